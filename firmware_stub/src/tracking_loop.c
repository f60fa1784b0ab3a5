/*
 * tracking_loop.c - single-precision type II / type III tracking loops (see tracking_loop.h).
 *
 * The arithmetic follows hil/core/kernels.py _track3 term by term and in the same order, so the
 * only differences from the float64 host reference are float32 rounding. Build without
 * floating-point contraction (-ffp-contract=off on gcc; the C28x FPU has no fused multiply-add
 * in the default TI code generation) to keep that true.
 */
#include "tracking_loop.h"

#include <math.h>

#define HIL_PI_F 3.14159265358979323846f
#define HIL_TWO_PI_F 6.28318530717958647692f

/* c0, s0 = cos, sin of theta_hat; amp = hypot(y_s, y_c), the supervisor's amplitude */
static float detector(const hil_loop_coeffs_t *c, float y_s, float y_c, float c0, float s0, float amp)
{
    float e = y_s * c0 - y_c * s0;
    if (c->mode == HIL_GAIN_NOMINAL) {
        e *= c->scale;
    } else if (c->mode == HIL_GAIN_INSTANTANEOUS) {
        e = (amp > 0.0f) ? e / amp : 0.0f;
    }
    return e;
}

/* theta_hat feeds no other state (it is the last integrator), so wrapping it is exact. */
static float wrap_state(float th)
{
    if (th > HIL_PI_F) {
        return th - HIL_TWO_PI_F;
    }
    if (th <= -HIL_PI_F) {
        return th + HIL_TWO_PI_F;
    }
    return th;
}

void hil_loop_init(hil_loop_t *loop, const hil_loop_coeffs_t *coeffs)
{
    loop->c = *coeffs;
    loop->det.enabled = 0;
    hil_loop_reset(loop);
}

void hil_loop_set_detection(hil_loop_t *loop, const hil_fault_thresholds_t *thresholds)
{
    if (thresholds != 0) {
        loop->det = *thresholds;
    } else {
        loop->det.enabled = 0;
    }
    hil_supervisor_reset(&loop->sup);
}

void hil_loop_reset(hil_loop_t *loop)
{
    loop->x[0] = 0.0f;
    loop->x[1] = 0.0f;
    loop->x[2] = 0.0f;
    loop->started = 0;
    hil_supervisor_reset(&loop->sup);
}

uint32_t hil_loop_step(hil_loop_t *loop, float y_s, float y_c, float *theta_rad, float *omega_rad_s)
{
    const hil_loop_coeffs_t *c = &loop->c;
    float x0, x1, x2, c0, s0, amp, e, n0, n1, n2;
    int32_t hold, reinit;
    uint32_t flags;

    if (!loop->started) {
        if (c->init == HIL_INIT_ATAN2) {
            loop->x[0] = atan2f(y_s, y_c);
        }
        loop->started = 1;
    }
    x0 = loop->x[0];
    x1 = loop->x[1];
    x2 = loop->x[2];
    c0 = cosf(x0);
    s0 = sinf(x0);
    amp = sqrtf(y_s * y_s + y_c * y_c);
    flags = hil_supervise(&loop->sup, &loop->det, y_s, y_c, amp, c0, s0, x1, loop->sup.last_step, &hold, &reinit);
    if (reinit) {
        x0 = atan2f(y_s, y_c);
        c0 = cosf(x0);
        s0 = sinf(x0);
        flags |= HIL_FLAG_REACQUIRED;
    }
    *theta_rad = x0;
    *omega_rad_s = x1;
    if (hold) {
        return flags; /* loss of signal: the estimates stay where they were */
    }
    e = detector(c, y_s, y_c, c0, s0, amp);
    n0 = c->gamma[0] * e + c->phi[0][0] * x0 + c->phi[0][1] * x1 + c->phi[0][2] * x2;
    n1 = c->gamma[1] * e + c->phi[1][0] * x0 + c->phi[1][1] * x1 + c->phi[1][2] * x2;
    n2 = c->gamma[2] * e + c->phi[2][0] * x0 + c->phi[2][1] * x1 + c->phi[2][2] * x2;
    loop->sup.last_step = n0 - x0; /* the step theta_hat just took (unwrapped), for DOS_MISMATCH */
    loop->x[0] = wrap_state(n0);
    loop->x[1] = n1;
    loop->x[2] = n2;
    return flags;
}

void hil_loop_process(hil_loop_t *loop, const float *y_s, const float *y_c, uint32_t n,
                      float *theta_rad, float *omega_rad_s, uint16_t *flags)
{
    uint32_t k, f;
    for (k = 0; k < n; ++k) {
        f = hil_loop_step(loop, y_s[k], y_c[k], &theta_rad[k], &omega_rad_s[k]);
        if (flags != 0) {
            flags[k] = (uint16_t)(f & 0xffffu);
        }
    }
}

uint32_t hil_loop_sizeof(void)
{
    return (uint32_t)sizeof(hil_loop_t);
}
