"""Correction of the envelope ahead of every demodulator: the scenario's ``[correction]`` table.

Three stages, each off by default (every default leaves the samples untouched: not even
multiplied by 1), applied in this order to each block of (y_s, y_c) before any loop sees it:

1. **Excitation phase** (``excitation_phase_deg``, ``excitation_phase_diff_deg``,
   ``sample_instant_deg``): the resolver model (:class:`hil.core.resolver.Resolver`) samples a
   winding whose carrier lags the excitation by phi at delta after the excitation peak, which
   leaves cos(delta - phi) of its envelope (cos(delta - phi - dphi) on the cos winding). Each
   channel is divided by its factor. A factor common to both channels is also what the online
   gain correction (stage 2) removes when it scales the pair to ``online_amplitude_v``; what only
   this stage removes is the difference between the channels when stage 2 is off, and the
   common factor before stage 2 has converged. The rotor's angle at the late sample instant
   (delta / (2 pi f_s) after t_k) leads the truth at t_k by omega times that delay: not a gain.
   With ``sample_delay_compensation = true`` each demodulator takes it out of its position
   estimate, theta_hat - omega_hat delta / (2 pi f_s) (its own velocity estimate; the loop itself
   runs on the samples as they are).
2. **Online offset, gain and quadrature** (``online = true``), in the manner of the resolver
   peripherals that estimate them while running (TI's AM26x RDC: "DC offset auto estimation",
   "phase gain auto estimation and correction" on the sin/cos samples; the PGA411-Q1 likewise):
   the samples of each whole turn of the corrected angle are fitted with the ellipse through
   them (least squares on the conic, :func:`hil.core.kernels.correct_online`); from its centre,
   axes and tilt come the offsets o_s, o_c, the amplitudes A_s, A_c and the quadrature error phi
   of ``y_s = o_s + A_s sin(t + phi)``, ``y_c = o_c + A_c cos(t)`` (the cos channel is the
   reference, as in the resolver model, which puts the quadrature error on the sin channel; one on
   the cos channel leaves a constant angle offset, which no correction without truth can see).
   The first fit is taken as it is; later fits through a first-order filter of time constant
   ``online_time_constant_s``. Until the first turn is complete the samples pass unchanged: the
   convergence time is one turn of the rotor's electrical angle plus a few time constants. A fit
   that is no resolver's ellipse (amplitudes more than a factor of 2 apart, a centre off by half
   an amplitude, a quadrature error of 30 degrees or more: a window with the signal lost or
   clipped) is refused, and a gap in the samples drops the window in progress.
3. **Harmonic compensation** from a table (``harmonic_orders``, ``harmonic_amplitudes_deg``,
   ``harmonic_phases_deg``, ``pole_pairs``: what ``hil calibrate`` writes): the pair is rotated by
   -e(theta) with theta its own angle and e :meth:`hil.core.harmonics.HarmonicTable.error_rad`,
   the error the table predicts at the measured angle. With ``pole_pairs`` > 1 the electrical
   turn is counted from the first sample (taken in [0, 2 pi)), the convention the fit without
   truth uses, so orders that are not multiples of ``pole_pairs`` need the run to start where the
   calibration run did (see :mod:`hil.core.harmonics`).

:class:`Corrector` is stateful and pure (no clock, no files): feeding a signal in blocks of any
size gives bit-identical results to feeding it whole.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from hil.core import kernels
from hil.core.harmonics import HarmonicTable
from hil.errors import expect

#: the fewest samples a window of the online fit holds (five unknowns; a fast rotor turns once in
#: a few samples, so its window spans several turns)
MIN_WINDOW_SAMPLES = 64
#: the smallest carrier factor cos(delta - phi) compensated: nearer the carrier's zero the
#: envelope is mostly noise and dividing by it would amplify that
MIN_CARRIER_FACTOR = 0.1
_SERIAL = 0  # the last serial number given to a corrector's state


def _number(name, v, lo=-math.inf, hi=math.inf, what="a finite number"):
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi
    expect(ok, f"correction.{name}", v, what)


@dataclass(frozen=True)
class Correction:
    """What ``[correction]`` switches on (every default: off)."""

    #: stage 2, the online offset/gain/quadrature estimation and correction
    online: bool = False
    #: its filter across turns (s; 0: each turn's fit as it is)
    online_time_constant_s: float = 0.1
    #: the amplitude both corrected channels are scaled to (V; 0: the mean of the two estimated)
    online_amplitude_v: float = 2.5
    #: stage 1: the carrier's phase lag, the cos winding's extra lag and the sample instant (deg of carrier)
    excitation_phase_deg: float = 0.0
    excitation_phase_diff_deg: float = 0.0
    sample_instant_deg: float = 0.0
    #: take the late instant's lead out of each demodulator's position: theta - omega_hat delta / (2 pi f_s)
    sample_delay_compensation: bool = False
    #: stage 3: the harmonic table (orders of the mechanical angle, electrical degrees)
    harmonic_orders: tuple = ()
    harmonic_amplitudes_deg: tuple = ()
    harmonic_phases_deg: tuple = ()
    pole_pairs: int = 1

    def __post_init__(self):
        expect(isinstance(self.online, bool), "correction.online", self.online, "true or false")
        expect(isinstance(self.sample_delay_compensation, bool), "correction.sample_delay_compensation", self.sample_delay_compensation,
               "true or false")
        _number("online_time_constant_s", self.online_time_constant_s, 0.0, 1e6, "a time constant from 0 to 1e6 s")
        _number("online_amplitude_v", self.online_amplitude_v, 0.0, 1e3, "an amplitude from 0 to 1000 V (0: keep the estimated)")
        for n in ("excitation_phase_deg", "excitation_phase_diff_deg", "sample_instant_deg"):
            _number(n, getattr(self, n), -180.0, 180.0, "an angle from -180 to 180 deg of carrier")
        g_s, g_c = self.carrier_factors()
        for name, g in (("sin", g_s), ("cos", g_c)):
            expect(abs(g) >= MIN_CARRIER_FACTOR, "correction.sample_instant_deg", self.sample_instant_deg,
                   f"a sample instant at which the {name} carrier is not near its zero (|cos(delta - phi)| = {abs(g):.3g}, "
                   f"at least {MIN_CARRIER_FACTOR} compensated)")
        try:
            table = HarmonicTable.from_degrees(tuple(int(k) if float(k).is_integer() else k for k in self.harmonic_orders),
                                               self.harmonic_amplitudes_deg, self.harmonic_phases_deg, self.pole_pairs)
        except TypeError:
            table = None
        expect(table is not None, "correction.harmonic_orders", list(self.harmonic_orders), "integer harmonic orders")
        object.__setattr__(self, "harmonic_orders", table.orders)

    def carrier_factors(self) -> tuple[float, float]:
        """(g_s, g_c) = (cos(delta - phi), cos(delta - phi - dphi)): what the sample instant leaves of each envelope."""
        d, phi = self.sample_instant_deg, self.excitation_phase_deg
        return math.cos(math.radians(d - phi)), math.cos(math.radians(d - phi - self.excitation_phase_diff_deg))

    @property
    def carrier_shifted(self) -> bool:
        return bool(self.sample_instant_deg or self.excitation_phase_deg or self.excitation_phase_diff_deg)

    def harmonic_table(self) -> HarmonicTable:
        return HarmonicTable.from_degrees(self.harmonic_orders, self.harmonic_amplitudes_deg, self.harmonic_phases_deg, self.pole_pairs)

    @property
    def harmonics(self) -> bool:
        return any(a != 0.0 for a in self.harmonic_amplitudes_deg)

    @property
    def active(self) -> bool:
        """Whether any stage changes the samples or the estimates."""
        return self.online or self.carrier_shifted or self.harmonics or self.delay_compensated

    @property
    def delay_compensated(self) -> bool:
        return self.sample_delay_compensation and self.sample_instant_deg != 0.0

    def as_dict(self) -> dict:
        return asdict(self)


class Corrector:
    """The stages of a :class:`Correction` over blocks of envelope samples, state carried."""

    def __init__(self, correction: Correction, sample_rate_hz: float):
        self.correction = correction
        self.sample_rate_hz = float(sample_rate_hz)
        g_s, g_c = correction.carrier_factors()
        self.gain_s, self.gain_c = 1.0 / g_s, 1.0 / g_c
        self.params = np.zeros(kernels.CP_SIZE)
        self.params[kernels.CP_RATE] = self.sample_rate_hz
        self.params[kernels.CP_TAU] = correction.online_time_constant_s
        self.params[kernels.CP_AMPLITUDE] = correction.online_amplitude_v
        self.params[kernels.CP_MIN_SAMPLES] = MIN_WINDOW_SAMPLES
        self.table = correction.harmonic_table() if correction.harmonics else None
        #: the late sample instant's delay taken out of the estimates (s; 0: none)
        self.delay_s = correction.sample_instant_deg / 360.0 / self.sample_rate_hz if correction.delay_compensated else 0.0
        self.reset()

    def reset(self) -> None:
        self._touch()
        self.state = np.zeros(kernels.CS_SIZE)
        #: the harmonic stage's electrical turn count (mod pole_pairs) and last angle in [0, 2 pi)
        self.turns = 0
        self.last_angle = math.nan

    def _touch(self) -> None:
        """A new serial number: this corrector's state may have changed (a bank compares them)."""
        global _SERIAL
        _SERIAL += 1
        self.serial = _SERIAL

    def same_as(self, other: Corrector) -> bool:
        """Whether ``other`` has this configuration and state (so one can correct for both)."""
        return (other.correction == self.correction and other.sample_rate_hz == self.sample_rate_hz and other.turns == self.turns
                and np.array_equal(other.state, self.state) and (other.last_angle == self.last_angle
                                                                  or (math.isnan(other.last_angle) and math.isnan(self.last_angle))))

    def gap(self) -> None:
        """Samples were lost: the online stage's window so far is dropped (its turn would count
        the jump across the gap) and starts again with the next sample; the estimates in force stay."""
        self._touch()
        s = self.state
        s[kernels.CS_N] = s[kernels.CS_ANGLE] = s[kernels.CS_HAVE_PREV] = 0.0
        s[kernels.CS_SUMS:kernels.CS_SUMS + 20] = 0.0

    def copy_state_from(self, other: Corrector) -> None:
        self._touch()
        self.state[:] = other.state
        self.turns, self.last_angle = other.turns, other.last_angle

    @property
    def fits(self) -> int:
        """Turns fitted so far by the online stage."""
        return int(self.state[kernels.CS_FITS])

    def estimates(self) -> dict:
        """The online stage's estimates in force (identity before its first fit)."""
        s = self.state
        if not self.fits:
            return {"fits": 0}
        return {"fits": self.fits, "offset_sin_v": float(s[kernels.CS_OS]), "offset_cos_v": float(s[kernels.CS_OC]),
                "amplitude_sin_v": float(s[kernels.CS_AS]), "amplitude_cos_v": float(s[kernels.CS_AC]),
                "quadrature_rad": math.asin(float(s[kernels.CS_SINPHI]))}

    def process(self, y_s: np.ndarray, y_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._touch()
        y_s = np.ascontiguousarray(y_s, dtype=np.float64)
        y_c = np.ascontiguousarray(y_c, dtype=np.float64)
        c = self.correction
        if c.carrier_shifted:
            y_s = y_s * self.gain_s
            y_c = y_c * self.gain_c
        if c.online:
            out_s, out_c = np.empty(y_s.size), np.empty(y_s.size)
            kernels.correct_online(y_s, y_c, self.params, self.state, out_s, out_c)
            y_s, y_c = out_s, out_c
        if self.table is not None and y_s.size:
            y_s, y_c = self._harmonics(y_s, y_c)
        return y_s, y_c

    def _electrical_angle(self, y_s: np.ndarray, y_c: np.ndarray) -> np.ndarray:
        """The pair's angle in [0, 2 pi) plus 2 pi times its electrical turn (mod pole pairs),
        counted from the first sample: integers carried across blocks, so block-invariant."""
        a = np.mod(np.arctan2(y_s, y_c), 2.0 * math.pi)
        p = self.table.pole_pairs
        if p == 1:
            return a
        prev = np.concatenate(([a[0] if math.isnan(self.last_angle) else self.last_angle], a[:-1]))
        d = a - prev
        step = (d < -math.pi).astype(np.int64) - (d > math.pi).astype(np.int64)
        turns = self.turns + np.cumsum(step)
        self.turns = int(turns[-1]) % p
        self.last_angle = float(a[-1])
        return a + 2.0 * math.pi * np.mod(turns, p)

    def _harmonics(self, y_s: np.ndarray, y_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = self.table.error_rad(self._electrical_angle(y_s, y_c))
        ce, se = np.cos(e), np.sin(e)
        return y_s * ce - y_c * se, y_c * ce + y_s * se


def shift_back(theta_rad: np.ndarray, omega_rad_s: np.ndarray, delay_s: float) -> np.ndarray:
    """Positions ``delay_s`` earlier at the estimated velocity, wrapped to (-pi, pi]."""
    x = np.asarray(theta_rad) - np.asarray(omega_rad_s) * delay_s
    return math.pi - np.mod(math.pi - x, 2.0 * math.pi)


def corrector(correction: Correction | None, sample_rate_hz: float) -> Corrector | None:
    """A :class:`Corrector` for ``correction``, or None where it changes nothing."""
    if correction is None or not correction.active:
        return None
    return Corrector(correction, sample_rate_hz)
