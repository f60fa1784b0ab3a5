/*
 * f28335_regs.h - the TMS320F28335 registers hal_f28335.c and main.c use, and nothing else.
 *
 * Written for this project from the register maps in TI's TMS320F28335 data manual and its 2833x
 * reference guides (eCAN, ADC, ePWM, system control and interrupts); not TI's device support
 * headers, whose names it deliberately does not use. Check an offset against those documents
 * before trusting it on a new board: the host tests can check the code's logic, not the map. Registers are
 * described as plain 16- and 32-bit words with masks for their fields (no bit-fields: their
 * layout is the compiler's choice, and the eCAN must be accessed 32 bits at a time anyway).
 * Offsets are in 16-bit words, as the C28x addresses memory; every 32-bit register is at an even
 * offset, where the C28x compiler puts a uint32_t.
 *
 * On the part (__TMS320C28XX__) each block is the memory at its address. Anywhere else the blocks
 * are ordinary objects (f28335/regs_host.c), so the HAL compiles and can be exercised on a host;
 * F28_HOST_SETTLE() then lets that host model update the status bits the HAL waits on.
 */
#ifndef HIL_F28335_REGS_H
#define HIL_F28335_REGS_H

#include <stdint.h>

/* --- CPU timer 0 (0x0C00) ------------------------------------------------------------------- */
struct f28_cputimer {
    uint32_t tim;   /* 0x00 counter, counts down */
    uint32_t prd;   /* 0x02 period: TIM reloads from it after reaching 0 */
    uint16_t tcr;   /* 0x04 control */
    uint16_t rsvd0; /* 0x05 */
    uint16_t tpr;   /* 0x06 prescale: TDDR (7:0) divide-down, PSC (15:8) its counter */
    uint16_t tprh;  /* 0x07 prescale high: TDDRH (7:0), PSCH (15:8) */
};
#define F28_TCR_TSS 0x0010u  /* stop */
#define F28_TCR_TRB 0x0020u  /* reload TIM from PRD and PSC from TDDR */
#define F28_TCR_FREE 0x0800u /* keep running when the debugger halts the CPU */

/* --- PIE (0x0CE0) and its vector table (0x0D00) ---------------------------------------------- */
struct f28_pie_ctrl {
    uint16_t piectrl; /* 0x00 ENPIE (bit 0) */
    uint16_t pieack;  /* 0x01 write 1 to acknowledge a group */
    struct {
        uint16_t ier;
        uint16_t ifr;
    } group[12];      /* 0x02.. PIEIERx, PIEIFRx */
};
#define F28_PIECTRL_ENPIE 0x0001u
#define F28_PIEACK_GROUP1 0x0001u
#define F28_PIE_INT1_6 0x0020u   /* ADCINT in group 1 (PIEIER1 bit 5) */
#define F28_PIE_VECT_ADCINT 37u  /* vector number of INT1.6: 32 + 6 - 1 */
#define F28_PIE_VECTORS 128u
#if defined(__TMS320C28XX__)
typedef __interrupt void (*f28_isr_t)(void);
#else
typedef void (*f28_isr_t)(void);
#endif

