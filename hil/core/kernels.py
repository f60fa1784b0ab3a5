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
def _track3(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out, state2_out):  # pragma: no cover - compiled
    """Three-state loops (type II and type III), state held in registers. ``state2_out``: the
    third state of each sample (a type III loop's acceleration) where it has the block's size,
    nothing where it is empty."""
    want2 = state2_out.size != 0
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
        if want2:
            state2_out[k] = x2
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
def _trackn(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out, state2_out):  # pragma: no cover - compiled
    """Loops of any order n (the same arithmetic, with the state in an array)."""
    want2 = state2_out.size != 0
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
        if want2:
            state2_out[k] = x[2]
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


def track(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out, state2_out=None):
    """Run the ZOH-discretised loop over a block; ``x`` (state, theta first) and ``fs`` (fault
    detector state) are updated in place. The estimate written for sample k is the state before
    sample k is used; flags_out[k] holds the fault flags of sample k, ``state2_out[k]`` (when
    given) its third state."""
    if state2_out is None:
        state2_out = _EMPTY
    (_track3 if x.size == 3 else _trackn)(y_s, y_c, phi, gamma, mode, scale, x, fp, fs, theta_out, omega_out, flags_out, state2_out)


_EMPTY = np.empty(0)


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
        none = np.empty(0)
        if n == 3:
            _track3(y_s, y_c, phi[p], gamma[p], mode[p], scale[p], xp, fp, fs, th_hat, om_hat, flags, none)
        else:
            _trackn(y_s, y_c, phi[p], gamma[p], mode[p], scale[p], xp, fp, fs, th_hat, om_hat, flags, none)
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


# --- several demodulators on the same block in one call (the live demodulator's tick) --------

#: the kinds of demodulator a bank runs (column BANK_KIND of its int rows)
BANK_LOOP3, BANK_ATAN = 0, 1
#: a bank's float rows, one per demodulator: where each piece of its parameters and state sits
BANK_PHI, BANK_GAMMA, BANK_X, BANK_SCALE, BANK_RATE, BANK_UNWRAP, BANK_B, BANK_A, BANK_ZI, BANK_LAST, BANK_FP, BANK_FS = (
    0, 9, 12, 15, 16, 17, 20, 23, 26, 28, 29, 42)
BANK_FLOATS = 51  # BANK_FS + the detector's 9 state values
BANK_KIND, BANK_MODE = 0, 1  # a bank's int rows


@numba.njit(cache=True)
def lowpass_section(raw, b, a, zi, last, omega_out):  # pragma: no cover - compiled
    """One second-order section (``a[0]`` = 1) over ``raw``, state ``zi`` (2,) carried, computed
    as scipy's ``lfilter`` computes it (transposed direct form II: y = z0 + b0 x, z0 = z1 + x b1 -
    y a1, z1 = x b2 - y a2, in that order: the same floating-point operations, so the same bits).
    A NaN sample (a velocity held by :func:`atan_track`) is not filtered: it gets ``last[0]``,
    the last output, as :meth:`hil.core.demodulators.AtanDemodulator._filter` holds it."""
    z0 = zi[0]
    z1 = zi[1]
    for k in range(raw.size):
        x = raw[k]
        if math.isnan(x):
            omega_out[k] = last[0]
            continue
        y = z0 + b[0] * x
        z0 = z1 + x * b[1] - y * a[1]
        z1 = x * b[2] - y * a[2]
        omega_out[k] = y
        last[0] = y
    zi[0] = z0
    zi[1] = z1


@numba.njit(cache=True)
def _bank(y_s, y_c, bank_f, bank_i, theta_out, omega_out, flags_out, state2_out):  # pragma: no cover - compiled
    raw = np.empty(y_s.size)
    for p in range(bank_f.shape[0]):
        f = bank_f[p]
        if bank_i[p, BANK_KIND] == BANK_LOOP3:
            _track3(y_s, y_c, f[BANK_PHI:BANK_PHI + 9].reshape((3, 3)), f[BANK_GAMMA:BANK_GAMMA + 3], bank_i[p, BANK_MODE], f[BANK_SCALE],
                    f[BANK_X:BANK_X + 3], f[BANK_FP:BANK_FS], f[BANK_FS:BANK_FLOATS], theta_out[p], omega_out[p], flags_out[p],
                    state2_out[p])
        else:
            atan_track(y_s, y_c, f[BANK_RATE], f[BANK_UNWRAP:BANK_UNWRAP + 3], f[BANK_FP:BANK_FS], f[BANK_FS:BANK_FLOATS], theta_out[p], raw,
                       flags_out[p])
            lowpass_section(raw, f[BANK_B:BANK_B + 3], f[BANK_A:BANK_A + 3], f[BANK_ZI:BANK_ZI + 2], f[BANK_LAST:BANK_LAST + 1], omega_out[p])


