/*
 * board.h - the board side of the hil wire contract (protocols/hil.dbc, protocols/README.md).
 *
 * The board samples the resolver envelopes at each excitation peak and streams them, two samples
 * per classic CAN frame (ENVELOPE, 0x100), with a 16-bit sample counter; it sends HEARTBEAT_BOARD
 * and the STATUS_BOARD pages at 10 Hz and obeys CONTROL (START, STOP, CONFIGURE, RESET).
 * Optionally it runs a float32 tracking loop (tracking_loop.h) on every sample.
 *
 * Two entry points drive it:
 *   hil_board_on_sample()  from the sample (ADC end-of-conversion) interrupt, once per sample;
 *   hil_board_poll()       from the main loop, as often as convenient (at least every 10 ms).
 * Frames are packed only by the cantools-generated code (generated/hil.c). No allocation, no OS.
 */
#ifndef HIL_BOARD_H
#define HIL_BOARD_H

#include <stdint.h>

#include "tracking_loop.h"

#ifdef __cplusplus
extern "C" {
#endif

#define HIL_BOARD_NODE_ID 2u             /* CtlTarget of the board */
#define HIL_BOARD_HEARTBEAT_PERIOD_US 100000u /* HEARTBEAT_BOARD and each STATUS page: 10 Hz */
#define HIL_BOARD_DEFAULT_RATE_HZ 10000u /* one sample per period of a 10 kHz excitation */
#define HIL_BOARD_STATUS_PAGES 5u        /* TX, RX, LOSS, LATENCY, PACING (3 and 4 sent as zeros) */

/* HbState */
#define HIL_STATE_BOOT 0u
#define HIL_STATE_READY 1u
#define HIL_STATE_RUNNING 2u
#define HIL_STATE_STOPPED 3u
#define HIL_STATE_FAULT 4u

/* HbFaults */
#define HIL_FAULT_PACING_OVERRUN 0x01u
#define HIL_FAULT_RX_LOSS 0x02u
#define HIL_FAULT_BUS_ERROR 0x04u
#define HIL_FAULT_CONFIG_ERROR 0x08u
#define HIL_FAULT_TX_OVERFLOW 0x10u

typedef struct {
    /* configuration (CONFIGURE) */
    uint32_t sample_rate_hz;
    uint32_t duration_samples; /* 0: until STOP */
    /* run state */
    volatile uint8_t state;    /* HIL_STATE_* */
    uint8_t faults;            /* HIL_FAULT_*, sticky until RESET */
    uint8_t ctl_seq;           /* last CtlSeq applied */
    uint8_t hb_counter;
    uint32_t sample_index;     /* samples taken in this run (the counter is its low 16 bits) */
    uint16_t pending_sin, pending_cos; /* first sample of the frame being filled */
    /* counters (STATUS_BOARD) */
    uint32_t frames_sent;
    uint32_t frames_received;  /* CONTROL frames for this board */
    uint32_t unknown_frames;   /* frames of another id or a bad length */
    uint32_t frames_lost;      /* ENVELOPE frames that found no free mailbox */
    /* time */
    uint32_t last_us;
    uint32_t uptime_ms;
    uint32_t uptime_rem_us;
    uint32_t next_beat_ms;
    uint8_t next_page;
    /* on-board demodulator */
    int32_t loop_enabled;
    hil_loop_t loop;
    float theta_rad[2], omega_rad_s[2]; /* estimates of the last frame's two samples */
} hil_board_t;

/* Power-on: READY at HIL_BOARD_DEFAULT_RATE_HZ, until STOP, demodulator off. */
void hil_board_init(hil_board_t *b);

/* Run the float32 loop on every sample from now on (NULL: stop running it). */
void hil_board_set_loop(hil_board_t *b, const hil_loop_coeffs_t *coeffs);

/* The sample interrupt: read one conversion; every second sample, send one ENVELOPE frame.
 * Returns 1 when a frame was completed by this sample (then the estimates of its two samples are
 * in theta_rad/omega_rad_s), else 0. */
int hil_board_on_sample(hil_board_t *b);

/* The main loop: apply received CONTROL frames, send the heartbeat and status pages when due. */
void hil_board_poll(hil_board_t *b);

/* Apply one received frame (hil_board_poll calls this for each frame from hal_can_receive). */
void hil_board_on_frame(hil_board_t *b, uint16_t id, const uint8_t *data, uint8_t dlc);

/* sizeof(hil_board_t), for hosts that allocate the state themselves (ctypes). */
uint32_t hil_board_sizeof(void);

#ifdef __cplusplus
}
#endif

#endif /* HIL_BOARD_H */
