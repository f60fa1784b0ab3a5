"""hil calibrate: a harmonic table learnt from a constant-speed run without truth, its constant-speed
check, gaps, and the command line (one-line errors, the overrides it prints, the file it writes)."""

import json
import math

import numpy as np
import pytest

from hil.analysis import calibrate
from hil.cli.main import main
from hil.core.harmonics import HarmonicTable, component_amplitude_rad
from hil.errors import UsageError
from hil.recording.model import Run, Stream

FS_HZ = 10_000.0


def synthetic_run(omega_rad_s=2 * math.pi, seconds=3.0, table=HarmonicTable((2,), (math.radians(0.5),), (0.8,)), seed=1,
                  noise_v=9.42e-4, amplitude_v=2.5, theta0_rad=0.3, alpha_rad_s2=0.0, drop=None, imbalance=0.0, offset_v=0.0,
                  quadrature_rad=0.0):
    """A Run whose windings carry theta + e(theta) (p = 1), with white noise, as a recording decodes."""
    rng = np.random.default_rng(seed)
    k = np.arange(int(seconds * FS_HZ), dtype=np.int64)
    if drop is not None:
        k = k[drop(k)]
    t = k / FS_HZ
    theta = theta0_rad + omega_rad_s * t + 0.5 * alpha_rad_s2 * t ** 2
    e = sum(a * np.sin(o * theta + ph) for o, a, ph in zip(table.orders, table.amplitudes_rad, table.phases_rad)) if table.orders else 0.0
    y_s = amplitude_v * np.sin(theta + e + quadrature_rad) + offset_v + rng.normal(0, noise_v, k.size)
    y_c = amplitude_v * (1 + imbalance) * np.cos(theta + e) + offset_v + rng.normal(0, noise_v, k.size)
    truth = Stream(k, np.remainder(theta, 2 * np.pi), omega_rad_s + alpha_rad_s2 * t)
    return Run(FS_HZ, k, y_s, y_c, truth=truth, truth_source="made by the test")


def atan_order2_before_after(run, table):
    """Order-2 amplitude of the arctangent angle's error against truth, without and with the table."""
    th = np.arctan2(run.y_s, run.y_c)
    tru = np.asarray(run.truth.theta_rad)
    err = np.remainder(th - tru + np.pi, 2 * np.pi) - np.pi
    corr = np.remainder(th - table.error_rad(th) - tru + np.pi, 2 * np.pi) - np.pi
    return component_amplitude_rad(tru, err, 2), component_amplitude_rad(tru, corr, 2)


def test_table_from_one_run_removes_the_harmonic_on_another():
    a = synthetic_run(seed=1)
    cal = calibrate.calibrate(a)
    assert cal.method.startswith("constant speed")
    # 60 000 samples of 3.8e-4 rad noise: the amplitude is known to ~3e-6 rad; 1 % of 0.5 degree is 8.7e-5 rad
    assert cal.table.amplitude_rad(2) == pytest.approx(math.radians(0.5), rel=0.01)
    assert max(cal.table.amplitude_rad(k) for k in (1, 3)) < 2e-5
    # the table is the error at the MEASURED angle: e'(m) = e(m - e'(m)) has an order-4 term of
    # k a^2 / 2 = 7.6e-5 rad (hil.core.harmonics), which the fit finds
    a2 = math.radians(0.5)
    assert cal.table.amplitude_rad(4) == pytest.approx(2 * a2 ** 2 / 2, rel=0.1)
    assert cal.speed_rad_s == pytest.approx(2 * math.pi, rel=1e-5)
    b = synthetic_run(omega_rad_s=4 * math.pi, seed=2, theta0_rad=2.0)  # another speed, seed and start
    before, after = atan_order2_before_after(b, cal.table)
    assert before == pytest.approx(math.radians(0.5), rel=0.01)
    assert after < 0.02 * before  # the issue asks for 90 % removed; the arctangent path leaves under 2 %