# nogil: a streamed replay runs the bank in a thread of its own while its main thread reads
@numba.njit(cache=True, nogil=True)
def track_bank(y_s, y_c, bank_f, bank_i, theta_out, omega_out, flags_out, state2_out):  # pragma: no cover - compiled
    """Demodulator p of a bank over one block: its float row ``bank_f[p]`` (parameters and state at the
    BANK_* columns) and int row ``bank_i[p]`` (kind, gain mode); BANK_LOOP3 runs :func:`_track3`,
    BANK_ATAN :func:`atan_track` then :func:`lowpass_section`. The state in ``bank_f`` is updated in
    place and row p of the outputs (P, N) written, exactly as the demodulators' own calls would;
    ``state2_out`` (P, N) the loops' third states, or (P, 0) for none."""
    _bank(y_s, y_c, bank_f, bank_i, theta_out, omega_out, flags_out, state2_out)


@numba.njit(cache=True)
def track_bank_codes(fields, rows, ispec, fspec, bank_f, bank_i, ints_out, est_out, flags_out, fixed_out, pair_flags_out, clip_out,
                     state2_out):  # pragma: no cover
    """A bank over the samples of frames of ADC codes, in one call: the live demodulator's tick.

    ``fields`` (M, >= 5) int64: decoded frames (columns ``ispec[0:4]``: sin of the first and second
    sample, cos of the first and second); ``rows``: the frames to take, in order (K); ``ispec`` =
    [4 columns, first sample index, ADC mid-scale code, lowest code, highest code]; ``fspec`` =
    [ADC LSB (V), angle LSB (rad), rate LSB (rad/s)]. Volts are (code - mid) * LSB, as
    :meth:`hil.core.resolver.Adc.to_volts` computes them; the bank runs as :func:`track_bank`.
    Written: ``ints_out`` (3, 2K) sample index, sin code, cos code; ``est_out`` (2, P, 2K) theta
    and omega; ``flags_out`` (P, 2K); ``fixed_out`` (2, P, 2K) the estimates as :func:`fixed_point`
    counts; ``pair_flags_out`` (P, K) the OR of each frame's two samples' flags; ``clip_out`` (K)
    1 where a frame has a code at the lowest or highest; ``state2_out`` as :func:`track_bank`'s.
    Returns how many samples carry a flag."""
    k_frames = rows.size
    n = 2 * k_frames
    y_s = np.empty(n)
    y_c = np.empty(n)
    codes_to_volts(fields, rows, ispec, fspec, ints_out, clip_out, y_s, y_c)
    _bank(y_s, y_c, bank_f, bank_i, est_out[0], est_out[1], flags_out, state2_out)
    return estimates_out(est_out, flags_out, fspec, k_frames, fixed_out, pair_flags_out)


@numba.njit(cache=True)
def codes_to_volts(fields, rows, ispec, fspec, ints_out, clip_out, y_s, y_c):  # pragma: no cover - compiled
    """The first half of :func:`track_bank_codes`: the frames' codes into ``ints_out`` and
    ``clip_out``, and their volts into ``y_s``, ``y_c`` (2 K each)."""
    mid, lo, hi = ispec[5], ispec[6], ispec[7]
    lsb = fspec[0]
    for i in range(rows.size):
        r = rows[i]
        s0, s1, c0, c1 = fields[r, ispec[0]], fields[r, ispec[1]], fields[r, ispec[2]], fields[r, ispec[3]]
        ints_out[0, 2 * i] = ispec[4] + 2 * i
        ints_out[0, 2 * i + 1] = ispec[4] + 2 * i + 1
        ints_out[1, 2 * i] = s0
        ints_out[1, 2 * i + 1] = s1
        ints_out[2, 2 * i] = c0
        ints_out[2, 2 * i + 1] = c1
        y_s[2 * i] = (s0 - mid) * lsb
        y_s[2 * i + 1] = (s1 - mid) * lsb
        y_c[2 * i] = (c0 - mid) * lsb
        y_c[2 * i + 1] = (c1 - mid) * lsb
        clip_out[i] = 1 if (s0 == lo or s1 == lo or c0 == lo or c1 == lo or s0 == hi or s1 == hi or c0 == hi or c1 == hi) else 0


@numba.njit(cache=True)
def estimates_out(est_out, flags_out, fspec, k_frames, fixed_out, pair_flags_out):  # pragma: no cover - compiled
    """The second half of :func:`track_bank_codes`: the estimates as fixed-point counts, each
    frame's OR of its two samples' flags; returns how many samples carry a flag."""
    fixed_point(est_out[0], est_out[1], fspec[1], fspec[2], fixed_out[0], fixed_out[1])
    flagged = 0
    for p in range(flags_out.shape[0]):
        for i in range(k_frames):
            a = flags_out[p, 2 * i]
            b = flags_out[p, 2 * i + 1]
            pair_flags_out[p, i] = a | b
            flagged += (a != 0) + (b != 0)
    return flagged


@numba.njit(cache=True, nogil=True)
def fixed_point(theta, omega, angle_lsb, rate_lsb, angle_out, rate_out):  # pragma: no cover - compiled
    """Angles and rates as signed 32-bit counts of an LSB, element by element: an angle rounded
    (half to even) to ``angle_lsb`` and wrapped modulo 2^32 into [-2^31, 2^31), a rate rounded to
    ``rate_lsb`` and saturated to that range; the same integers as numpy's ``rint``, ``%`` and
    ``clip`` give (:func:`hil.protocol.wire.angle_raw`, :func:`~hil.protocol.wire.velocity_raw`),
    in one call for a block of estimates (P, N)."""
    lo, span = -2147483648.0, 4294967296
    hi = 2147483647.0
    for p in range(theta.shape[0]):
        for k in range(theta.shape[1]):
            a = np.int64(np.rint(theta[p, k] / angle_lsb))
            angle_out[p, k] = ((a + 2147483648) % span) - 2147483648
            r = np.rint(omega[p, k] / rate_lsb)
            rate_out[p, k] = np.int64(min(max(r, lo), hi))


