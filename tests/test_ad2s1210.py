"""AD2S1210 resolution presets (hil.core.ad2s1210): the loop per mode and the chip's output stage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.core import ad2s1210, analysis
from hil.core import trajectories as tr
from hil.core.demodulators import DemodulatorBank, LoopOptions, Type2Config, Type3Config, build_demodulator
from hil.core.resolver import Resolver, sample
from hil.errors import UsageError
from hil.scenario import loader

FS = 10e3
NOMINAL = LoopOptions(normalization="nominal")


def test_presets_are_the_datasheet_table_29_and_its_lsbs():
    p = ad2s1210.PRESETS
    assert [(b, p[b].t1_s, p[b].t2_s, p[b].ka_per_s2, p[b].tracking_rate_rps) for b in (10, 12, 14, 16)] == [
        (10, 0.4e-3, 42e-6, 39.6e6, 2500.0), (12, 1e-3, 91e-6, 6.5e6, 1000.0), (14, 2e-3, 160e-6, 1.6e6, 250.0),
        (16, 8e-3, 728e-6, 92.7e3, 62.5)]
    assert p[12].position_lsb_rad == 2 * math.pi / 4096
    # the data sheet's 12-bit velocity LSB, 0.488 rps
    assert p[12].velocity_lsb_rad_s / (2 * math.pi) == pytest.approx(0.488, abs=5e-4)
    # 2500 rev/s electrical is the 10-bit mode's tracking rate: 15 708 rad/s
    assert p[10].tracking_rate_rad_s == pytest.approx(15708, abs=0.5)


def test_a_preset_sets_the_loop_at_the_nominal_amplitude():
    for bits, pre in ad2s1210.PRESETS.items():
        for opts in (NOMINAL, LoopOptions()):
            loop = Type2Config(resolution_bits=bits, loop=opts).tracking_loop()
            # the loop gain the detector sees at the nominal 2.5 V is the data sheet's Ka
            assert loop.params["ka_per_s2"] * opts.detector_gain(opts.nominal_amplitude_v) == pytest.approx(pre.ka_per_s2, rel=1e-12)
            assert (loop.params["t1_s"], loop.params["t2_s"]) == (pre.t1_s, pre.t2_s)


@pytest.mark.parametrize("bits", sorted(ad2s1210.PRESETS))
def test_closed_loop_bandwidths_match_the_datasheet_loop(bits):
    """The -3 dB bandwidth of the discrete loop as it runs, against the continuous loop of the
    data sheet's Table 29 parameters (eq. 6): within 5 % at 100 kHz for every mode (the discrete
    loop's sample delay peaks it a little), and at 10 kHz within 10 % for 12 to 16 bits (the
    10-bit loop, 3.7 kHz wide, is within 6 % there too)."""
    continuous = ad2s1210.closed_loop_bandwidth_hz(bits)
    assert continuous == pytest.approx({10: 3692.2, 12: 1541.5, 14: 771.2, 16: 178.7}[bits], abs=0.1)
    for rate, tol in ((100e3, 0.05), (10e3, 0.10)):
        d = build_demodulator(Type2Config(resolution_bits=bits, loop=NOMINAL), rate)
        bw = analysis.discrete_bandwidth_rad_s(d.discrete, "position") / (2 * math.pi)
        assert bw == pytest.approx(continuous, rel=tol), (bits, rate, bw)


def test_position_output_steps_one_lsb_at_a_time():
    pre = ad2s1210.PRESETS[12]
    lsb = pre.position_lsb_rad
    out = ad2s1210.Output(pre)
    theta = np.linspace(-math.pi, math.pi, 100001)[1:]  # a slow ramp across a whole turn, 24 points an LSB
    q, _ = out.apply(theta, np.zeros(theta.size))
    counts = np.rint(q / lsb)
    assert np.array_equal(counts * lsb, q)  # whole LSBs
    steps = np.diff(counts)
    steps = (steps + 2048) % 4096 - 2048  # across the wrap at +-pi
    assert set(np.unique(steps)) == {0.0, 1.0} and int(steps.sum()) == 4096  # from -pi back round to +pi: a whole turn
    behind = np.abs(np.angle(np.exp(1j * (q - theta))))
    assert behind.max() <= lsb + 1e-12  # never more than the hysteresis behind (wrapped: +pi is -pi)


def test_hysteresis_suppresses_a_half_lsb_dither():
    pre = ad2s1210.PRESETS[14]
    lsb = pre.position_lsb_rad
    k = np.arange(5000)
    theta = (1000.5 + 0.25 * np.sin(2 * math.pi * k / 37.0)) * lsb  # 1/2 LSB peak to peak across a code boundary
    assert np.unique(np.rint(theta / lsb)).size == 2  # plain rounding toggles between the two codes
    q, _ = ad2s1210.Output(pre).apply(theta, np.zeros(k.size))
    assert np.unique(q).size == 1
    # one LSB of movement does get through
    q2, _ = ad2s1210.Output(pre).apply(np.array([1000.0, 1000.9, 1001.0, 1002.2]) * lsb, np.zeros(4))
    assert np.array_equal(np.rint(q2 / lsb), [1000, 1000, 1001, 1002])


def test_velocity_is_quantised_and_saturated_at_the_tracking_rate():
    pre = ad2s1210.PRESETS[12]
    v_lsb = pre.velocity_lsb_rad_s
    omega = np.array([0.2 * v_lsb, 0.7 * v_lsb, 123.4, 1e6, -1e6])
    _, w = ad2s1210.Output(pre).apply(np.zeros(omega.size), omega)
    assert w[0] == 0.0 and w[1] == v_lsb and w[2] == pytest.approx(123.4, abs=v_lsb / 2)
    assert w[3] == pytest.approx(pre.tracking_rate_rad_s - v_lsb) and w[4] == pytest.approx(-pre.tracking_rate_rad_s)


def test_a_preset_demodulator_in_blocks_and_in_a_bank_equals_its_own_process():
    s = sample(Resolver(noise_std_v=1e-3, seed=2), tr.SinusoidalSpeed(), 0, 20000, FS)
    cfg = Type2Config(resolution_bits=12, loop=NOMINAL)
    whole = build_demodulator(cfg, FS).process(s.y_s, s.y_c)
    lsb = ad2s1210.PRESETS[12].position_lsb_rad
    assert np.allclose(np.rint(whole.theta_rad / lsb) * lsb, whole.theta_rad, rtol=0, atol=1e-12)
    bank = DemodulatorBank([build_demodulator(cfg, FS), build_demodulator(Type3Config(), FS)])
    assert not bank.one_call  # the output stage runs outside the compiled bank
    parts = [bank.process(a, b)[0][0] for a, b in zip(np.array_split(s.y_s, 7), np.array_split(s.y_c, 7))]
    assert np.array_equal(np.concatenate(parts), whole.theta_rad)


def test_resolution_bits_is_a_scenario_key():
    text = """
[scenario]
name = "preset"
duration_s = 1.0
[trajectory]
kind = "constant_speed"
[demodulators.rdc]
kind = "type2"
resolution_bits = {bits}
normalization = "nominal"
"""
    assert loader.loads(text.format(bits=14)).demodulators["rdc"].preset == ad2s1210.PRESETS[14]
    with pytest.raises(UsageError, match=r"demodulators\.rdc\.resolution_bits"):
        loader.loads(text.format(bits=11))
