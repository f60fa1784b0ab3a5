/*
 * main.c - the hil board on a TMS320F28335: start-up order, the sample interrupt, the main loop.
 *
 * Build with src/board.c, src/tracking_loop.c, src/fault_supervisor.c, generated/hil.c and f28335/hal_f28335.c, include
 * paths include/, generated/ and f28335/ (firmware_stub/README.md, docs/real-board.md).
 * HIL_BOARD_LOOP picks the float32 loop run on board: 0 none (the default: the bench demodulates
 * the ENVELOPE stream on the PC), 2 the type II loop, 3 the type III PLL (generated/loop_coeffs.h).
 */
#include "board.h"
#include "f28335_regs.h"
#include "hal_f28335.h"
#include "loop_coeffs.h"

#ifndef HIL_BOARD_LOOP
#define HIL_BOARD_LOOP 0
#endif

/* The board's state: written by the sample interrupt and the main loop, each its own fields
 * (board.h). Not static, so a host test can reach it. */
hil_board_t hil_board;

static const hil_loop_coeffs_t *board_loop(void)
{
    switch (HIL_BOARD_LOOP) {
    case 2:
        return &HIL_LOOP_TYPE2;
    case 3:
        return &HIL_LOOP_TYPE3;
    default:
        return 0;
    }
}

/* ADCINT: sequencer 1 has converted the pair ePWM1's SOCA started at an excitation peak. */
F28_INTERRUPT void hil_sample_isr(void);
F28_INTERRUPT void hil_sample_isr(void)
{
    (void)hil_board_on_sample(&hil_board);
    F28_ADC.adctrl2 = (uint16_t)(F28_ADC.adctrl2 | F28_ADCTRL2_RST_SEQ1); /* back to CONV00 for the next SOC */
    F28_ADC.adcst = F28_ADCST_INT_SEQ1_CLR;
    F28_PIE_CTRL.pieack = F28_PIEACK_GROUP1;
}

/* Everything before the main loop, in this order: clocks first (the PLL), then the peripherals
 * (the timer before the ADC, whose power-up wait it times), then the board, which reads the
 * clock, then the interrupt, last, when everything it touches is ready. */
void hil_start(void);
void hil_start(void)
{
    F28_DINT();
    hal_f28335_init_clocks();
    hal_f28335_init();
    hil_board_init(&hil_board);
    hil_board_set_loop(&hil_board, board_loop());
    hil_board_set_detection(&hil_board, &HIL_DETECTION); /* the scenario's [detection]: LOS, DOS, LOT in ESTIMATE_BOARD */
    hal_f28335_enable_sample_interrupt(hil_sample_isr);
}

int main(void)
{
    hil_start();
    for (;;) {
        hil_board_poll(&hil_board); /* at least every 10 ms; spinning, every few microseconds */
    }
}
