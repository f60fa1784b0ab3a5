/*
 * hal_f28335.c - hal.h on the TMS320F28335 (see hal_f28335.h for the choices it makes).
 *
 * Contexts (hal.h): hal_adc_read runs in the sample interrupt; everything else in the main loop
 * or at start-up. So nothing here masks interrupts or guards a read-modify-write: the only
 * state shared with the interrupt is the ADC result registers, which it alone reads.
 */
#include "hal_f28335.h"

#include "f28335_regs.h"
#include "hal.h"

#define PLL_DIV 10u /* 30 MHz x 10 / 2 = 150 MHz */
#define RX_MASK UINT32_C(0x0000000F) /* mailboxes 0..3 */
#define RX_OPC UINT32_C(0x0000000E)  /* 1..3 protected: a new frame moves on to the next one down */
#define TX_MASK UINT32_C(0xFFFFFFF0) /* mailboxes 4..31 */
#define TPL_NONE 32u
#define ADC_POWER_UP_US 5000u

/* The transmit priority of the frame queued last, while frames are pending (TPL_NONE when the
 * eCAN had nothing pending). Main loop only. */
static uint16_t last_tpl = TPL_NONE;
/* The receive mailboxes pending when last looked at, not yet read. Main loop only. */
static uint32_t rx_unread;

static void wait_us(uint32_t us)
{
    uint32_t t0 = hal_time_us();
    while ((uint32_t)(hal_time_us() - t0) < us) {
        F28_HOST_SETTLE();
    }
}

void hal_f28335_init_clocks(void)
{
    F28_EALLOW();
    F28_SYSCTRL.wdcr = F28_WDCR_DISABLE;
    /* With the oscillator missing (MCLKSTS) the device runs in limp mode and the PLL must not
     * be touched; the board then runs slow, and the conformance suite's rate check says so. */
    if ((F28_SYSCTRL.pllsts & F28_PLLSTS_MCLKSTS) == 0u && (F28_SYSCTRL.pllcr & 0x000Fu) != PLL_DIV) {
        F28_SYSCTRL.pllsts = (uint16_t)(F28_SYSCTRL.pllsts & ~F28_PLLSTS_DIVSEL_MASK); /* /4 while PLLCR changes */
        F28_SYSCTRL.pllsts = (uint16_t)(F28_SYSCTRL.pllsts | F28_PLLSTS_MCLKOFF);
        F28_SYSCTRL.pllcr = PLL_DIV;
        while ((F28_SYSCTRL.pllsts & F28_PLLSTS_PLLLOCKS) == 0u) {
            F28_HOST_SETTLE();
        }
        F28_SYSCTRL.pllsts = (uint16_t)(F28_SYSCTRL.pllsts & ~F28_PLLSTS_MCLKOFF);
    }
    F28_SYSCTRL.pllsts = (uint16_t)((F28_SYSCTRL.pllsts & ~F28_PLLSTS_DIVSEL_MASK) | F28_PLLSTS_DIVSEL_2);
    F28_SYSCTRL.hispcp = 3u; /* HSPCLK = 150 MHz / (2 x 3) = 25 MHz, the ADC's maximum clock */
    F28_SYSCTRL.pclkcr0 = (uint16_t)((F28_SYSCTRL.pclkcr0 | F28_PCLKCR0_ADCENCLK | F28_PCLKCR0_ECANAENCLK) &
                                     ~F28_PCLKCR0_TBCLKSYNC); /* ePWM time bases held until set up */
    F28_SYSCTRL.pclkcr1 = (uint16_t)(F28_SYSCTRL.pclkcr1 | F28_PCLKCR1_EPWM1ENCLK);
    F28_SYSCTRL.pclkcr3 = (uint16_t)(F28_SYSCTRL.pclkcr3 | F28_PCLKCR3_CPUTIMER0ENCLK | F28_PCLKCR3_GPIOINENCLK);
    F28_EDIS();
}

/* --- time: CPU timer 0 at 1 MHz over the full 32 bits ------------------------------------------- */

static void timer0_init(void)
{
    F28_CPUTIMER0.tcr = F28_TCR_TSS;
    F28_CPUTIMER0.prd = UINT32_C(0xFFFFFFFF); /* TIM runs PRD .. 0 and reloads: a period of 2^32 counts */
    F28_CPUTIMER0.tpr = (uint16_t)((HAL_F28_TIMER_DIVIDE - 1u) & 0xFFu);
    F28_CPUTIMER0.tprh = (uint16_t)(((HAL_F28_TIMER_DIVIDE - 1u) >> 8) & 0xFFu);
    F28_CPUTIMER0.tcr = F28_TCR_TSS | F28_TCR_TRB; /* load TIM and the prescaler */
    F28_CPUTIMER0.tcr = F28_TCR_FREE;             /* TSS = 0: count */
}

