import dataclasses
import math

import numpy as np
import pytest

from hil import offline, scenario
from hil.core import trajectories as tr
from hil.core.demodulators import (
    AtanConfig,
    LoopOptions,
    Type2Config,
    Type3Config,
    build_demodulator,
    demodulate,
)
from hil.core.faults import FLAGS, Detection
from hil.core.metrics import errors
from hil.core.resolver import Resolver, sample
from tests.conftest import FS_HZ, clean_samples, mean_pos_error

KA = 46.3e3
CONFIGS = [Type2Config(), Type3Config(), AtanConfig(), Type3Config(prototype="butterworth"), Type3Config(prototype="bessel", order=4)]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c.kind}-{getattr(c, 'prototype', '')}")
def test_streaming_in_any_blocks_is_bit_identical_to_batch(config):
    s = sample(Resolver(noise_std_v=1e-3, seed=7), tr.SinusoidalSpeed(), 0, 30000, FS_HZ)
    whole = demodulate(config, s.y_s, s.y_c, FS_HZ)
    d = build_demodulator(config, FS_HZ)
    rng = np.random.default_rng(1)
    cuts = np.sort(rng.choice(np.arange(1, s.y_s.size), 200, replace=False))
    parts = [d.process(a, b) for a, b in zip(np.split(s.y_s, cuts), np.split(s.y_c, cuts))]
    assert np.array_equal(np.concatenate([p.theta_rad for p in parts]), whole.theta_rad)
    assert np.array_equal(np.concatenate([p.omega_rad_s for p in parts]), whole.omega_rad_s)


@pytest.mark.parametrize("config", [Type2Config(), Type3Config()], ids=["type2", "type3"])
def test_constant_speed_noise_free_mean_position_error_below_1e_6(config):
    s = clean_samples(tr.ConstantSpeed(2 * math.pi), seconds=2.0)
    pos, vel = mean_pos_error(s, demodulate(config, s.y_s, s.y_c, FS_HZ), k0=5000)
    assert abs(pos) < 1e-6 and abs(vel) < 1e-6


def test_case2_type2_mean_equals_final_value_and_type3_is_below_1e_6():
    # Shipped case 2 scenario (with its noise): type II mean position error = alpha/(A ka) within 3 %
    # (the noise mean over 1.5 s is about 1 % of it); type III < 1e-6 rad.
    scn = scenario.load("paper-case2")
    r = offline.run(scn)
    alpha, amp = scn.trajectory.alpha_rad_s2, scn.resolver.amplitude_v
    predicted = alpha / (amp * KA)
    assert r.metrics["type2"].pos_avg == pytest.approx(predicted, rel=0.03)
    assert abs(r.metrics["type3"].pos_avg) < 1e-6
    # Noise-free the match is to round-off of the discrete loop (which keeps its type exactly).
    clean = offline.run(dataclasses.replace(scn, resolver=dataclasses.replace(scn.resolver, noise_std_v=0.0)))
    assert clean.metrics["type2"].pos_avg == pytest.approx(predicted, rel=1e-3)
    assert abs(clean.metrics["type3"].pos_avg) < 1e-9


@pytest.mark.parametrize("normalization, expected_gain", [("none", 2.5), ("nominal", 1.0), ("instantaneous", 1.0)])
def test_how_the_amplitude_enters_the_loop_gain(normalization, expected_gain):
    # Type II steady error under acceleration is alpha/(gain ka): it reads the loop gain directly.
    alpha = 10 * math.pi
    s = clean_samples(tr.ConstantAcceleration(alpha), seconds=1.0, amplitude_v=2.5)
    cfg = Type2Config(loop=LoopOptions(normalization=normalization, nominal_amplitude_v=2.5))
    pos, _ = mean_pos_error(s, demodulate(cfg, s.y_s, s.y_c, FS_HZ), k0=5000)
    assert pos == pytest.approx(alpha / (expected_gain * KA), rel=1e-3)


