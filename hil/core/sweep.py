"""Parameter sweeps: many tracking-loop configurations over one signal in one call.

All configurations of the same loop order are stacked along a parameter axis (phi (P, n, n),
gamma (P, n)) and handed to one compiled kernel, which runs them in parallel on numba's threads
and reduces each to its error statistics on the fly: no Python per sample or per configuration,
and no estimate arrays returned. A grid of ripple x omega0 values over a long recording costs the
arithmetic of the loops and nothing else (see benchmarks/bench_core.py for the figures).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np

from hil.core import kernels
from hil.core.demodulators import LoopDemodulator, Type2Config, Type3Config
from hil.core.faults import Detection
from hil.core.metrics import Window
from hil.errors import expect


def grid(base: Type2Config | Type3Config, **axes) -> list:
    """Every combination of the given parameter values on top of ``base``.

    ``grid(Type3Config(), ripple_db=[0.5, 1, 2], omega0_rad_s=np.linspace(200, 600, 41))``
    """
    names = list(axes)
    return [replace(base, **dict(zip(names, combo))) for combo in itertools.product(*(list(axes[n]) for n in names))]


def sweep(configs, y_s, y_c, theta_true, omega_true, sample_rate_hz: float, window: Window = Window(),
          detection: Detection = Detection()) -> list[dict]:
    """Run every loop configuration over the signal; return one dict of metrics per configuration:
    pos_avg, pos_std, vel_avg, vel_std, pos_peak, vel_peak (rad, rad/s) over ``window``."""
    y_s = np.ascontiguousarray(y_s, dtype=float)
    y_c = np.ascontiguousarray(y_c, dtype=float)
    th = np.ascontiguousarray(theta_true, dtype=float)
    om = np.ascontiguousarray(omega_true, dtype=float)
    k0, k1 = window.indices(y_s.size, sample_rate_hz)
    demods = [LoopDemodulator(c, sample_rate_hz, detection=detection) for c in configs]
    expect(len(demods) > 0, "configs", configs, "at least one loop configuration")
    results: list[dict | None] = [None] * len(demods)
    by_order: dict[int, list[int]] = {}
    for i, d in enumerate(demods):
        by_order.setdefault(d.discrete.loop.order, []).append(i)
    for order, idx in by_order.items():
        phi = np.ascontiguousarray([demods[i].discrete.phi for i in idx])
        gamma = np.ascontiguousarray([demods[i].discrete.gamma for i in idx])
        mode = np.array([demods[i].config.loop.mode for i in idx], dtype=np.int64)
        scale = np.array([demods[i].config.loop.scale for i in idx])
        x = np.zeros((len(idx), order))
        for row, i in enumerate(idx):
            if demods[i].config.loop.init == "atan2":
                x[row, 0] = math.atan2(y_s[0], y_c[0])
        stats = np.zeros((len(idx), 9))
        kernels.sweep_track(y_s[:k1], y_c[:k1], th[:k1], om[:k1], phi, gamma, mode, scale, x, detection.params(sample_rate_hz), k0, stats)
        for row, i in enumerate(idx):
            n, s1, s2, v1, v2, pp, vp, ps, vs = stats[row]
            pm, vm = s1 / n, v1 / n
            results[i] = {
                "pos_avg": float(ps + pm),
                "pos_std": math.sqrt(max(s2 / n - pm * pm, 0.0)),
                "vel_avg": float(vs + vm),
                "vel_std": math.sqrt(max(v2 / n - vm * vm, 0.0)),
                "pos_peak": float(pp),
                "vel_peak": float(vp),
            }
    return results
