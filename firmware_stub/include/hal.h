/*
 * hal.h - what a board must provide to run the hil firmware (board.c).
 *
 * Five groups of functions, all called from board.c only. On a TMS320F28335 they map onto the
 * eCAN-A mailboxes, the ADC sequencer triggered by an ePWM at the excitation peak, and CPU timer 0
 * (see firmware_stub/README.md). On this machine, host/hal_host.c implements them with queues
 * that the stand-in board (hil/board.py) fills and drains.
 *
 * Contract:
 * - All functions are non-blocking and return at once.
 * - hal_can_send and hal_adc_read may be called from the sample interrupt; hal_can_receive and
 *   hal_time_us from the main loop. A HAL needs no other synchronisation with board.c.
 */
#ifndef HIL_HAL_H
#define HIL_HAL_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define HAL_CAN_MAX_DLC 8u /* classic CAN 2.0: the eCAN has no CAN FD */

/* --- CAN (classic, 11-bit identifiers) ---------------------------------------------------- */

/* Queue one data frame for transmission. Returns 0 when queued, -1 when no mailbox is free
 * (the frame is dropped and the board counts it as lost). dlc <= 8. */
int hal_can_send(uint16_t id, const uint8_t *data, uint8_t dlc);

/* Take one received frame if there is one: returns 1 and fills id, data[0..dlc-1], dlc;
 * returns 0 when nothing is pending. Only CONTROL (0x010) needs to pass the acceptance filter. */
int hal_can_receive(uint16_t *id, uint8_t *data, uint8_t *dlc);

/* --- ADC ------------------------------------------------------------------------------------ */

/* The latest simultaneous conversion of the sin and cos envelopes, taken at the excitation peak:
 * 12-bit codes 0..4095, code 2048 = 0 V (+-3 V conditioned onto the ADC's 0..3 V input). */
void hal_adc_read(uint16_t *code_sin, uint16_t *code_cos);

/* --- sample timer ----------------------------------------------------------------------------- */

/* Start the sample trigger at sample_rate_hz (one conversion per excitation peak): after this,
 * the board's sample interrupt calls hil_board_on_sample once per conversion. Returns 0, or -1 if
 * the rate cannot be produced (the board then reports CONFIG_ERROR). */
int hal_sample_timer_start(uint32_t sample_rate_hz);

/* Stop the sample trigger: no more hil_board_on_sample calls until the next start. */
void hal_sample_timer_stop(void);

/* --- time ------------------------------------------------------------------------------------- */

/* A free-running microsecond counter over the full 32 bits: it counts every microsecond and wraps
 * from 0xFFFFFFFF to 0 (every 2^32 us, 71.6 minutes). board.c only ever takes unsigned differences
 * of two values, so that wrap is harmless; a counter that wraps anywhere else is not: on an
 * unprescaled 150 MHz timer, `count / 150` wraps at 2^32 / 150 us = 28.6 s, and the difference
 * across that wrap reads as 2^32 - 28.6e6 us, an uptime jump of 71.1 minutes. On the F28335:
 * CPU timer 0 with divide-down 149 (150 SYSCLKOUT cycles = 1 us per count), PRD = 0xFFFFFFFF,
 * and return ~TIM (it counts down, and reloads PRD after 0: a period of exactly 2^32 counts). */
uint32_t hal_time_us(void);

#ifdef __cplusplus
}
#endif

#endif /* HIL_HAL_H */
