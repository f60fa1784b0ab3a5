/*
 * hal_host.c - hal.h on this machine, driven by the stand-in board through hal_host.h.
 * Static queues only; nothing here is needed on a real board.
 */
#include "hal_host.h"

#include <string.h>

#include "hal.h"

typedef struct {
    uint16_t id;
    uint8_t dlc;
    uint8_t data[HAL_CAN_MAX_DLC];
} host_frame_t;

static host_frame_t tx_queue[HOST_TX_CAPACITY];
static uint32_t tx_head, tx_count;
static host_frame_t rx_queue[HOST_RX_CAPACITY];
static uint32_t rx_head, rx_count;
static int32_t can_connected = 1;
static uint16_t adc_sin = 2048u, adc_cos = 2048u;
static uint32_t timer_rate_hz;
static int32_t timer_running;
static uint32_t time_us;

void host_hal_reset(void)
{
    tx_head = tx_count = rx_head = rx_count = 0u;
    can_connected = 1;
    adc_sin = adc_cos = 2048u;
    timer_rate_hz = 0u;
    timer_running = 0;
    time_us = 0u;
}

void host_set_time_us(uint32_t now_us) { time_us = now_us; }
void host_can_set_connected(int32_t connected) { can_connected = connected; }
uint32_t host_timer_rate_hz(void) { return timer_rate_hz; }
int32_t host_timer_running(void) { return timer_running; }

static int push(host_frame_t *q, uint32_t cap, uint32_t head, uint32_t *count, uint16_t id, const uint8_t *data,
                uint8_t dlc)
{
    host_frame_t *f;
    if (*count >= cap || dlc > HAL_CAN_MAX_DLC) {
        return -1;
    }
    f = &q[(head + *count) % cap];
    f->id = id;
    f->dlc = dlc;
    memset(f->data, 0, sizeof(f->data));
    memcpy(f->data, data, dlc);
    (*count)++;
    return 0;
}

int32_t host_can_rx_push(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    return push(rx_queue, HOST_RX_CAPACITY, rx_head, &rx_count, id, data, dlc);
}

uint32_t host_can_tx_pop(uint16_t *ids, uint8_t *dlcs, uint8_t *data, uint32_t max_frames)
{
    uint32_t n = 0u;
    while (n < max_frames && tx_count > 0u) {
        const host_frame_t *f = &tx_queue[tx_head];
        ids[n] = f->id;
        dlcs[n] = f->dlc;
        memcpy(&data[n * HAL_CAN_MAX_DLC], f->data, HAL_CAN_MAX_DLC);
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
    if (!can_connected) {
        return -1;
    }
    return push(tx_queue, HOST_TX_CAPACITY, tx_head, &tx_count, id, data, dlc);
}

int hal_can_receive(uint16_t *id, uint8_t *data, uint8_t *dlc)
{
    const host_frame_t *f;
    if (rx_count == 0u) {
        return 0;
    }
    f = &rx_queue[rx_head];
    *id = f->id;
    *dlc = f->dlc;
    memcpy(data, f->data, f->dlc);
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
