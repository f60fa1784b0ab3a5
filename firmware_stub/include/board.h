/*
 * board.h - the board side of the hil wire contract (protocols/hil.dbc, protocols/README.md).
 *
 * The board samples the resolver envelopes at each excitation peak and streams them, two samples
 * per classic CAN frame (ENVELOPE, 0x100), end-to-end protected as AUTOSAR E2E profile 2 lays it
 * out: a CRC-8 in byte 0 and the frame counter (mod 256) in byte 1; it sends HEARTBEAT_BOARD
 * and the STATUS_BOARD pages at 10 Hz and obeys CONTROL (START, STOP, CONFIGURE, RESET).
 * Optionally it runs a float32 tracking loop (tracking_loop.h) on every sample.
 *
 * Two contexts drive it, and only the main loop touches CAN:
 *   hil_board_on_sample()  the sample (ADC end-of-conversion) interrupt, once per sample: reads the
 *                          conversion, runs the loop, and queues a complete ENVELOPE frame's samples
 *                          in a ring (no CAN, no HAL call but hal_adc_read);
 *   hil_board_poll()       the main loop, as often as convenient (at least every 10 ms): sends what
 *                          the ring holds (hil_board_drain), applies CONTROL, sends the heartbeat
 *                          and status pages when due.
 * Each field below is written by one context only (see "who writes" on each group), so the two
 * need no lock: the interrupt reports to the main loop through the ring and through counters
 * only it writes, which the main loop merges.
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
/* With the loop on, one ESTIMATE_BOARD frame per this many ENVELOPE frames (the first of a run
 * included): 100 Hz at 10 kHz, 1.35 % of 1 Mbit/s, which keeps the board's bus within its 70 %
 * budget (hil protocol; hil.protocol.wire.BOARD_ESTIMATE_EVERY says the same, by test). */
#define HIL_BOARD_ESTIMATE_EVERY 50u

/* ENVELOPE's E2E Data ID: the DBC's attribute E2EDataId of ENVELOPE (cantools generates no
 * attributes; hil.protocol.wire.envelope_data_id says the same, by test). The CRC covers payload
 * bytes 1..7 and then this byte, so a frame of another message with the same bytes fails it. */
#define HIL_ENVELOPE_E2E_DATA_ID 107u

/* EbFlags: VALID, and the fault supervisor's flags (fault_supervisor.h) ORed over the samples
 * since the previous ESTIMATE_BOARD, so a fault between two estimates is not lost */
#define HIL_EB_FLAG_VALID 0x1u /* the loop has acquired (it has seen a sample of this run) */
#define HIL_EB_FLAG_LOS 0x2u   /* HIL_FLAG_LOS */
#define HIL_EB_FLAG_DOS 0x4u   /* HIL_FLAG_DOS_OVERRANGE or HIL_FLAG_DOS_MISMATCH */
#define HIL_EB_FLAG_LOT 0x8u   /* HIL_FLAG_LOT */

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

/* One ENVELOPE frame's worth of samples, as the sample interrupt queues it for the main loop, and,
 * on the frames that carry one, the loop's estimate of its second sample for ESTIMATE_BOARD. */
typedef struct {
    uint16_t counter; /* index of the frame's first sample, mod 2^16 (EnvCounter is counter / 2 mod 2^8) */
    uint16_t sin0, cos0, sin1, cos1;
    uint16_t estimate; /* 1: send ESTIMATE_BOARD after this frame */
    uint16_t est_flags; /* EbFlags */
    float est_theta_rad, est_omega_rad_s;
} hil_board_envelope_t;

/* The ring between the sample interrupt and the main loop, in ENVELOPE frames (a power of two).
 * 64 frames = 128 samples: 12.8 ms at 10 kHz, longer than the 10 ms poll period board.c asks for;
 * at a rate R the main loop must come round within 128 / R. A full ring drops the new frame and
 * counts it lost (HIL_FAULT_TX_OVERFLOW), as a full set of mailboxes does. */
#define HIL_BOARD_RING_FRAMES 64u