/* --- eCAN-A control (0x6000) and mailboxes (0x6100): 32-bit access only ---------------------- */
struct f28_ecan {
    uint32_t canme;  /* 0x00 mailbox enable */
    uint32_t canmd;  /* 0x02 mailbox direction: 1 receive */
    uint32_t cantrs; /* 0x04 transmit request set: write 1 sets, the module clears when sent */
    uint32_t cantrr; /* 0x06 transmit request reset */
    uint32_t canta;  /* 0x08 transmit acknowledge: write 1 clears */
    uint32_t canaa;  /* 0x0A abort acknowledge */
    uint32_t canrmp; /* 0x0C received message pending: write 1 clears */
    uint32_t canrml; /* 0x0E received message lost */
    uint32_t canrfp; /* 0x10 remote frame pending */
    uint32_t cangam; /* 0x12 global acceptance mask */
    uint32_t canmc;  /* 0x14 master control */
    uint32_t canbtc; /* 0x16 bit timing */
    uint32_t canes;  /* 0x18 error and status */
    uint32_t cantec; /* 0x1A */
    uint32_t canrec; /* 0x1C */
    uint32_t cangif0; /* 0x1E */
    uint32_t cangim; /* 0x20 */
    uint32_t cangif1; /* 0x22 */
    uint32_t canmim; /* 0x24 */
    uint32_t canmil; /* 0x26 */
    uint32_t canopc; /* 0x28 overwrite protection */
    uint32_t cantioc; /* 0x2A TX pin I/O control */
    uint32_t canrioc; /* 0x2C RX pin I/O control */
};
struct f28_ecan_mbox {
    uint32_t msgid;   /* standard id in 28:18, AME 30, IDE 31 */
    uint32_t msgctrl; /* DLC 3:0, RTR 4, TPL 12:8 */
    uint32_t mdl;     /* data bytes 0..3 */
    uint32_t mdh;     /* data bytes 4..7 */
};
#define F28_CANMC_ABO UINT32_C(0x00000080) /* auto bus-on after bus-off */
#define F28_CANMC_DBO UINT32_C(0x00000400) /* data byte order: least significant byte first */
#define F28_CANMC_CCR UINT32_C(0x00001000) /* change configuration request (bit timing) */
#define F28_CANMC_SCB UINT32_C(0x00002000) /* eCAN mode: 32 mailboxes */
#define F28_CANES_CCE UINT32_C(0x00000010) /* configuration change enabled */
#define F28_CANTIOC_TXFUNC UINT32_C(0x00000008)
#define F28_CANRIOC_RXFUNC UINT32_C(0x00000008)
#define F28_CANBTC(brpreg, sjwreg, tseg1reg, tseg2reg) \
    (((uint32_t)(brpreg) << 16) | ((uint32_t)(sjwreg) << 8) | ((uint32_t)(tseg1reg) << 3) | (uint32_t)(tseg2reg))
#define F28_MSGID_STD_SHIFT 18u
#define F28_MSGCTRL_TPL_SHIFT 8u
#define F28_ECAN_MBOXES 32u

/* --- ePWM1 (0x6800) ----------------------------------------------------------------------------- */
struct f28_epwm {
    uint16_t tbctl;   /* 0x00 CTRMODE 1:0, PHSEN 2, HSPCLKDIV 9:7, CLKDIV 12:10, FREE_SOFT 15:14 */
    uint16_t tbsts;   /* 0x01 */
    uint16_t tbphshr; /* 0x02 */
    uint16_t tbphs;   /* 0x03 */
    uint16_t tbctr;   /* 0x04 */
    uint16_t tbprd;   /* 0x05 */
    uint16_t rsvd0;   /* 0x06 */
    uint16_t cmpctl;  /* 0x07 */
    uint16_t cmpahr;  /* 0x08 */
    uint16_t cmpa;    /* 0x09 */
    uint16_t cmpb;    /* 0x0A */
    uint16_t rsvd1[14]; /* 0x0B..0x18 action qualifier, dead band, trip zone: not used here */
    uint16_t etsel;   /* 0x19 SOCASEL 10:8, SOCAEN 11 */
    uint16_t etps;    /* 0x1A SOCAPRD 9:8: SOCA on the 1st, 2nd or 3rd event */
    uint16_t etflg;   /* 0x1B */
    uint16_t etclr;   /* 0x1C SOCA 2: write 1 clears */
};
#define F28_TBCTL_UP 0x0000u            /* CTRMODE up-count, TBCLK = SYSCLKOUT (dividers 0) */
#define F28_TBCTL_FREE_RUN 0xC000u      /* FREE_SOFT: keep running when the debugger halts */
#define F28_ETSEL_SOCASEL_CMPA_UP 0x0400u /* SOCA when TBCTR = CMPA while counting up */
#define F28_ETSEL_SOCAEN 0x0800u
#define F28_ETSEL_SOCASEL_MASK 0x0700u
#define F28_ETPS_SOCAPRD_SHIFT 8u
#define F28_ETPS_SOCAPRD_MASK 0x0300u
#define F28_ETCLR_SOCA 0x0004u

