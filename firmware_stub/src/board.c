/*
 * board.c - sampling-to-frames loop, control handling, heartbeat and status (see board.h).
 *
 * Every frame is packed and unpacked by the cantools-generated code (generated/hil.h, from
 * protocols/hil.dbc); this file only decides what goes into the frames and when.
 *
 * Two contexts, one writer per field (board.h): the sample interrupt (hil_board_on_sample) fills
 * the ring and its own counters; everything else, every hal_can_send included, runs in the main
 * loop. The main loop cannot be interrupted by itself, and the interrupt runs to completion, so
 * a read-modify-write such as `faults |=` is safe as long as only one context does it.
 */
#include "board.h"

#include "hal.h"
#include "hil.h"

#define ADC_MID_CODE 2048
#define ADC_LSB_V 0.00146484375f /* 6 V / 4096, exact in float32 */
#define MAX_RATE_HZ 100000u       /* 50 k ENVELOPE frames/s would already exceed a 1 Mbit/s bus */

#define RING_MASK (HIL_BOARD_RING_FRAMES - 1u)

/* ESTIMATE_BOARD's raw units (protocols/hil.dbc): EbPosition LSB 2 pi / 2^24, EbVelocity 1/32 rad/s
 * (+-16 384 rad/s: 2500 rev/s electrical, 15 708 rad/s, fits; a power of two, exact in float32) */
#define EB_POS_PER_RAD 2670176.8f     /* 2^24 / (2 pi), float32 */
#define EB_POS_HALF_TURN 8388608L     /* 2^23: +pi, which the signed 24-bit field holds as -pi */
#define EB_VEL_PER_RAD_S 32.0f
#define EB_VEL_MAX 524287L            /* 20 bits, signed */

/*
 * Payload buffers and the generated packers. A payload byte is a uint8_t, 8 bits wide here and
 * 16 on the C28x (no 8-bit type). The generated pack functions start with
 * `memset(&dst_p[0], 0, 8)`, a count of chars: it clears 8 bytes only where a uint8_t is one char
 * (this machine: both 8 bits; the C28x: both 16 bits), and half of them where uint8_t is wider
 * than char (the host's C28x-model build, which exists to find such assumptions). So board.c
 * zeroes every buffer itself before packing, and passes the packers their size argument as the
 * element count (HIL_*_LENGTH), never sizeof(buffer), which counts chars and not bytes of payload.
 * The packers' own arithmetic is right at either width: every byte is masked with 0xff.
 */

/* Returns 1 when the frame was queued; else counts the fault. */
static int send_or_count(hil_board_t *b, uint16_t id, const uint8_t *data, int len, uint8_t fault)
{
    if (len < 0 || hal_can_send(id, data, (uint8_t)len) != 0) {
        b->faults |= fault;
        return 0;
    }
    return 1;
}

static void stop_run(hil_board_t *b)
{
    if (b->state == HIL_STATE_RUNNING) {
        hal_sample_timer_stop();
        b->state = HIL_STATE_STOPPED;
    }
}

static void clear_counters(hil_board_t *b)
{
    b->frames_sent = 0u;
    b->frames_received = 0u;
    b->unknown_frames = 0u;
    b->frames_lost = 0u;
    b->estimates_sent = 0u;
    b->sample_index = 0u;
    b->isr_dropped_seen = b->isr_dropped; /* drops before the RESET are forgotten with the rest */
}

void hil_board_init(hil_board_t *b)
{
    b->sample_rate_hz = HIL_BOARD_DEFAULT_RATE_HZ;
    b->duration_samples = 0u;
    b->state = HIL_STATE_READY;
    b->faults = 0u;
    b->ctl_seq = 0u;
    b->hb_counter = 0u;
    b->pending_sin = 0u;
    b->pending_cos = 0u;
    b->ring_head = 0u;
    b->ring_tail = 0u;
    b->isr_dropped = 0u;
    b->isr_run_done = 0u;
    clear_counters(b);
    b->last_us = hal_time_us();
    b->uptime_ms = 0u;
    b->uptime_rem_us = 0u;
    b->next_beat_ms = 0u;
    b->loop_enabled = 0;
    b->theta_rad[0] = b->theta_rad[1] = 0.0f;
    b->omega_rad_s[0] = b->omega_rad_s[1] = 0.0f;
    b->fault_flags = 0u;
}

