"""`hil paper`: the numbers, the report and the figures, checked rather than only printed."""

import json

import matplotlib.image
import numpy as np
import pytest

from hil.analysis import figures, paper
from hil.cli.main import main
from hil.core.loops import type2_loop, type3_loop


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["paper", "--out", str(out), "--json"]) == 0
    return out, json.loads(buf.getvalue())


def test_json_keys_and_units(run):
    _, r = run
    assert [set(row) >= {"ripple_db", "a1", "a2", "a3"} for row in r["table1"]] == [True] * 5
    assert [row["ripple_db"] for row in r["table1"]] == [0.1, 0.5, 1.0, 2.0, 3.0]
    assert set(r["bandwidth_rad_s"]) == {"type2", "type3"}
    for case in ("case1", "case2"):
        for loop in ("type2", "type3"):
            assert set(r["table2"][case][loop]) == {"pos_avg", "pos_std", "vel_avg", "vel_std"}


def test_table1_and_bandwidth(run):
    _, r = run
    for row in r["table1"]:
        assert [round(row[k], 5) for k in ("a1", "a2", "a3")] == list(paper.PAPER_TABLE1[row["ripple_db"]])
    assert abs(r["bandwidth_rad_s"]["type2"] - 601) < 1 and abs(r["bandwidth_rad_s"]["type3"] - 601) < 1
    assert round(r["omega0_rad_s"]) == 378


def test_table2_reproduces_what_is_deterministic(run):
    _, r = run
    t2 = r["table2"]
    # deterministic: the type II tracking error under acceleration (paper 2.714e-4), within 3 %
    assert t2["case2"]["type2"]["pos_avg"] == pytest.approx(2.714e-4, rel=0.03)
    assert abs(t2["case2"]["type3"]["pos_avg"]) < 1e-6
    # the inferred noise fixes the type II position STD of case 1; with a different noise realisation
    # over 15000 correlated samples its STD estimate scatters by a few percent
    assert t2["case1"]["type2"]["pos_std"] == pytest.approx(9.302e-5, rel=0.06)
    # the other STDs are predictions; they must agree with the analytic white-noise prediction
    pred = r["inference"]["predicted_std"]
    for case in ("case1", "case2"):
        for loop in ("type2", "type3"):
            for k in ("pos_std", "vel_std"):
                assert t2[case][loop][k] == pytest.approx(pred[loop][k], rel=0.08), (case, loop, k)
    # and type III must beat type II on velocity STD by a wide margin in both cases
    for case in ("case1", "case2"):
        assert r["vel_std_reduction"]["ours"][case] > 0.5


def test_inferred_amplitude(run):
    _, r = run
    assert r["inference"]["amplitude_v"] == pytest.approx(2.5, rel=1e-3)


def test_report_puts_each_number_beside_the_papers(run):
    out, r = run
    text = (out / "report.md").read_text()
    for row in r["table1"]:
        assert f"{row['a1']:.5f} | {paper.PAPER_TABLE1[row['ripple_db']][0]:.5f}" in text
    ours = r["table2"]["case2"]["type2"]["pos_avg"]
    rd = paper.rel_diff(ours, 2.714e-4)
    assert f"| case2 | type2 | position AVG (rad) | {ours:.4g} | 0.0002714 | {100 * rd:+.1f}% |" in text
    for name in ("figure5", "figure6", "figure7", "figure9", "figure10"):
        assert f"]({name}.png)" in text


@pytest.mark.parametrize("name", ["figure5", "figure6", "figure7", "figure9", "figure10"])
def test_figures_are_real_pictures(run, name):
    out, _ = run
    img = matplotlib.image.imread(out / f"{name}.png")
    assert img.shape[0] > 300 and img.shape[1] > 500
    assert img[..., :3].std() > 0.05  # not blank


def test_figure_data_are_the_designed_curves(tmp_path):
    d5 = figures.figure5(tmp_path / "f5.png", omega0_rad_s=100.0)
    w = d5["w_rad_s"]
    i = int(np.flatnonzero(w == 100.0)[0])
    for xi, curve in d5["curves"].items():
        assert curve["mag_db"][i] == pytest.approx(-xi, abs=1e-9)  # -xi dB at omega0 (odd order)
    d6 = figures.figure6(tmp_path / "f6.png", type2_loop(), type3_loop())
    for loop in ("type2", "type3"):
        mag = d6["velocity"][loop]
        cross = d6["w_rad_s"][np.flatnonzero(mag < -3.0103)[0]]
        assert cross == pytest.approx(601, rel=0.01)  # grid resolution 1.2 %
