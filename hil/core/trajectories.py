"""Rotor trajectories with exact theta(t) (rad, unwrapped) and omega(t) (rad/s).

A trajectory is a frozen dataclass with ``evaluate(t_s) -> (theta_rad, omega_rad_s)``; time is
passed in (seconds as float64 arrays, normally ``sample_index / sample_rate_hz``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.errors import expect

# scipy's modules are imported where they are used: every command imports the core, and
# scipy.signal (with the scipy.stats it brings) and scipy.interpolate took 1.3 s of each start-up


def _finite(name: str, v) -> None:
    expect(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), name, v, "a finite number")


@dataclass(frozen=True)
class ConstantSpeed:
    """theta = theta0 + omega t (paper case 1: omega = 2 pi rad/s)."""

    omega_rad_s: float = 2.0 * math.pi
    theta0_rad: float = 0.0
    kind: str = "constant_speed"

    def __post_init__(self):
        _finite("omega_rad_s", self.omega_rad_s)
        _finite("theta0_rad", self.theta0_rad)

    def evaluate(self, t_s):
        t = np.asarray(t_s, dtype=float)
        return self.theta0_rad + self.omega_rad_s * t, np.full_like(t, self.omega_rad_s)


@dataclass(frozen=True)
class ConstantAcceleration:
    """omega = omega0 + alpha t (paper case 2: omega = 10 pi t rad/s)."""

    alpha_rad_s2: float = 10.0 * math.pi
    omega0_rad_s: float = 0.0
    theta0_rad: float = 0.0
    kind: str = "constant_acceleration"

    def __post_init__(self):
        for n in ("alpha_rad_s2", "omega0_rad_s", "theta0_rad"):
            _finite(n, getattr(self, n))

    def evaluate(self, t_s):
        t = np.asarray(t_s, dtype=float)
        return self.theta0_rad + self.omega0_rad_s * t + 0.5 * self.alpha_rad_s2 * t * t, self.omega0_rad_s + self.alpha_rad_s2 * t


@dataclass(frozen=True)
class SinusoidalSpeed:
    """omega = mean + amplitude sin(2 pi f t + phase)."""

    mean_rad_s: float = 2.0 * math.pi
    amplitude_rad_s: float = math.pi
    frequency_hz: float = 1.0
    phase_rad: float = 0.0
    theta0_rad: float = 0.0
    kind: str = "sinusoidal_speed"

    def __post_init__(self):
        for n in ("mean_rad_s", "amplitude_rad_s", "frequency_hz", "phase_rad", "theta0_rad"):
            _finite(n, getattr(self, n))
        expect(self.frequency_hz > 0, "frequency_hz", self.frequency_hz, "a frequency > 0 Hz")

    def evaluate(self, t_s):
        t = np.asarray(t_s, dtype=float)
        w = 2.0 * math.pi * self.frequency_hz
        ph = w * t + self.phase_rad
        theta = self.theta0_rad + self.mean_rad_s * t - self.amplitude_rad_s / w * (np.cos(ph) - math.cos(self.phase_rad))
        return theta, self.mean_rad_s + self.amplitude_rad_s * np.sin(ph)


@dataclass(frozen=True)
class SpeedReversal:
    """+omega_peak until t_start_s, a linear ramp to -omega_peak over ramp_s, then -omega_peak."""

    omega_peak_rad_s: float = 2.0 * math.pi
    t_start_s: float = 0.5
    ramp_s: float = 0.4
    theta0_rad: float = 0.0
    kind: str = "speed_reversal"

    def __post_init__(self):
        for n in ("omega_peak_rad_s", "t_start_s", "ramp_s", "theta0_rad"):
            _finite(n, getattr(self, n))
        expect(self.ramp_s > 0, "ramp_s", self.ramp_s, "a ramp duration > 0 s")

    def evaluate(self, t_s):
        t = np.asarray(t_s, dtype=float)
        w, t0, r = self.omega_peak_rad_s, self.t_start_s, self.ramp_s
        a = -2.0 * w / r
        tau = np.clip(t - t0, 0.0, r)  # time spent in the ramp
        after = np.maximum(t - t0 - r, 0.0)
        before = np.minimum(t, t0)
        theta = self.theta0_rad + w * before + w * tau + 0.5 * a * tau * tau - w * after
        omega = np.where(t < t0, w, np.where(t < t0 + r, w + a * (t - t0), -w))
        return theta, omega


@dataclass(frozen=True)
class PositionStep:
    """theta jumps by step_rad at t_step_s on top of a constant speed (default 0)."""

    step_rad: float = math.radians(179.0)
    t_step_s: float = 0.1
    omega_rad_s: float = 0.0
    theta0_rad: float = 0.0
    kind: str = "position_step"

    def __post_init__(self):
        for n in ("step_rad", "t_step_s", "omega_rad_s", "theta0_rad"):
            _finite(n, getattr(self, n))

    def evaluate(self, t_s):
        t = np.asarray(t_s, dtype=float)
        theta = self.theta0_rad + self.omega_rad_s * t + np.where(t >= self.t_step_s, self.step_rad, 0.0)
        return theta, np.full_like(t, self.omega_rad_s)


@dataclass(frozen=True)
class Table:
    """A user-supplied table of (t_s, theta_rad), interpolated by a C2 cubic spline whose exact
    derivative is omega. Held constant outside the table."""

    t_s: tuple = (0.0, 1.0)
    theta_rad: tuple = (0.0, 0.0)
    kind: str = "table"
    _spline: object = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        import scipy.interpolate
        t = np.asarray(self.t_s, dtype=float)
        th = np.asarray(self.theta_rad, dtype=float)
        expect(t.ndim == 1 and t.size >= 2, "t_s", list(self.t_s)[:4], "at least two times")
        expect(th.shape == t.shape, "theta_rad", f"{th.size} values", f"{t.size} values, one per time in t_s")
        expect(bool(np.all(np.isfinite(t)) and np.all(np.isfinite(th))), "table", "a non-finite value", "finite numbers")
        expect(bool(np.all(np.diff(t) > 0)), "t_s", list(self.t_s)[:4], "strictly increasing times")
        object.__setattr__(self, "_spline", scipy.interpolate.CubicSpline(t, th, bc_type="natural"))

    def evaluate(self, t_s):
        t = np.asarray(t_s, dtype=float)
        tc = np.clip(t, self.t_s[0], self.t_s[-1])
        theta = self._spline(tc)
        omega = np.where((t >= self.t_s[0]) & (t <= self.t_s[-1]), self._spline(tc, 1), 0.0)
        return theta, omega


TRAJECTORIES = {c.__dataclass_fields__["kind"].default: c for c in (ConstantSpeed, ConstantAcceleration, SinusoidalSpeed, SpeedReversal, PositionStep, Table)}

Trajectory = ConstantSpeed | ConstantAcceleration | SinusoidalSpeed | SpeedReversal | PositionStep | Table