uint32_t hal_time_us(void)
{
    /* TIM counts down one per microsecond; its complement counts up, 0 .. 2^32 - 1, and wraps
     * exactly when TIM reloads. One 32-bit read: the two halves cannot tear. */
    return (uint32_t)~F28_CPUTIMER0.tim;
}

/* --- CAN: eCAN-A ------------------------------------------------------------------------------- */

static void gpio_init(void)
{
    F28_EALLOW();
    /* GPIO30 = CANRXA and GPIO31 = CANTXA (pin function 1), pull-ups on, GPIO30's input not
     * qualified (asynchronous: the eCAN samples the bus itself) */
    F28_GPIO_CTRL.gpapud &= ~((UINT32_C(1) << 30) | (UINT32_C(1) << 31));
    F28_GPIO_CTRL.gpaqsel2 |= UINT32_C(3) << 28;
    F28_GPIO_CTRL.gpamux2 = (F28_GPIO_CTRL.gpamux2 & ~(UINT32_C(0xF) << 28)) | (UINT32_C(1) << 28) | (UINT32_C(1) << 30);
    F28_EDIS();
}

static void ecan_init(void)
{
    uint16_t n;

    F28_EALLOW();
    F28_ECANA.cantioc = F28_CANTIOC_TXFUNC;
    F28_ECANA.canrioc = F28_CANRIOC_RXFUNC;
    F28_ECANA.canmc = F28_CANMC_SCB;
    F28_EDIS();
    for (n = 0u; n < F28_ECAN_MBOXES; ++n) {
        F28_ECANA_MBOX[n].msgctrl = 0u; /* message RAM is not initialised at reset */
    }
    F28_ECANA.canme = 0u;
    F28_WRITE1_CLEAR(F28_ECANA.canta, UINT32_C(0xFFFFFFFF));
    F28_WRITE1_CLEAR(F28_ECANA.canrmp, UINT32_C(0xFFFFFFFF));
    F28_WRITE1_CLEAR(F28_ECANA.cangif0, UINT32_C(0xFFFFFFFF));
    F28_WRITE1_CLEAR(F28_ECANA.cangif1, UINT32_C(0xFFFFFFFF));

    F28_EALLOW();
    F28_ECANA.canmc |= F28_CANMC_CCR;
    while ((F28_ECANA.canes & F28_CANES_CCE) == 0u) {
        F28_HOST_SETTLE();
    }
    F28_ECANA.canbtc = F28_CANBTC(HAL_F28_CAN_BRPREG, HAL_F28_CAN_SJWREG, HAL_F28_CAN_TSEG1REG, HAL_F28_CAN_TSEG2REG);
    F28_ECANA.canmc &= ~F28_CANMC_CCR;
    while ((F28_ECANA.canes & F28_CANES_CCE) != 0u) {
        F28_HOST_SETTLE();
    }
    /* DBO: payload byte 0 in MDL bits 7:0, sent first; ABO: back on the bus after bus-off by
     * itself (128 x 11 recessive bits), so a board unplugged and plugged back resumes alone */
    F28_ECANA.canmc |= F28_CANMC_DBO | F28_CANMC_ABO;
    F28_EDIS();

    for (n = HAL_F28_CAN_RX_FIRST; n <= HAL_F28_CAN_RX_LAST; ++n) {
        F28_ECANA_MBOX[n].msgid = (uint32_t)HAL_F28_CONTROL_ID << F28_MSGID_STD_SHIFT; /* AME 0: only this id */
    }
    F28_ECANA.canopc = RX_OPC;
    F28_ECANA.canmd = RX_MASK; /* 0..3 receive, 4..31 transmit */
    F28_ECANA.canme = RX_MASK; /* transmit mailboxes are enabled as they are loaded */
    rx_unread = 0u;
    last_tpl = TPL_NONE;
}