@numba.njit(cache=True)
def crc8_fields(payload, row_bytes, table, cspec, starts, masks, valid_out, fields_out):  # pragma: no cover - compiled
    """Rows of ``row_bytes`` (<= 8) bytes in ``payload`` (M * row_bytes,): each row's CRC-8 by
    ``table`` (crc = table[crc ^ byte]) from ``cspec`` = [initial value, final XOR, a byte
    appended after the row (a Data ID), the CRC's byte, first byte covered, byte after the last
    covered] checked against its CRC byte (``valid_out``), and each row's little-endian bit fields
    ``(row >> starts[f]) & masks[f]`` (``fields_out`` (M, bank_f)): what :mod:`hil.protocol.e2e` and
    :func:`hil.protocol.wire.unpack_fast` compute, for a tick's frames in one call."""
    m = valid_out.size
    for i in range(m):
        base = i * row_bytes
        crc = cspec[0]
        for b in range(cspec[4], cspec[5]):
            crc = table[crc ^ payload[base + b]]
        crc = table[crc ^ cspec[2]] ^ cspec[1]
        valid_out[i] = crc == payload[base + cspec[3]]
        if starts.size == 0:  # the CRC only
            continue
        word = np.uint64(0)
        for b in range(row_bytes):
            word |= np.uint64(payload[base + b]) << np.uint64(8 * b)
        for f in range(starts.size):
            fields_out[i, f] = np.int64((word >> np.uint64(starts[f])) & np.uint64(masks[f]))


# --- online correction of the envelope ahead of the loops (hil.core.correction) -------------

#: the online estimator's state vector: samples and angle gone round in the current window, the
#: previous corrected angle (and whether there is one), the fits made so far, the window's sums
#: for the conic's normal equations (15 of the symmetric 5 x 5 matrix, then 5 of the right-hand
#: side), and the estimates in force (offsets, amplitudes, sin of the quadrature error)
CS_N, CS_ANGLE, CS_PREV, CS_HAVE_PREV, CS_FITS, CS_SUMS = 0, 1, 2, 3, 4, 5
CS_EST = CS_SUMS + 20
CS_OS, CS_OC, CS_AS, CS_AC, CS_SINPHI = CS_EST, CS_EST + 1, CS_EST + 2, CS_EST + 3, CS_EST + 4
CS_SIZE = CS_EST + 5
#: its parameters: sample rate, time constant across windows (0: each window's fit as it is),
#: the amplitude the corrected pair is scaled to (0: the mean of the two estimated), the fewest
#: samples a window holds before it is fitted
CP_RATE, CP_TAU, CP_AMPLITUDE, CP_MIN_SAMPLES = 0, 1, 2, 3
CP_SIZE = 4


#: the largest RMS of a window's algebraic residual (the conic's value minus 1, about twice the
#: relative radial error) a fit is taken with: noise of 1 % of the amplitude gives ~0.02; a
#: window that mixes two ellipses (the signal weak or lost for part of it) gives far more
CONIC_MAX_RESIDUAL = 0.05


