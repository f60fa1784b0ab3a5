"""The resolver and its ADC: envelope samples at the excitation peak (paper eq. 2-3), with the
errors the paper names as real (amplitude imbalance, DC offsets, quadrature phase shift,
excitation interference, white noise) and ADC quantization.

    y_s = A sin(theta + phase_shift) + offset_s + interference + n_s
    y_c = A (1 + imbalance) cos(theta) + offset_c + interference + n_c

Sample k is taken at t_k = k / sample_rate_hz (the k-th excitation peak). Noise is generated in
fixed chunks of ``NOISE_CHUNK`` samples, chunk j seeded by (seed, j): any range of samples is
reproducible on its own, whatever block size the caller uses (live simulator or offline run).

Optionally, :func:`modulated_windings` generates the amplitude-modulated windings of eq. 1 at a
multiple of the excitation frequency and :func:`peak_detect` samples them at each excitation peak,
so the envelope path and the full path can be compared.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from hil.errors import expect

NOISE_CHUNK = 4096


def _nonneg(name, v):
    expect(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0, name, v, "a finite number >= 0")


def _finite(name, v):
    expect(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), name, v, "a finite number")


@dataclass(frozen=True)
class Adc:
    """A bipolar ADC: ``bits`` bits over [-full_scale_v, +full_scale_v), codes 0 .. 2^bits - 1,
    mid-scale code 2^(bits-1) at 0 V, clipping at the rails. The F28335 ADC is 12-bit; its 0-3 V
    input is reached through signal conditioning that maps +-3 V of envelope onto it."""

    bits: int = 12
    full_scale_v: float = 3.0
    enabled: bool = False

    def __post_init__(self):
        expect(isinstance(self.bits, int) and 2 <= self.bits <= 24, "adc.bits", self.bits, "an integer from 2 to 24")
        expect(isinstance(self.full_scale_v, (int, float)) and self.full_scale_v > 0, "adc.full_scale_v", self.full_scale_v, "a full scale > 0 V")

    @property
    def lsb_v(self) -> float:
        return 2.0 * self.full_scale_v / (1 << self.bits)

    @property
    def max_code(self) -> int:
        return (1 << self.bits) - 1

    def to_codes(self, v: np.ndarray) -> np.ndarray:
        """Volts to codes (round to nearest, clip at the rails)."""
        c = np.rint(np.asarray(v, dtype=float) / self.lsb_v) + (1 << (self.bits - 1))
        return np.clip(c, 0, self.max_code).astype(np.int64)

    def to_volts(self, codes: np.ndarray) -> np.ndarray:
        return (np.asarray(codes, dtype=np.int64) - (1 << (self.bits - 1))) * self.lsb_v


@dataclass(frozen=True)
class Resolver:
    """Resolver envelope model (volts at the ADC input before conditioning)."""

    amplitude_v: float = 2.5
    noise_std_v: float = 0.0
    amplitude_imbalance: float = 0.0
    offset_sin_v: float = 0.0
    offset_cos_v: float = 0.0
    phase_shift_rad: float = 0.0
    interference_v: float = 0.0
    interference_hz: float = 50.0
    seed: int = 0
    adc: Adc = field(default_factory=Adc)

    def __post_init__(self):
        expect(isinstance(self.amplitude_v, (int, float)) and self.amplitude_v > 0, "amplitude_v", self.amplitude_v, "an amplitude > 0 V")
        _nonneg("noise_std_v", self.noise_std_v)
        _nonneg("interference_v", self.interference_v)
        _nonneg("interference_hz", self.interference_hz)
        for n in ("amplitude_imbalance", "offset_sin_v", "offset_cos_v", "phase_shift_rad"):
            _finite(n, getattr(self, n))
        expect(self.amplitude_imbalance > -1, "amplitude_imbalance", self.amplitude_imbalance, "a relative imbalance > -1")
        expect(isinstance(self.seed, int) and self.seed >= 0, "seed", self.seed, "an integer >= 0")

    def noise(self, start: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Unit-variance white noise for samples [start, start + n) on the sin and cos channels."""
        if n <= 0:
            return np.zeros(0), np.zeros(0)
        j0, j1 = start // NOISE_CHUNK, (start + n - 1) // NOISE_CHUNK
        blocks = [np.random.default_rng([self.seed, j]).standard_normal((2, NOISE_CHUNK)) for j in range(j0, j1 + 1)]
        both = np.concatenate(blocks, axis=1)
        off = start - j0 * NOISE_CHUNK
        return both[0, off:off + n], both[1, off:off + n]

    def envelope_at(self, theta_rad: np.ndarray, t_s: np.ndarray, start: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Envelope volts for true angles ``theta_rad`` at times ``t_s`` (sample indices from ``start``)."""
        theta = np.asarray(theta_rad, dtype=float)
        a = self.amplitude_v
        y_s = a * np.sin(theta + self.phase_shift_rad) + self.offset_sin_v
        y_c = a * (1.0 + self.amplitude_imbalance) * np.cos(theta) + self.offset_cos_v
        if self.interference_v:
            i = self.interference_v * np.sin(2.0 * math.pi * self.interference_hz * np.asarray(t_s, dtype=float))
            y_s = y_s + i
            y_c = y_c + i
        if self.noise_std_v:
            n_s, n_c = self.noise(start, theta.size)
            y_s = y_s + self.noise_std_v * n_s
            y_c = y_c + self.noise_std_v * n_c
        return y_s, y_c


@dataclass(frozen=True)
class Samples:
    """A block of envelope samples with the truth that produced them."""

    sample_index: np.ndarray  # int64
    t_s: np.ndarray
    theta_rad: np.ndarray  # true angle, unwrapped
    omega_rad_s: np.ndarray
    y_s: np.ndarray  # volts as the demodulators see them (after the ADC when it is enabled)
    y_c: np.ndarray
    code_s: np.ndarray | None = None  # ADC codes when the ADC is enabled
    code_c: np.ndarray | None = None


def sample(resolver: Resolver, trajectory, start: int, n: int, sample_rate_hz: float) -> Samples:
    """Samples [start, start + n) at ``sample_rate_hz``: truth, envelope, and ADC codes if enabled."""
    expect(sample_rate_hz > 0, "sample_rate_hz", sample_rate_hz, "a rate > 0 Hz")
    k = np.arange(start, start + n, dtype=np.int64)
    t = k / float(sample_rate_hz)
    theta, omega = trajectory.evaluate(t)
    y_s, y_c = resolver.envelope_at(theta, t, start)
    if resolver.adc.enabled:
        cs, cc = resolver.adc.to_codes(y_s), resolver.adc.to_codes(y_c)
        return Samples(k, t, theta, omega, resolver.adc.to_volts(cs), resolver.adc.to_volts(cc), cs, cc)
    return Samples(k, t, theta, omega, y_s, y_c)


def modulated_windings(
    resolver: Resolver, trajectory, n_periods: int, excitation_hz: float = 10e3, oversample: int = 40, carrier_phase_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stator windings of eq. 1 at ``oversample`` points per excitation period:
    v = A sin(w_e t + carrier_phase) sin(theta(t)) (+ the same errors and noise as the envelope).
    Returns (t_s, v_sin, v_cos)."""
    expect(isinstance(oversample, int) and oversample >= 4 and oversample % 4 == 0, "oversample", oversample,
           "a multiple of 4 (so a sample falls on each peak)")
    m = n_periods * oversample
    t = np.arange(m) / (excitation_hz * oversample)
    theta, _ = trajectory.evaluate(t)
    clean = dataclasses.replace(resolver, noise_std_v=0.0, interference_v=0.0)
    env_s, env_c = clean.envelope_at(theta, t, 0)
    carrier = np.sin(2.0 * math.pi * excitation_hz * t + carrier_phase_rad)
    v_s, v_c = carrier * env_s, carrier * env_c
    additive = dataclasses.replace(resolver, amplitude_v=1.0, phase_shift_rad=0.0, amplitude_imbalance=0.0, offset_sin_v=0.0, offset_cos_v=0.0)
    # additive terms (interference, noise) appear on the windings themselves, drawn at the winding rate
    a_s, a_c = additive.envelope_at(np.zeros(m), t, 0)
    a_c = a_c - 1.0  # envelope_at(theta=0) puts cos(0) = 1 on the cos channel
    return t, v_s + a_s, v_c + a_c


def peak_detect(v: np.ndarray, oversample: int) -> np.ndarray:
    """Sample-and-hold at each excitation peak (a quarter period into each period)."""
    return np.asarray(v)[oversample // 4::oversample]
