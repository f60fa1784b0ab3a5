import math

import numpy as np
import pytest

from hil.core import trajectories as tr
from hil.core.resolver import (
    NOISE_CHUNK,
    Adc,
    Resolver,
    modulated_windings,
    peak_detect,
    sample,
)
from hil.errors import UsageError

FS = 10e3


def test_noise_is_reproducible_whatever_the_blocks():
    r = Resolver(noise_std_v=1e-3, seed=5)
    whole = sample(r, tr.ConstantSpeed(), 0, 3 * NOISE_CHUNK + 17, FS)
    cuts = [0, 1, 100, NOISE_CHUNK - 1, NOISE_CHUNK + 3, 2 * NOISE_CHUNK + 5, 3 * NOISE_CHUNK + 17]
    parts = [sample(r, tr.ConstantSpeed(), a, b - a, FS) for a, b in zip(cuts, cuts[1:])]
    assert np.array_equal(np.concatenate([p.y_s for p in parts]), whole.y_s)
    assert np.array_equal(np.concatenate([p.y_c for p in parts]), whole.y_c)
    other = sample(Resolver(noise_std_v=1e-3, seed=6), tr.ConstantSpeed(), 0, 1000, FS)
    assert not np.array_equal(other.y_s, whole.y_s[:1000])


def test_white_noise_level_and_independence():
    s = sample(Resolver(noise_std_v=1e-3, seed=1), tr.ConstantSpeed(0.0), 0, 200000, FS)
    n_s, n_c = s.y_s - 0.0, s.y_c - 2.5
    assert n_s.std() == pytest.approx(1e-3, rel=0.01)  # 200k samples: STD known to 0.3 %
    assert abs(np.corrcoef(n_s, n_c)[0, 1]) < 0.01
    assert abs(np.corrcoef(n_s[1:], n_s[:-1])[0, 1]) < 0.01  # white


def test_the_errors_the_paper_names():
    theta = np.linspace(0, 2 * math.pi, 50)
    t = np.zeros_like(theta)
    r = Resolver(amplitude_v=2.0, amplitude_imbalance=0.1, offset_sin_v=0.01, offset_cos_v=-0.02, phase_shift_rad=0.05)
    y_s, y_c = r.envelope_at(theta, t)
    assert np.allclose(y_s, 2.0 * np.sin(theta + 0.05) + 0.01)
    assert np.allclose(y_c, 2.2 * np.cos(theta) - 0.02)
    i = Resolver(interference_v=0.1, interference_hz=50.0)
    ts = np.array([0.005])  # a quarter period of 50 Hz: interference at its peak on both channels
    ys, yc = i.envelope_at(np.zeros(1), ts)
    assert ys[0] == pytest.approx(0.1) and yc[0] == pytest.approx(2.5 + 0.1)


def test_adc_quantization_and_clipping():
    adc = Adc(bits=12, full_scale_v=3.0, enabled=True)
    v = np.linspace(-2.9, 2.9, 10001)
    assert np.max(np.abs(adc.to_volts(adc.to_codes(v)) - v)) <= adc.lsb_v / 2 + 1e-15
    assert adc.to_codes(np.array([0.0]))[0] == 2048
    assert list(adc.to_codes(np.array([-5.0, 5.0]))) == [0, 4095]  # the rails
    s = sample(Resolver(amplitude_v=2.5, adc=adc), tr.ConstantSpeed(), 0, 100, FS)
    assert s.code_s.dtype == np.int64 and np.array_equal(adc.to_volts(s.code_s), s.y_s)


def test_peak_sampled_windings_equal_the_envelope_model():
    r = Resolver(amplitude_v=2.5, offset_sin_v=0.01, phase_shift_rad=0.02)
    traj = tr.ConstantAcceleration()
    _, v_s, v_c = modulated_windings(r, traj, 500, excitation_hz=10e3, oversample=40)
    t_peak = (np.arange(500) + 0.25) / 10e3  # peaks of sin(w_e t) a quarter period into each period
    theta, _ = traj.evaluate(t_peak)
    e_s, e_c = r.envelope_at(theta, t_peak)
    assert np.allclose(peak_detect(v_s, 40), e_s, atol=1e-12)
    assert np.allclose(peak_detect(v_c, 40), e_c, atol=1e-12)


def test_carrier_phase_error_shrinks_the_detected_envelope_by_its_cosine():
    r = Resolver(amplitude_v=2.5)
    _, v_s, v_c = modulated_windings(r, tr.ConstantSpeed(1.0), 200, oversample=40, carrier_phase_rad=0.3)
    amp = np.hypot(peak_detect(v_s, 40), peak_detect(v_c, 40))
    assert np.allclose(amp, 2.5 * math.cos(0.3), rtol=1e-12)


@pytest.mark.parametrize("kwargs, key", [
    ({"amplitude_v": 0.0}, "amplitude_v"), ({"noise_std_v": -1.0}, "noise_std_v"),
    ({"amplitude_imbalance": -1.5}, "amplitude_imbalance"), ({"seed": -1}, "seed"),
])
def test_bad_resolver_parameters(kwargs, key):
    with pytest.raises(UsageError, match=key):
        Resolver(**kwargs)
