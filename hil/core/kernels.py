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

#: detector gain modes, shared with :mod:`hil.core.demodulators`
GAIN_NONE, GAIN_NOMINAL, GAIN_INSTANTANEOUS = 0, 1, 2


@numba.njit(cache=True, inline="always")
def wrap_pi(d):
    """Wrap an angle to (-pi, pi]."""
    return math.pi - ((math.pi - d) % TWO_PI)


@numba.njit(cache=True, inline="always")
def _detector(ys, yc, th, mode, scale):
    e = ys * math.cos(th) - yc * math.sin(th)
    if mode == GAIN_NOMINAL:
        e *= scale
    elif mode == GAIN_INSTANTANEOUS:
        a = math.sqrt(ys * ys + yc * yc)
        e = e / a if a > 0.0 else 0.0
    return e


@numba.njit(cache=True, inline="always")
def _wrap_state(th):
    # theta_hat feeds no other state (it is the last integrator), so wrapping it is exact.
    if th > math.pi:
        return th - TWO_PI
    if th <= -math.pi:
        return th + TWO_PI
    return th


@numba.njit(cache=True)
def _track3(y_s, y_c, phi, gamma, mode, scale, x, theta_out, omega_out):  # pragma: no cover - compiled
    """Three-state loops (type II and type III), state held in registers."""
    x0, x1, x2 = x[0], x[1], x[2]
    p00, p01, p02 = phi[0, 0], phi[0, 1], phi[0, 2]
    p10, p11, p12 = phi[1, 0], phi[1, 1], phi[1, 2]
    p20, p21, p22 = phi[2, 0], phi[2, 1], phi[2, 2]
    g0, g1, g2 = gamma[0], gamma[1], gamma[2]
    for k in range(y_s.size):
        theta_out[k] = x0
        omega_out[k] = x1
        e = _detector(y_s[k], y_c[k], x0, mode, scale)
        n0 = g0 * e + p00 * x0 + p01 * x1 + p02 * x2
        n1 = g1 * e + p10 * x0 + p11 * x1 + p12 * x2
        n2 = g2 * e + p20 * x0 + p21 * x1 + p22 * x2
        x0, x1, x2 = _wrap_state(n0), n1, n2
    x[0], x[1], x[2] = x0, x1, x2


@numba.njit(cache=True)
def _trackn(y_s, y_c, phi, gamma, mode, scale, x, theta_out, omega_out):  # pragma: no cover - compiled
    """Loops of any order n (same arithmetic order as :func:`_track3`)."""
    n = x.size
    nxt = np.empty(n)
    for k in range(y_s.size):
        theta_out[k] = x[0]
        omega_out[k] = x[1]
        e = _detector(y_s[k], y_c[k], x[0], mode, scale)
        for i in range(n):
            acc = gamma[i] * e
            for j in range(n):
                acc += phi[i, j] * x[j]
            nxt[i] = acc
        for i in range(n):
            x[i] = nxt[i]
        x[0] = _wrap_state(x[0])


def track(y_s, y_c, phi, gamma, mode, scale, x, theta_out, omega_out):
    """Run the ZOH-discretised loop over a block; ``x`` (state, theta first) is updated in place.
    The estimate written for sample k is the state before sample k is used."""
    (_track3 if x.size == 3 else _trackn)(y_s, y_c, phi, gamma, mode, scale, x, theta_out, omega_out)


@numba.njit(cache=True)
def atan_track(y_s, y_c, sample_rate_hz, state, theta_out, omega_raw_out):  # pragma: no cover - compiled
    """atan2, unwrap and first difference. ``state`` = [previous atan2 angle, has_previous]."""
    prev = state[0]
    have = state[1]
    for k in range(y_s.size):
        th = math.atan2(y_s[k], y_c[k])
        theta_out[k] = th
        if have > 0.0:
            omega_raw_out[k] = wrap_pi(th - prev) * sample_rate_hz
        else:
            omega_raw_out[k] = 0.0
            have = 1.0
        prev = th
    state[0] = prev
    state[1] = have


@numba.njit(cache=True, parallel=True)
def sweep_track(y_s, y_c, theta_true, omega_true, phi, gamma, mode, scale, x, k_start, stats):  # pragma: no cover
    """Run P loops over one signal and accumulate error statistics from sample ``k_start``.

    phi (P, n, n), gamma (P, n), mode and scale (P,), x (P, n) updated in place. Each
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
        xp = x[p].copy()
        if n == 3:
            _track3(y_s, y_c, phi[p], gamma[p], mode[p], scale[p], xp, th_hat, om_hat)
        else:
            _trackn(y_s, y_c, phi[p], gamma[p], mode[p], scale[p], xp, th_hat, om_hat)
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
