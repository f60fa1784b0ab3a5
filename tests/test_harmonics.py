"""The harmonic table: what it predicts, and fitting one from an angle with or without truth."""

import math

import numpy as np
import pytest

from hil.core.harmonics import HarmonicTable, component_amplitude_rad, fit_against_truth, fit_constant_speed
from hil.errors import UsageError


def _measured(theta_true, table):
    """The measured angle of a resolver with ``table``'s harmonics: theta_w = p theta_m + e(theta_m)."""
    p = table.pole_pairs
    e = np.zeros_like(theta_true)
    for k, a, ph in zip(table.orders, table.amplitudes_rad, table.phases_rad):
        e += a * np.sin(k * theta_true / p + ph)
    return theta_true + e


def test_error_rad_is_the_sum_of_sines():
    t = HarmonicTable((2, 3), (0.01, 0.002), (0.3, -1.0))
    th = np.linspace(-7, 7, 101)
    expect = 0.01 * np.sin(2 * th + 0.3) + 0.002 * np.sin(3 * th - 1.0)
    np.testing.assert_allclose(t.error_rad(th), expect, rtol=0, atol=1e-15)
    assert np.all(HarmonicTable().error_rad(th) == 0.0)


def test_pole_pairs_orders_that_are_multiples_repeat_every_electrical_turn():
    t = HarmonicTable((2, 3), (0.01, 0.01), (0.0, 0.0), pole_pairs=2)
    th = np.linspace(0.1, 6.0, 50)
    # order 2 of the mechanical angle at p = 2 is order 1 of the electrical angle: wrapping is harmless
    only2 = HarmonicTable((2,), (0.01,), (0.0,), pole_pairs=2)
    np.testing.assert_allclose(only2.error_rad(th + 2 * np.pi), only2.error_rad(th), atol=1e-15)
    # order 3 is not: the next electrical turn is the other mechanical half
    assert t.sector_ambiguous_orders == (3,)
    assert not np.allclose(t.error_rad(th + 2 * np.pi), t.error_rad(th))


@pytest.mark.parametrize("p", [1, 3])
def test_fit_constant_speed_recovers_known_harmonics_with_noise(p):
    rng = np.random.default_rng(5)
    fs = 10_000.0
    t = np.arange(40_000) / fs  # 4 s
    w = 2 * np.pi * 2.0 * p  # 2 mechanical rev/s: 8 mechanical turns
    truth = 0.4 + w * t
    true_table = HarmonicTable((1, 2, 4), (math.radians(0.2), math.radians(0.5), math.radians(0.05)), (0.7, -2.0, 1.5), p)
    noise_rad = 2e-3  # 0.11 degree RMS per sample, 40 000 samples
    meas = _measured(truth, true_table) + rng.normal(0, noise_rad, t.size)
    fitted = fit_constant_speed(t, meas, (1, 2, 3, 4), p)
    # least squares' standard error per coefficient ~ noise * sqrt(2 / N) = 1.4e-5 rad; allow 5x it
    # plus the second-order term of evaluating at the measured angle (k a^2 / p <= 1.5e-4 rad at k=2)
    tol = 5 * noise_rad * math.sqrt(2 / t.size) + 2 * max(true_table.amplitudes_rad) ** 2
    for k in (1, 2, 4):
        assert abs(fitted.amplitude_rad(k) - true_table.amplitude_rad(k)) < tol, (k, fitted)
    assert fitted.amplitude_rad(3) < tol
    # the fitted table, applied at the measured angle, leaves less than 5 % of the order-2 harmonic:
    # the phase counts too (the first sample's electrical angle 0.4 is in [0, 2 pi): zero is kept)
    resid = meas - fitted.error_rad(meas) - truth
    before = component_amplitude_rad(truth, meas - truth, 2, p)
    after = component_amplitude_rad(truth, resid, 2, p)
    assert before == pytest.approx(math.radians(0.5), rel=0.01)
    assert after < 0.05 * before