void hil_board_set_loop(hil_board_t *b, const hil_loop_coeffs_t *coeffs)
{
    if (coeffs == 0) {
        b->loop_enabled = 0;
        return;
    }
    hil_loop_init(&b->loop, coeffs);
    b->loop_enabled = 1;
}

void hil_board_set_detection(hil_board_t *b, const hil_fault_thresholds_t *thresholds)
{
    if (b->loop_enabled) {
        hil_loop_set_detection(&b->loop, thresholds);
    }
}

/* EbFlags from the supervisor's HIL_FLAG_* (protocols/hil.dbc: bit1 LOS, bit2 DOS, bit3 LOT) */
static uint16_t eb_fault_flags(uint32_t f)
{
    return (uint16_t)(((f & HIL_FLAG_LOS) ? HIL_EB_FLAG_LOS : 0u)
                      | ((f & (HIL_FLAG_DOS_OVERRANGE | HIL_FLAG_DOS_MISMATCH)) ? HIL_EB_FLAG_DOS : 0u)
                      | ((f & HIL_FLAG_LOT) ? HIL_EB_FLAG_LOT : 0u));
}

/* Interrupt side: the frame's samples into the ring, or a drop the main loop will count. */
static void queue_envelope(hil_board_t *b, uint16_t code_sin, uint16_t code_cos)
{
    uint16_t head = b->ring_head;
    volatile hil_board_envelope_t *e;

    if ((uint16_t)(head - b->ring_tail) >= HIL_BOARD_RING_FRAMES) {
        b->isr_dropped = (uint16_t)(b->isr_dropped + 1u);
        return;
    }
    e = &b->ring[head & RING_MASK];
    e->counter = (uint16_t)((b->sample_index - 2u) & 0xffffu); /* index of the frame's first sample */
    e->sin0 = b->pending_sin;
    e->cos0 = b->pending_cos;
    e->sin1 = code_sin;
    e->cos1 = code_cos;
    /* frame j = sample_index / 2 - 1 of the run (the full index: a 16-bit counter would shift the
     * decimation's phase at each wrap, 32768 frames not being a multiple of 50) */
    e->estimate = (uint16_t)(b->loop_enabled && ((b->sample_index / 2u - 1u) % HIL_BOARD_ESTIMATE_EVERY) == 0u);
    e->est_flags = (uint16_t)((b->loop_enabled && b->loop.started ? HIL_EB_FLAG_VALID : 0u) | eb_fault_flags(b->fault_flags));
    if (e->estimate) {
        b->fault_flags = 0u; /* the next estimate reports what happens from here on */
    }
    e->est_theta_rad = b->theta_rad[1];
    e->est_omega_rad_s = b->omega_rad_s[1];
    b->ring_head = (uint16_t)(head + 1u); /* volatile, after the entry: the main loop sees it whole */
}

int hil_board_on_sample(hil_board_t *b)
{
    uint16_t code_sin, code_cos;
    uint32_t slot;
    int done = 0;

    if (b->state != HIL_STATE_RUNNING || b->isr_run_done) {
        return 0; /* a pending interrupt after STOP, or after the run's last sample */
    }
    hal_adc_read(&code_sin, &code_cos);
    code_sin &= 0x0fffu;
    code_cos &= 0x0fffu;
    slot = b->sample_index & 1u;
    if (b->loop_enabled) {
        float y_s = (float)((int32_t)code_sin - ADC_MID_CODE) * ADC_LSB_V;
        float y_c = (float)((int32_t)code_cos - ADC_MID_CODE) * ADC_LSB_V;
        b->fault_flags |= hil_loop_step(&b->loop, y_s, y_c, &b->theta_rad[slot], &b->omega_rad_s[slot]);
    }
    b->sample_index++;
    if (slot == 0u) {
        b->pending_sin = code_sin;
        b->pending_cos = code_cos;
    } else {
        queue_envelope(b, code_sin, code_cos);
        done = 1;
    }
    if (b->duration_samples != 0u && b->sample_index >= b->duration_samples) {
        b->isr_run_done = 1u; /* the main loop stops the timer and changes the state */
    }
    return done;
}

