"""Spatial harmonics of the resolver's angle: a table of them, what it predicts, and fitting one.

A resolver with ``p`` pole pairs whose windings are not ideal carries the electrical angle

    theta_w = p theta_m + e(theta_m),   e(theta_m) = sum_k a_k sin(k theta_m + phi_k)

(orders ``k`` of the MECHANICAL angle, amplitudes ``a_k`` in electrical radians: what the
demodulator's angle is off by). Order 1 is eccentricity.

**The angle the table is evaluated at.** A correction only has the measured angle, not the true
one, so :meth:`HarmonicTable.error_rad` and both fits take the MEASURED electrical angle as the
argument: the table is the error as a function of what the demodulator sees,
``e'(theta_w) = theta_w - p theta_m``. For small errors this equals ``e`` evaluated at the true
angle up to second order (``k a_k^2 / p``: 1.5e-4 rad for 0.5 degree at order 2), and a table
fitted this way is exactly the inverse a correction needs.

**Pole pairs > 1.** An electrical angle names the mechanical angle only up to ``2 pi / p``. The
table takes ``theta_m = theta_e / p`` of the angle it is given: pass the electrical angle
unwrapped from the mechanical zero and every order is right; pass a wrapped one and only orders
that are multiples of ``p`` are (they repeat every electrical turn), the others are evaluated in
the first electrical turn's sector. :attr:`HarmonicTable.sector_ambiguous_orders` lists the orders
that need the unwrapped angle. A fit without truth has no mechanical zero: it counts from the
first sample's electrical angle taken in [0, 2 pi), and its phases for ambiguous orders are
relative to that start.

Pure numpy: no files, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.errors import UsageError, expect


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(float(v))


def _check_orders(name: str, orders) -> tuple[int, ...]:
    expect(isinstance(orders, (tuple, list)), name, orders, "a list of harmonic orders (integers >= 1)")
    for k in orders:
        expect(_is_int(k) and 1 <= k <= 1000, name, list(orders), "harmonic orders that are integers from 1 to 1000")
    expect(len(set(int(k) for k in orders)) == len(orders), name, list(orders), "harmonic orders without repeats")
    return tuple(int(k) for k in orders)


def _check_pole_pairs(name: str, p) -> int:
    expect(_is_int(p) and 1 <= p <= 64, name, p, "an integer number of pole pairs from 1 to 64")
    return int(p)


@dataclass(frozen=True)
class HarmonicTable:
    """Spatial harmonics: ``e(theta_m) = sum_k a_k sin(k theta_m + phi_k)``, ``theta_m = theta_e / p``."""

    orders: tuple[int, ...] = ()
    amplitudes_rad: tuple[float, ...] = ()
    phases_rad: tuple[float, ...] = ()
    pole_pairs: int = 1

    def __post_init__(self):
        orders = _check_orders("harmonics.orders", self.orders)
        for name, vals in (("harmonics.amplitudes_rad", self.amplitudes_rad), ("harmonics.phases_rad", self.phases_rad)):
            expect(isinstance(vals, (tuple, list)), name, vals, "a list of numbers")
            expect(len(vals) == len(orders), name, list(vals), f"{len(orders)} numbers, one per harmonic order {list(orders)}")
            for v in vals:
                expect(_is_num(v), name, list(vals), "finite numbers")
        for a in self.amplitudes_rad:
            expect(abs(float(a)) <= 0.5, "harmonics.amplitudes_rad", list(self.amplitudes_rad), "amplitudes within +-0.5 rad (a small angle error)")
        object.__setattr__(self, "orders", orders)
        object.__setattr__(self, "amplitudes_rad", tuple(float(a) for a in self.amplitudes_rad))
        object.__setattr__(self, "phases_rad", tuple(float(a) for a in self.phases_rad))
        object.__setattr__(self, "pole_pairs", _check_pole_pairs("harmonics.pole_pairs", self.pole_pairs))

    @property
    def sector_ambiguous_orders(self) -> tuple[int, ...]:
        """Orders that are not multiples of the pole pairs: they need the angle unwrapped from the
        mechanical zero (see the module's docstring)."""
        return tuple(k for k in self.orders if k % self.pole_pairs)

    def error_rad(self, theta_e_rad) -> np.ndarray:
        """The angle error (electrical radians) the table predicts at the (measured) electrical angle."""
        th = np.asarray(theta_e_rad, dtype=float)
        out = np.zeros_like(th)
        if not self.orders:
            return out
        theta_m = th / self.pole_pairs
        for k, a, ph in zip(self.orders, self.amplitudes_rad, self.phases_rad):
            out += a * np.sin(k * theta_m + ph)
        return out

    def amplitude_rad(self, order: int) -> float:
        """The table's amplitude at ``order`` (0 when the order is not in the table)."""
        for k, a in zip(self.orders, self.amplitudes_rad):
            if k == order:
                return abs(a)
        return 0.0

    def normalised(self) -> HarmonicTable:
        """The same table with amplitudes >= 0 and phases in (-pi, pi]."""
        amps, phs = [], []
        for a, ph in zip(self.amplitudes_rad, self.phases_rad):
            if a < 0:
                a, ph = -a, ph + math.pi
            amps.append(a)
            phs.append(math.remainder(ph, 2 * math.pi))
        return HarmonicTable(self.orders, tuple(amps), tuple(phs), self.pole_pairs)

    def to_degrees(self) -> dict:
        """The scenario's ``[correction]`` keys (degrees), the form ``hil calibrate`` writes."""
        t = self.normalised()
        return {
            "harmonic_orders": list(t.orders),
            "harmonic_amplitudes_deg": [math.degrees(a) for a in t.amplitudes_rad],
            "harmonic_phases_deg": [math.degrees(p) for p in t.phases_rad],
            "pole_pairs": t.pole_pairs,
        }

    @classmethod
    def from_degrees(cls, orders, amplitudes_deg, phases_deg, pole_pairs: int = 1) -> HarmonicTable:
        for name, vals in (("harmonic_amplitudes_deg", amplitudes_deg), ("harmonic_phases_deg", phases_deg)):
            expect(isinstance(vals, (tuple, list)) and all(_is_num(v) for v in vals), name, vals, "a list of finite numbers")
        return cls(tuple(orders), tuple(math.radians(a) for a in amplitudes_deg), tuple(math.radians(p) for p in phases_deg), pole_pairs)


def _design(theta_m: np.ndarray, orders: tuple[int, ...]) -> np.ndarray:
    cols = []
    for k in orders:
        cols.append(np.sin(k * theta_m))
        cols.append(np.cos(k * theta_m))
    return np.stack(cols, axis=1) if cols else np.zeros((theta_m.size, 0))


def _table_from_coef(coef: np.ndarray, orders: tuple[int, ...], pole_pairs: int) -> HarmonicTable:
    # a sin(x) + b cos(x) = A sin(x + phi), A = hypot(a, b), phi = atan2(b, a)
    amps, phs = [], []
    for i in range(len(orders)):
        a, b = float(coef[2 * i]), float(coef[2 * i + 1])
        amps.append(math.hypot(a, b))
        phs.append(math.atan2(b, a))
    return HarmonicTable(orders, tuple(amps), tuple(phs), pole_pairs)


def _check_series(name: str, x) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise UsageError(f"{name}: expected an array of numbers, but got {type(x).__name__}") from None
    expect(arr.ndim == 1, name, f"shape {arr.shape}", "a one-dimensional array")
    expect(bool(np.all(np.isfinite(arr))), name, "non-finite samples", "finite samples")
    return arr


def _check_coverage(theta_e: np.ndarray, orders: tuple[int, ...], pole_pairs: int) -> None:
    # the sines of an order are told from each other (and from a line) only over at least one
    # mechanical turn; fewer samples than unknowns leave the fit undetermined
    need = 2 * len(orders) + 2
    expect(theta_e.size >= 4 * need, "harmonic fit", f"{theta_e.size} samples", f"at least {4 * need} samples")
    span_turns = abs(float(theta_e[-1] - theta_e[0])) / (2 * math.pi * pole_pairs)
    if orders:
        expect(span_turns >= 1.0, "harmonic fit", f"{span_turns:.3g} mechanical turns", "a run covering at least one mechanical turn")


def fit_constant_speed(t_s, theta_e_unwrapped_rad, orders, pole_pairs: int = 1) -> HarmonicTable:
    """Fit a table from an angle measured at constant speed, without truth.

    Least squares on ``theta = c0 + w t + sum_k (a_k sin(k theta/p) + b_k cos(k theta/p))``: the line
    is the rotor's true (electrical) angle at constant speed, what is left of the measured angle
    ``theta`` at the mechanical orders is the table. The angle must be unwrapped (continuous); the
    mechanical zero is its first sample's electrical angle in [0, 2 pi) (see the module's note for
    p > 1). A speed that is not constant leaks into the harmonics: the caller checks it.
    """
    orders = _check_orders("orders", orders)
    pole_pairs = _check_pole_pairs("pole_pairs", pole_pairs)
    t = _check_series("t_s", t_s)
    th = _check_series("theta_e_unwrapped_rad", theta_e_unwrapped_rad)
    expect(t.size == th.size, "theta_e_unwrapped_rad", f"{th.size} samples", f"as many samples as t_s ({t.size})")
    _check_coverage(th, orders, pole_pairs)
    expect(bool(np.all(np.diff(t) > 0)), "t_s", "times not increasing", "strictly increasing times")
    start = math.floor(th[0] / (2 * math.pi)) * 2 * math.pi
    theta_m = (th - start) / pole_pairs
    # centre and scale time so the line's two columns are as well conditioned as the sines
    tc = (t - t.mean()) / max(float(np.ptp(t)), 1e-30)
    a = np.column_stack([np.ones_like(tc), tc, _design(theta_m, orders)])
    coef, *_ = np.linalg.lstsq(a, th, rcond=None)
    return _table_from_coef(coef[2:], orders, pole_pairs)


def fit_against_truth(theta_e_true_rad, theta_e_measured_rad, orders, pole_pairs: int = 1, *, with_offset: bool = True) -> HarmonicTable:
    """Fit a table from the measured angle's error against a true angle (any speed profile).

    The error ``wrap(measured - true)`` is regressed on the sines of ``k theta_m`` with
    ``theta_m`` the measured angle over ``p`` (as a correction evaluates it), plus a constant when
    ``with_offset`` (a fixed angle offset is not a harmonic). Both angles unwrapped or both wrapped;
    for p > 1 the true angle's sector is used (the measured one follows it within the error).
    """
    orders = _check_orders("orders", orders)
    pole_pairs = _check_pole_pairs("pole_pairs", pole_pairs)
    tru = _check_series("theta_e_true_rad", theta_e_true_rad)
    meas = _check_series("theta_e_measured_rad", theta_e_measured_rad)
    expect(tru.size == meas.size, "theta_e_measured_rad", f"{meas.size} samples", f"as many samples as the true angle ({tru.size})")
    err = np.remainder(meas - tru + math.pi, 2 * math.pi) - math.pi
    meas_cont = tru + err
    expect(meas.size >= 4 * (2 * len(orders) + 1), "harmonic fit", f"{meas.size} samples", f"at least {4 * (2 * len(orders) + 1)} samples")
    # the sines need the angle to have gone round: a mechanical turn's worth of angles visited
    if orders:
        theta_m_mod = np.remainder(meas_cont / pole_pairs, 2 * math.pi)
        hist, _ = np.histogram(theta_m_mod, bins=16, range=(0, 2 * math.pi))
        visited = f"{int(np.sum(hist > 0))} of 16 sectors of the mechanical turn visited"
        expect(bool(np.all(hist > 0)), "harmonic fit", visited, "a run whose angle visits the whole mechanical turn")
    cols = [_design(meas_cont / pole_pairs, orders)]
    if with_offset:
        cols.insert(0, np.ones((meas.size, 1)))
    a = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(a, err, rcond=None)
    return _table_from_coef(coef[1:] if with_offset else coef, orders, pole_pairs)


def component_amplitude_rad(theta_e_rad, error_rad, order: int, pole_pairs: int = 1) -> float:
    """Amplitude of one mechanical order's sinusoid in an angle error (least squares with a
    constant): how much of that harmonic is left, before or after a correction."""
    th = _check_series("theta_e_rad", theta_e_rad)
    e = _check_series("error_rad", error_rad)
    expect(th.size == e.size and th.size >= 8, "error_rad", f"{e.size} samples", f"at least 8 samples, as many as the angle ({th.size})")
    (order,) = _check_orders("order", [order])
    theta_m = th / _check_pole_pairs("pole_pairs", pole_pairs)
    a = np.column_stack([np.ones_like(th), np.sin(order * theta_m), np.cos(order * theta_m)])
    coef, *_ = np.linalg.lstsq(a, e, rcond=None)
    return float(math.hypot(coef[1], coef[2]))
