"""Sequence counters on the wire and how a receiver turns them back into full indices.

EstCounter and EbCounter carry the low 16 bits of a sample index, TruthCounter the low 32: a
receiver takes each as the full index nearest to the one it expects (:func:`nearest`,
:func:`unwrap`), so steps of up to half the counter's range in either direction are exact.

EnvCounter is 8 bits (the frame index mod 256, beside the CRC in ENVELOPE's first two bytes), which
wraps every 256 frames (51.2 ms at 10 kHz): the steps of a stream with a gap of a few tens of
milliseconds could not be told from the counter alone. So the expectation also runs on the receive
time: the frames elapsed since a reference frame are predicted as round(dt_ns / frame_period_ns),
and the counter picks the nearest index congruent to it (:func:`nearest_by_time`). That is exact
as long as the arrival of a frame is within 128 frame periods (25.6 ms at 10 kHz) of where the
reference frame's timing puts it: any gap, however long, when frames are lost; not a sender that
stalls longer than that and then sends its backlog (docs/wire-integrity.md).
"""

from __future__ import annotations

import numpy as np


def nearest(counter: int, reference: int, bits: int) -> int:
    """The full index nearest to ``reference`` whose low ``bits`` bits are ``counter`` (ties: the lower)."""
    half = 1 << (bits - 1)
    return reference + ((int(counter) - reference + half) & ((1 << bits) - 1)) - half


def unwrap(counters, bits: int, start: int | None = None) -> np.ndarray:
    """Full indices of counters in arrival order, each the nearest to the one before it (the first
    nearest to ``start``, or taken as it is)."""
    c = np.asarray(counters, dtype=np.int64)
    if c.size == 0:
        return c
    m = 1 << bits
    half = m >> 1
    d = ((np.diff(c) + half) % m) - half
    first = int(c[0]) if start is None else nearest(int(c[0]), start, bits)
    return np.concatenate([[first], first + np.cumsum(d)])


#: the most frame periods a gap is taken to span (2^40 frames: years at any rate), so that the
#: receive times of a damaged recording cannot push an index past int64
MAX_ELAPSED_FRAMES = 1 << 40


def frames_elapsed(dt_ns: int, period_ns: float) -> int:
    """round(dt_ns / period_ns), half to even: the frames a paced sender sends in ``dt_ns``
    (within +-MAX_ELAPSED_FRAMES)."""
    return int(round(min(max(float(dt_ns) / period_ns, -MAX_ELAPSED_FRAMES), MAX_ELAPSED_FRAMES)))


def nearest_by_time(counter: int, ref_index: int, ref_t_ns: int, t_ns: int, period_ns: float, bits: int) -> int:
    """The full index, congruent to ``counter`` mod 2^bits, nearest to where the receive time puts
    a frame: ``ref_index`` (received at ``ref_t_ns``) plus the frame periods elapsed since."""
    return nearest(counter, ref_index + frames_elapsed(t_ns - ref_t_ns, period_ns), bits)


def unwrap_by_time(counters, t_ns, period_ns: float, bits: int, ref_index: int, ref_t_ns: int) -> np.ndarray:
    """Full indices of counters in arrival order, each :func:`nearest_by_time` the one before it
    (the first against ``ref_index`` received at ``ref_t_ns``): the vectorised form of that
    recursion, equal to it frame for frame (tested)."""
    c = np.asarray(counters, dtype=np.int64)
    t = np.asarray(t_ns, dtype=np.int64)
    if c.size == 0:
        return c
    m = 1 << bits
    half = m >> 1
    t_prev = np.concatenate([[ref_t_ns], t[:-1]]).astype(np.int64)
    # np.rint is round half to even, as frames_elapsed's round(); the same float64 division
    d = np.rint(np.clip((t - t_prev).astype(np.float64) / period_ns, -MAX_ELAPSED_FRAMES, MAX_ELAPSED_FRAMES)).astype(np.int64)
    c_prev = np.concatenate([[ref_index], c[:-1]])
    # idx_i = idx_(i-1) + d_i + wrap(c_i - c_(i-1) - d_i), idx_(i-1) being congruent to c_(i-1)
    step = d + ((c - c_prev - d + half) % m) - half
    return ref_index + np.cumsum(step)
