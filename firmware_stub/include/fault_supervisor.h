/*
 * fault_supervisor.h - the board's fault supervisor in single precision (float32).
 *
 * The same per-sample detector as the host's (hil/core/faults.py, logic in hil/core/kernels.py
 * _supervise), modelled on the AD2S1210's fault register, with the same definitions, thresholds
 * and order of decisions. Per sample, with a = hypot(y_s, y_c) and te = theta - theta_hat read
 * from the loop's own sin/cos (cos te = (y_c cos theta_hat + y_s sin theta_hat) / a):
 *
 *   LOS            a < los_set_v; clears when a > los_clear_v. While set the loop is held (not fed);
 *                  when it clears, theta_hat restarts from atan2 (REACQUIRED).
 *   DOS_OVERRANGE  a > dos_overrange_v.
 *   DOS_MISMATCH   |peak |y_s| - peak |y_c|| > dos_mismatch_v, the peaks over each full (signed)
 *                  revolution of theta_hat, judged when it completes and latched until the next.
 *   LOT            cos te < cos_lot_set (|te| > lot_set_rad); clears when cos te > cos_lot_clear.
 *   CLIP           |y_s| or |y_c| >= clip_v.
 *   OVERSPEED      |omega_hat| > overspeed_rad_s.
 *   FALSE_LOCK     cos te < cos_false_lock for false_lock_samples samples in a row: theta_hat
 *                  restarts from atan2.
 *
 * Not here: COAST and the re-acquisition after a long gap. Those answer samples missing from the
 * bus; the board takes every conversion of its own ADC, so it has no gap to coast through.
 *
 * The thresholds are computed on the host (hil.board.float32.thresholds, from the scenario's
 * [detection], the angles as cosines in float64) and handed over as float32, by a call or from
 * the generated header (HIL_DETECTION in loop_coeffs.h). Pure C99, no global state; every
 * integer that counts is 32 bits wide (int is 16 bits on the C28x).
 */
#ifndef HIL_FAULT_SUPERVISOR_H
#define HIL_FAULT_SUPERVISOR_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* flag bits, the same as hil.core.faults.FLAGS */
#define HIL_FLAG_LOS 0x0001u
#define HIL_FLAG_DOS_OVERRANGE 0x0002u
#define HIL_FLAG_DOS_MISMATCH 0x0004u
#define HIL_FLAG_LOT 0x0008u
#define HIL_FLAG_CLIP 0x0010u
#define HIL_FLAG_OVERSPEED 0x0020u
#define HIL_FLAG_FALSE_LOCK 0x0040u
#define HIL_FLAG_REACQUIRED 0x0100u

typedef struct {
    int32_t enabled;          /* 0: no detection at all (the bare loop) */
    float los_set_v;          /* envelope amplitude, V */
    float los_clear_v;
    float dos_overrange_v;
    float dos_mismatch_v;
    float cos_lot_set;        /* cos(lot_set_rad) */
    float cos_lot_clear;      /* cos(lot_clear_rad) */
    float overspeed_rad_s;
    float clip_v;
    float cos_false_lock;     /* cos(false_lock_rad) */
    uint32_t false_lock_samples;
} hil_fault_thresholds_t;

typedef struct {
    int32_t los;              /* LOS is set (hysteresis state) */
    int32_t lot;              /* LOT is set (hysteresis state) */
    uint32_t false_lock_n;    /* samples in a row beyond the false-lock angle */
    float peak_s, peak_c;     /* max |y_s|, |y_c| in the revolution under way */
    float turned;             /* signed travel of theta_hat in the revolution under way, rad */
    int32_t mismatch;         /* the last completed revolution's DOS_MISMATCH verdict */
    float last_step;          /* the step theta_hat took at the loop's last update (unwrapped) */
} hil_supervisor_t;

/* Forget the state (no fault set, no revolution under way). */
void hil_supervisor_reset(hil_supervisor_t *s);

/* One sample. amp = sqrtf(y_s^2 + y_c^2); c0, s0 = cos, sin of theta_hat before this sample;
 * omega = omega_hat; dtheta = s->last_step as the loop left it. Returns the HIL_FLAG_* bits of
 * this sample (REACQUIRED is the loop's to add) and sets *hold (do not feed the loop) and
 * *reinit (restart theta_hat from atan2), never both. */
uint32_t hil_supervise(hil_supervisor_t *s, const hil_fault_thresholds_t *t, float y_s, float y_c, float amp,
                       float c0, float s0, float omega, float dtheta, int32_t *hold, int32_t *reinit);

#ifdef __cplusplus
}
#endif

#endif /* HIL_FAULT_SUPERVISOR_H */
