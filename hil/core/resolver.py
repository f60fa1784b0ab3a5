"""The resolver and its ADC: envelope samples at the excitation peak (paper eq. 2-3), with the
errors the paper names as real (amplitude imbalance, DC offsets, quadrature phase shift,
excitation interference, white noise) and ADC quantization, and the resolver's own errors beyond
them (docs/resolver-model.md): pole pairs, spatial harmonics and eccentricity, the windings'
carrier phase lag and an ADC sample instant off the excitation peak.

    theta_w = p theta_m + e(theta_m),   e(theta_m) = sum_k a_k sin(k theta_m + phi_k)   (+ eccentricity, k = 1)
    y_s = A g_s sin(theta_w + phase_shift) + offset_s + interference + n_s
    y_c = A g_c (1 + imbalance) cos(theta_w) + offset_c + interference + n_c
    g_s = cos(delta - phi),  g_c = cos(delta - phi - dphi)

theta_m is the trajectory's (mechanical) angle, p the pole pairs, e the spatial error (orders of
the mechanical angle). A winding's carrier lags the excitation by phi (dphi more on the cos
winding: eq. 1 with sin(omega_e t - phi)); sampled delta of carrier after the excitation peak it
is sin(pi/2 + delta - phi) = cos(delta - phi) times its envelope, and the rotor angle is the one at
that instant, t_k + delta / (2 pi f_s) (one sample per excitation period: the excitation frequency
is the sample rate). Offsets, interference and noise enter after the sample-and-hold, unscaled.

The truth (:class:`Samples`) is the true electrical angle p theta_m and speed p omega_m at the
sample's nominal time t_k: what a demodulator estimates; the mechanical truth is it over p (the
scenario a recording carries names p). Every new field at its default gives today's samples bit
for bit (nothing is multiplied or added where it would be by 1 or 0).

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
MAX_POLE_PAIRS = 64
MAX_HARMONIC_ORDER = 64
#: a spatial error term's amplitude stays below this (a larger one is no resolver: the windings'
#: angle would no longer grow with the rotor's)
MAX_HARMONIC_DEG = 45.0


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
    #: pole pairs (speed ratio): the windings carry p times the mechanical angle
    pole_pairs: int = 1
    #: phase lag of the windings' carrier against the excitation (the sin winding; deg of carrier)
    excitation_phase_deg: float = 0.0
    #: how much more the cos winding's carrier lags than the sin winding's (deg of carrier)
    excitation_phase_diff_deg: float = 0.0
    #: where in the carrier period the ADC samples, after the excitation peak (deg of carrier; 0 = at the peak)
    sample_instant_deg: float = 0.0
    #: spatial harmonics of the angle, in orders of the mechanical angle (parallel tuples)
    harmonic_orders: tuple = ()
    harmonic_amplitudes_deg: tuple = ()
    harmonic_phases_deg: tuple = ()
    #: eccentricity: the order-1 spatial error (deg of electrical angle, phase in deg)
    eccentricity_deg: float = 0.0
    eccentricity_phase_deg: float = 0.0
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
        expect(isinstance(self.pole_pairs, int) and not isinstance(self.pole_pairs, bool) and 1 <= self.pole_pairs <= MAX_POLE_PAIRS,
               "pole_pairs", self.pole_pairs, f"an integer from 1 to {MAX_POLE_PAIRS}")
        for n in ("excitation_phase_deg", "excitation_phase_diff_deg", "sample_instant_deg"):
            v = getattr(self, n)
            _finite(n, v)
            expect(-180.0 <= v <= 180.0, n, v, "an angle from -180 to 180 deg of carrier")
        for n in ("eccentricity_deg", "eccentricity_phase_deg"):
            _finite(n, getattr(self, n))
        expect(abs(self.eccentricity_deg) < MAX_HARMONIC_DEG, "eccentricity_deg", self.eccentricity_deg,
               f"an amplitude below {MAX_HARMONIC_DEG:g} deg")
        self._check_harmonics()

    def _check_harmonics(self) -> None:
        names = ("harmonic_orders", "harmonic_amplitudes_deg", "harmonic_phases_deg")
        for n in names:
            v = getattr(self, n)
            expect(isinstance(v, (tuple, list)), n, v, "an array of numbers")
            for x in v:
                _finite(n, x)
        lengths = [len(getattr(self, n)) for n in names]
        expect(len(set(lengths)) == 1, "harmonic_amplitudes_deg, harmonic_phases_deg", f"{lengths[1]} and {lengths[2]} values",
               f"{lengths[0]} values each, one per entry of harmonic_orders")
        orders = []
        for k in self.harmonic_orders:
            expect(float(k).is_integer() and 1 <= k <= MAX_HARMONIC_ORDER, "harmonic_orders", k,
                   f"integer orders from 1 to {MAX_HARMONIC_ORDER} (of the mechanical angle)")
            orders.append(int(k))
        expect(len(set(orders)) == len(orders), "harmonic_orders", list(orders), "each order once")
        for a in self.harmonic_amplitudes_deg:
            expect(abs(a) < MAX_HARMONIC_DEG, "harmonic_amplitudes_deg", a, f"amplitudes below {MAX_HARMONIC_DEG:g} deg")
        # a TOML array of numbers arrives as floats: orders are kept as the integers they are
        object.__setattr__(self, "harmonic_orders", tuple(orders))
        object.__setattr__(self, "harmonic_amplitudes_deg", tuple(float(a) for a in self.harmonic_amplitudes_deg))
        object.__setattr__(self, "harmonic_phases_deg", tuple(float(a) for a in self.harmonic_phases_deg))

    def spatial_terms(self) -> tuple[tuple[int, float, float], ...]:
        """The spatial error as (order, amplitude rad, phase rad) terms of the mechanical angle,
        the harmonics then the eccentricity (order 1); none at the defaults."""
        terms = [(k, math.radians(a), math.radians(ph))
                 for k, a, ph in zip(self.harmonic_orders, self.harmonic_amplitudes_deg, self.harmonic_phases_deg) if a != 0.0]
        if self.eccentricity_deg != 0.0:
            terms.append((1, math.radians(self.eccentricity_deg), math.radians(self.eccentricity_phase_deg)))
        return tuple(terms)

    def spatial_error_rad(self, theta_m_rad) -> np.ndarray:
        """e(theta_m): the electrical angle's error at mechanical angles ``theta_m_rad`` (rad)."""
        theta_m = np.asarray(theta_m_rad, dtype=float)
        e = np.zeros_like(theta_m)
        for k, a, ph in self.spatial_terms():
            e = e + a * np.sin(k * theta_m + ph)
        return e

    def winding_angle_rad(self, theta_m_rad) -> np.ndarray:
        """The electrical angle the windings carry, p theta_m + e(theta_m) (the mechanical angle
        itself at the defaults, the same array values)."""
        theta = np.asarray(theta_m_rad, dtype=float)
        if self.pole_pairs != 1:
            theta = self.pole_pairs * theta
        if self.spatial_terms():
            theta = theta + self.spatial_error_rad(theta_m_rad)
        return theta

    def carrier_gains(self) -> tuple[float, float]:
        """(g_s, g_c): what sampling delta after the excitation peak a carrier lagging by phi
        leaves of each winding's envelope, cos(delta - phi) (1.0 each at the defaults)."""
        d, phi = self.sample_instant_deg, self.excitation_phase_deg
        return math.cos(math.radians(d - phi)), math.cos(math.radians(d - phi - self.excitation_phase_diff_deg))

    @property
    def carrier_shifted(self) -> bool:
        return bool(self.sample_instant_deg or self.excitation_phase_deg or self.excitation_phase_diff_deg)

    def sample_delay_s(self, sample_rate_hz: float) -> float:
        """How long after the excitation peak the ADC samples: delta / (2 pi f_s)."""
        return self.sample_instant_deg / 360.0 / float(sample_rate_hz)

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
        """Envelope volts for mechanical angles ``theta_rad`` (the rotor's at the sample instants)
        at times ``t_s`` (sample indices from ``start``)."""
        theta = self.winding_angle_rad(theta_rad)
        a = self.amplitude_v
        if self.carrier_shifted:
            g_s, g_c = self.carrier_gains()
            y_s = a * g_s * np.sin(theta + self.phase_shift_rad) + self.offset_sin_v
            y_c = a * g_c * (1.0 + self.amplitude_imbalance) * np.cos(theta) + self.offset_cos_v
        else:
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
    theta_rad: np.ndarray  # true electrical angle p theta_m, unwrapped (the mechanical one: it over p)
    omega_rad_s: np.ndarray  # true electrical speed p omega_m
    y_s: np.ndarray  # volts as the demodulators see them (after the ADC when it is enabled)
    y_c: np.ndarray
    code_s: np.ndarray | None = None  # ADC codes when the ADC is enabled
    code_c: np.ndarray | None = None