@numba.njit(cache=True)
def _conic_fit(sums, n, out):  # pragma: no cover - compiled
    """Solve the 5 x 5 normal equations of the conic P s^2 + Q s c + R c^2 + D s + E c = 1 (Gaussian
    elimination, partial pivots) and read the ellipse s = o_s + A sin(t + phi), c = o_c + B cos(t)
    from it into ``out`` = [o_s, o_c, A, B, sin phi]. Returns False for a window that does not
    determine an ellipse (too few distinct angles, or not an ellipse)."""
    m = np.empty((5, 6))
    idx = 0
    for i in range(5):
        for j in range(i, 5):
            m[i, j] = sums[idx]
            m[j, i] = sums[idx]
            idx += 1
    for i in range(5):
        m[i, 5] = sums[15 + i]
    scale = 0.0
    for i in range(5):
        scale = max(scale, abs(m[i, i]))
    if not scale > 0.0:
        return False
    for col in range(5):
        piv = col
        for r in range(col + 1, 5):
            if abs(m[r, col]) > abs(m[piv, col]):
                piv = r
        if abs(m[piv, col]) <= 1e-12 * scale:
            return False
        if piv != col:
            for j in range(6):
                t = m[col, j]
                m[col, j] = m[piv, j]
                m[piv, j] = t
        for r in range(col + 1, 5):
            f = m[r, col] / m[col, col]
            for j in range(col, 6):
                m[r, j] -= f * m[col, j]
    x = np.empty(5)
    for i in range(4, -1, -1):
        acc = m[i, 5]
        for j in range(i + 1, 5):
            acc -= m[i, j] * x[j]
        x[i] = acc / m[i, i]
    # the residual sum of squares from the sums: x^T M x - 2 x^T b + n
    rss = float(n)
    idx = 0
    for i in range(5):
        for j in range(i, 5):
            rss += (1.0 if i == j else 2.0) * x[i] * x[j] * sums[idx]
            idx += 1
    for i in range(5):
        rss -= 2.0 * x[i] * sums[15 + i]
    if not rss < CONIC_MAX_RESIDUAL * CONIC_MAX_RESIDUAL * n:
        return False
    p, q, r, d, e = x[0], x[1], x[2], x[3], x[4]
    det = 4.0 * p * r - q * q
    if not (p > 0.0 and r > 0.0 and det > 0.0):
        return False
    # the centre, where the conic's gradient vanishes
    o_s = (q * e - 2.0 * r * d) / det
    o_c = (q * d - 2.0 * p * e) / det
    k = 1.0 - 0.5 * (d * o_s + e * o_c)  # 1 - F(centre): the centred conic is p x^2 + q x y + r y^2 = k
    if not k > 0.0:
        return False
    sin_phi = -q / (2.0 * math.sqrt(p * r))
    cos2 = 1.0 - sin_phi * sin_phi
    if not (abs(sin_phi) < 0.5 and cos2 > 0.0):
        return False
    a_s = math.sqrt(k / (p * cos2))
    a_c = math.sqrt(k / (r * cos2))
    # a resolver's ellipse: amplitudes within a factor of 2 of each other, its centre inside it
    # (anything else is a window the signal was lost or clipped in, not an error to correct)
    if not (0.5 * a_c < a_s < 2.0 * a_c and abs(o_s) < 0.5 * a_s and abs(o_c) < 0.5 * a_c):
        return False
    out[0] = o_s
    out[1] = o_c
    out[2] = a_s
    out[3] = a_c
    out[4] = sin_phi
    return True


@numba.njit(cache=True)
def correct_online(y_s, y_c, params, state, out_s, out_c):  # pragma: no cover - compiled
    """Online offset, gain and quadrature correction of a block (hil.core.correction).

    Each sample is corrected with the estimates in force before it (identity until the first
    fit): u = (s - o_s)/A, v = (c - o_c)/B, sin t = (u - v sin phi)/cos phi, cos t = v, scaled to
    the output amplitude. The raw samples are added to the window's least-squares sums of the
    conic through them; once the corrected angle has gone a whole turn round (signed, so a rotor
    at rest or rocking never completes one) in at least ``CP_MIN_SAMPLES`` samples, the conic is
    fitted, its ellipse taken (the first fit as it is, later ones through a first-order filter of
    time constant ``CP_TAU`` over the window's duration) and the window started again. A conic
    fit does not depend on how the samples are spread round the ellipse, so a speed that varies
    within the turn or a spatial harmonic (which moves the samples along a circle) does not bias
    it. The same operations whatever the block size."""
    rate = params[CP_RATE]
    tau = params[CP_TAU]
    amp_out = params[CP_AMPLITUDE]
    min_n = params[CP_MIN_SAMPLES]
    fit = np.empty(5)
    for k in range(y_s.size):
        s = y_s[k]
        c = y_c[k]
        if state[CS_FITS] > 0.0:
            a_s = state[CS_AS]
            a_c = state[CS_AC]
            sp = state[CS_SINPHI]
            cp = math.sqrt(1.0 - sp * sp)
            u = (s - state[CS_OS]) / a_s
            v = (c - state[CS_OC]) / a_c
            g = amp_out if amp_out > 0.0 else 0.5 * (a_s + a_c)
            cs = g * (u - v * sp) / cp
            cc = g * v
        else:
            cs = s
            cc = c
        out_s[k] = cs
        out_c[k] = cc
        # the window's sums of z z^T and z, z = (s^2, s c, c^2, s, c)
        z0 = s * s
        z1 = s * c
        z2 = c * c
        b = CS_SUMS
        state[b] += z0 * z0
        state[b + 1] += z0 * z1
        state[b + 2] += z0 * z2
        state[b + 3] += z0 * s
        state[b + 4] += z0 * c
        state[b + 5] += z1 * z1
        state[b + 6] += z1 * z2
        state[b + 7] += z1 * s
        state[b + 8] += z1 * c
        state[b + 9] += z2 * z2
        state[b + 10] += z2 * s
        state[b + 11] += z2 * c
        state[b + 12] += s * s
        state[b + 13] += s * c
        state[b + 14] += c * c
        state[b + 15] += z0
        state[b + 16] += z1
        state[b + 17] += z2
        state[b + 18] += s
        state[b + 19] += c
        state[CS_N] += 1.0
        ang = math.atan2(cs, cc)
        if state[CS_HAVE_PREV] > 0.0:
            state[CS_ANGLE] += wrap_pi(ang - state[CS_PREV])
        state[CS_PREV] = ang
        state[CS_HAVE_PREV] = 1.0
        if abs(state[CS_ANGLE]) >= TWO_PI and state[CS_N] >= min_n:
            if _conic_fit(state[CS_SUMS:CS_SUMS + 20], state[CS_N], fit):
                if state[CS_FITS] == 0.0 or tau <= 0.0:
                    w = 1.0
                else:
                    w = 1.0 - math.exp(-state[CS_N] / (rate * tau))
                for i in range(5):
                    state[CS_EST + i] += w * (fit[i] - state[CS_EST + i])
                state[CS_FITS] += 1.0
            for i in range(20):
                state[CS_SUMS + i] = 0.0
            state[CS_N] = 0.0
            state[CS_ANGLE] = 0.0


