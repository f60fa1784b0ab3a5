"""Compiled per-sample recursions (numba). The only module that imports numba.

A tracking loop is nonlinear (the phase detector takes sin/cos of its own state), so it cannot be
vectorised over time; these loops are compiled instead. They are written so that feeding a signal
in blocks of any size performs exactly the same floating-point operations as feeding it whole:
streaming and batch results are bit-identical. ``fastmath`` stays off for the same reason.
"""

from __future__ import annotations

import math

import numba
import numpy as np

TWO_PI = 2.0 * math.pi


def set_threads(n: int) -> None:
    """Threads the parallel kernels (the sweep) may use in this process: 1 on a cluster worker,
    where the cluster runs one task per core already."""
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))

#: detector gain modes, shared with :mod:`hil.core.demodulators`
GAIN_NONE, GAIN_NOMINAL, GAIN_INSTANTANEOUS = 0, 1, 2


@numba.njit(cache=True, inline="always")
def wrap_pi(d):
    """Wrap an angle to (-pi, pi]."""
    return math.pi - ((math.pi - d) % TWO_PI)


# fault flags and detector vector layout: see hil.core.faults (kept in step by a test)
F_LOS, F_DOS_OVERRANGE, F_DOS_MISMATCH, F_LOT, F_CLIP, F_OVERSPEED, F_FALSE_LOCK, F_COAST, F_REACQUIRED = (
    1, 2, 4, 8, 16, 32, 64, 128, 256)


@numba.njit(cache=True, inline="always")
def _gain(e, amp, mode, scale):
    if mode == GAIN_NOMINAL:
        return e * scale
    if mode == GAIN_INSTANTANEOUS:
        return e / amp if amp > 0.0 else 0.0
    return e


@numba.njit(cache=True, inline="always")
def _supervise(ys, yc, amp, c0, s0, omega, dtheta, fp, fs):
    """The shared fault detector (hil.core.faults). Returns (flags, hold, reinit)."""
    flags = 0
    if fp[11] == 0.0:  # P_ENABLED
        return flags, False, False
    reinit = False
    # LOS with hysteresis: hold while lost, re-acquire from atan2 when the signal returns
    if fs[0] > 0.0:
        if amp <= fp[1]:
            return F_LOS, True, False
        fs[0] = 0.0
        return flags, False, True  # the signal is back: restart from atan2 before anything else
    if amp < fp[0]:
        fs[0] = 1.0
        return F_LOS, True, False
    if fs[6] > 0.0:  # re-acquisition requested (after a gap longer than the coasting limit)
        fs[6] = 0.0
        return flags, False, True
    if abs(ys) >= fp[7] or abs(yc) >= fp[7]:
        flags |= F_CLIP
    if amp > fp[2]:
        flags |= F_DOS_OVERRANGE
    # mismatch: peaks of |y_s| and |y_c| over each full revolution of the estimate (signed, so a
    # rotor at rest never completes one), judged when the revolution completes, latched until the next
    fs[3] = max(fs[3], abs(ys))
    fs[4] = max(fs[4], abs(yc))
    fs[5] += dtheta
    if abs(fs[5]) >= TWO_PI:
        fs[7] = 1.0 if abs(fs[3] - fs[4]) > fp[3] else 0.0
        fs[3] = 0.0
        fs[4] = 0.0
        fs[5] = 0.0
    if fs[7] > 0.0:
        flags |= F_DOS_MISMATCH
    # tracking error te = theta - theta_hat from the detector's own sin and cos:
    # eps = A sin(te) = y_s cos(th) - y_c sin(th), A cos(te) = y_c cos(th) + y_s sin(th)
    cos_te = (yc * c0 + ys * s0) / amp
    if fs[1] > 0.0:
        if cos_te > fp[5]:
            fs[1] = 0.0
    elif cos_te < fp[4]:
        fs[1] = 1.0
    if fs[1] > 0.0:
        flags |= F_LOT
    if cos_te < fp[8]:
        fs[2] += 1.0
        if fs[2] >= fp[9]:
            flags |= F_FALSE_LOCK
            reinit = True
            fs[2] = 0.0
    else:
        fs[2] = 0.0
    if abs(omega) > fp[6]:
        flags |= F_OVERSPEED
    return flags, False, reinit