/* --- ADC (0x7100) ------------------------------------------------------------------------------ */
struct f28_adc {
    uint16_t adctrl1;      /* 0x00 ACQ_PS 11:8, CPS 7, CONT_RUN 6, SEQ_CASC 4 */
    uint16_t adctrl2;      /* 0x01 RST_SEQ1 14, INT_ENA_SEQ1 11, EPWM_SOCA_SEQ1 8 */
    uint16_t adcmaxconv;   /* 0x02 MAX_CONV1 3:0 */
    uint16_t adcchselseq1; /* 0x03 CONV00 3:0 */
    uint16_t adcchselseq2; /* 0x04 */
    uint16_t adcchselseq3; /* 0x05 */
    uint16_t adcchselseq4; /* 0x06 */
    uint16_t adcaseqsr;    /* 0x07 */
    uint16_t adcresult[16]; /* 0x08..0x17 results, left-justified (code in 15:4) */
    uint16_t adctrl3;      /* 0x18 ADCBGRFDN 7:6, ADCPWDN 5, ADCCLKPS 4:1, SMODE_SEL 0 */
    uint16_t adcst;        /* 0x19 INT_SEQ1_CLR 4: write 1 clears */
};
#define F28_ADCTRL1_ACQ_PS(n) ((uint16_t)((n) << 8))
#define F28_ADCTRL2_EPWM_SOCA_SEQ1 0x0100u
#define F28_ADCTRL2_INT_ENA_SEQ1 0x0800u
#define F28_ADCTRL2_RST_SEQ1 0x4000u
#define F28_ADCTRL3_SMODE_SEL 0x0001u
#define F28_ADCTRL3_ADCPWDN 0x0020u
#define F28_ADCTRL3_ADCBGRFDN 0x00C0u
#define F28_ADCST_INT_SEQ1_CLR 0x0010u

/* --- system control (0x7010) ------------------------------------------------------------------- */
struct f28_sysctrl {
    uint16_t xclk;     /* 0x00 */
    uint16_t pllsts;   /* 0x01 PLLLOCKS 0, MCLKSTS 3, MCLKOFF 6, DIVSEL 8:7 */
    uint16_t rsvd0[8]; /* 0x02..0x09 */
    uint16_t hispcp;   /* 0x0A high-speed peripheral clock (ADC) prescaler */
    uint16_t lospcp;   /* 0x0B */
    uint16_t pclkcr0;  /* 0x0C TBCLKSYNC 2, ADCENCLK 3, ECANAENCLK 14 */
    uint16_t pclkcr1;  /* 0x0D EPWM1ENCLK 0 */
    uint16_t lpmcr0;   /* 0x0E */
    uint16_t rsvd1;    /* 0x0F */
    uint16_t pclkcr3;  /* 0x10 CPUTIMER0ENCLK 8, GPIOINENCLK 13 */
    uint16_t pllcr;    /* 0x11 DIV 3:0 */
    uint16_t scsr;     /* 0x12 */
    uint16_t wdcntr;   /* 0x13 */
    uint16_t rsvd2;    /* 0x14 */
    uint16_t wdkey;    /* 0x15 */
    uint16_t rsvd3[3]; /* 0x16..0x18 */
    uint16_t wdcr;     /* 0x19 */
};
#define F28_PLLSTS_PLLLOCKS 0x0001u
#define F28_PLLSTS_MCLKSTS 0x0008u
#define F28_PLLSTS_MCLKOFF 0x0040u
#define F28_PLLSTS_DIVSEL_MASK 0x0180u
#define F28_PLLSTS_DIVSEL_2 0x0100u /* SYSCLKOUT = OSCCLK x DIV / 2 */
#define F28_PCLKCR0_TBCLKSYNC 0x0004u
#define F28_PCLKCR0_ADCENCLK 0x0008u
#define F28_PCLKCR0_ECANAENCLK 0x4000u
#define F28_PCLKCR1_EPWM1ENCLK 0x0001u
#define F28_PCLKCR3_CPUTIMER0ENCLK 0x0100u
#define F28_PCLKCR3_GPIOINENCLK 0x2000u
#define F28_WDCR_DISABLE 0x0068u /* WDDIS with the check bits 101 */