def test_truth_fit_agrees_and_needs_truth():
    a = synthetic_run(seed=3)
    cal = calibrate.calibrate(a, truth="frames")
    assert cal.method == "against TRUTH frames"
    assert cal.table.amplitude_rad(2) == pytest.approx(math.radians(0.5), rel=0.01)
    a.truth = None
    a.truth_source = "none"
    with pytest.raises(UsageError, match="TRUTH frames"):
        calibrate.calibrate(a, truth="frames")


def test_a_ramp_is_refused_without_truth_and_fitted_with_it():
    ramp = synthetic_run(alpha_rad_s2=2.0, seconds=3.0)  # 2*pi -> 12.3 rad/s: nowhere near constant
    with pytest.raises(UsageError) as e:
        calibrate.calibrate(ramp)
    msg = str(e.value)
    assert "expected a run at constant speed" in msg and "\n" not in msg
    cal = calibrate.calibrate(ramp, truth="frames")  # truth named: any speed profile will do
    assert cal.table.amplitude_rad(2) == pytest.approx(math.radians(0.5), rel=0.02)


def test_gaps_are_crossed_at_the_mean_speed():
    # 50 ms holes every 0.5 s (5 % of the samples, gaps longer than half a turn at 3 rev/s)
    run = synthetic_run(omega_rad_s=6 * math.pi, drop=lambda k: (k % 5000) >= 500)
    assert not run.contiguous()
    cal = calibrate.calibrate(run)
    assert cal.table.amplitude_rad(2) == pytest.approx(math.radians(0.5), rel=0.01)
    assert cal.speed_rad_s == pytest.approx(6 * math.pi, rel=1e-5)


def test_envelope_errors_are_corrected_ahead_of_the_fit_when_the_scenario_asks():
    from hil.core.correction import Correction

    run = synthetic_run(seconds=4.0, imbalance=0.02, offset_v=0.02, quadrature_rad=math.radians(1.0))
    raw = calibrate.calibrate(run)
    # imbalance and quadrature are electrical order 2 as well (0.57 and 0.5 degree): learnt as harmonics
    assert abs(raw.table.amplitude_rad(2) - math.radians(0.5)) > math.radians(0.2)
    assert raw.precorrection == "none"
    cal = calibrate.calibrate(run, correction=Correction(online=True))
    assert cal.precorrection == "online offset/gain/quadrature"
    # fitted after the online stage's first turn (1 s at 1 rev/s) and 5 time constants of 0.1 s
    assert cal.start_s == pytest.approx(1.5, abs=0.05) and any("settled" in w for w in cal.warnings)
    assert cal.table.amplitude_rad(2) == pytest.approx(math.radians(0.5), rel=0.03)
    assert cal.table.amplitude_rad(1) < math.radians(0.01)  # the offsets (order 1) are gone too
    with pytest.raises(UsageError, match="online correction to complete a fit"):
        calibrate.calibrate(synthetic_run(seconds=0.9, omega_rad_s=2 * math.pi), correction=Correction(online=True))


def test_window_and_orders_are_checked():
    run = synthetic_run(seconds=1.0)
    with pytest.raises(UsageError, match="--end-s"):
        calibrate.calibrate(run, start_s=0.5, end_s=0.2)
    with pytest.raises(UsageError, match="at least 100 samples"):
        calibrate.calibrate(run, start_s=0.995)
    with pytest.raises(UsageError, match="--start-s: expected a time inside the recording"):
        calibrate.calibrate(run, start_s=5.0)
    with pytest.raises(UsageError, match="at least one mechanical turn"):
        calibrate.calibrate(run, end_s=0.5)  # half a turn at 1 rev/s
    with pytest.raises(UsageError, match="--orders"):
        calibrate.parse_orders("1,x")
    assert calibrate.parse_orders("2,4") == (2, 4)


