/*
 * fault_supervisor.c - the board's float32 fault supervisor (see fault_supervisor.h).
 *
 * Decision for decision in the order of hil/core/kernels.py _supervise, so the board and the host
 * differ only where float32 rounding puts a value on the other side of a threshold.
 */
#include "fault_supervisor.h"

#include <math.h>

#define HIL_TWO_PI_F 6.28318530717958647692f

void hil_supervisor_reset(hil_supervisor_t *s)
{
    s->los = 0;
    s->lot = 0;
    s->false_lock_n = 0u;
    s->peak_s = 0.0f;
    s->peak_c = 0.0f;
    s->turned = 0.0f;
    s->mismatch = 0;
    s->last_step = 0.0f;
}

uint32_t hil_supervise(hil_supervisor_t *s, const hil_fault_thresholds_t *t, float y_s, float y_c, float amp,
                       float c0, float s0, float omega, float dtheta, int32_t *hold, int32_t *reinit)
{
    uint32_t flags = 0u;
    float as = fabsf(y_s);
    float ac = fabsf(y_c);
    float cos_te;

    *hold = 0;
    *reinit = 0;
    if (!t->enabled) {
        return flags;
    }
    /* LOS with hysteresis: hold while lost; when the signal is back, restart from atan2 before
     * judging anything else on this sample */
    if (s->los) {
        if (amp <= t->los_clear_v) {
            *hold = 1;
            return HIL_FLAG_LOS;
        }
        s->los = 0;
        *reinit = 1;
        return flags;
    }
    if (amp < t->los_set_v) {
        s->los = 1;
        *hold = 1;
        return HIL_FLAG_LOS;
    }
    if (as >= t->clip_v || ac >= t->clip_v) {
        flags |= HIL_FLAG_CLIP;
    }
    if (amp > t->dos_overrange_v) {
        flags |= HIL_FLAG_DOS_OVERRANGE;
    }
    /* mismatch: peaks over each full revolution of the estimate (signed, so a rotor at rest never
     * completes one), judged when the revolution completes, latched until the next */
    if (as > s->peak_s) {
        s->peak_s = as;
    }
    if (ac > s->peak_c) {
        s->peak_c = ac;
    }
    s->turned += dtheta;
    if (fabsf(s->turned) >= HIL_TWO_PI_F) {
        s->mismatch = (fabsf(s->peak_s - s->peak_c) > t->dos_mismatch_v) ? 1 : 0;
        s->peak_s = 0.0f;
        s->peak_c = 0.0f;
        s->turned = 0.0f;
    }
    if (s->mismatch) {
        flags |= HIL_FLAG_DOS_MISMATCH;
    }
    /* tracking error from the detector's own sin and cos:
     * eps = A sin(te) = y_s cos(th) - y_c sin(th), A cos(te) = y_c cos(th) + y_s sin(th) */
    cos_te = (y_c * c0 + y_s * s0) / amp;
    if (s->lot) {
        if (cos_te > t->cos_lot_clear) {
            s->lot = 0;
        }
    } else if (cos_te < t->cos_lot_set) {
        s->lot = 1;
    }
    if (s->lot) {
        flags |= HIL_FLAG_LOT;
    }
    if (cos_te < t->cos_false_lock) {
        s->false_lock_n += 1u;
        if (s->false_lock_n >= t->false_lock_samples) {
            flags |= HIL_FLAG_FALSE_LOCK;
            *reinit = 1;
            s->false_lock_n = 0u;
        }
    } else {
        s->false_lock_n = 0u;
    }
    if (fabsf(omega) > t->overspeed_rad_s) {
        flags |= HIL_FLAG_OVERSPEED;
    }
    return flags;
}