@numba.njit(cache=True)
def quantise_hysteresis(theta, lsb, counts, state, out):  # pragma: no cover - compiled
    """Angles to a whole number of ``lsb`` with one LSB of hysteresis (the AD2S1210's): the output
    count q moves only when the angle is a whole LSB or more away from it (modulo ``counts`` per
    turn), and then to the nearest count, so a ramp steps one LSB at a time and a dither of less
    than one LSB peak to peak about a code boundary does not toggle it. ``state`` = [q, have q]."""
    q = state[0]
    have = state[1]
    half = 0.5 * counts
    for k in range(theta.size):
        r = theta[k] / lsb
        if have == 0.0:
            q = float(np.rint(r))
            have = 1.0
        else:
            d = r - q
            d = d - counts * math.floor((d + half) / counts)  # wrapped into [-counts/2, counts/2)
            if abs(d) >= 1.0:
                q = float(np.rint(q + d))
                q = q - counts * math.floor((q + half) / counts)
        # q is kept in [-counts/2, counts/2): its angle is q LSBs exactly, -pi given as +pi
        out[k] = q * lsb if q > -half else half * lsb
    state[0] = q
    state[1] = have


@numba.njit(cache=True)
def difference(omega, rate, filtered, b, a, state, out):  # pragma: no cover - compiled
    """alpha_k = rate (omega_k - omega_(k-1)) (0 for the very first sample), then, where
    ``filtered``, one second-order section ``b``, ``a`` computed as scipy's ``lfilter`` computes it
    (as :func:`lowpass_section`). ``state`` = [last omega, have it, z0, z1], carried."""
    last = state[0]
    have = state[1]
    z0 = state[2]
    z1 = state[3]
    for k in range(omega.size):
        w = omega[k]
        x = (w - last) * rate if have > 0.0 else 0.0
        last = w
        have = 1.0
        if filtered:
            y = z0 + b[0] * x
            z0 = z1 + x * b[1] - y * a[1]
            z1 = x * b[2] - y * a[2]
            out[k] = y
        else:
            out[k] = x
    state[0] = last
    state[1] = have
    state[2] = z0
    state[3] = z1


@numba.njit(cache=True)
def saturated_counts(x, lsb, out):  # pragma: no cover - compiled
    """Values as signed 32-bit counts of ``lsb``: rounded (half to even) and saturated, element by
    element, the integers numpy's ``rint`` and ``clip`` give (the rate half of :func:`fixed_point`)."""
    lo, hi = -2147483648.0, 2147483647.0
    for p in range(x.shape[0]):
        for k in range(x.shape[1]):
            r = np.rint(x[p, k] / lsb)
            out[p, k] = np.int64(min(max(r, lo), hi))


# --- block statistics of a long run's report (hil.analysis.report's scan) ---------------------

#: 2 pi in two parts, the first with its 27 low mantissa bits cleared, so q times either is exact
#: for every whole q below 2^26 and x - q 2 pi is fmod's exact remainder (Cody and Waite)
_TWO_PI_HI = float((np.array([TWO_PI]).view(np.uint64) & np.uint64(0xFFFFFFFFF8000000)).view(np.float64)[0])
_TWO_PI_LO = TWO_PI - _TWO_PI_HI
_REDUCE_MAX = float(1 << 26) * TWO_PI
# Each takes one pass over a block where numpy takes several and a temporary each; ``nogil`` so
# the report's spectra go on in their threads meanwhile.

@numba.njit(cache=True, nogil=True)
def wrap_diff(a, b, out):  # pragma: no cover - compiled
    """out = wrap_pi(a - b), element by element: bit for bit hil.core.metrics.wrap_pi's
    pi - np.mod(pi - d, 2 pi). numpy's remainder is fmod, then the divisor added to a negative
    one and a zero made +0.0; fmod is slow (~10 ns) and stops the loop being vectorised, so the
    remainder is found by an exact reduction instead (Cody and Waite: for |e| < 2^26 2 pi, with q
    the whole quotient, e - q 2pi_hi - q 2pi_lo is fmod's remainder exactly), branch-free, and a
    quotient one off (the division rounded to the next whole number) taken again; what is
    outside that range (NaN, inf, beyond 4e8) is done by numba's float %, numpy's remainder, in a
    second pass."""
    rare = False
    for k in range(a.size):
        e = math.pi - (a[k] - b[k])
        q = math.trunc(e / TWO_PI)
        r = (e - q * _TWO_PI_HI) - q * _TWO_PI_LO
        pos = e >= 0.0
        low = r < 0.0 if pos else r > 0.0  # the quotient rounded away from zero
        high = r >= TWO_PI if pos else r <= -TWO_PI  # rounded towards zero
        step = 1.0 if pos else -1.0
        q2 = q - step if low else (q + step if high else q)
        r = (e - q2 * _TWO_PI_HI) - q2 * _TWO_PI_LO
        r = r + TWO_PI if r < 0.0 else r + 0.0  # numpy's sign and +0.0
        out[k] = math.pi - r
        rare |= not (-_REDUCE_MAX < e < _REDUCE_MAX)
    if rare:
        for k in range(a.size):
            e = math.pi - (a[k] - b[k])
            if not (-_REDUCE_MAX < e < _REDUCE_MAX):
                out[k] = math.pi - (e % TWO_PI)


