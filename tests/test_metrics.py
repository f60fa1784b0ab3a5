import math

import numpy as np
import pytest

from hil.core.metrics import Window, compute, settling_time_s, wrap_pi
from hil.errors import UsageError


def test_wrap_range_is_minus_pi_exclusive_to_pi_inclusive():
    w = wrap_pi(np.array([math.pi, -math.pi, 3 * math.pi, 2 * math.pi, 1e4 + 0.1]))
    assert w[0] == pytest.approx(math.pi) and w[1] == pytest.approx(math.pi) and w[2] == pytest.approx(math.pi)
    assert w[3] == pytest.approx(0.0, abs=1e-12)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)


def test_metrics_of_a_known_error_signal():
    fs, n = 1000.0, 4000
    rng = np.random.default_rng(0)
    pos_err = 1e-4 + 1e-5 * rng.standard_normal(n)
    vel_err = -0.5 + 0.1 * rng.standard_normal(n)
    theta = np.linspace(0, 50, n)  # many turns: errors must be wrapped, not the angles
    omega = np.full(n, 3.0)
    m = compute(theta, omega, theta - pos_err, omega - vel_err, fs, Window(start_s=1.0, end_s=3.0))
    w = slice(1000, 3000)
    assert m.samples == 2000
    assert m.pos_avg == pytest.approx(pos_err[w].mean(), rel=1e-9)
    assert m.pos_std == pytest.approx(pos_err[w].std(), rel=1e-6)
    assert m.vel_avg == pytest.approx(vel_err[w].mean(), rel=1e-9)
    assert m.vel_peak == pytest.approx(np.abs(vel_err[w]).max())


def test_settling_time():
    e = np.concatenate([np.ones(10), np.zeros(90)])
    assert settling_time_s(e, 0.5, 100.0) == pytest.approx(0.1)
    assert settling_time_s(np.zeros(5), 0.5, 100.0) == 0.0
    assert math.isnan(settling_time_s(np.ones(5), 0.5, 100.0))


def test_window_outside_the_run_is_refused():
    with pytest.raises(UsageError, match="metrics window"):
        compute(np.zeros(10), np.zeros(10), np.zeros(10), np.zeros(10), 10.0, Window(start_s=5.0))
    with pytest.raises(UsageError, match="end_s"):
        Window(start_s=1.0, end_s=0.5)


def test_velocity_noise_bands_put_a_tone_in_its_band():
    from hil.core.metrics import velocity_noise_bands, velocity_stats

    fs = 10_000.0
    t = np.arange(40_000) / fs
    w = 6.0 + 0.3 * np.sin(2 * np.pi * 50.0 * t)  # 0.3 rad/s at 50 Hz on 6 rad/s
    b = velocity_noise_bands(w, fs)
    # Parseval: the band holding the tone carries its RMS, a / sqrt(2); Welch's Hann window spreads
    # it over a few bins (all inside 10-100 Hz), so 2 % holds; the mean is removed first
    assert b["10-100 Hz"] == pytest.approx(0.3 / np.sqrt(2), rel=0.02)
    assert b["0-10 Hz"] < 0.01 and b["100-1000 Hz"] < 0.01 and b["1000-5000 Hz"] < 0.01
    v = velocity_stats(w, commanded_rad_s=6.5)
    assert v.vel_avg == pytest.approx(6.0, abs=1e-3) and v.vel_avg_minus_commanded == pytest.approx(-0.5, abs=1e-3)