@numba.njit(cache=True, inline="always")
def _wrap_state(th):
    # theta_hat feeds no other state (it is the last integrator), so wrapping it is exact.
    if th > math.pi:
        return th - TWO_PI
    if th <= -math.pi:
        return th + TWO_PI
    return th


@numba.njit(cache=True)
def _track3(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out):  # pragma: no cover - compiled
    """Three-state loops (type II and type III), state held in registers."""
    x0, x1, x2 = x[0], x[1], x[2]
    p00, p01, p02 = phi[0, 0], phi[0, 1], phi[0, 2]
    p10, p11, p12 = phi[1, 0], phi[1, 1], phi[1, 2]
    p20, p21, p22 = phi[2, 0], phi[2, 1], phi[2, 2]
    g0, g1, g2 = gamma[0], gamma[1], gamma[2]
    for k in range(y_s.size):
        ys = y_s[k]
        yc = y_c[k]
        c0 = math.cos(x0)
        s0 = math.sin(x0)
        amp = math.sqrt(ys * ys + yc * yc)
        flags, hold, reinit = _supervise(ys, yc, amp, c0, s0, x1, fs[8], fp, fs)
        if reinit:
            x0 = math.atan2(ys, yc)
            c0 = math.cos(x0)
            s0 = math.sin(x0)
            flags |= F_REACQUIRED
        theta_out[k] = x0
        omega_out[k] = x1
        flags_out[k] = flags
        if hold:
            continue
        e = _gain(ys * c0 - yc * s0, amp, mode, scale)
        n0 = g0 * e + p00 * x0 + p01 * x1 + p02 * x2
        n1 = g1 * e + p10 * x0 + p11 * x1 + p12 * x2
        n2 = g2 * e + p20 * x0 + p21 * x1 + p22 * x2
        fs[8] = n0 - x0  # the step theta_hat just took (unwrapped)
        x0, x1, x2 = _wrap_state(n0), n1, n2
    x[0], x[1], x[2] = x0, x1, x2


@numba.njit(cache=True)
def _trackn(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out):  # pragma: no cover - compiled
    """Loops of any order n (the same arithmetic, with the state in an array)."""
    n = x.size
    nxt = np.empty(n)
    for k in range(y_s.size):
        ys = y_s[k]
        yc = y_c[k]
        c0 = math.cos(x[0])
        s0 = math.sin(x[0])
        amp = math.sqrt(ys * ys + yc * yc)
        flags, hold, reinit = _supervise(ys, yc, amp, c0, s0, x[1], fs[8], fp, fs)
        if reinit:
            x[0] = math.atan2(ys, yc)
            c0 = math.cos(x[0])
            s0 = math.sin(x[0])
            flags |= F_REACQUIRED
        theta_out[k] = x[0]
        omega_out[k] = x[1]
        flags_out[k] = flags
        if hold:
            continue
        e = _gain(ys * c0 - yc * s0, amp, mode, scale)
        for i in range(n):
            acc = gamma[i] * e
            for j in range(n):
                acc += phi[i, j] * x[j]
            nxt[i] = acc
        fs[8] = nxt[0] - x[0]
        for i in range(n):
            x[i] = nxt[i]
        x[0] = _wrap_state(x[0])


def track(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out):
    """Run the ZOH-discretised loop over a block; ``x`` (state, theta first) and ``fs`` (fault
    detector state) are updated in place. The estimate written for sample k is the state before
    sample k is used; flags_out[k] holds the fault flags of sample k."""
    (_track3 if x.size == 3 else _trackn)(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out)


@numba.njit(cache=True)
def coast(phi, x, n, theta_out, omega_out):  # pragma: no cover - compiled
    """Propagate the loop model through n missing samples with no detector input (eps = 0)."""
    m = x.size
    nxt = np.empty(m)
    for k in range(n):
        theta_out[k] = x[0]
        omega_out[k] = x[1]
        for i in range(m):
            acc = 0.0
            for j in range(m):
                acc += phi[i, j] * x[j]
            nxt[i] = acc
        for i in range(m):
            x[i] = nxt[i]
        x[0] = _wrap_state(x[0])