int hal_can_send(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    uint32_t pending = F28_ECANA.cantrs & TX_MASK;
    uint32_t bit = 0u, lo = 0u, hi = 0u;
    uint16_t n, i, tpl;
    volatile struct f28_ecan_mbox *mb;

    if (dlc > HAL_CAN_MAX_DLC || id > 0x7FFu) {
        return -1;
    }
    /* Order: with several mailboxes pending, the eCAN sends the one of highest TPL first (then
     * the highest-numbered), not the oldest. Each frame gets a TPL below every pending one, so
     * frames leave in the order they were queued; the count restarts at 31 whenever the eCAN
     * has sent everything. 32 frames queued with the bus never catching up in between, or 31
     * pending at once, mean the bus is not taking frames: the frame is refused (lost). */
    if (pending == 0u) {
        last_tpl = TPL_NONE;
    }
    if (last_tpl == 0u) {
        return -1;
    }
    tpl = (uint16_t)(last_tpl - 1u);
    for (n = HAL_F28_CAN_TX_LAST; n >= HAL_F28_CAN_TX_FIRST; --n) {
        if ((pending & (UINT32_C(1) << n)) == 0u) {
            bit = UINT32_C(1) << n;
            break;
        }
    }
    if (bit == 0u) {
        return -1;
    }
    for (i = 0u; i < 4u; ++i) { /* each payload byte is masked: a uint8_t is 16 bits on the C28x */
        if (i < dlc) {
            lo |= ((uint32_t)data[i] & UINT32_C(0xFF)) << (8u * i);
        }
        if (i + 4u < dlc) {
            hi |= ((uint32_t)data[i + 4u] & UINT32_C(0xFF)) << (8u * i);
        }
    }
    mb = &F28_ECANA_MBOX[n];
    F28_ECANA.canme &= ~bit; /* the identifier can be written only with the mailbox disabled */
    mb->msgid = (uint32_t)id << F28_MSGID_STD_SHIFT;
    mb->msgctrl = ((uint32_t)tpl << F28_MSGCTRL_TPL_SHIFT) | (uint32_t)dlc;
    mb->mdl = lo;
    mb->mdh = hi;
    F28_ECANA.canme |= bit;
    F28_WRITE1_CLEAR(F28_ECANA.canta, bit); /* the acknowledge of the mailbox's previous frame */
    F28_WRITE1_SET(F28_ECANA.cantrs, bit);  /* this request alone */
    last_tpl = tpl;
    return 0;
}

int hal_can_receive(uint16_t *id, uint8_t *data, uint8_t *dlc)
{
    volatile struct f28_ecan_mbox *mb;
    uint32_t lo, hi, bit = 0u;
    uint16_t i, n;

    /* Frames fill the free receive mailboxes from the highest number down, so reading a snapshot
     * of the pending ones from the highest down, and taking a new snapshot only when it is used
     * up, returns them in the order they arrived, also when more arrive while it is read. */
    if (rx_unread == 0u) {
        rx_unread = F28_ECANA.canrmp & RX_MASK;
        if (rx_unread == 0u) {
            return 0;
        }
    }
    for (n = HAL_F28_CAN_RX_LAST + 1u; n-- > HAL_F28_CAN_RX_FIRST;) {
        if ((rx_unread & (UINT32_C(1) << n)) != 0u) {
            bit = UINT32_C(1) << n;
            break;
        }
    }
    rx_unread &= ~bit;
    mb = &F28_ECANA_MBOX[n];
    *id = (uint16_t)((mb->msgid >> F28_MSGID_STD_SHIFT) & 0x7FFu);
    n = (uint16_t)(mb->msgctrl & 0xFu);
    if (n > HAL_CAN_MAX_DLC) {
        n = HAL_CAN_MAX_DLC; /* DLC 9..15 still carries 8 bytes on classic CAN */
    }
    lo = mb->mdl;
    hi = mb->mdh;
    F28_WRITE1_CLEAR(F28_ECANA.canrmp, bit); /* the mailbox may take the next frame */
    for (i = 0u; i < n; ++i) {
        data[i] = (uint8_t)(((i < 4u ? lo : hi) >> (8u * (i & 3u))) & 0xFFu);
    }
    *dlc = (uint8_t)n;
    return 1;
}

/* --- sampling: ePWM1 SOCA at the excitation peak starts ADC sequencer 1 --------------------------- */

