"""Error metrics as in the paper's Table 2, plus peak error and settling time.

Errors are truth minus estimate (the paper's theta~ = theta - theta_hat); position errors are
wrapped to (-pi, pi]. AVG and STD (population, ddof=0) are taken over a steady-state window of
sample indices [start, end).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from hil.errors import expect


def wrap_pi(d: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi] (the same formula as the compiled kernels)."""
    return math.pi - np.mod(math.pi - np.asarray(d, dtype=float), 2.0 * math.pi)


@dataclass(frozen=True)
class Window:
    """Metric window in seconds from the start of the run; ``end_s`` None means to the end."""

    start_s: float = 0.5
    end_s: float | None = None
    settle_pos_rad: float = 1e-3
    settle_vel_rad_s: float = 0.5

    def __post_init__(self):
        expect(isinstance(self.start_s, (int, float)) and self.start_s >= 0, "metrics.start_s", self.start_s, "a start >= 0 s")
        if self.end_s is not None:
            expect(isinstance(self.end_s, (int, float)) and self.end_s > self.start_s, "metrics.end_s", self.end_s, f"an end after start_s = {self.start_s} s")
        expect(self.settle_pos_rad > 0, "metrics.settle_pos_rad", self.settle_pos_rad, "a band > 0 rad")
        expect(self.settle_vel_rad_s > 0, "metrics.settle_vel_rad_s", self.settle_vel_rad_s, "a band > 0 rad/s")

    def indices(self, n: int, sample_rate_hz: float) -> tuple[int, int]:
        k0 = int(math.ceil(self.start_s * sample_rate_hz - 1e-9))
        k1 = n if self.end_s is None else min(n, int(math.ceil(self.end_s * sample_rate_hz - 1e-9)))
        expect(k1 > k0, "metrics window", (self.start_s, self.end_s), f"a window inside the run of {n / sample_rate_hz:g} s")
        return k0, k1


@dataclass(frozen=True)
class Metrics:
    pos_avg: float  # rad
    pos_std: float  # rad
    vel_avg: float  # rad/s
    vel_std: float  # rad/s
    pos_peak: float  # max |position error| in the window, rad
    vel_peak: float  # max |velocity error| in the window, rad/s
    settling_pos_s: float  # time after which |pos error| stays within the band (nan: never)
    settling_vel_s: float
    samples: int

    def as_dict(self) -> dict:
        return asdict(self)


def settling_time_s(err: np.ndarray, band: float, sample_rate_hz: float) -> float:
    """Time of the first sample after the last excursion beyond ``band`` (0 if never outside, nan if never settles)."""
    outside = np.flatnonzero(np.abs(err) > band)
    if outside.size == 0:
        return 0.0
    if outside[-1] == err.size - 1:
        return float("nan")
    return float((outside[-1] + 1) / sample_rate_hz)


def errors(theta_true, omega_true, theta_hat, omega_hat) -> tuple[np.ndarray, np.ndarray]:
    """(position error wrapped to (-pi, pi], velocity error) = truth - estimate."""
    return wrap_pi(np.asarray(theta_true) - np.asarray(theta_hat)), np.asarray(omega_true) - np.asarray(omega_hat)


def compute(theta_true, omega_true, theta_hat, omega_hat, sample_rate_hz: float, window: Window = Window()) -> Metrics:
    """Table 2 metrics of one demodulator's estimates against the truth."""
    pe, ve = errors(theta_true, omega_true, theta_hat, omega_hat)
    k0, k1 = window.indices(pe.size, sample_rate_hz)
    wp, wv = pe[k0:k1], ve[k0:k1]
    return Metrics(
        pos_avg=float(wp.mean()),
        pos_std=float(wp.std()),
        vel_avg=float(wv.mean()),
        vel_std=float(wv.std()),
        pos_peak=float(np.abs(wp).max()),
        vel_peak=float(np.abs(wv).max()),
        settling_pos_s=settling_time_s(pe[:k1], window.settle_pos_rad, sample_rate_hz),
        settling_vel_s=settling_time_s(ve[:k1], window.settle_vel_rad_s, sample_rate_hz),
        samples=int(k1 - k0),
    )