/*
 * CRC-8H2F, MSB first, one bit at a time. A bitwise loop rather than a 256-entry table: 64 shift
 * steps a frame, 5000 frames/s at 10 kHz, are a few hundred thousand cycles a second (well under
 * 1 % of the C28x's 150 MHz), spent in the main loop, never in the sample interrupt; and there is no
 * table to get wrong or to hold in flash (on the C28x a table of "bytes" is 256 16-bit words). Only
 * 16-bit arithmetic on values below 0x200, so the C28x's 16-bit int never overflows.
 */
#define E2E_CRC_POLY 0x2fu
#define E2E_CRC_INIT 0xffu
#define E2E_CRC_XOR_OUT 0xffu

static uint16_t crc8_h2f_byte(uint16_t crc, uint16_t byte)
{
    uint16_t bit;

    crc = (uint16_t)((crc ^ (byte & 0xffu)) & 0xffu);
    for (bit = 0u; bit < 8u; ++bit) {
        crc = (uint16_t)((crc & 0x80u) != 0u ? (((uint16_t)(crc << 1) ^ E2E_CRC_POLY) & 0xffu) : ((uint16_t)(crc << 1) & 0xffu));
    }
    return crc;
}

uint16_t hil_envelope_crc(const uint8_t *data)
{
    uint16_t crc = E2E_CRC_INIT;
    uint16_t i;

    for (i = 1u; i < HIL_ENVELOPE_LENGTH; ++i) {
        crc = crc8_h2f_byte(crc, (uint16_t)data[i]);
    }
    crc = crc8_h2f_byte(crc, HIL_ENVELOPE_E2E_DATA_ID);
    return (uint16_t)(crc ^ E2E_CRC_XOR_OUT);
}

/* Main-loop side: pack and send one frame from the ring. The generated packer places every signal,
 * the CRC included: packed once with EnvCrc 0 to compute the CRC over bytes 1..7 (the CRC does not
 * cover byte 0), then again with it. */
static void send_envelope(hil_board_t *b, const volatile hil_board_envelope_t *e)
{
    struct hil_envelope_t m;
    uint8_t data[HIL_ENVELOPE_LENGTH] = {0};
    int len;

    m.env_crc = 0u;
    m.env_counter = (uint8_t)((e->counter >> 1) & 0xffu); /* frame index mod 256: counter / 2, as 2^16 / 2 is a multiple of 256 */
    m.sin0 = e->sin0;
    m.cos0 = e->cos0;
    m.sin1 = e->sin1;
    m.cos1 = e->cos1;
    len = hil_envelope_pack(data, &m, HIL_ENVELOPE_LENGTH);
    if (len >= 0) {
        m.env_crc = (uint8_t)hil_envelope_crc(data);
        len = hil_envelope_pack(data, &m, HIL_ENVELOPE_LENGTH);
    }
    if (len >= 0 && hal_can_send(HIL_ENVELOPE_FRAME_ID, data, (uint8_t)len) == 0) {
        b->frames_sent++;
    } else {
        b->frames_lost++;
        b->faults |= HIL_FAULT_TX_OVERFLOW;
    }
}

/* Round half away from zero in float32, as the board's FPU would (no double on the hot path). */
static int32_t round_f32(float x)
{
    return (int32_t)(x >= 0.0f ? x + 0.5f : x - 0.5f);
}

