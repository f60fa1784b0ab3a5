import math

import numpy as np
import pytest
import scipy.signal

from hil.core import analysis
from hil.core.demodulators import Type2Config, Type3Config, demodulate
from hil.core.faults import Detection
from hil.core.loops import discretize, type2_loop, type3_loop
from hil.errors import UsageError

KA, T1, T2 = 46.3e3, 8e-3, 728e-6
W = np.logspace(0, 5, 300)


def resp(num, den):
    return scipy.signal.freqs(num, den, worN=W)[1]


def test_type2_transfer_functions_are_paper_eq6_eq7():
    c = analysis.closed_loop(type2_loop(KA, T1, T2))
    den = [T2, 1, KA * T1, KA]  # eq. 6
    assert np.allclose(analysis.freq_response(c.position, W), resp([KA * T1, KA], den), rtol=1e-10)
    assert np.allclose(analysis.freq_response(c.velocity, W), resp([KA * T1, KA], den), rtol=1e-10)
    assert np.allclose(analysis.freq_response(c.position_error, W), resp([T2, 1, 0, 0], den), rtol=1e-10)  # eq. 7
    assert np.allclose(analysis.freq_response(c.velocity_error, W), resp([T2, 1, 0, 0], den), rtol=1e-10)


def test_type3_transfer_functions_are_paper_eq8_eq9():
    loop = type3_loop(378.0, 1.0)
    q1, q2, q3 = loop.params["q"]
    c = analysis.closed_loop(loop)
    den = [1, q1, q2, q3]
    assert np.allclose(analysis.freq_response(c.position, W), resp([q1, q2, q3], den), rtol=1e-10)  # eq. 8
    assert np.allclose(analysis.freq_response(c.velocity, W), resp([q2, q3], den), rtol=1e-10)
    assert np.allclose(analysis.freq_response(c.position_error, W), resp([1, 0, 0, 0], den), rtol=1e-10)  # eq. 9
    assert np.allclose(analysis.freq_response(c.velocity_error, W), resp([1, q1, 0, 0], den), rtol=1e-10)


@pytest.mark.parametrize("loop", [type2_loop(), type3_loop()], ids=["type2", "type3"])
def test_state_space_forward_path_matches_its_polynomials(loop):
    # The kernel runs (F, G); the analysis uses (num, den): they must be the same system.
    n = loop.order
    num, den = scipy.signal.ss2tf(loop.F, loop.G.reshape(n, 1), np.eye(n)[:1], np.zeros((1, 1)))
    ours = resp(loop.num_theta, loop.den)
    assert np.allclose(resp(num[0], den), ours, rtol=1e-8)


def test_bandwidth_match_601_rad_s():
    bw2 = analysis.bandwidth_rad_s(analysis.closed_loop(type2_loop()).velocity)
    bw3 = analysis.bandwidth_rad_s(analysis.closed_loop(type3_loop(378.0, 1.0)).velocity)
    assert abs(bw2 - 601.0) < 1.0 and abs(bw3 - 601.0) < 1.0
    # the omega0 that matches exactly rounds to the paper's 378
    assert round(analysis.match_omega0(bw2, 1.0)) == 378


def test_discrete_loop_keeps_designed_bandwidth_and_converges():
    # ZOH adds half a sample of delay: +2.0 % (type II) and +1.1 % (type III) at 10 kHz; the excess
    # is O(T), so at 100 kHz it must be ten times smaller.
    for loop in (type2_loop(), type3_loop()):
        bw = analysis.bandwidth_rad_s(analysis.closed_loop(loop).velocity)
        d10 = analysis.discrete_bandwidth_rad_s(discretize(loop, 10e3))
        d100 = analysis.discrete_bandwidth_rad_s(discretize(loop, 100e3))
        assert abs(d10 / bw - 1) < 0.025
        assert abs(d100 / bw - 1) < 0.003


@pytest.mark.parametrize("config", [Type2Config(), Type3Config()], ids=["type2", "type3"])
def test_discrete_analysis_describes_what_the_kernel_runs(config):
    # Drive the compiled loop with a small sinusoidal angle (linear regime) and compare the measured
    # gain and phase of theta_hat with discrete_response at that frequency.
    fs, f = 10e3, 100.0
    dl = discretize(config.tracking_loop(), fs)
    k = np.arange(40000)
    theta = 1e-4 * np.sin(2 * math.pi * f * k / fs)
    th = demodulate(config, np.sin(theta), np.cos(theta), fs, Detection(enabled=False)).theta_rad
    ref = np.exp(1j * 2 * math.pi * f * k / fs)[20000:]
    measured = 2 * np.mean(th[20000:] * np.conj(ref)) / 1e-4 * 1j  # sin = Im -> phasor of the output
    predicted = analysis.discrete_response(dl, [2 * math.pi * f])[0][0]
    assert abs(measured - predicted) < 1e-3 * abs(predicted)


def test_final_values():
    alpha = 10 * math.pi
    for gain in (1.0, 2.5):
        c2 = analysis.closed_loop(type2_loop(), gain)
        c3 = analysis.closed_loop(type3_loop(), gain)
        assert analysis.final_value(c2.position_error, 2, alpha) == pytest.approx(alpha / (gain * KA), rel=1e-12)
        assert analysis.final_value(c3.position_error, 2, alpha) == 0.0
        assert analysis.final_value(c2.position_error, 1, 1.0) == 0.0  # constant speed: no error
        assert analysis.final_value(c2.velocity_error, 1, 1.0) == 0.0  # constant acceleration: no velocity error
        assert math.isinf(analysis.final_value(c2.position_error, 3, 1.0))  # jerk: type II diverges
        assert analysis.final_value(c3.position_error, 3, 1.0) > 0  # type III: finite under jerk


def test_unstable_sample_rate_is_refused_with_its_value():
    with pytest.raises(UsageError, match=r"sample_rate_hz: .* but got 200\.0"):
        discretize(type2_loop(), 200.0, gain=2.5)


def test_bode_data_shape():
    b = analysis.bode(analysis.closed_loop(type3_loop()).velocity, W)
    assert b["mag_db"].shape == W.shape and b["mag_db"][0] == pytest.approx(0.0, abs=1e-3)
    # (q2 s + q3)/(s^3 + ...) has relative degree 2: the phase tends to -180 degrees far above omega0
    assert -181.0 < b["phase_deg"][-1] < -175.0