def test_fit_constant_speed_with_offset_start_keeps_phases_for_multiples():
    # start at 5 turns: the mechanical zero is the first sample's turn, orders that are multiples of p keep their phase
    t = np.arange(20_000) / 10_000.0
    truth = 10 * np.pi + 0.2 + 2 * np.pi * 3 * t
    true_table = HarmonicTable((2,), (0.01,), (1.0,))
    fitted = fit_constant_speed(t, _measured(truth, true_table), (2,))
    assert fitted.phases_rad[0] == pytest.approx(1.0, abs=0.02)


def test_fit_against_truth_any_speed_profile():
    t = np.arange(30_000) / 10_000.0
    truth = 2 * np.pi * (1.0 * t + 0.5 * t ** 2)  # accelerating: a constant-speed fit could not do this
    true_table = HarmonicTable((2,), (math.radians(0.5),), (0.9,))
    meas = _measured(truth, true_table) + 0.003  # a fixed offset is not a harmonic
    fitted = fit_against_truth(np.remainder(truth, 2 * np.pi), np.remainder(meas, 2 * np.pi), (2, 3))
    assert fitted.amplitude_rad(2) == pytest.approx(math.radians(0.5), rel=0.02)
    assert fitted.amplitude_rad(3) < 2e-4


def test_degrees_round_trip_and_normalisation():
    t = HarmonicTable((2,), (-0.01,), (0.0,), 2)
    d = t.to_degrees()
    assert d["harmonic_orders"] == [2] and d["pole_pairs"] == 2
    assert d["harmonic_amplitudes_deg"][0] == pytest.approx(math.degrees(0.01))
    assert abs(d["harmonic_phases_deg"][0]) == pytest.approx(180.0)
    back = HarmonicTable.from_degrees(d["harmonic_orders"], d["harmonic_amplitudes_deg"], d["harmonic_phases_deg"], d["pole_pairs"])
    th = np.linspace(0, 20, 77)
    np.testing.assert_allclose(back.error_rad(th), t.error_rad(th), atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(orders=(0,), amplitudes_rad=(0.1,), phases_rad=(0.0,)), "harmonics.orders"),
        (dict(orders=(2, 2), amplitudes_rad=(0.1, 0.1), phases_rad=(0.0, 0.0)), "without repeats"),
        (dict(orders=(2,), amplitudes_rad=(), phases_rad=(0.0,)), "harmonics.amplitudes_rad"),
        (dict(orders=(2,), amplitudes_rad=(float("nan"),), phases_rad=(0.0,)), "finite"),
        (dict(orders=(2,), amplitudes_rad=(1.0,), phases_rad=(0.0,)), "+-0.5 rad"),
        (dict(orders=(2,), amplitudes_rad=(0.1,), phases_rad=(0.0,), pole_pairs=0), "pole pairs"),
        (dict(orders=(True,), amplitudes_rad=(0.1,), phases_rad=(0.0,)), "harmonics.orders"),
    ],
)
def test_bad_table_is_a_one_line_usage_error(kwargs, words):
    with pytest.raises(UsageError) as e:
        HarmonicTable(**kwargs)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_fit_refuses_too_short_or_too_few_samples():
    t = np.arange(1000) / 10_000.0
    with pytest.raises(UsageError, match="at least one mechanical turn"):
        fit_constant_speed(t, 2 * np.pi * 1.0 * t, (2,))  # a tenth of a turn
    with pytest.raises(UsageError, match="samples"):
        fit_constant_speed(t[:5], t[:5], (2,))
    with pytest.raises(UsageError, match="as many samples"):
        fit_constant_speed(t, t[:-1], (2,))
    with pytest.raises(UsageError, match="finite"):
        fit_constant_speed(t, np.full(t.size, np.nan), (2,))
    with pytest.raises(UsageError, match="whole mechanical turn"):
        fit_against_truth(t, t + 0.01, (2,))
