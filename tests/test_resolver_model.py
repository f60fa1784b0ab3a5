"""The resolver's own errors (hil.core.resolver, docs/resolver-model.md), each against its closed
form: pole pairs, spatial harmonics and eccentricity, the carrier's phase lag and an ADC sample
instant off the excitation peak. No noise and the ADC off unless a test says otherwise, so the
closed forms hold to float64 rounding (1e-12 rad / V: a few hundred ulps of angles up to ~100 rad)."""

import dataclasses
import math

import numpy as np
import pytest

from hil import offline
from hil.core import trajectories as tr
from hil.core.resolver import Adc, Resolver, modulated_windings, peak_detect, sample
from hil.errors import UsageError
from hil.scenario.loader import loads

FS = 10e3
EXACT = 1e-12


def _wrap(x):
    return np.mod(np.asarray(x) + math.pi, 2 * math.pi) - math.pi


def test_defaults_are_the_paper_envelope_bit_for_bit():
    """Every new field at its default: the same arrays as eq. 2-3 computed directly (==, not
    allclose: the Table 2 numbers must not move)."""
    r = Resolver(amplitude_imbalance=0.01, offset_sin_v=0.003, phase_shift_rad=0.002)
    traj = tr.ConstantAcceleration()
    s = sample(r, traj, 0, 5000, FS)
    theta, omega = traj.evaluate(np.arange(5000) / FS)
    assert np.array_equal(s.theta_rad, theta) and np.array_equal(s.omega_rad_s, omega)
    assert np.array_equal(s.y_s, 2.5 * np.sin(theta + 0.002) + 0.003)
    assert np.array_equal(s.y_c, 2.5 * (1.0 + 0.01) * np.cos(theta) + 0.0)


@pytest.mark.parametrize("p", [1, 2, 4, 7])
def test_pole_pairs_multiply_angle_and_speed(p):
    traj = tr.ConstantAcceleration(alpha_rad_s2=30.0, omega0_rad_s=2.0)
    s = sample(Resolver(pole_pairs=p), traj, 0, 4000, FS)
    theta_m, omega_m = traj.evaluate(np.arange(4000) / FS)
    assert np.allclose(s.theta_rad, p * theta_m, rtol=0, atol=EXACT)
    assert np.allclose(s.omega_rad_s, p * omega_m, rtol=0, atol=EXACT)
    # the windings carry the electrical angle: atan2 of the envelope is p theta_m
    assert np.max(np.abs(_wrap(np.arctan2(s.y_s, s.y_c) - p * theta_m))) < EXACT


@pytest.mark.parametrize("p", [1, 3])
def test_second_spatial_harmonic_is_a_sin_2theta_m_error(p):
    """0.5 deg of order 2 at phase 30 deg: atan2 of the envelope minus the electrical truth is
    0.5 deg sin(2 theta_m + 30 deg) (orders are of the mechanical angle)."""
    traj = tr.ConstantSpeed(omega_rad_s=2 * math.pi * 3.0)
    r = Resolver(pole_pairs=p, harmonic_orders=(2,), harmonic_amplitudes_deg=(0.5,), harmonic_phases_deg=(30.0,))
    s = sample(r, traj, 0, 10000, FS)
    theta_m, _ = traj.evaluate(np.arange(10000) / FS)
    err = _wrap(np.arctan2(s.y_s, s.y_c) - s.theta_rad)
    expected = math.radians(0.5) * np.sin(2 * theta_m + math.radians(30.0))
    assert np.max(np.abs(err - expected)) < EXACT
    assert np.max(np.abs(err)) == pytest.approx(math.radians(0.5), rel=1e-4)  # 10 000 samples over 3 revolutions reach the peak


def test_harmonics_and_eccentricity_add_as_a_fourier_series():
    traj = tr.ConstantSpeed(omega_rad_s=5.0)
    r = Resolver(pole_pairs=2, harmonic_orders=(2, 4), harmonic_amplitudes_deg=(0.3, -0.1), harmonic_phases_deg=(0.0, 90.0),
                 eccentricity_deg=0.2, eccentricity_phase_deg=-45.0)
    s = sample(r, traj, 0, 8000, FS)
    th = traj.evaluate(np.arange(8000) / FS)[0]
    d = math.radians
    expected = d(0.3) * np.sin(2 * th) + d(-0.1) * np.sin(4 * th + d(90)) + d(0.2) * np.sin(th + d(-45))
    assert np.max(np.abs(_wrap(np.arctan2(s.y_s, s.y_c) - 2 * th) - expected)) < EXACT
    assert np.max(np.abs(r.spatial_error_rad(th) - expected)) < EXACT