def test_overrides_are_scenario_keys_and_round_trip():
    t = HarmonicTable((2, 3), (math.radians(0.5), -math.radians(0.1)), (0.8, 0.1))
    ov = calibrate.overrides(t)
    assert [o.split("=")[0] for o in ov] == ["correction.harmonic_orders", "correction.harmonic_amplitudes_deg",
                                             "correction.harmonic_phases_deg", "correction.pole_pairs"]
    assert all(" " not in o for o in ov)  # each one shell word
    import tomllib
    vals = {o.split("=", 1)[0].split(".")[1]: tomllib.loads("v = " + o.split("=", 1)[1])["v"] for o in ov}
    back = HarmonicTable.from_degrees(vals["harmonic_orders"], vals["harmonic_amplitudes_deg"], vals["harmonic_phases_deg"],
                                      vals["pole_pairs"])
    th = np.linspace(0, 7, 50)
    np.testing.assert_allclose(back.error_rad(th), t.error_rad(th), atol=1e-10)  # 9 significant digits of degrees


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 2 s in-process bench recording (bench-default: 2 pi rad/s through the 12-bit ADC)."""
    from hil.live import bench

    out = bench.run(bench.BenchOptions(overrides=["scenario.duration_s=2.0"], bus=None, out_dir=tmp_path_factory.mktemp("cal")))
    return out["recording"]


def test_cli_on_a_recording(recording, tmp_path, capsys):
    out_json = tmp_path / "table.json"
    assert main(["calibrate", recording, "--json", "-o", str(out_json)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["method"] == "constant speed, no truth" and d["samples"] == 20_000
    # no harmonic in this resolver: what the fit finds is the ADC's and the noise's (under 0.005 degree)
    assert max(d["table"]["harmonic_amplitudes_deg"]) < 0.005
    assert d["speed_rad_s"] == pytest.approx(2 * math.pi, rel=1e-4)
    assert json.loads(out_json.read_text())["table"] == d["table"]
    toml_out = tmp_path / "table.toml"
    assert main(["calibrate", recording, "--orders", "2", "--truth", "frames", "-o", str(toml_out)]) == 0
    text = capsys.readouterr().out
    assert "against TRUTH frames" in text and "--set correction.harmonic_orders=[2]" in text
    import tomllib
    frag = tomllib.loads(toml_out.read_text())
    assert frag["correction"]["harmonic_orders"] == [2] and frag["correction"]["pole_pairs"] == 1


def test_cli_errors_are_one_line(recording, tmp_path, capsys):
    assert main(["calibrate", str(tmp_path / "missing.mcap")]) == 2
    assert main(["calibrate", recording, "--orders", "0"]) == 2
    assert main(["calibrate", recording, "--end-s", "0.3"]) == 2  # 0.3 turns: too short for a harmonic fit
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)


HARMONIC = ["resolver.harmonic_orders=[2]", "resolver.harmonic_amplitudes_deg=[0.5]", "resolver.harmonic_phases_deg=[30.0]"]


@pytest.fixture(scope="module")
def harmonic_recordings(tmp_path_factory):
    """Two in-process bench recordings of a resolver with a 0.5 degree second spatial harmonic: the
    first to calibrate on (seed 1, 3 pi rad/s), the second to correct (seed 2, 5 pi rad/s, another
    start angle); 1.2 s each (1.8 and 3 turns) through the 12-bit ADC, with TRUTH frames."""
    from hil.live import bench

    d = tmp_path_factory.mktemp("harm")
    common = ["scenario.duration_s=1.2", *HARMONIC]
    a = bench.run(bench.BenchOptions(overrides=common + ["resolver.seed=1", f"trajectory.omega_rad_s={3 * math.pi!r}"], bus=None,
                                     out_dir=d / "a"))
    b = bench.run(bench.BenchOptions(overrides=common + ["resolver.seed=2", f"trajectory.omega_rad_s={5 * math.pi!r}",
                                                         "trajectory.theta0_rad=0.7"], bus=None, out_dir=d / "b"))
    return a["recording"], b["recording"]


def test_table_from_one_recording_removes_90_percent_of_the_harmonic_on_another(harmonic_recordings, tmp_path, capsys):
    from hil.analysis import replay
    from hil.core.metrics import wrap_pi
    from hil.recording import reader

    first, second = harmonic_recordings
    table = tmp_path / "table.json"
    assert main(["calibrate", first, "-o", str(table)]) == 0  # no truth
    capsys.readouterr()
    cal = json.loads(table.read_text())
    assert cal["method"] == "constant speed, no truth"
    assert cal["table"]["harmonic_amplitudes_deg"][1] == pytest.approx(0.5, rel=0.02)  # order 2; the ADC's LSB is 0.034 degree
    rec, run = reader.load(second)
    assert run.truth is not None  # the second recording's TRUTH frames score the correction
    off = replay.offline(rec, run).run
    on = replay.offline(rec, run, cal["overrides"]).run
    k0 = 3000  # from 0.3 s: the loops' start-up transient (0.1 s) is over
    truth = np.asarray(run.truth.theta_rad)[k0:]
    removed = {}
    for name in ("type2", "type3", "atan"):
        e_off = wrap_pi(truth - np.asarray(off.estimates[name].theta_rad)[k0:])
        e_on = wrap_pi(truth - np.asarray(on.estimates[name].theta_rad)[k0:])
        before, after = component_amplitude_rad(truth, e_off, 2), component_amplitude_rad(truth, e_on, 2)
        assert before == pytest.approx(math.radians(0.5), rel=0.05), name  # the loops pass 7.5 Hz unchanged to 5 %
        removed[name] = 1 - after / before
    assert all(r >= 0.9 for r in removed.values()), removed


def test_pole_pairs_orders_that_are_multiples_apply_anywhere_the_others_from_the_same_sector():
    """p = 2, 0.3 degree at mechanical order 1 (eccentricity) and 0.5 at order 2: calibrated without
    truth on one run, applied to runs starting in the same electrical turn and in the other
    mechanical half (theta0 = pi + 0.5). Order 2 is a multiple of p and removed in both; order 1
    is removed in the first and doubled in the second: the mechanical angle's sector is not in an
    electrical angle (hil.core.harmonics)."""
    from hil import offline, scenario
    from hil.core.metrics import wrap_pi
    from hil.recording import model

    h = ["resolver.pole_pairs=2", "resolver.harmonic_orders=[1,2]", "resolver.harmonic_amplitudes_deg=[0.3,0.5]",
         "resolver.harmonic_phases_deg=[20.0,30.0]", "scenario.duration_s=6.0", "metrics.start_s=1.0"]
    first = offline.run(scenario.load("errors-base", h + ["resolver.seed=5", "trajectory.omega_rad_s=8.0"]))
    cal = calibrate.calibrate(model.from_offline(first), pole_pairs=2)
    assert cal.table.pole_pairs == 2
    assert cal.table.amplitude_rad(1) == pytest.approx(math.radians(0.3), rel=0.01)
    assert cal.table.amplitude_rad(2) == pytest.approx(math.radians(0.5), rel=0.01)
    left = {}
    for theta0 in (0.5, math.pi + 0.5):
        ov = h + ["resolver.seed=6", f"trajectory.omega_rad_s={4 * math.pi!r}", f"trajectory.theta0_rad={theta0!r}"]
        off = offline.run(scenario.load("errors-base", ov))
        on = offline.run(scenario.load("errors-base", ov + calibrate.overrides(cal.table)))
        tr = off.samples.theta_rad[10_000:]  # from 1 s: 10 whole mechanical turns
        e_off = wrap_pi(tr - off.estimates["type3"].theta_rad[10_000:])
        e_on = wrap_pi(tr - on.estimates["type3"].theta_rad[10_000:])
        left[theta0] = [component_amplitude_rad(tr, e_on, k, 2) / component_amplitude_rad(tr, e_off, k, 2) for k in (1, 2)]
    assert left[0.5][0] < 0.01 and left[0.5][1] < 0.01
    assert left[math.pi + 0.5][1] < 0.01
    assert left[math.pi + 0.5][0] == pytest.approx(2.0, rel=0.02)  # sin(x + pi) = -sin(x): the correction adds it