@numba.njit(cache=True, nogil=True)
def squared_deviations(x, mean):  # pragma: no cover - compiled
    """sum((x - mean)^2), in four interleaved partial sums (four chains of additions at once, not
    one; the order differs from numpy's pairwise sum only by rounding)."""
    s0 = s1 = s2 = s3 = 0.0
    n4 = x.size - x.size % 4
    for k in range(0, n4, 4):
        d0 = x[k] - mean
        d1 = x[k + 1] - mean
        d2 = x[k + 2] - mean
        d3 = x[k + 3] - mean
        s0 += d0 * d0
        s1 += d1 * d1
        s2 += d2 * d2
        s3 += d3 * d3
    for k in range(n4, x.size):
        d = x[k] - mean
        s0 += d * d
    return (s0 + s1) + (s2 + s3)


@numba.njit(cache=True, nogil=True)
def histogram_add(x, lo, scale, counts):  # pragma: no cover - compiled
    """counts[clip(int((x - lo) * scale), 0, counts.size - 1)] += 1 for each x: numpy's
    astype(intp) truncation, then the clip, then the count (the values are finite)."""
    top = counts.size - 1
    for k in range(x.size):
        i = int((x[k] - lo) * scale)
        if i < 0:
            i = 0
        elif i > top:
            i = top
        counts[i] += 1


@numba.njit(cache=True, nogil=True)
def counter_steps_all(counter, step, bits):  # pragma: no cover - compiled
    """Whether every counter is the one before it plus ``step``, modulo 2^bits (the wrapped
    difference, in (-2^(bits-1), 2^(bits-1)])."""
    mask = (np.int64(1) << bits) - 1
    half = (mask + 1) >> 1
    for i in range(1, counter.size):
        d = ((np.int64(counter[i]) - np.int64(counter[i - 1]) + half) & mask) - half  # the % 2^bits of two's complement
        if d != step:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def intact_in_step(counter, valid, i, j, first, bits):  # pragma: no cover - compiled
    """The stretch of frames i .. j-1 in order from the expected frame ``first``: how many
    intact frames (``valid``) at its start have the counters ``first``, ``first`` + 1, ...
    modulo 2^bits, and where the stretch stops (the first intact frame that does not, else
    ``j``). What np.flatnonzero, a fancy index, a subtraction, a modulo and a comparison over
    every frame did (hil.protocol.sequence.Sequence.offer_many), in one pass."""
    mask = (np.int64(1) << bits) - 1
    k = 0
    for p in range(i, j):
        if valid[p]:
            if ((np.int64(counter[p]) - first - k) & mask) != 0:
                return k, p
            k += 1
    return k, j


# --- the records of an MCAP chunk and the frame batches in them (hil.recording.mcap_io) ----------
# A chunk holds ~30 records; taken apart one by one in Python they held the GIL for a few
# microseconds each, and two reading threads then took turns instead of working side by side.

@numba.njit(cache=True, nogil=True)
def _u64(raw, p):  # pragma: no cover - compiled
    v = np.uint64(0)
    for j in range(8):
        v |= np.uint64(raw[p + j]) << np.uint64(8 * j)
    return v


@numba.njit(cache=True, nogil=True)
def record_spans(raw):  # pragma: no cover - compiled
    """The records (u8 opcode, u64 length, body) one after another in ``raw``: (opcode, body
    start, body length) of each whole one, where the walk stopped, and why: 0 the end, 1 fewer
    than the 9 bytes of a record header left, 2 a length past the end (nothing after it can be
    found)."""
    end = raw.size
    n = 0
    pos = 0
    why = 0
    while pos < end:  # counted first, so nothing is sized by a length not yet checked
        if end - pos < 9:
            why = 1
            break
        ln = _u64(raw, pos + 1)
        if ln > np.uint64(end - pos - 9):
            why = 2
            break
        n += 1
        pos += 9 + np.int64(ln)
    op = np.empty(n, np.uint8)
    start = np.empty(n, np.int64)
    length = np.empty(n, np.int64)
    p = 0
    for i in range(n):
        op[i] = raw[p]
        length[i] = np.int64(_u64(raw, p + 1))
        start[i] = p + 9
        p += 9 + length[i]
    return op, start, length, pos, why