/* Main-loop side: the loop's estimate of a frame's second sample, on classic CAN. */
static void send_estimate(hil_board_t *b, const volatile hil_board_envelope_t *e)
{
    struct hil_estimate_board_t m;
    uint8_t data[HIL_ESTIMATE_BOARD_LENGTH] = {0};
    int32_t pos = round_f32(e->est_theta_rad * EB_POS_PER_RAD);
    int32_t vel = round_f32(e->est_omega_rad_s * EB_VEL_PER_RAD_S);

    if (pos >= EB_POS_HALF_TURN) {
        pos -= 2L * EB_POS_HALF_TURN; /* theta_hat is wrapped to (-pi, pi]: +pi goes as -pi */
    }
    m.eb_counter = (uint16_t)((e->counter + 1u) & 0xffffu);
    m.eb_position = pos;
    m.eb_velocity = vel > EB_VEL_MAX ? EB_VEL_MAX : (vel < -EB_VEL_MAX - 1L ? -EB_VEL_MAX - 1L : vel);
    m.eb_flags = (uint8_t)(e->est_flags & 0x0fu);
    if (send_or_count(b, HIL_ESTIMATE_BOARD_FRAME_ID, data, hil_estimate_board_pack(data, &m, HIL_ESTIMATE_BOARD_LENGTH),
                      HIL_FAULT_TX_OVERFLOW)) {
        b->estimates_sent++;
    }
}

void hil_board_drain(hil_board_t *b)
{
    uint16_t dropped;

    while (b->ring_tail != b->ring_head) {
        const volatile hil_board_envelope_t *e = &b->ring[b->ring_tail & RING_MASK];
        send_envelope(b, e);
        if (e->estimate) {
            send_estimate(b, e);
        }
        b->ring_tail = (uint16_t)(b->ring_tail + 1u); /* after the send: the slot is free only now */
    }
    dropped = (uint16_t)(b->isr_dropped - b->isr_dropped_seen);
    if (dropped != 0u) {
        b->frames_lost += dropped;
        b->isr_dropped_seen = (uint16_t)(b->isr_dropped_seen + dropped);
        b->faults |= HIL_FAULT_TX_OVERFLOW;
    }
    if (b->isr_run_done && b->state == HIL_STATE_RUNNING) {
        stop_run(b);
    }
}

static void start_run(hil_board_t *b)
{
    b->sample_index = 0u;
    b->isr_run_done = 0u; /* the interrupt is idle: no run is in progress */
    if (b->loop_enabled) {
        hil_loop_reset(&b->loop);
    }
    b->fault_flags = 0u;
    if (hal_sample_timer_start(b->sample_rate_hz) != 0) {
        b->faults |= HIL_FAULT_CONFIG_ERROR;
        b->state = HIL_STATE_FAULT;
        return;
    }
    b->state = HIL_STATE_RUNNING;
}

/* Returns 1 when the command was applied (its CtlSeq is then echoed in the heartbeat). */
static int apply_control(hil_board_t *b, const struct hil_control_t *m)
{
    switch (m->ctl_command) {
    case HIL_CONTROL_CTL_COMMAND_NOP_CHOICE:
        return 1;
    case HIL_CONTROL_CTL_COMMAND_START_CHOICE:
        if (b->state == HIL_STATE_RUNNING) {
            return 0; /* a START while RUNNING is ignored */
        }
        start_run(b);
        return b->state == HIL_STATE_RUNNING;
    case HIL_CONTROL_CTL_COMMAND_STOP_CHOICE:
        stop_run(b);
        return 1;
    case HIL_CONTROL_CTL_COMMAND_CONFIGURE_CHOICE:
        if (b->state == HIL_STATE_RUNNING || m->ctl_sample_rate_hz > MAX_RATE_HZ) {
            b->faults |= HIL_FAULT_CONFIG_ERROR;
            return 0;
        }
        if (m->ctl_sample_rate_hz != 0u) {
            b->sample_rate_hz = m->ctl_sample_rate_hz;
        }
        /* CtlDuration has a 0.1 s LSB */
        b->duration_samples = (uint32_t)(((uint64_t)m->ctl_duration * b->sample_rate_hz) / 10u);
        return 1;
    case HIL_CONTROL_CTL_COMMAND_RESET_CHOICE:
        stop_run(b);
        b->state = HIL_STATE_READY;
        b->faults = 0u;
        clear_counters(b);
        if (b->loop_enabled) {
            hil_loop_reset(&b->loop);
        }
        return 1;
    default:
        b->faults |= HIL_FAULT_CONFIG_ERROR;
        return 0;
    }
}

