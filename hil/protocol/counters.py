"""Sequence counters on the wire: EnvCounter and EstCounter carry the low 16 bits of a sample
index, TruthCounter the low 32. A receiver takes each counter as the full index nearest to the one
it expects, so steps of up to half the counter's range in either direction are exact: loss,
duplication and reordering all stay visible, and the index runs on past a wrap."""

from __future__ import annotations

import numpy as np


def nearest(counter: int, reference: int, bits: int) -> int:
    """The full index nearest to ``reference`` whose low ``bits`` bits are ``counter``."""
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