def test_instantaneous_normalization_is_independent_of_amplitude():
    cfg = Type3Config(loop=LoopOptions(normalization="instantaneous"))
    out = []
    for amp in (1.0, 2.5):  # both above the default loss-of-signal threshold (0.75 V)
        s = sample(Resolver(amplitude_v=amp), tr.SinusoidalSpeed(), 0, 10000, FS_HZ)
        out.append(demodulate(cfg, s.y_s, s.y_c, FS_HZ).omega_rad_s)
    assert np.allclose(out[0], out[1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("kind", [Type2Config, Type3Config])
def test_atan2_start_avoids_the_180_degree_false_lock(kind):
    # Rotor at rest at 180 degrees, noise-free. Started at 0 rad, the detector output is
    # A sin(pi) ~ 1e-16: the loop sits on the unstable equilibrium (false lock) until round-off grows
    # out of it, about ln(pi / 1e-16) / (loop bandwidth) = 30-50 ms here. Started from atan2 of the
    # first sample, there is nothing to escape from.
    s = clean_samples(tr.ConstantSpeed(0.0, theta0_rad=math.pi), seconds=0.5)
    off = Detection(enabled=False)  # without the false-lock detector, to show the phenomenon
    cold = demodulate(kind(loop=LoopOptions(init="zero")), s.y_s, s.y_c, FS_HZ, off)
    warm = demodulate(kind(loop=LoopOptions(init="atan2")), s.y_s, s.y_c, FS_HZ, off)
    pe_cold, _ = errors(s.theta_rad, s.omega_rad_s, cold.theta_rad, cold.omega_rad_s)
    pe_warm, _ = errors(s.theta_rad, s.omega_rad_s, warm.theta_rad, warm.omega_rad_s)
    assert np.all(np.abs(pe_cold[:200]) > 3.1)  # stuck half a turn away for at least 20 ms
    assert np.flatnonzero(np.abs(pe_cold) > 0.01).max() > 400  # and not locked before 40 ms
    assert np.max(np.abs(pe_warm)) < 1e-12


@pytest.mark.parametrize("kind", [Type2Config, Type3Config])
def test_false_lock_detector_breaks_a_cold_start_at_180_degrees(kind):
    s = clean_samples(tr.ConstantSpeed(0.0, theta0_rad=math.pi), seconds=0.1)
    det = Detection()
    e = demodulate(kind(loop=LoopOptions(init="zero")), s.y_s, s.y_c, FS_HZ, det)
    pe, _ = errors(s.theta_rad, s.omega_rad_s, e.theta_rad, e.omega_rad_s)
    n = det.false_lock_samples
    # flagged on the n-th sample in a row near 180 degrees, re-initialised from atan2 there
    assert e.flags[n - 1] & FLAGS["FALSE_LOCK"] and e.flags[n - 1] & FLAGS["REACQUIRED"]
    assert not np.any(e.flags[: n - 1] & FLAGS["FALSE_LOCK"])
    assert np.max(np.abs(pe[n:])) < 1e-12


@pytest.mark.parametrize("kind", [Type2Config, Type3Config])
def test_179_degree_step_is_reacquired(kind):
    s = clean_samples(tr.PositionStep(math.radians(179.0), t_step_s=0.1), seconds=0.6)
    e = demodulate(kind(), s.y_s, s.y_c, FS_HZ, Detection(enabled=False))  # the loop alone
    pe, ve = errors(s.theta_rad, s.omega_rad_s, e.theta_rad, e.omega_rad_s)
    assert abs(pe[1001]) > 3.0  # just after the step the error is the step
    assert np.max(np.abs(pe[5000:])) < 1e-4 and np.max(np.abs(ve[5000:])) < 1e-2


def test_atan_method_position_is_exact_and_velocity_settles():
    s = clean_samples(tr.ConstantSpeed(2 * math.pi), seconds=0.5)
    e = demodulate(AtanConfig(), s.y_s, s.y_c, FS_HZ)
    pe, ve = errors(s.theta_rad, s.omega_rad_s, e.theta_rad, e.omega_rad_s)
    assert np.max(np.abs(pe)) < 1e-12  # unfiltered atan2: exact without noise
    assert np.max(np.abs(ve[1000:])) < 1e-6  # the low-pass has settled on 2 pi


def test_estimates_are_wrapped():
    s = clean_samples(tr.ConstantSpeed(50.0), seconds=0.5)
    for cfg in (Type2Config(), Type3Config(), AtanConfig()):
        th = demodulate(cfg, s.y_s, s.y_c, FS_HZ).theta_rad
        assert th.max() <= math.pi and th.min() > -math.pi