@pytest.mark.parametrize("delta, phi, dphi", [(20.0, 0.0, 0.0), (0.0, 8.0, 0.0), (20.0, 5.0, 3.0), (-30.0, 10.0, -2.0)])
def test_off_peak_sampling_scales_each_envelope_by_cos_delta_minus_phi(delta, phi, dphi):
    traj = tr.ConstantSpeed(omega_rad_s=0.0, theta0_rad=0.7)  # still rotor: only the carrier's cosine
    r = Resolver(amplitude_v=2.0, sample_instant_deg=delta, excitation_phase_deg=phi, excitation_phase_diff_deg=dphi)
    s = sample(r, traj, 0, 10, FS)
    g_s, g_c = math.cos(math.radians(delta - phi)), math.cos(math.radians(delta - phi - dphi))
    assert np.allclose(s.y_s, 2.0 * g_s * math.sin(0.7), rtol=0, atol=EXACT)
    assert np.allclose(s.y_c, 2.0 * g_c * math.cos(0.7), rtol=0, atol=EXACT)
    assert r.carrier_gains() == (pytest.approx(g_s, abs=1e-15), pytest.approx(g_c, abs=1e-15))


def test_a_late_sample_sees_the_rotor_where_it_is_then():
    """20 deg of carrier after the peak at 10 kHz is 5.56 us later: at 2500 rev/s the windings'
    angle leads the truth at t_k by omega dt; the truth stays the nominal t_k's."""
    w = 2 * math.pi * 2500.0
    traj = tr.ConstantSpeed(omega_rad_s=w)
    s = sample(Resolver(sample_instant_deg=20.0), traj, 0, 1000, FS)
    lead = _wrap(np.arctan2(s.y_s, s.y_c) - s.theta_rad)
    assert np.allclose(lead, w * 20.0 / 360.0 / FS, rtol=0, atol=1e-9)  # angles up to 1e3 rad: 1e-9 covers their rounding
    assert np.array_equal(s.theta_rad, traj.evaluate(np.arange(1000) / FS)[0])


def test_the_modulated_windings_sampled_off_peak_equal_the_envelope_model():
    """The full path of eq. 1 (carriers lagging by phi, phi + dphi; the sample-and-hold 20 deg after
    the excitation peak) against the envelope model at the same instants."""
    r = Resolver(amplitude_v=2.5, offset_sin_v=0.01, pole_pairs=2, harmonic_orders=(2,), harmonic_amplitudes_deg=(0.5,),
                 harmonic_phases_deg=(0.0,), excitation_phase_deg=5.0, excitation_phase_diff_deg=2.5, sample_instant_deg=20.0)
    traj = tr.ConstantAcceleration()
    over = 72  # 5 deg of carrier a point: 20 deg is on the grid
    _, v_s, v_c = modulated_windings(r, traj, 400, excitation_hz=FS, oversample=over)
    t_k = (np.arange(400) + 0.25 + 20.0 / 360.0) / FS
    theta_m, _ = traj.evaluate(t_k)
    g_s, g_c = r.carrier_gains()
    clean = dataclasses.replace(r, excitation_phase_deg=0.0, excitation_phase_diff_deg=0.0, sample_instant_deg=0.0)
    e_s, e_c = clean.envelope_at(theta_m, t_k)
    # offsets are modulated with the envelope on this path (they scale with the carrier too)
    assert np.allclose(peak_detect(v_s, over, 20.0), g_s * e_s, rtol=0, atol=EXACT)
    assert np.allclose(peak_detect(v_c, over, 20.0), g_c * e_c, rtol=0, atol=EXACT)
    with pytest.raises(UsageError, match="sample_instant_deg"):
        peak_detect(v_s, over, 7.0)  # not on a 5 deg grid


