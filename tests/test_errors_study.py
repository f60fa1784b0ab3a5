"""The resolver-error study: the issue's cases meet their criteria, the sweep's rows are the offline
runs' metrics, a missing correction makes a row say so (no number), the highest-speed search finds
the arctangent method's Nyquist limit, and the command writes its table, JSON and figures."""

import json
import math

import matplotlib.image
import numpy as np
import pytest

from hil import offline, scenario
from hil.analysis import errors_study as es
from hil.cli.main import main


def test_online_correction_reduces_the_peak_tenfold_and_converges():
    c = es.case_online()
    assert c["available"], c.get("reason")
    assert set(c["demodulators"]) == {"type2", "type3", "atan"}
    for name, d in c["demodulators"].items():
        assert d["peak_ratio"] >= 10, (name, d)
        # the fit needs one whole turn (1 s at 2 pi rad/s) and then filters at 0.1 s: converged
        # before the metric window opens at 2 s, and not before the first turn is complete
        assert 0.9 <= d["convergence_s"] < c["window_start_s"], (name, d["convergence_s"])
    assert c["passed"] is True


def test_calibrated_table_removes_90_percent_of_the_harmonic_on_another_run():
    c = es.case_harmonic()
    assert c["available"] and c["corrected"], c.get("reason")
    assert c["table"]["harmonic_amplitudes_deg"][1] == pytest.approx(0.5, rel=0.01)  # learnt without truth
    for name, d in c["demodulators"].items():
        assert d["off_order2_rad"] == pytest.approx(math.radians(0.5), rel=0.05), name
        assert d["removed"] >= 0.9, (name, d)
    assert c["passed"] is True


def test_sample_instant_rows_carry_the_lead_the_late_instant_makes():
    c = es.case_sample_instant(20.0, es.TOP_SPEED_RAD_S)
    assert c["available"]
    # 2500 rev/s sampled 20 deg of carrier late at 10 kHz: the rotor has turned 15708 * 5.56 us = 0.0873 rad
    assert c["lead_rad"] == pytest.approx(es.TOP_SPEED_RAD_S * 20 / 360 / 1e4)
    for name, d in c["demodulators"].items():
        assert d["off"]["pos_mean_rad"] == pytest.approx(-c["lead_rad"], rel=0.01), name  # truth minus a leading estimate
        assert abs(d["at_peak"]["pos_mean_rad"]) < 1e-4, name
        # the gain alone leaves the lead; with the lead taken out the mean error is the peak-sampled
        # run's (1e-4 rad: the loops' own mean error at this speed, ~1/900 of the lead)
        assert d["gain_only"]["pos_mean_rad"] == pytest.approx(-c["lead_rad"], rel=0.01), name
        assert abs(d["on"]["pos_mean_rad"]) < 1e-4, name


def test_sweep_rows_are_the_offline_metrics():
    src = es.Source("imbalance", "amplitude imbalance", "fraction", (0.02,), "online")
    (row,) = es.sweep([src])
    res = offline.run(scenario.load(es.BASE, ["resolver.amplitude_imbalance=0.02"]))
    for name, m in res.metrics.items():
        assert row["off"][name]["pos_peak_rad"] == m.pos_peak
        assert row["off"][name]["vel_rms_rad_s"] == pytest.approx(math.hypot(m.vel_avg, m.vel_std), rel=1e-12)
    assert row["corrected"] and all(row["on"][n]["pos_peak_rad"] < row["off"][n]["pos_peak_rad"] / 5 for n in row["on"])


def test_a_missing_correction_is_not_available_never_a_number(monkeypatch):
    real = es.unavailable

    def without_correction(overrides, base=es.BASE):
        if any(o.startswith("correction.") for o in overrides) or base == es.ENVELOPE_CASE:
            return "correction: unknown section"
        return real(overrides, base)

    monkeypatch.setattr(es, "unavailable", without_correction)
    (row,) = es.sweep([es.Source("offsets", "DC offsets", "V", (0.02,), "online")])
    assert row["available"] and not row["corrected"] and "on" not in row and "unknown section" in row["reason"]
    c = es.case_online()
    assert c["available"] is False and "demodulators" not in c
    h = es.case_harmonic()
    assert h["corrected"] is False and h["passed"] is None and all("removed" not in d for d in h["demodulators"].values())
    md = es.markdown({"base": es.BASE, "rows": [row], "must_show": [c, h]})
    assert "not available: correction: unknown section" in md and "FAILED" not in md and "passed" not in md


def test_highest_speed_of_the_arctangent_is_its_nyquist_limit_and_the_loops_hold_2500_rev_s():
    scn = scenario.load(es.BASE)
    r = es.max_speed(scn, "atan", 10_000.0, coarse=8, bisections=6)
    # the differenced angle aliases at pi f_s = 31 416 rad/s; the bisection's last step is ~1 %
    assert 0.97 * math.pi * 1e4 < r["max_rad_s"] < math.pi * 1e4 < r["below_rad_s"] * 1.0001
    for name in ("type2", "type3"):
        h = es.holds(scn, name, es.TOP_SPEED_RAD_S, 10_000.0)
        assert h["held"] and h["pos_peak_rad"] < 0.01, (name, h)
    # aliasing the arctangent: its velocity is off by 2 pi f_s, its wrapped angle is not
    h = es.holds(scn, "atan", 1.2 * math.pi * 1e4, 10_000.0)
    assert not h["held"] and h["vel_mean_error_rad_s"] > 0.5 * 2 * math.pi * 1e4


def test_presets_saturate_at_their_tracking_rates():
    p = es.presets()
    if not p:
        pytest.fail("the AD2S1210 presets (Type2Config.resolution_bits) are not in this hil")
    scn = scenario.load(es.BASE)
    name, cfg = p["ad2s1210-14bit"]
    rate = es.datasheet_rate_rad_s("ad2s1210-14bit")
    assert rate == pytest.approx(250 * 2 * math.pi)
    assert es.holds(scn, name, 0.9 * rate, 10_000.0, cfg)["held"]
    assert not es.holds(scn, name, 1.1 * rate, 10_000.0, cfg)["held"]


def test_ramp_hold_is_continuous():
    t = np.linspace(0, 3, 3001)
    th, om = es.RampHold(100.0, 1.0).evaluate(t)
    assert om[-1] == 100.0 and th[1000] == pytest.approx(50.0) and th[-1] == pytest.approx(250.0)
    np.testing.assert_allclose(np.diff(th) / np.diff(t), 0.5 * (om[1:] + om[:-1]), rtol=1e-9, atol=1e-9)


def test_cli_writes_table_json_and_figures(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["study", "--no-max-speed", "--sources", "imbalance,harmonic2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "## Each error source swept" in text and "peak reduced >= 10x: passed" in text
    s = json.loads((out / "study.json").read_text())
    assert [r["source"] for r in s["rows"]] == ["imbalance"] * 4 + ["harmonic2"] * 4
    assert len(s["must_show"]) == 4
    for key in ("sweeps", "convergence"):
        img = matplotlib.image.imread(out / f"{key}.png")
        assert img.shape[0] > 300 and img[..., :3].std() > 0.05
        assert f"({key}.png)" in (out / "study.md").read_text()


def test_cli_refuses_a_file_as_out_and_unknown_sources(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("")
    assert main(["study", "--out", str(f)]) == 2
    assert main(["study", "--sources", "imbalance,wobble"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("error: --out: expected a directory") and err[1].startswith("error: --sources: expected names from")
