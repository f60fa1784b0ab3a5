/*
 * hal_f28335.h - the reference TMS320F28335 implementation of hal.h (hal_f28335.c): its set-up
 * calls and the choices it makes, for main.c and for docs/real-board.md.
 *
 *   clock      30 MHz crystal, PLL x10 / 2: SYSCLKOUT 150 MHz; eCAN module clock SYSCLKOUT / 2
 *   time       CPU timer 0 divided down by 150: 1 count per microsecond over the full 32 bits
 *   CAN        eCAN-A on GPIO30 (CANRXA) / GPIO31 (CANTXA), 1 Mbit/s, sample point 80 %
 *              mailboxes 0..3 receive CONTROL (0x010, exact match), 4..31 transmit
 *   sampling   ePWM1 is the excitation's time base (10 kHz); its SOCA, at the counter value of
 *              the envelope peak, starts ADC sequencer 1: ADCINA0 (sin) and ADCINB0 (cos) in
 *              simultaneous mode, one pair per trigger; the end of the sequence raises ADCINT
 */
#ifndef HIL_HAL_F28335_H
#define HIL_HAL_F28335_H

#include <stdint.h>

#define HAL_F28_SYSCLK_HZ UINT32_C(150000000)
#define HAL_F28_CAN_CLK_HZ UINT32_C(75000000) /* SYSCLKOUT / 2 */

/* 1 Mbit/s from 75 MHz, sample point 80 %:
 *   bit = 75 MHz / 1 Mbit/s = 75 module clocks = BRP x N, with BRP = BRPREG + 1 and
 *   N = 1 (sync) + TSEG1 + TSEG2 quanta, TSEG1 = TSEG1REG + 1, TSEG2 = TSEG2REG + 1.
 *   BRP 5 -> N = 15: TSEG1 11, TSEG2 3, sample point (1 + 11) / 15 = 80 % exactly.
 *   (BRP 3 -> N = 25 would need TSEG1 19 for 80 %, beyond its 16.) SJW 2 quanta (<= TSEG2). */
#define HAL_F28_CAN_BRPREG 4u
#define HAL_F28_CAN_TSEG1REG 10u
#define HAL_F28_CAN_TSEG2REG 2u
#define HAL_F28_CAN_SJWREG 1u

/* Mailboxes 0..3 all receive CONTROL: the eCAN stores a frame in the highest-numbered matching
 * mailbox that is free, or that has no overwrite protection (OPC, set on 1..3), so the four hold
 * up to four frames that arrive before the main loop reads them; the fifth overwrites mailbox 0
 * (CANRML). Mailboxes 4..31 transmit. */
#define HAL_F28_CAN_RX_FIRST 0u
#define HAL_F28_CAN_RX_LAST 3u
#define HAL_F28_CAN_TX_FIRST 4u
#define HAL_F28_CAN_TX_LAST 31u
#define HAL_F28_CONTROL_ID 0x010u

/* The excitation: ePWM1 counts up at SYSCLKOUT, one period per excitation period. */
#define HAL_F28_EXCITATION_HZ UINT32_C(10000)
#define HAL_F28_EPWM_TBPRD ((uint16_t)(HAL_F28_SYSCLK_HZ / HAL_F28_EXCITATION_HZ - 1u)) /* 14999 */
/* The counter value at the envelope peak: where the excitation generator (yours) puts it, found
 * once with a scope on the excitation and SOCA (or an ePWM pin set at CMPA). */
#ifndef HAL_F28_PEAK_TBCTR
#define HAL_F28_PEAK_TBCTR 3750u /* a quarter period: the peak of a sine that starts at TBCTR 0 */
#endif
/* SOCA on the 1st, 2nd or 3rd excitation peak: 10 000, 5 000 or 3 333.3 samples/s; only rates
 * that are exactly 10 kHz / n are produced (others: hal_sample_timer_start returns -1). */
#define HAL_F28_MAX_DIVIDER 3u

/* Timer 0: divide-down 149 (TDDRH:TDDR + 1 = 150 SYSCLKOUT cycles = 1 us per count). */
#define HAL_F28_TIMER_DIVIDE 150u

/* Watchdog off, PLL to 150 MHz, clocks to the peripherals used. First thing in main. */
void hal_f28335_init_clocks(void);

/* CPU timer 0, GPIO, eCAN-A, ADC and ePWM1, in that order (the ADC's power-up wait uses the
 * timer). The sample trigger is left off: hal_sample_timer_start turns it on. */
void hal_f28335_init(void);

#if defined(__TMS320C28XX__)
typedef __interrupt void (*hal_f28_isr_t)(void);
#else
typedef void (*hal_f28_isr_t)(void);
#endif

/* PIE vector of ADCINT to isr, PIE group 1 and CPU INT1 on, interrupts enabled globally. */
void hal_f28335_enable_sample_interrupt(hal_f28_isr_t isr);

#endif /* HIL_HAL_F28335_H */
