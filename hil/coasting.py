"""The offline twin of a live demodulator that lost frames: run every demodulator over samples
whose sample indices have gaps, coasting through each gap with ``demod.coast(n)`` exactly as
:class:`hil.live.demodulator.DemodulatorNode` does, so live == offline bit for bit on any set of
received samples (with or without loss)."""

from __future__ import annotations

import numpy as np

from hil.core.demodulators import Estimates, build_demodulator


def runs(sample_index: np.ndarray) -> list[tuple[int, int, int]]:
    """(start, stop, missing samples before start) of each gap-free run of ``sample_index``."""
    idx = np.asarray(sample_index, dtype=np.int64)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) != 1) + 1
    starts = np.concatenate(([0], cut))
    stops = np.concatenate((cut, [idx.size]))
    return [(int(a), int(b), int(idx[a] - idx[a - 1] - 1) if a else 0) for a, b in zip(starts, stops)]


def demodulate_all(scn, samples) -> dict:
    """Every configured demodulator over ``samples`` (sample indices increasing, maybe with gaps)."""
    out = {}
    pieces = runs(samples.sample_index)
    for name, cfg in scn.demodulators.items():
        d = build_demodulator(cfg, scn.sample_rate_hz, name, scn.detection)
        th, om, fl = [], [], []
        for a, b, missing in pieces:
            if missing > 0:
                d.coast(missing)
            e = d.process(samples.y_s[a:b], samples.y_c[a:b])
            th.append(e.theta_rad)
            om.append(e.omega_rad_s)
            fl.append(e.flags)
        cat = (lambda xs, dt: np.concatenate(xs) if xs else np.empty(0, dt))
        out[name] = Estimates(cat(th, float), cat(om, float), cat(fl, np.uint16))
    return out