static void adc_init(void)
{
    /* Calibration (ADCREFSEL, ADCOFFTRIM) is loaded by the boot ROM's call of TI's ADC_cal; a
     * debugger session that bypasses the boot ROM must load it itself. */
    F28_ADC.adctrl3 = F28_ADCTRL3_ADCBGRFDN | F28_ADCTRL3_ADCPWDN | F28_ADCTRL3_SMODE_SEL; /* ADCCLK = HSPCLK */
    wait_us(ADC_POWER_UP_US); /* band gap, reference and converter power up */
    F28_ADC.adctrl1 = F28_ADCTRL1_ACQ_PS(3u); /* acquisition 4 ADCCLK = 160 ns; SEQ1 alone, start-stop */
    F28_ADC.adcmaxconv = 0u;   /* one conversion pair per trigger */
    F28_ADC.adcchselseq1 = 0u; /* CONV00: ADCINA0 (sin) with ADCINB0 (cos), into ADCRESULT0/1 */
    F28_ADC.adctrl2 = F28_ADCTRL2_EPWM_SOCA_SEQ1 | F28_ADCTRL2_INT_ENA_SEQ1; /* interrupt at every end of sequence */
}

static void epwm_init(void)
{
    F28_EPWM1.tbctl = F28_TBCTL_UP | F28_TBCTL_FREE_RUN; /* TBCLK = SYSCLKOUT */
    F28_EPWM1.tbprd = HAL_F28_EPWM_TBPRD;
    F28_EPWM1.tbctr = 0u;
    F28_EPWM1.cmpa = HAL_F28_PEAK_TBCTR;
    F28_EPWM1.etsel = F28_ETSEL_SOCASEL_CMPA_UP; /* SOCAEN off until a run starts */
    F28_EPWM1.etps = (uint16_t)(1u << F28_ETPS_SOCAPRD_SHIFT);
    F28_EALLOW();
    F28_SYSCTRL.pclkcr0 = (uint16_t)(F28_SYSCTRL.pclkcr0 | F28_PCLKCR0_TBCLKSYNC); /* time bases run */
    F28_EDIS();
}

void hal_f28335_init(void)
{
    timer0_init();
    gpio_init();
    ecan_init();
    adc_init();
    epwm_init();
}

int hal_sample_timer_start(uint32_t sample_rate_hz)
{
    uint32_t divider;

    if (sample_rate_hz == 0u || HAL_F28_EXCITATION_HZ % sample_rate_hz != 0u) {
        return -1;
    }
    divider = HAL_F28_EXCITATION_HZ / sample_rate_hz;
    if (divider > HAL_F28_MAX_DIVIDER) {
        return -1;
    }
    F28_EPWM1.etps = (uint16_t)((F28_EPWM1.etps & ~F28_ETPS_SOCAPRD_MASK) | (uint16_t)(divider << F28_ETPS_SOCAPRD_SHIFT));
    F28_EPWM1.etclr = F28_ETCLR_SOCA;
    F28_ADC.adctrl2 = (uint16_t)(F28_ADC.adctrl2 | F28_ADCTRL2_RST_SEQ1); /* start again from CONV00 */
    F28_ADC.adcst = F28_ADCST_INT_SEQ1_CLR;
    F28_EPWM1.etsel = (uint16_t)(F28_EPWM1.etsel | F28_ETSEL_SOCAEN);
    return 0;
}

void hal_sample_timer_stop(void)
{
    F28_EPWM1.etsel = (uint16_t)(F28_EPWM1.etsel & ~F28_ETSEL_SOCAEN);
}

void hal_adc_read(uint16_t *code_sin, uint16_t *code_cos)
{
    *code_sin = (uint16_t)(F28_ADC.adcresult[0] >> 4); /* results are left-justified */
    *code_cos = (uint16_t)(F28_ADC.adcresult[1] >> 4);
}

/* --- interrupts ---------------------------------------------------------------------------------- */

void hal_f28335_enable_sample_interrupt(hal_f28_isr_t isr)
{
    uint16_t g;

    F28_DINT();
    F28_PIE_CTRL.piectrl = 0u;
    for (g = 0u; g < 12u; ++g) {
        F28_PIE_CTRL.group[g].ier = 0u;
        F28_PIE_CTRL.group[g].ifr = 0u;
    }
    F28_CPU_IER = 0u;
    F28_CPU_IFR = 0u;
    F28_EALLOW();
    F28_PIE_VECT[F28_PIE_VECT_ADCINT] = isr;
    F28_EDIS();
    F28_PIE_CTRL.piectrl = F28_PIECTRL_ENPIE;
    F28_PIE_CTRL.group[0].ier = F28_PIE_INT1_6; /* only ADCINT: no other vector can be taken */
    F28_CPU_IER = 0x0001u;                      /* CPU INT1 = PIE group 1 */
    F28_EINT();
}
