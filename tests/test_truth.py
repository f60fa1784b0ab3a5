"""Truth is explicit: a capture without TRUTH frames (a board on the bus, the paper's real-motor
run) gives what needs no truth (Table 4, the demodulators against each other, noise by band) and
no error against a model nobody named; naming one (``--truth scenario``, ``--truth-model``) brings
the errors back. The metric window counts from the first sample received."""

import json
import subprocess
import sys

import numpy as np
import pytest

from hil import offline, scenario
from hil.analysis import report
from hil.bus import config
from hil.bus.interface import Frame
from hil.core.metrics import Window
from hil.live.demodulator import DemodulatorNode
from hil.protocol import wire
from hil.recording import reader
from hil.recording.session import recorder_for

FIRST = 20_000  # the capture starts 2 s into the run (sample index 20000 at 10 kHz)
MS = 1_000_000


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A board-like capture: ENVELOPE frames from sample FIRST on (no TRUTH frames), demodulated
    live by the DemodulatorNode as they arrive, recorded with its ESTIMATE frames; the scenario
    (2 pi rad/s, the paper's case 1) is attached as a board run's would be."""
    scn = scenario.load("paper-case1", ["scenario.duration_s=4.0", "resolver.adc.enabled=true"])
    s = offline.simulate(scn)
    node = DemodulatorNode(scn, warm_up=False)
    node.expected = FIRST  # joined mid-run: the first frame it hears is sample FIRST
    path = tmp_path_factory.mktemp("truth") / "capture.mcap"
    estimate_ids = {wire.frame_id(wire.estimate_name(k)) for k in range(wire.MAX_ESTIMATE_SLOTS)}
    with recorder_for(path, config.BusConfig("virtual", "x"), scn) as out:
        for j in range(FIRST, scn.n_samples, 2):
            t = 10**18 + j * 100_000  # 0.1 ms a sample
            f = Frame(wire.frame_id(wire.ENVELOPE), wire.envelope_payload(j, s.code_s[j:j + 2], s.code_c[j:j + 2]), False, t)
            out.write(f)
            for fid, data, fd in node.update(t, [f]):
                if fid in estimate_ids:
                    out.write(Frame(fid, data, fd, t + 1000))
    return path, scn


def test_without_truth_frames_no_error_is_computed_and_table_4_is(capture):
    path, scn = capture
    rec, run = reader.load(path)
    assert run.truth is None and run.truth_source == "none"
    assert any("no TRUTH frames" in w for w in run.warnings)
    s = report.summary(run, scn.window)
    assert s["metrics"] == {}  # nothing against the attached trajectory nobody named as truth
    v = s["without_truth"]["velocity"]
    assert set(v) == {"type2", "type3", "atan"}
    # at 2 pi rad/s the velocity estimates average the speed: the loops have no steady-state error
    # at constant speed (eq. 7, 9), and the noise (STD ~0.1 rad/s) averages down over 15000 samples
    for m in v.values():
        assert m["vel_avg"] == pytest.approx(2 * np.pi, abs=0.01) and 0 < m["vel_std"] < 0.5
    # the paper's Table 4 ordering: the type III loop's velocity is the smoother one
    assert v["type3"]["vel_std"] < v["type2"]["vel_std"]
    pairs = s["without_truth"]["pairs"]
    assert set(pairs) == {"type2 - type3", "type2 - atan", "type3 - atan"}
    assert abs(pairs["type2 - type3"]["pos_diff_avg"]) < 1e-3
    assert set(s["without_truth"]["noise_bands"]["type3"]) == {"0-10 Hz", "10-100 Hz", "100-1000 Hz", "1000-5000 Hz"}


def test_the_window_counts_from_the_first_sample_received(capture):
    path, scn = capture
    _, run = reader.load(path)
    assert report.first_sample(run) == FIRST
    w = Window(start_s=0.5)
    v = report.without_truth(run, w)["velocity"]["type3"]
    est = run.estimates["type3"]
    after = est.omega_rad_s[est.sample_index >= FIRST + 5000]  # 0.5 s after the first sample received
    assert v["samples"] == after.size and v["vel_std"] == pytest.approx(after.std(), rel=1e-12)
    # from sample 0 the window would hold the start-up transient of a loop that joined at FIRST:
    # what the report gives is not that
    assert v["vel_std"] < est.omega_rad_s.std() / 2


def test_a_commanded_speed_gives_the_offset_and_the_rms_about_it(capture):
    path, scn = capture
    _, run = reader.load(path)
    v = report.without_truth(run, scn.window, commanded_rad_s=6.0)["velocity"]["type2"]
    assert v["vel_avg_minus_commanded"] == pytest.approx(v["vel_avg"] - 6.0)
    assert v["vel_rms_about_commanded"] == pytest.approx(np.hypot(v["vel_std"], v["vel_avg"] - 6.0), rel=1e-9)


def test_naming_a_truth_brings_the_errors_back(capture, tmp_path):
    path, scn = capture
    _, named = reader.load(path, truth="scenario")
    assert named.truth is not None and "attached" in named.truth_source
    m = report.compare(named, scn.window)
    # the attached trajectory is what the rotor did here: position errors are of the noise's size
    assert set(m) == {"type2", "type3", "atan"} and all(abs(x["pos_avg"]) < 1e-3 for x in m.values())
    # a model the user gives: a motor standing at 1 rad is far from this capture, and says so
    still = tmp_path / "still.toml"
    still.write_text('[scenario]\nname = "still"\nduration_s = 4.0\n[trajectory]\nkind = "constant_speed"\nomega_rad_s = 0.0\n'
                     'theta0_rad = 1.0\n')
    _, other = reader.load(path, truth=scenario.load(str(still)))
    assert "still (given)" in other.truth_source
    assert abs(report.compare(other, scn.window)["type3"]["vel_avg"]) == pytest.approx(2 * np.pi, rel=0.01)
    with pytest.raises(Exception, match="truth: expected one of"):
        reader.load(path, truth="sometimes")


def test_hil_report_says_there_is_no_truth_and_prints_table_4(capture):
    path, _ = capture
    r = subprocess.run([sys.executable, "-m", "hil", "report", str(path), "--no-figures", "--commanded-speed", "6.2832"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "truth: none" in r.stdout and "vel AVG (rad/s)" in r.stdout and "pos AVG" not in r.stdout
    j = subprocess.run([sys.executable, "-m", "hil", "report", str(path), "--no-figures", "--json"], capture_output=True, text=True,
                       timeout=120)
    s = json.loads(j.stdout)
    assert s["metrics"] == {} and s["truth"] == "none" and s["window"]["from_sample"] == FIRST