@numba.njit(cache=True, nogil=True)
def message_batches(raw, start, length, magic, version, header, per_frame, max_payload):  # pragma: no cover - compiled
    """For each MCAP message record body at ``start`` (``length`` bytes; u16 channel id, u32
    sequence, u64 log time, u64 publish time, then the data): its channel id, log time, where
    its data starts, and what the data is: -1 a body shorter than its 22-byte header, 0 not a
    frame batch (it does not begin with ``magic``), 1 a valid batch of ``frames`` frames (version,
    count against the bytes, payload lengths summing to the payload bytes, none over
    ``max_payload``), 2 one that begins like a batch and is not."""
    n = start.size
    cid = np.zeros(n, np.int64)
    log_time = np.zeros(n, np.uint64)
    data = np.zeros(n, np.int64)
    kind = np.zeros(n, np.int8)
    frames = np.zeros(n, np.int64)
    for i in range(n):
        s, ln = start[i], length[i]
        if ln < 22:
            kind[i] = -1
            continue
        cid[i] = np.int64(raw[s]) | (np.int64(raw[s + 1]) << 8)
        log_time[i] = _u64(raw, s + 6)
        d, dl = s + 22, ln - 22
        data[i] = d
        if dl < 4 or raw[d] != magic[0] or raw[d + 1] != magic[1] or raw[d + 2] != magic[2] or raw[d + 3] != magic[3]:
            continue
        kind[i] = 2
        if dl < header or raw[d + 4] != version:
            continue
        m = np.int64(raw[d + 8]) | (np.int64(raw[d + 9]) << 8) | (np.int64(raw[d + 10]) << 16) | (np.int64(raw[d + 11]) << 24)
        fixed = header + m * per_frame
        if dl < fixed:
            continue
        lo = d + header + 13 * m  # the lengths column, after t_ns, id and flags
        total = 0
        longest = 0
        for j in range(m):
            b = np.int64(raw[lo + j])
            total += b
            longest = max(longest, b)
        if total == dl - fixed and longest <= max_payload:
            kind[i] = 1
            frames[i] = m
    return cid, log_time, data, kind, frames


@numba.njit(cache=True, nogil=True)
def batch_codes(raw, data, frames, header, table, none, odd_flags, whole, code, per, every, longest, first_at, first_pos,
                order, batch_of, payload_at):  # pragma: no cover - compiled
    """The channel code of each frame of the valid batches whose data start at ``data`` in
    ``raw`` (``frames`` each), in order: ``table`` of its id, ``none`` for a frame with any of
    ``odd_flags`` or an id above 0x7FF. With, per code, its frames (``per``), its longest
    payload (``longest``), and its first frame whose payload is ``whole`` bytes (``first_at``,
    its number among all; ``first_pos``, where its payload starts in ``raw``; -1 for none); the
    frames of each id below 2048 (``every``); for each frame its batch and where its payload
    starts (``batch_of``, ``payload_at``), and the frames' numbers by code, each code's in
    order (``order``: a counting sort, so that writing out one code's frames visits only
    them). Returns whether any frame is such an odd one (then ``every`` counts them too, and
    the caller counts by kind)."""
    o = 0
    odd = False
    for b in range(data.size):
        d, m = data[b], frames[b]
        pi = d + header + 8 * m
        pf = pi + 4 * m
        pl = pf + m
        pp = pl + m
        for j in range(m):
            fid = np.int64(raw[pi + 4 * j]) | (np.int64(raw[pi + 4 * j + 1]) << 8) | (np.int64(raw[pi + 4 * j + 2]) << 16) \
                | (np.int64(raw[pi + 4 * j + 3]) << 24)
            f = raw[pf + j]
            ln = raw[pl + j]
            if fid < 2048:
                every[fid] += 1
            if fid >= 2048 or (f & odd_flags) != 0:
                odd = True
                c = none
            else:
                c = table[fid]
            code[o + j] = c
            per[c] += 1
            if ln > longest[c]:
                longest[c] = ln
            if first_at[c] < 0 and ln == whole[c]:
                first_at[c] = o + j
                first_pos[c] = pp
            batch_of[o + j] = b
            payload_at[o + j] = pp
            pp += ln
        o += m
    at = np.zeros(per.size, np.int64)
    for c in range(1, per.size):
        at[c] = at[c - 1] + per[c - 1]
    for i in range(o):
        c = code[i]
        order[at[c]] = i
        at[c] += 1
    return odd


@numba.njit(cache=True, nogil=True)
def batch_columns(raw, data, frames, header, t_bytes, id_bytes, flags, length):  # pragma: no cover - compiled
    """The time, id, flags and length columns of the valid batches at ``data`` (``frames``
    each), joined: ``t_bytes`` and ``id_bytes`` are the bytes of little-endian i8 and u4 arrays
    (the batches' own byte order, copied as they are)."""
    o = 0
    for b in range(data.size):
        d, m = data[b], frames[b]
        pt = d + header
        pi = pt + 8 * m
        pf = pi + 4 * m
        pl = pf + m
        t_bytes[8 * o:8 * (o + m)] = raw[pt:pi]
        id_bytes[4 * o:4 * (o + m)] = raw[pi:pf]
        flags[o:o + m] = raw[pf:pl]
        length[o:o + m] = raw[pl:pl + m]
        o += m


