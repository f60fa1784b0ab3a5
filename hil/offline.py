"""Run a scenario without a bus: simulate the envelope samples, run every configured demodulator,
compute the Table 2 metrics. The live bench feeds the same functions the samples it received."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.core import metrics as metrics_mod
from hil.core.demodulators import Estimates, build_demodulator
from hil.core.resolver import Samples, sample
from hil.scenario import Scenario, faults, inject


@dataclass(frozen=True)
class OfflineResult:
    scenario: Scenario
    samples: Samples
    estimates: dict  # name -> Estimates
    metrics: dict  # name -> Metrics

    def metrics_dict(self) -> dict:
        return {name: m.as_dict() for name, m in self.metrics.items()}


def simulate(scn: Scenario, start: int = 0, n: int | None = None) -> Samples:
    """The envelope samples [start, start + n) of a scenario (all of it by default)."""
    return sample(scn.resolver, scn.trajectory, start, scn.n_samples if n is None else n, scn.sample_rate_hz)


def runs(sample_index: np.ndarray) -> list[tuple[int, int, int]]:
    """(start, stop, missing samples before start) of each gap-free run of ``sample_index``."""
    idx = np.asarray(sample_index, dtype=np.int64)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) != 1) + 1
    starts = np.concatenate(([0], cut))
    stops = np.concatenate((cut, [idx.size]))
    return [(int(a), int(b), int(idx[a] - idx[a - 1] - 1) if a else 0) for a, b in zip(starts, stops)]


def simulate_with_faults(scn: Scenario, start: int = 0, n: int | None = None) -> Samples:
    """:func:`simulate` with the scenario's signal-level faults (``[faults]``) applied: what a live
    simulator running the scenario puts on the wire."""
    return inject.apply_signal(faults.of(scn), simulate(scn, start, n), scn.sample_rate_hz, scn.resolver.adc)


def demodulate_all(scn: Scenario, samples) -> dict:
    """Every configured demodulator over ``samples`` (anything with ``sample_index``, ``y_s`` and
    ``y_c``: Samples, or a recording's Run), sample indices increasing. Where indices are missing
    each demodulator (after the scenario's ``[correction]``, when it has one) coasts through the
    gap with ``demod.coast(n)`` exactly as the live
    :class:`hil.live.demodulator.DemodulatorNode` does, so live == offline bit for bit on any set of
    received samples; a gap-free run is one batch call."""
    out = {}
    pieces = runs(samples.sample_index)
    for name, cfg in scn.demodulators.items():
        d = build_demodulator(cfg, scn.sample_rate_hz, name, scn.detection, scn.correction)
        if len(pieces) == 1 and pieces[0][2] == 0:
            out[name] = d.process(samples.y_s, samples.y_c)
            continue
        th, om, fl, al = [], [], [], []
        for a, b, missing in pieces:
            if missing > 0:
                d.coast(missing)
            e = d.process(samples.y_s[a:b], samples.y_c[a:b])
            th.append(e.theta_rad)
            om.append(e.omega_rad_s)
            fl.append(e.flags)
            al.append(e.alpha_rad_s2)
        cat = (lambda xs, dt: np.concatenate(xs) if xs else np.empty(0, dt))
        alpha = cat(al, float) if al and all(a is not None for a in al) else None
        out[name] = Estimates(cat(th, float), cat(om, float), cat(fl, np.uint16), alpha)
    return out


def score(scn: Scenario, samples: Samples, estimates: dict) -> dict:
    """Table 2 metrics of each demodulator's estimates against the samples' truth."""
    return {
        name: metrics_mod.compute(samples.theta_rad, samples.omega_rad_s, e.theta_rad, e.omega_rad_s, scn.sample_rate_hz, scn.window)
        for name, e in estimates.items()
    }


def run(scn: Scenario, samples: Samples | None = None) -> OfflineResult:
    samples = simulate(scn) if samples is None else samples
    est: dict[str, Estimates] = demodulate_all(scn, samples)
    return OfflineResult(scn, samples, est, score(scn, samples, est))


def run_with_faults(scn: Scenario) -> OfflineResult:
    """:func:`run` on the faulted samples (the offline twin of a faulted live run)."""
    return run(scn, simulate_with_faults(scn))
