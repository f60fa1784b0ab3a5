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

# scipy's modules are imported where they are used: every command imports the core, and
# scipy.signal (with the scipy.stats it brings) and scipy.interpolate took 1.3 s of each start-up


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


# --- without truth (the paper's Table 4: a real motor, no reference) ----------------------------

#: velocity noise bands (Hz) for :func:`velocity_noise_bands`: below the loops' bandwidth, around
#: it (the paper's 601 rad/s is 96 Hz), and above
NOISE_BANDS_HZ = ((0.0, 10.0), (10.0, 100.0), (100.0, 1000.0), (1000.0, float("inf")))


@dataclass(frozen=True)
class VelocityStats:
    """Table 4 of the paper: AVG and STD of the velocity estimates, and, with a commanded speed,
    the mean's offset from it and the RMS about it."""

    vel_avg: float  # rad/s
    vel_std: float  # rad/s
    commanded_rad_s: float | None
    vel_avg_minus_commanded: float | None  # rad/s
    vel_rms_about_commanded: float | None  # rad/s
    samples: int

    def as_dict(self) -> dict:
        return asdict(self)


def velocity_stats(omega_hat, commanded_rad_s: float | None = None) -> VelocityStats:
    """Table 4 statistics of velocity estimates (already windowed)."""
    w = np.asarray(omega_hat, dtype=float)
    expect(w.size > 0, "velocity estimates", w.size, "at least one sample in the metric window")
    avg = float(w.mean())
    if commanded_rad_s is None:
        return VelocityStats(avg, float(w.std()), None, None, None, int(w.size))
    return VelocityStats(avg, float(w.std()), float(commanded_rad_s), avg - commanded_rad_s,
                         float(np.sqrt(np.mean((w - commanded_rad_s) ** 2))), int(w.size))


def difference_stats(theta_a, omega_a, theta_b, omega_b) -> dict:
    """Two demodulators against each other on the same samples (a minus b): mean and STD of the
    position difference (wrapped to (-pi, pi]) and of the velocity difference."""
    dp = wrap_pi(np.asarray(theta_a) - np.asarray(theta_b))
    dv = np.asarray(omega_a) - np.asarray(omega_b)
    return {"pos_diff_avg": float(dp.mean()), "pos_diff_std": float(dp.std()), "vel_diff_avg": float(dv.mean()),
            "vel_diff_std": float(dv.std()), "samples": int(dp.size)}


def _welch(omega_hat, sample_rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD ((rad/s)^2/Hz) of the mean-removed estimates, in segments of about an eighth of
    the run (a power of two, 256 at least): averaging eight segments keeps the spread low."""
    import scipy.signal
    w = np.asarray(omega_hat, dtype=float)
    nper = int(min(w.size, max(256, 2 ** int(np.log2(max(w.size // 8, 1))))))
    return scipy.signal.welch(w - w.mean(), fs=sample_rate_hz, nperseg=nper)


def velocity_noise_bands(omega_hat, sample_rate_hz: float, bands=NOISE_BANDS_HZ) -> dict:
    """RMS of the velocity estimates' fluctuation in each frequency band (rad/s), from the Welch
    PSD; bands above Nyquist are left out."""
    f, psd = _welch(omega_hat, sample_rate_hz)
    df = f[1] - f[0] if f.size > 1 else 0.0
    nyquist = sample_rate_hz / 2
    out = {}
    for lo, hi in bands:
        if lo >= nyquist:
            continue
        sel = (f >= lo) & (f < hi) if hi < nyquist else f >= lo
        out[f"{lo:g}-{min(hi, nyquist):g} Hz"] = float(np.sqrt(np.sum(psd[sel]) * df))
    return out


def velocity_spectrum(omega_hat, sample_rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(frequency Hz, amplitude spectral density (rad/s)/sqrt(Hz)) of the velocity estimates."""
    f, psd = _welch(omega_hat, sample_rate_hz)
    return f, np.sqrt(psd)
