/*
 * hal_host.h - the host side of host/hal_host.c: how the stand-in board (hil/board/standin.py, through
 * ctypes) plays the board's hardware. One board per process (the HAL is global, as on a board).
 *
 *   CAN:   frames the board sends queue up until host_can_tx_pop; frames for the board are
 *          queued with host_can_rx_push. host_can_set_connected(0) makes every send fail (a bus
 *          without acknowledgement), to exercise recovery.
 *   ADC:   host_board_run feeds one (sin, cos) code pair per sample interrupt.
 *   timer: host_timer_rate_hz / host_timer_running report what the board asked for.
 *   time:  host_set_time_us sets what hal_time_us returns.
 */
#ifndef HIL_HAL_HOST_H
#define HIL_HAL_HOST_H

#include <stdint.h>

#include "board.h"

#define HOST_TX_CAPACITY 8192u
#define HOST_RX_CAPACITY 256u

/* A real 8-bit byte: what crosses to Python (ctypes uint8). Inside the firmware a payload byte is
 * a uint8_t, which the C28x-model build makes 16 bits wide, as on the part; the functions below
 * convert between the two, so Python sees the same frames from either build. */
typedef unsigned char host_octet_t;

void host_hal_reset(void);
void host_set_time_us(uint32_t now_us);
void host_can_set_connected(int32_t connected);
/* dlc octets of data for the board; -1 if its queue is full or dlc > 8 */
int32_t host_can_rx_push(uint16_t id, const host_octet_t *data, uint32_t dlc);
/* up to max_frames sent frames: ids[k], dlcs[k], data[8k .. 8k+7] (zero past the dlc) */
uint32_t host_can_tx_pop(uint16_t *ids, host_octet_t *dlcs, host_octet_t *data, uint32_t max_frames);
/* payload bytes handed to hal_can_send with a bit above bit 7 set: on the part such a "byte"
 * would not fit the eCAN's 8-bit data field; 0 unless the firmware relies on 8-bit wrap-around */
uint32_t host_can_tx_wide_bytes(void);
/* sizeof(uint8_t) as the firmware was compiled: 1, or 2 in the C28x-model build */
uint32_t host_sizeof_uint8(void);
uint32_t host_timer_rate_hz(void);
int32_t host_timer_running(void);

/* Run up to n sample interrupts with the given ADC codes while the sample timer runs. Writes the
 * on-board estimate of each sample taken (when the loop is enabled). Returns the samples taken.
 * main_loop != 0: the main loop gets its turn between two interrupts, as on a board whose main
 * loop spins while the interrupt takes a fraction of the sample period; only its hil_board_drain
 * part, since time stands still inside this call (no heartbeat falls due) and frames for the
 * board are applied at the next hil_board_poll as before. main_loop == 0: the interrupts come
 * back to back with the main loop starved, to fill the ring. */
/* hil_envelope_crc of 8 octets (for the tests: the board's CRC against cantools') */
uint32_t host_envelope_crc(const host_octet_t *data);
uint32_t host_board_run(hil_board_t *b, const uint16_t *code_sin, const uint16_t *code_cos, uint32_t n,
                        int32_t main_loop, float *theta_rad, float *omega_rad_s);

#endif /* HIL_HAL_HOST_H */