@numba.njit(cache=True, nogil=True)
def scatter_batches(raw, data, frames, header, first, order, batch_of, payload_at, anchor_order, before0, out_t, out_id,
                    out_flags, out_length, out_rows, out_before, skip, out_side):  # pragma: no cover - compiled
    """One code's frames of the valid batches at ``data`` (``frames`` each), in order, straight
    into the out_ arrays (each of their number of rows, or empty: not wanted; views of a
    reader's columns where these rows go): ``order`` (those frames' numbers), ``batch_of`` and
    ``payload_at`` as :func:`batch_codes` made them, ``first`` the number of the first frame of
    the chunk's valid batches' (each batch's first frame's number). Their times, ids, flags,
    lengths, payloads (each row out_rows.shape[1] bytes from payload byte ``skip``, zero padded;
    out_side, unless empty, the first out_side.shape[1] bytes) and ``before0`` plus how many of
    the frames ``anchor_order`` numbers came before each. The GIL let go, and no joined copy of
    the chunk's columns in between."""
    width = out_rows.shape[1]
    side = out_side.shape[1] if out_side.shape[0] > 0 else 0
    want_t = out_t.size > 0
    want_id = out_id.size > 0
    want_meta = out_flags.size > 0
    want_before = out_before.size > 0
    seen = 0
    for r in range(order.size):
        i = order[r]
        b = batch_of[i]
        m = frames[b]
        j = i - first[b]
        pt = data[b] + header
        pi = pt + 8 * m
        pf = pi + 4 * m
        pl = pf + m
        ln = np.int64(raw[pl + j])
        if want_t:
            v = np.int64(0)
            for q in range(8):
                v |= np.int64(raw[pt + 8 * j + q]) << (8 * q)
            out_t[r] = v
        if want_id:
            out_id[r] = np.uint32(raw[pi + 4 * j]) | (np.uint32(raw[pi + 4 * j + 1]) << 8) | (np.uint32(raw[pi + 4 * j + 2]) << 16) \
                | (np.uint32(raw[pi + 4 * j + 3]) << 24)
        if want_meta:
            out_flags[r] = raw[pf + j]
            out_length[r] = ln
        pp = payload_at[i]
        w = max(min(ln - skip, width), 0)
        for q in range(w):
            out_rows[r, q] = raw[pp + skip + q]
        for q in range(w, width):
            out_rows[r, q] = 0
        for q in range(side):
            out_side[r, q] = raw[pp + q] if q < ln else 0
        if want_before:
            while seen < anchor_order.size and anchor_order[seen] < i:
                seen += 1
            out_before[r] = before0 + seen


# --- the bus a recording's frames put on it (hil.protocol.busload.measure_chunk) -----------------

@numba.njit(cache=True, nogil=True)
def by_id(t, ids, length, kind, busy_table, t_out, busy_out, diff_out, counts):  # pragma: no cover - compiled
    """The frames of ids below ``counts.size`` grouped by id, ascending, in arrival order within
    each (a stable counting sort): their receive times (``t_out``) and seconds on the bus
    (``busy_out``, ``busy_table[kind, length]``), the nanoseconds from each to the next
    (``diff_out``, numpy's ``diff``; the one across two ids is never read), and the frames of
    each id (``counts``). Returns False, with the outputs not all written, where a frame came
    before the one of its id received ahead of it (the caller sorts those ids' times). One pass
    each, the GIL let go: what an argsort, three takes, a difference and a cast did over every
    chunk's frames while reading a recording."""
    n = t.size
    for i in range(n):
        counts[ids[i]] += 1
    at = np.empty(counts.size, np.int64)
    s = 0
    for k in range(counts.size):
        at[k] = s
        s += counts[k]
    for i in range(n):
        p = at[ids[i]]
        at[ids[i]] = p + 1
        t_out[p] = t[i]
        busy_out[p] = busy_table[kind[i], min(np.int64(length[i]), 64)]
    s = 0
    for k in range(counts.size):
        for p in range(s + 1, s + counts[k]):
            if t_out[p] < t_out[p - 1]:
                return False
        s += counts[k]
    for p in range(n - 1):
        diff_out[p] = t_out[p + 1] - t_out[p]
    return True


# --- the report's spectra (hil.analysis.report._Welch) -------------------------------------------

@numba.njit(cache=True, nogil=True)
def real_power_add(z, twiddle, total):  # pragma: no cover - compiled
    """total[k] += |X[k]|^2, k = 0..M, where X is the DFT of N = 2M real values and ``z`` the
    length-M complex DFT of those values taken in pairs (x[2m] + i x[2m+1]): a real transform
    done as one complex transform of half its length, its two interleaved halves split here
    (X[k] = E[k] + W^k O[k], E and O the transforms of the even and odd values, from z[k] and
    conj(z[M - k])). ``twiddle``: W^k = exp(-2 pi i k / N) for k = 0..M/2 (the rest by
    W^(M-k) = -conj(W^k)). One pass, no power or spectrum array in between."""
    m = z.size
    z0 = z[0]
    total[0] += (z0.real + z0.imag) * (z0.real + z0.imag)
    total[m] += (z0.real - z0.imag) * (z0.real - z0.imag)
    half = m // 2
    for k in range(1, m):
        a = z[k]
        b = z[m - k].conjugate()
        e = 0.5 * (a + b)
        d = a - b
        o = complex(0.5 * d.imag, -0.5 * d.real)  # (a - b) / 2i
        w = twiddle[k] if k <= half else -twiddle[m - k].conjugate()
        x = e + w * o
        total[k] += x.real * x.real + x.imag * x.imag