@numba.njit(cache=True)
def atan_track(y_s, y_c, sample_rate_hz, state, fp, fs, theta_out, omega_raw_out, flags_out):  # pragma: no cover - compiled
    """atan2, unwrap and first difference, with the shared fault detector.

    ``state`` = [previous atan2 angle, has_previous, last raw velocity]. A sample whose velocity must be held (loss of
    signal, or the first sample after re-acquisition) gets NaN in ``omega_raw_out``; the caller holds
    the filtered velocity there. ``fp`` must have tracking-error checks disabled (no loop to track).
    """
    prev = state[0]
    have = state[1]
    last_w = state[2]
    for k in range(y_s.size):
        ys = y_s[k]
        yc = y_c[k]
        amp = math.sqrt(ys * ys + yc * yc)
        flags, hold, reinit = _supervise(ys, yc, amp, 1.0, 0.0, last_w, last_w * fp[12], fp, fs)
        flags_out[k] = flags
        if hold:
            theta_out[k] = prev
            omega_raw_out[k] = math.nan
            continue
        th = math.atan2(ys, yc)
        theta_out[k] = th
        if reinit:
            flags_out[k] = flags | F_REACQUIRED
            omega_raw_out[k] = math.nan
        elif have > 0.0:
            last_w = wrap_pi(th - prev) * sample_rate_hz
            omega_raw_out[k] = last_w
        else:
            omega_raw_out[k] = 0.0
            have = 1.0
        prev = th
    state[0] = prev
    state[1] = have
    state[2] = last_w


@numba.njit(cache=True, parallel=True)
def sweep_track(y_s, y_c, theta_true, omega_true, phi, gamma, mode, scale, x, fp, k_start, stats):  # pragma: no cover
    """Run P loops over one signal and accumulate error statistics from sample ``k_start``.

    phi (P, n, n), gamma (P, n), mode and scale (P,), x (P, n) updated in place; fp the fault
    detector's parameters (each configuration starts with a fresh detector state). Each
    configuration runs over the whole signal with its state in registers (the signal is small
    next to the arithmetic); configurations run in parallel on numba's threads
    (``numba.set_num_threads`` or NUMBA_NUM_THREADS limits them). stats (P, 9): count, sum and sum of squares of (pos_err - shift),
    the same for velocity, peak |pos_err| and |vel_err|, and the two shifts (the first errors
    in the window, which keep the sums well conditioned).
    """
    P, n = x.shape
    th_true_w = np.empty(y_s.size)  # wrapped once, so the per-configuration wrap is two compares
    for k in range(k_start, y_s.size):
        th_true_w[k] = wrap_pi(theta_true[k])
    for p in numba.prange(P):
        th_hat = np.empty(y_s.size)
        om_hat = np.empty(y_s.size)
        flags = np.empty(y_s.size, np.int64)
        fs = np.zeros(9)
        xp = x[p].copy()
        if n == 3:
            _track3(y_s, y_c, phi[p], gamma[p], mode[p], scale[p], xp, fp, fs, th_hat, om_hat, flags)
        else:
            _trackn(y_s, y_c, phi[p], gamma[p], mode[p], scale[p], xp, fp, fs, th_hat, om_hat, flags)
        x[p] = xp
        if k_start >= y_s.size:
            continue
        ps = _wrap_state(th_true_w[k_start] - th_hat[k_start])
        vs = omega_true[k_start] - om_hat[k_start]
        c = 0.0
        s1 = 0.0
        s2 = 0.0
        v1 = 0.0
        v2 = 0.0
        pp = 0.0
        vp = 0.0
        for k in range(k_start, y_s.size):
            pe = _wrap_state(th_true_w[k] - th_hat[k])
            ve = omega_true[k] - om_hat[k]
            a = pe - ps
            b = ve - vs
            c += 1.0
            s1 += a
            s2 += a * a
            v1 += b
            v2 += b * b
            pp = max(pp, abs(pe))
            vp = max(vp, abs(ve))
        stats[p, 0] = c
        stats[p, 1] = s1
        stats[p, 2] = s2
        stats[p, 3] = v1
        stats[p, 4] = v2
        stats[p, 5] = pp
        stats[p, 6] = vp
        stats[p, 7] = ps
        stats[p, 8] = vs
