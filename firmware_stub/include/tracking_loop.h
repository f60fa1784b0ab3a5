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
 *
 * With thresholds given (hil_loop_set_detection), the fault supervisor (fault_supervisor.h) runs
 * on every sample, as the host's loops run hil.core.faults: it flags the sample, holds the loop
 * during loss of signal and restarts theta_hat from atan2 (x0 <- atan2(y_s, y_c), the rest of the
 * state kept) when the signal returns or a false lock is broken, before the estimate is written.
 * Without (hil_loop_init's default) the recursion above is all there is: the bare loop.
 * Pure C99: no allocation, no OS calls, no global state.
 */
#ifndef HIL_TRACKING_LOOP_H
#define HIL_TRACKING_LOOP_H

#include <stdint.h>

#include "fault_supervisor.h"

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
    hil_fault_thresholds_t det; /* det.enabled 0: no supervisor (the bare loop) */
    hil_supervisor_t sup;
} hil_loop_t;

/* Copy the coefficients and reset the state; the supervisor is off (the bare loop). */
void hil_loop_init(hil_loop_t *loop, const hil_loop_coeffs_t *coeffs);

/* Run the fault supervisor with these thresholds (NULL: turn it off), from a reset state. */
void hil_loop_set_detection(hil_loop_t *loop, const hil_fault_thresholds_t *thresholds);

/* Forget the state, the supervisor's included: the next sample initialises theta_hat again. */
void hil_loop_reset(hil_loop_t *loop);

/* One envelope sample (volts). Writes the estimate for this sample (the state before the update,
 * after a re-acquisition) and returns the sample's HIL_FLAG_* bits (0 without a supervisor). */
uint32_t hil_loop_step(hil_loop_t *loop, float y_s, float y_c, float *theta_rad, float *omega_rad_s);

/* A block of n samples; the same operations as n calls of hil_loop_step. flags may be NULL. */
void hil_loop_process(hil_loop_t *loop, const float *y_s, const float *y_c, uint32_t n,
                      float *theta_rad, float *omega_rad_s, uint16_t *flags);

/* sizeof(hil_loop_t), for hosts that mirror the struct (ctypes). */
uint32_t hil_loop_sizeof(void);

#ifdef __cplusplus
}
#endif

#endif /* HIL_TRACKING_LOOP_H */
