/*
 * tracking_loop.h - the type II loop and the type III PLL in single precision (float32).
 *
 * Both are three-state loops run as the same recursion as the host reference
 * (hil/core/kernels.py _track3, hil/core/loops.py), one call per envelope sample:
 *
 *     eps_k   = y_s[k] cos(x0) - y_c[k] sin(x0)      (times the gain-mode scale)
 *     output  (theta_hat_k, omega_hat_k) = (x0, x1)   BEFORE the update
 *     x      <- phi x + gamma eps_k,  x0 wrapped to (-pi, pi]
 *
 * phi (3x3) and gamma (3) are the zero-order-hold discretisation of the loop at the sample rate.
 * They are computed on the host in double precision (hil.core.loops.discretize) and handed over
 * as float32, either by an init call or from a generated header (hil firmware coefficients).
 * Pure C99: no allocation, no OS calls, no global state.
 */
#ifndef HIL_TRACKING_LOOP_H
#define HIL_TRACKING_LOOP_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* phase-detector gain modes, the same numbers as hil.core.kernels.GAIN_* */
#define HIL_GAIN_NONE 0          /* eps = A sin(theta - theta_hat): A multiplies the loop gain */
#define HIL_GAIN_NOMINAL 1       /* eps scaled by 1 / nominal amplitude */
#define HIL_GAIN_INSTANTANEOUS 2 /* eps divided by hypot(y_s, y_c) each sample */

/* loop initialisation */
#define HIL_INIT_ZERO 0  /* theta_hat starts at 0 rad (a cold RDC) */
#define HIL_INIT_ATAN2 1 /* theta_hat starts at atan2(y_s, y_c) of the first sample */

typedef struct {
    float phi[3][3]; /* state transition, row-major, state order (theta_hat, omega_hat, third) */
    float gamma[3];  /* input vector of the phase-detector output */
    int32_t mode;    /* HIL_GAIN_* */
    float scale;     /* HIL_GAIN_NOMINAL: 1 / nominal amplitude (V^-1); else unused */
    int32_t init;    /* HIL_INIT_* */
} hil_loop_coeffs_t;

typedef struct {
    hil_loop_coeffs_t c;
    float x[3];      /* x[0] theta_hat (rad, wrapped), x[1] omega_hat (rad/s), x[2] loop-specific */
    int32_t started; /* 0 until the first sample has been seen */
} hil_loop_t;

/* Copy the coefficients and reset the state. */
void hil_loop_init(hil_loop_t *loop, const hil_loop_coeffs_t *coeffs);

/* Forget the state: the next sample initialises theta_hat again. */
void hil_loop_reset(hil_loop_t *loop);

/* One envelope sample (volts). Writes the estimate for this sample (the state before the update). */
void hil_loop_step(hil_loop_t *loop, float y_s, float y_c, float *theta_rad, float *omega_rad_s);

/* A block of n samples; the same operations as n calls of hil_loop_step. */
void hil_loop_process(hil_loop_t *loop, const float *y_s, const float *y_c, uint32_t n,
                      float *theta_rad, float *omega_rad_s);

#ifdef __cplusplus
}
#endif

#endif /* HIL_TRACKING_LOOP_H */