/* --- GPIO control (0x6F80): port A, 32-bit registers --------------------------------------------- */
struct f28_gpio_ctrl {
    uint32_t gpactrl;  /* 0x00 */
    uint32_t gpaqsel1; /* 0x02 */
    uint32_t gpaqsel2; /* 0x04 GPIO16..31 input qualification, 2 bits each */
    uint32_t gpamux1;  /* 0x06 */
    uint32_t gpamux2;  /* 0x08 GPIO16..31 pin function, 2 bits each */
    uint32_t gpadir;   /* 0x0A */
    uint32_t gpapud;   /* 0x0C pull-up disable: 0 enables */
};

/* Flag registers where a 1 written acts on its bit (clears it, or sets it) and a 0 leaves its bit
 * alone, such as CANTA, CANRMP (clear) and CANTRS (set). On the part that is a plain write of the
 * bits; registers that are memory need the effect spelled out. */
#if defined(__TMS320C28XX__)
#define F28_WRITE1_CLEAR(reg, bits) ((reg) = (bits))
#define F28_WRITE1_SET(reg, bits) ((reg) = (bits))
#else
#define F28_WRITE1_CLEAR(reg, bits) ((reg) &= ~(bits))
#define F28_WRITE1_SET(reg, bits) ((reg) |= (bits))
#endif

#if defined(__TMS320C28XX__)
#define F28_BLOCK(type, address) (*(volatile struct type *)(address))
#define F28_CPUTIMER0 F28_BLOCK(f28_cputimer, 0x0C00u)
#define F28_PIE_CTRL F28_BLOCK(f28_pie_ctrl, 0x0CE0u)
#define F28_PIE_VECT ((volatile f28_isr_t *)0x0D00u)
#define F28_ECANA F28_BLOCK(f28_ecan, 0x6000u)
#define F28_ECANA_MBOX ((volatile struct f28_ecan_mbox *)0x6100u)
#define F28_EPWM1 F28_BLOCK(f28_epwm, 0x6800u)
#define F28_GPIO_CTRL F28_BLOCK(f28_gpio_ctrl, 0x6F80u)
#define F28_SYSCTRL F28_BLOCK(f28_sysctrl, 0x7010u)
#define F28_ADC F28_BLOCK(f28_adc, 0x7100u)
extern __cregister volatile unsigned int IER;
extern __cregister volatile unsigned int IFR;
#define F28_CPU_IER IER
#define F28_CPU_IFR IFR
#define F28_EALLOW() __asm(" EALLOW")
#define F28_EDIS() __asm(" EDIS")
#define F28_EINT() __asm(" clrc INTM")
#define F28_DINT() __asm(" setc INTM")
#define F28_INTERRUPT __interrupt
#define F28_HOST_SETTLE() ((void)0)
#else
extern volatile struct f28_cputimer f28_cputimer0;
extern volatile struct f28_pie_ctrl f28_pie_ctrl;
extern volatile f28_isr_t f28_pie_vect[F28_PIE_VECTORS];
extern volatile struct f28_ecan f28_ecana;
extern volatile struct f28_ecan_mbox f28_ecana_mbox[F28_ECAN_MBOXES];
extern volatile struct f28_epwm f28_epwm1;
extern volatile struct f28_gpio_ctrl f28_gpio_ctrl;
extern volatile struct f28_sysctrl f28_sysctrl;
extern volatile struct f28_adc f28_adc;
extern volatile uint16_t f28_cpu_ier, f28_cpu_ifr, f28_cpu_intm, f28_cpu_eallow;
void f28_host_settle(void);
#define F28_CPUTIMER0 f28_cputimer0
#define F28_PIE_CTRL f28_pie_ctrl
#define F28_PIE_VECT f28_pie_vect
#define F28_ECANA f28_ecana
#define F28_ECANA_MBOX f28_ecana_mbox
#define F28_EPWM1 f28_epwm1
#define F28_GPIO_CTRL f28_gpio_ctrl
#define F28_SYSCTRL f28_sysctrl
#define F28_ADC f28_adc
#define F28_CPU_IER f28_cpu_ier
#define F28_CPU_IFR f28_cpu_ifr
#define F28_EALLOW() (f28_cpu_eallow = 1u)
#define F28_EDIS() (f28_cpu_eallow = 0u)
#define F28_EINT() (f28_cpu_intm = 0u)
#define F28_DINT() (f28_cpu_intm = 1u)
#define F28_INTERRUPT
#define F28_HOST_SETTLE() f28_host_settle()
#endif

#endif /* HIL_F28335_REGS_H */