def sample(resolver: Resolver, trajectory, start: int, n: int, sample_rate_hz: float) -> Samples:
    """Samples [start, start + n) at ``sample_rate_hz``: truth (electrical, at t_k), envelope (the
    rotor's angle at the sample instant), and ADC codes if enabled."""
    expect(sample_rate_hz > 0, "sample_rate_hz", sample_rate_hz, "a rate > 0 Hz")
    k = np.arange(start, start + n, dtype=np.int64)
    t = k / float(sample_rate_hz)
    theta_m, omega_m = trajectory.evaluate(t)
    theta_at = theta_m
    if resolver.sample_instant_deg:
        theta_at, _ = trajectory.evaluate(t + resolver.sample_delay_s(sample_rate_hz))
    y_s, y_c = resolver.envelope_at(theta_at, t, start)
    theta, omega = electrical(resolver.pole_pairs, theta_m, omega_m)
    if resolver.adc.enabled:
        cs, cc = resolver.adc.to_codes(y_s), resolver.adc.to_codes(y_c)
        return Samples(k, t, theta, omega, resolver.adc.to_volts(cs), resolver.adc.to_volts(cc), cs, cc)
    return Samples(k, t, theta, omega, y_s, y_c)


def electrical(pole_pairs: int, theta_m_rad, omega_m_rad_s):
    """(p theta_m, p omega_m): the electrical angle and speed of mechanical ones (the same arrays
    for p = 1)."""
    if pole_pairs == 1:
        return theta_m_rad, omega_m_rad_s
    return pole_pairs * np.asarray(theta_m_rad, dtype=float), pole_pairs * np.asarray(omega_m_rad_s, dtype=float)


