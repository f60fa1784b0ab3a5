/*
 * hal.h - what a board must provide to run the hil firmware (board.c).
 *
 * Five groups of functions, all called from board.c only. On a TMS320F28335 they map onto the
 * eCAN-A mailboxes, the ADC sequencer triggered by an ePWM at the excitation peak, and CPU timer 0
 * (firmware_stub/f28335/hal_f28335.c, firmware_stub/README.md). On this machine, host/hal_host.c implements them with queues
 * that the stand-in board (hil/board/standin.py, through hil/board/ffi.py) fills and drains.
 *
 * Contract:
 * - All functions are non-blocking and return at once.
 * - One context each: hal_adc_read is called from the sample interrupt only (hil_board_on_sample);
 *   every other function from the main loop only (hil_board_poll, hil_board_drain, hil_board_init).
 *   So hal_can_send never re-enters itself: a HAL may pick a free mailbox by reading its
 *   transmit-request bits and then claiming one, with no interrupt masking and no lock.
 * - Why CAN is main-loop only: sending from both contexts (ENVELOPE from the interrupt, heartbeat
 *   and status from the main loop) made the mailbox choice a read-modify-write that an interrupt
 *   could split (both contexts claiming one mailbox), and made board.c's `faults |=` a
 *   read-modify-write in both contexts (an interrupt between the read and the write lost its
 *   fault bit). Now the interrupt puts each complete frame's samples in a ring (board.h) and the
 *   main loop packs and sends them; what the interrupt reports (frames the ring had no room for,
 *   the end of a timed run) sits in fields only the interrupt writes, merged by the main loop.
 * - The price is latency: an ENVELOPE frame leaves when the main loop next comes round, not at the
 *   end of the interrupt. With a main loop that only calls hil_board_poll, that is one pass of it,
 *   at most a pass that sends the heartbeat and five status pages (a few thousand cycles, of the
 *   order of 10 us at 150 MHz: an estimate, not a measurement), against a frame every 200 us at
 *   10 kHz and a ring that holds 12.8 ms (board.h).
 */
#ifndef HIL_HAL_H
#define HIL_HAL_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define HAL_CAN_MAX_DLC 8u /* classic CAN 2.0: the eCAN has no CAN FD */

/* --- CAN (classic, 11-bit identifiers) ---------------------------------------------------- */

/* Queue one data frame for transmission, to go on the wire after every frame queued before it
 * (the board's frames must leave in the order it sends them). Returns 0 when queued, -1 when no
 * mailbox is free (the frame is dropped and the board counts it as lost). dlc <= 8. */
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

/* Stop the sample trigger: no more hil_board_on_sample calls until the next start (one already
 * pending may still come; board.c ignores it). */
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