def test_offline_run_with_pole_pairs_scores_against_the_electrical_truth():
    text = """
[scenario]
name = "pp"
sample_rate_hz = 10000.0
duration_s = 0.3
[trajectory]
kind = "constant_speed"
omega_rad_s = 100.0
[resolver]
pole_pairs = 4
harmonic_orders = [2]
harmonic_amplitudes_deg = [0.5]
harmonic_phases_deg = [0.0]
[demodulators.type3]
kind = "type3"
[metrics]
start_s = 0.1
"""
    scn = loads(text)
    assert scn.resolver.pole_pairs == 4 and scn.resolver.harmonic_orders == (2,)
    assert isinstance(scn.resolver.harmonic_orders[0], int)  # TOML arrays arrive as floats: kept as the integer order
    res = offline.run(scn)
    assert np.allclose(res.samples.omega_rad_s, 400.0, rtol=0, atol=EXACT)
    err = _wrap(res.estimates["type3"].theta_rad - res.samples.theta_rad)[1000:]
    # the loop follows a 0.5 deg error at 2 x 100 rad/s = 31.8 Hz (inside its bandwidth): its error
    # is the harmonic itself, within 20 % (the loop's gain and phase at 31.8 Hz)
    assert 0.8 * math.radians(0.5) < np.max(np.abs(err)) < 1.2 * math.radians(0.5)


@pytest.mark.parametrize("kwargs, name", [
    ({"pole_pairs": 0}, "pole_pairs"), ({"pole_pairs": 65}, "pole_pairs"), ({"pole_pairs": 2.0}, "pole_pairs"),
    ({"pole_pairs": True}, "pole_pairs"),
    ({"harmonic_orders": (0,), "harmonic_amplitudes_deg": (0.1,), "harmonic_phases_deg": (0.0,)}, "harmonic_orders"),
    ({"harmonic_orders": (65,), "harmonic_amplitudes_deg": (0.1,), "harmonic_phases_deg": (0.0,)}, "harmonic_orders"),
    ({"harmonic_orders": (2.5,), "harmonic_amplitudes_deg": (0.1,), "harmonic_phases_deg": (0.0,)}, "harmonic_orders"),
    ({"harmonic_orders": (2, 2), "harmonic_amplitudes_deg": (0.1, 0.1), "harmonic_phases_deg": (0.0, 0.0)}, "harmonic_orders"),
    ({"harmonic_orders": (2,), "harmonic_amplitudes_deg": (), "harmonic_phases_deg": (0.0,)}, "harmonic_amplitudes_deg"),
    ({"harmonic_orders": (2,), "harmonic_amplitudes_deg": (45.0,), "harmonic_phases_deg": (0.0,)}, "harmonic_amplitudes_deg"),
    ({"harmonic_orders": (2,), "harmonic_amplitudes_deg": (math.nan,), "harmonic_phases_deg": (0.0,)}, "harmonic_amplitudes_deg"),
    ({"harmonic_orders": (2,), "harmonic_amplitudes_deg": (0.1,), "harmonic_phases_deg": (math.inf,)}, "harmonic_phases_deg"),
    ({"eccentricity_deg": -50.0}, "eccentricity_deg"), ({"eccentricity_phase_deg": math.nan}, "eccentricity_phase_deg"),
    ({"sample_instant_deg": 181.0}, "sample_instant_deg"), ({"excitation_phase_deg": math.inf}, "excitation_phase_deg"),
    ({"excitation_phase_diff_deg": -200.0}, "excitation_phase_diff_deg"),
])
def test_bad_fields_are_one_line_usage_errors_naming_the_value(kwargs, name):
    with pytest.raises(UsageError) as e:
        Resolver(**kwargs)
    msg = str(e.value)
    assert msg.startswith(name) and "expected" in msg and "but got" in msg and "\n" not in msg


def test_bad_fields_from_a_scenario_file_are_usage_errors():
    base = ('[scenario]\nname = "x"\nsample_rate_hz = 10000.0\nduration_s = 0.1\n[trajectory]\nkind = "constant_speed"\n'
            '[demodulators.atan]\nkind = "atan"\n[metrics]\nstart_s = 0.0\n')
    with pytest.raises(UsageError, match="harmonic_orders"):
        loads(base + "[resolver]\nharmonic_orders = [1.5]\nharmonic_amplitudes_deg = [0.1]\nharmonic_phases_deg = [0.0]\n")
    with pytest.raises(UsageError, match="pole_pairs"):
        loads(base + "[resolver]\npole_pairs = 2.5\n")


def test_adc_codes_follow_the_new_errors_too():
    adc = Adc(enabled=True)
    r = Resolver(pole_pairs=3, sample_instant_deg=20.0, adc=adc)
    s = sample(r, tr.ConstantSpeed(50.0), 0, 500, FS)
    ref = sample(dataclasses.replace(r, adc=Adc()), tr.ConstantSpeed(50.0), 0, 500, FS)
    assert np.array_equal(s.code_s, adc.to_codes(ref.y_s)) and np.array_equal(s.code_c, adc.to_codes(ref.y_c))