typedef struct {
    /* --- who writes: the main loop (hil_board_poll and what it calls) ------------------------- */
    /* configuration (CONFIGURE) */
    uint32_t sample_rate_hz;
    uint32_t duration_samples; /* 0: until STOP */
    /* run state; the interrupt reads state */
    volatile uint8_t state;    /* HIL_STATE_* */
    uint8_t faults;            /* HIL_FAULT_*, sticky until RESET */
    uint8_t ctl_seq;           /* last CtlSeq applied */
    uint8_t hb_counter;
    /* counters (STATUS_BOARD) */
    uint32_t frames_sent;
    uint32_t frames_received;  /* CONTROL frames for this board */
    uint32_t unknown_frames;   /* frames of another id or a bad length */
    uint32_t frames_lost;      /* ENVELOPE frames refused by hal_can_send or dropped by a full ring */
    uint32_t estimates_sent;   /* ESTIMATE_BOARD frames */
    /* time */
    uint32_t last_us;          /* hal_time_us at the last poll: only differences of it are used */
    uint32_t uptime_ms;
    uint32_t uptime_rem_us;
    uint32_t next_beat_ms;
    /* the ring's read side and what was merged of the interrupt's reports */
    volatile uint16_t ring_tail;  /* frames taken from the ring, mod 2^16 */
    uint16_t isr_dropped_seen;    /* isr_dropped when last merged (or at RESET) */
    /* on-board demodulator (set while no run is in progress) */
    int32_t loop_enabled;

    /* --- who writes: the sample interrupt (the main loop only while no run is in progress) -- */
    uint32_t sample_index;     /* samples taken in this run (the counter is its low 16 bits) */
    uint16_t pending_sin, pending_cos; /* first sample of the frame being filled */
    volatile hil_board_envelope_t ring[HIL_BOARD_RING_FRAMES];
    volatile uint16_t ring_head;    /* frames put in the ring, mod 2^16 */
    volatile uint16_t isr_dropped;  /* frames the ring had no room for, mod 2^16 */
    volatile uint16_t isr_run_done; /* 1: the run's duration is reached; the main loop stops the run */
    hil_loop_t loop;
    float theta_rad[2], omega_rad_s[2]; /* estimates of the last frame's two samples */
    uint32_t fault_flags;      /* the supervisor's HIL_FLAG_* ORed since the last ESTIMATE_BOARD */
} hil_board_t;

/* Power-on: READY at HIL_BOARD_DEFAULT_RATE_HZ, until STOP, demodulator off. */
void hil_board_init(hil_board_t *b);

/* Run the float32 loop on every sample from now on (NULL: stop running it). On a board, call it
 * while no run is in progress: the sample interrupt runs the loop. */
void hil_board_set_loop(hil_board_t *b, const hil_loop_coeffs_t *coeffs);

/* Run the fault supervisor in the loop with these thresholds (the scenario's [detection], as
 * `hil firmware coefficients` writes them: HIL_DETECTION); NULL: the bare loop. After
 * hil_board_set_loop, while no run is in progress. */
void hil_board_set_detection(hil_board_t *b, const hil_fault_thresholds_t *thresholds);

/* The sample interrupt: read one conversion; every second sample, queue one ENVELOPE frame for
 * the main loop. Returns 1 when a frame was completed by this sample (then the estimates of its
 * two samples are in theta_rad/omega_rad_s), else 0. Calls no HAL function but hal_adc_read. */
int hil_board_on_sample(hil_board_t *b);

/* The main loop: drain the ring, apply received CONTROL frames, send the heartbeat and status
 * pages when due. */
void hil_board_poll(hil_board_t *b);

/* The main loop's part of the hand-over from the sample interrupt: send the ENVELOPE frames the
 * ring holds, in order, merge the frames the interrupt dropped (lost, TX_OVERFLOW), and stop a
 * timed run whose last sample the interrupt has taken. hil_board_poll calls it first; a main loop
 * may call it more often to send ENVELOPE frames sooner. */
void hil_board_drain(hil_board_t *b);

/* Apply one received frame (hil_board_poll calls this for each frame from hal_can_receive). */
void hil_board_on_frame(hil_board_t *b, uint16_t id, const uint8_t *data, uint8_t dlc);

/* ENVELOPE's CRC (byte 0) for a packed payload of HIL_ENVELOPE_LENGTH bytes: CRC-8H2F (AUTOSAR E2E
 * profile 2: polynomial 0x2F, initial value 0xFF, final XOR 0xFF) over bytes 1..7, then
 * HIL_ENVELOPE_E2E_DATA_ID. Bytes are taken as their low 8 bits (a uint8_t is 16 bits on the C28x). */
uint16_t hil_envelope_crc(const uint8_t *data);

/* sizeof(hil_board_t), for hosts that allocate the state themselves (ctypes). */
uint32_t hil_board_sizeof(void);

#ifdef __cplusplus
}
#endif

#endif /* HIL_BOARD_H */
