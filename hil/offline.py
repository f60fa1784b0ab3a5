"""Run a scenario without a bus: simulate the envelope samples, run every configured demodulator,
compute the Table 2 metrics. The live bench feeds the same functions the samples it received."""

from __future__ import annotations

from dataclasses import dataclass

from hil.core import metrics as metrics_mod
from hil.core.demodulators import Estimates, build_demodulator
from hil.core.resolver import Samples, sample
from hil.scenario import Scenario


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


def demodulate_all(scn: Scenario, samples) -> dict:
    """Every configured demodulator over the samples (anything with ``y_s`` and ``y_c``: Samples,
    or a recording's Run), in batch."""
    return {name: build_demodulator(cfg, scn.sample_rate_hz, name, scn.detection).process(samples.y_s, samples.y_c)
            for name, cfg in scn.demodulators.items()}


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
