/*
 * hal_host.c - hal.h on this machine, driven by the stand-in board through hal_host.h.
 * Static queues only; nothing here is needed on a real board.
 */
#include "hal_host.h"

#include "hal.h"

/* Payloads are copied element by element, never by memcpy/memset counts: a count of uint8_t
 * elements is a count of chars only where uint8_t is one char wide, which the C28x-model build
 * (uint8_t 16 bits, char 8) deliberately breaks. */
typedef struct {
    uint16_t id;
    uint32_t dlc;
    uint8_t data[HAL_CAN_MAX_DLC]; /* zero past dlc */
} host_frame_t;

static host_frame_t tx_queue[HOST_TX_CAPACITY];
static uint32_t tx_head, tx_count;
static host_frame_t rx_queue[HOST_RX_CAPACITY];
static uint32_t rx_head, rx_count;
static int32_t can_connected = 1;
static uint32_t tx_wide_bytes;
static uint16_t adc_sin = 2048u, adc_cos = 2048u;
static uint32_t timer_rate_hz;
static int32_t timer_running;
static uint32_t time_us;

void host_hal_reset(void)
{
    tx_head = tx_count = rx_head = rx_count = 0u;
    can_connected = 1;
    tx_wide_bytes = 0u;
    adc_sin = adc_cos = 2048u;
    timer_rate_hz = 0u;
    timer_running = 0;
    time_us = 0u;
}

void host_set_time_us(uint32_t now_us) { time_us = now_us; }
void host_can_set_connected(int32_t connected) { can_connected = connected; }
uint32_t host_timer_rate_hz(void) { return timer_rate_hz; }
int32_t host_timer_running(void) { return timer_running; }
uint32_t host_can_tx_wide_bytes(void) { return tx_wide_bytes; }
uint32_t host_sizeof_uint8(void) { return (uint32_t)sizeof(uint8_t); }

/* The slot a frame goes into, or 0 if the queue is full; the caller fills it. */
static host_frame_t *push(host_frame_t *q, uint32_t cap, uint32_t head, uint32_t *count, uint16_t id, uint32_t dlc)
{
    host_frame_t *f;
    uint32_t i;
    if (*count >= cap || dlc > HAL_CAN_MAX_DLC) {
        return 0;
    }
    f = &q[(head + *count) % cap];
    f->id = id;
    f->dlc = dlc;
    for (i = 0u; i < HAL_CAN_MAX_DLC; ++i) {
        f->data[i] = 0u;
    }
    (*count)++;
    return f;
}

int32_t host_can_rx_push(uint16_t id, const host_octet_t *data, uint32_t dlc)
{
    host_frame_t *f = push(rx_queue, HOST_RX_CAPACITY, rx_head, &rx_count, id, dlc);
    uint32_t i;
    if (f == 0) {
        return -1;
    }
    for (i = 0u; i < dlc; ++i) {
        f->data[i] = (uint8_t)data[i];
    }
    return 0;
}

uint32_t host_envelope_crc(const host_octet_t *data)
{
    uint8_t buf[HAL_CAN_MAX_DLC]; /* an ENVELOPE payload: 8 bytes */
    uint32_t i;
    for (i = 0u; i < HAL_CAN_MAX_DLC; ++i) {
        buf[i] = (uint8_t)data[i];
    }
    return (uint32_t)hil_envelope_crc(buf);
}

uint32_t host_can_tx_pop(uint16_t *ids, host_octet_t *dlcs, host_octet_t *data, uint32_t max_frames)
{
    uint32_t n = 0u, i;
    while (n < max_frames && tx_count > 0u) {
        const host_frame_t *f = &tx_queue[tx_head];
        ids[n] = f->id;
        dlcs[n] = (host_octet_t)f->dlc;
        for (i = 0u; i < HAL_CAN_MAX_DLC; ++i) {
            data[n * HAL_CAN_MAX_DLC + i] = (host_octet_t)(f->data[i] & 0xffu); /* hal_can_send counted any excess */
        }
        tx_head = (tx_head + 1u) % HOST_TX_CAPACITY;
        tx_count--;
        n++;
    }
    return n;
}

uint32_t host_board_run(hil_board_t *b, const uint16_t *code_sin, const uint16_t *code_cos, uint32_t n,
                        int32_t main_loop, float *theta_rad, float *omega_rad_s)
{
    uint32_t k;
    for (k = 0u; k < n && timer_running; ++k) {
        uint32_t slot = b->sample_index & 1u;
        adc_sin = code_sin[k];
        adc_cos = code_cos[k];
        hil_board_on_sample(b);
        theta_rad[k] = b->theta_rad[slot];
        omega_rad_s[k] = b->omega_rad_s[slot];
        if (main_loop) {
            hil_board_drain(b);
        }
    }
    return k;
}

/* --- hal.h ------------------------------------------------------------------------------------ */

int hal_can_send(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    host_frame_t *f;
    uint32_t i;
    if (!can_connected) {
        return -1;
    }
    f = push(tx_queue, HOST_TX_CAPACITY, tx_head, &tx_count, id, dlc);
    if (f == 0) {
        return -1;
    }
    for (i = 0u; i < dlc; ++i) {
        if (((uint32_t)data[i] & ~0xffu) != 0u) {
            tx_wide_bytes++;
        }
        f->data[i] = data[i];
    }
    return 0;
}

int hal_can_receive(uint16_t *id, uint8_t *data, uint8_t *dlc)
{
    const host_frame_t *f;
    uint32_t i;
    if (rx_count == 0u) {
        return 0;
    }
    f = &rx_queue[rx_head];
    *id = f->id;
    *dlc = (uint8_t)f->dlc;
    for (i = 0u; i < f->dlc; ++i) {
        data[i] = f->data[i];
    }
    rx_head = (rx_head + 1u) % HOST_RX_CAPACITY;
    rx_count--;
    return 1;
}

void hal_adc_read(uint16_t *code_sin, uint16_t *code_cos)
{
    *code_sin = adc_sin;
    *code_cos = adc_cos;
}

int hal_sample_timer_start(uint32_t sample_rate_hz)
{
    if (sample_rate_hz == 0u) {
        return -1;
    }
    timer_rate_hz = sample_rate_hz;
    timer_running = 1;
    return 0;
}

void hal_sample_timer_stop(void) { timer_running = 0; }

uint32_t hal_time_us(void) { return time_us; }
