"""A bench run as arrays: what a recording holds once decoded, or what an offline run produced.

Replay, report and tune work on a :class:`Run`, whatever it came from. Sample times are
``sample_index / sample_rate_hz`` (the counter, never the arrival time); receive times are integer
nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Stream:
    """Per-sample estimates of one demodulator (or the truth)."""

    sample_index: np.ndarray  # int64
    theta_rad: np.ndarray
    omega_rad_s: np.ndarray
    status: np.ndarray | None = None  # uint8 flags per sample (estimates only)
    t_ns: np.ndarray | None = None  # receive time of the frame that carried each sample


@dataclass
class Run:
    sample_rate_hz: float
    sample_index: np.ndarray  # int64, envelope samples in order of sample index (deduplicated)
    y_s: np.ndarray  # volts
    y_c: np.ndarray
    t_ns: np.ndarray | None = None  # receive time of each envelope sample's frame
    truth: Stream | None = None
    estimates: dict = field(default_factory=dict)  # name -> Stream
    frame_stats: dict = field(default_factory=dict)  # received, lost, duplicated, out_of_order, ...
    latency_ns: np.ndarray | None = None  # envelope arrival to estimate sent, per estimate frame
    metadata: dict = field(default_factory=dict)
    scenario_text: str = ""
    warnings: list = field(default_factory=list)
    truth_source: str = "none"  # where ``truth`` came from: TRUTH frames, a scenario named for it, or none

    @property
    def n_samples(self) -> int:
        return int(self.sample_index.size)

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    def contiguous(self) -> bool:
        """True when the envelope samples are 0..n-1 with no gap."""
        return self.n_samples > 0 and bool(np.all(np.diff(self.sample_index) == 1))


def from_offline(result) -> Run:
    """A :class:`Run` from a :class:`hil.offline.OfflineResult` (no frames, no latency)."""
    s = result.samples
    est = {n: Stream(s.sample_index, e.theta_rad, e.omega_rad_s) for n, e in result.estimates.items()}
    return Run(result.scenario.sample_rate_hz, s.sample_index, s.y_s, s.y_c, None,
               Stream(s.sample_index, s.theta_rad, s.omega_rad_s), est, {}, None, {"source": "offline"}, result.scenario.source_text,
               truth_source=f"scenario {result.scenario.name} (simulated)")