void hil_board_on_frame(hil_board_t *b, uint16_t id, const uint8_t *data, uint8_t dlc)
{
    struct hil_control_t m;

    if (id != HIL_CONTROL_FRAME_ID || dlc != HIL_CONTROL_LENGTH || hil_control_unpack(&m, data, dlc) != 0) {
        b->unknown_frames++;
        return;
    }
    if (m.ctl_target != HIL_CONTROL_CTL_TARGET_ALL_CHOICE && m.ctl_target != HIL_BOARD_NODE_ID) {
        return; /* for another node */
    }
    if (apply_control(b, &m)) {
        b->ctl_seq = m.ctl_seq;
    }
    b->frames_received++;
}

static void send_heartbeat(hil_board_t *b)
{
    struct hil_heartbeat_board_t hb;
    uint8_t data[HIL_HEARTBEAT_BOARD_LENGTH] = {0};

    hb.hb_state = b->state;
    hb.hb_faults = b->faults;
    hb.hb_ctl_seq = b->ctl_seq;
    hb.hb_counter = b->hb_counter;
    b->hb_counter = (uint8_t)((b->hb_counter + 1u) & 0xffu); /* HbCounter is 8 bits; a uint8_t may be 16 */
    hb.hb_uptime = b->uptime_ms; /* 1 ms LSB */
    send_or_count(b, HIL_HEARTBEAT_BOARD_FRAME_ID, data, hil_heartbeat_board_pack(data, &hb, HIL_HEARTBEAT_BOARD_LENGTH),
                  HIL_FAULT_BUS_ERROR);
}

static void send_status_page(hil_board_t *b, uint8_t page)
{
    struct hil_status_board_t st;
    uint8_t data[HIL_STATUS_BOARD_LENGTH] = {0};
    uint32_t lost = b->frames_lost > 0xffffffu ? 0xffffffu : b->frames_lost;
    uint32_t unknown = b->unknown_frames > 0xffffffu ? 0xffffffu : b->unknown_frames;

    /* pages the board has nothing for (duplicates, out of order, latency, pacing) go as zeros */
    st.st_page = page;
    st.st_frames_sent = b->frames_sent;
    st.st_sample_rate_hz = b->sample_rate_hz;
    st.st_frames_received = b->frames_received;
    st.st_unknown_frames = unknown;
    st.st_frames_lost = lost;
    st.st_frames_duplicated = 0u;
    st.st_frames_out_of_order = 0u;
    st.st_latency_p50 = st.st_latency_p99 = st.st_latency_p999 = 0u;
    st.st_pacing_err_p50 = st.st_pacing_err_p99 = 0u;
    st.st_pacing_err_max = 0u;
    send_or_count(b, HIL_STATUS_BOARD_FRAME_ID, data, hil_status_board_pack(data, &st, HIL_STATUS_BOARD_LENGTH),
                  HIL_FAULT_BUS_ERROR);
}

void hil_board_poll(hil_board_t *b)
{
    uint16_t id;
    uint8_t data[HAL_CAN_MAX_DLC];
    uint8_t dlc;
    uint32_t now = hal_time_us();
    uint8_t page;

    b->uptime_rem_us += now - b->last_us; /* unsigned: correct across the 2^32 us wrap */
    b->last_us = now;
    b->uptime_ms += b->uptime_rem_us / 1000u;
    b->uptime_rem_us %= 1000u;

    hil_board_drain(b); /* frames sampled before this poll leave before anything it sends */
    while (hal_can_receive(&id, data, &dlc)) {
        hil_board_on_frame(b, id, data, dlc);
    }
    if ((int32_t)(b->uptime_ms - b->next_beat_ms) >= 0) {
        send_heartbeat(b);
        for (page = 0u; page < HIL_BOARD_STATUS_PAGES; ++page) {
            send_status_page(b, page);
        }
        b->next_beat_ms += HIL_BOARD_HEARTBEAT_PERIOD_US / 1000u;
        if ((int32_t)(b->uptime_ms - b->next_beat_ms) >= 0) {
            b->next_beat_ms = b->uptime_ms + HIL_BOARD_HEARTBEAT_PERIOD_US / 1000u; /* fell behind: no burst */
        }
    }
}

uint32_t hil_board_sizeof(void)
{
    return (uint32_t)sizeof(hil_board_t);
}