def modulated_windings(
    resolver: Resolver, trajectory, n_periods: int, excitation_hz: float = 10e3, oversample: int = 40, carrier_phase_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stator windings of eq. 1 at ``oversample`` points per excitation period:
    v_s = A sin(w_e t + carrier_phase - phi_s) sin(theta_w(t)) (v_c likewise with phi_c and the
    cos), phi_s = excitation_phase_deg, phi_c = phi_s + excitation_phase_diff_deg, with the same
    errors and noise as the envelope; the ADC's sample instant is :func:`peak_detect`'s.
    Returns (t_s, v_sin, v_cos)."""
    expect(isinstance(oversample, int) and oversample >= 4 and oversample % 4 == 0, "oversample", oversample,
           "a multiple of 4 (so a sample falls on each peak)")
    m = n_periods * oversample
    t = np.arange(m) / (excitation_hz * oversample)
    theta, _ = trajectory.evaluate(t)
    # the carriers' lag is applied to the carriers here, not as the sampled envelope's cosine
    clean = dataclasses.replace(resolver, noise_std_v=0.0, interference_v=0.0, excitation_phase_deg=0.0,
                                excitation_phase_diff_deg=0.0, sample_instant_deg=0.0)
    env_s, env_c = clean.envelope_at(theta, t, 0)
    wt = 2.0 * math.pi * excitation_hz * t + carrier_phase_rad
    phi_s = math.radians(resolver.excitation_phase_deg)
    phi_c = phi_s + math.radians(resolver.excitation_phase_diff_deg)
    v_s = (np.sin(wt - phi_s) if phi_s else np.sin(wt)) * env_s
    v_c = (np.sin(wt - phi_c) if phi_c else np.sin(wt)) * env_c
    additive = Resolver(amplitude_v=1.0, noise_std_v=resolver.noise_std_v, interference_v=resolver.interference_v,
                        interference_hz=resolver.interference_hz, seed=resolver.seed)
    # additive terms (interference, noise) appear on the windings themselves, drawn at the winding rate
    a_s, a_c = additive.envelope_at(np.zeros(m), t, 0)
    a_c = a_c - 1.0  # envelope_at(theta=0) puts cos(0) = 1 on the cos channel
    return t, v_s + a_s, v_c + a_c


def peak_detect(v: np.ndarray, oversample: int, sample_instant_deg: float = 0.0) -> np.ndarray:
    """Sample-and-hold once per excitation period: at the peak (a quarter period into each period)
    plus ``sample_instant_deg`` of carrier, which must fall on the ``oversample`` grid."""
    shift = sample_instant_deg / 360.0 * oversample
    expect(math.isfinite(shift) and float(shift).is_integer() and -oversample // 4 <= shift < 3 * oversample // 4,
           "sample_instant_deg", sample_instant_deg, f"a multiple of {360.0 / oversample:g} deg within the period")
    return np.asarray(v)[oversample // 4 + int(shift)::oversample]
