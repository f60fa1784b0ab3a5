"""The [faults] section: every key checked with a one-line UsageError; signal-level faults are a
pure function of the sample index (offline and live see the same samples, so the live
demodulator equals the offline path bit for bit under faults too); bus faults are reproducible."""

import numpy as np
import pytest

from hil import offline, scenario
from hil.bus.interface import Frame
from hil.errors import UsageError
from hil.live import compare
from hil.live.demodulator import DemodulatorNode
from hil.live.simulator import SimulatorNode
from hil.protocol import wire
from hil.scenario import faults as timeline
from hil.scenario import inject

MS = 1_000_000
T0 = 10 * 1_000_000_000


def _scn(faults, duration_s=0.4):
    base = scenario.load("bench-default", [f"scenario.duration_s={duration_s}", "metrics.start_s=0.1"])
    return scenario.from_dict({**base.data, "faults": faults}, None, "")


@pytest.mark.parametrize("faults, match", [
    ({"sead": 1}, "faults.sead: unknown key"),
    ({"seed": -1}, "faults.seed: expected an integer >= 0, but got -1"),
    ({"events": {"kind": "drop"}}, "faults.events: expected a list"),
    ({"events": [{"kind": "meteor", "start_s": 0, "duration_s": 1}]}, r"faults.events\[0\].kind: expected one of .*, but got 'meteor'"),
    ({"events": [{"kind": "drop", "duration_s": 1}]}, r"faults.events\[0\].start_s: expected a time in s"),
    ({"events": [{"kind": "drop", "start_s": 0, "duration_s": 0}]}, r"duration_s: expected a duration > 0 s, but got 0"),
    ({"events": [{"kind": "drop", "start_s": 0, "duration_s": 1, "probability": 2}]}, r"probability: expected a probability in \(0, 1\], but got 2"),
    ({"events": [{"kind": "drop", "start_s": 0, "duration_s": 1, "level": 0}]}, r"faults.events\[0\].level: unknown key for kind 'drop'"),
    ({"events": [{"kind": "unknown_id", "start_s": 0, "duration_s": 1, "frame_id": 0x100}]}, "an 11-bit id the DBC does not define, but got 256"),
    ({"events": [{"kind": "wrong_dlc", "start_s": 0, "duration_s": 1, "dlc": 6.5}]}, "dlc: expected an integer 0..7, but got 6.5"),
    ({"events": [{"kind": "noise_burst", "start_s": "soon", "duration_s": 1}]}, "start_s: expected a number, but got 'soon'"),
])
def test_every_key_is_checked_with_a_one_line_error(faults, match):
    with pytest.raises(UsageError, match=match) as e:
        _scn(faults)
    assert "\n" not in str(e.value)


def test_a_scenario_file_with_a_faults_timeline_loads(tmp_path):
    text = (scenario.resolve_path("bench-default").read_text()
            + '\n[faults]\nseed = 3\n[[faults.events]]\nkind = "signal_loss"\nstart_s = 0.2\nduration_s = 0.01\n')
    p = tmp_path / "f.toml"
    p.write_text(text)
    f = timeline.of(scenario.load(str(p)))
    assert f.seed == 3 and [e.as_dict() for e in f.events] == [{"kind": "signal_loss", "start_s": 0.2, "duration_s": 0.01, "level": 0.0}]


ALL_SIGNAL = {"seed": 5, "events": [
    {"kind": "noise_burst", "start_s": 0.05, "duration_s": 0.03, "std_v": 0.3},
    {"kind": "phase_drift", "start_s": 0.1, "duration_s": 0.05},
    {"kind": "amplitude_mismatch", "start_s": 0.12, "duration_s": 0.05},
    {"kind": "dc_offset", "start_s": 0.2, "duration_s": 0.02},
    {"kind": "adc_clipping", "start_s": 0.25, "duration_s": 0.02},
    {"kind": "signal_loss", "start_s": 0.3, "duration_s": 0.02},
]}


def test_signal_faults_are_the_same_whatever_the_block():
    scn = _scn(ALL_SIGNAL)
    whole = offline.simulate_with_faults(scn)
    f = timeline.of(scn)
    parts = [inject.apply_signal(f, offline.simulate(scn, a, 333), scn.sample_rate_hz, scn.resolver.adc)
             for a in range(0, scn.n_samples, 333)]
    assert np.array_equal(np.concatenate([p.code_s for p in parts])[:scn.n_samples], whole.code_s)
    assert np.array_equal(np.concatenate([p.code_c for p in parts])[:scn.n_samples], whole.code_c)
    clean = offline.simulate(scn)
    changed = whole.code_s != clean.code_s
    t = whole.sample_index / scn.sample_rate_hz
    assert not changed[t < 0.05].any() and changed[(t >= 0.05) & (t < 0.08)].mean() > 0.9  # only inside its window
    assert (whole.code_s[(t >= 0.3) & (t < 0.32)] == 2048).all()  # signal loss: 0 V


def _run(scn):
    sim = SimulatorNode(scn, truth_every=0)
    dem = DemodulatorNode(scn, warm_up=False)
    t, env = T0, []
    while not sim.finished:
        out = sim.update(t, [])
        env += [d for i, d, _ in out if i == wire.frame_id("ENVELOPE")]
        dem.update(t, [Frame(i, d, fd, t) for i, d, fd in out])
        t += MS
    return sim, dem, env


def test_live_under_signal_faults_equals_offline_bit_for_bit():
    scn = _scn(ALL_SIGNAL)
    _, dem, _ = _run(scn)
    ref = offline.run_with_faults(scn)
    got = dem.store.arrays()
    assert np.array_equal(got["code_s"], ref.samples.code_s)
    for n in scn.demodulators:
        assert np.array_equal(got[f"theta_rad.{n}"], ref.estimates[n].theta_rad), n
        assert np.array_equal(got[f"flags.{n}"], ref.estimates[n].flags), n


def test_bus_faults_are_reproducible_and_a_seed_changes_them():
    ev = [{"kind": "drop", "start_s": 0.1, "duration_s": 0.1, "probability": 0.3},
          {"kind": "duplicate", "start_s": 0.2, "duration_s": 0.05, "probability": 0.5},
          {"kind": "reorder", "start_s": 0.25, "duration_s": 0.05, "probability": 0.5},
          {"kind": "delay", "start_s": 0.3, "duration_s": 0.02, "delay_s": 0.003}]
    a = _run(_scn({"seed": 1, "events": ev}))
    b = _run(_scn({"seed": 1, "events": ev}))
    c = _run(_scn({"seed": 2, "events": ev}))
    assert a[2] == b[2] and a[2] != c[2]
    sim, dem, env = a
    n = sim.injector.counts
    assert n.envelope_in == sim.n_frames and len(env) == n.envelope_in - n.dropped + n.duplicated  # delayed/reordered frames all go out by the end
    assert dem.lost == n.dropped and dem.duplicated == n.duplicated
    assert not sim.injector.holding


def test_no_faults_section_changes_nothing():
    scn = scenario.load("bench-default", ["scenario.duration_s=0.2", "metrics.start_s=0.1"])
    sim, _, env = _run(scn)
    assert sim.injector is None
    s = offline.simulate(scn)
    assert [wire.envelope_codes(d)[1][0] for d in env] == s.code_s[0::2].tolist()


def test_every_fault_kind_and_parameter_is_documented():
    from pathlib import Path
    doc = (Path(__file__).resolve().parent.parent / "docs" / "faults.md").read_text()
    for kind, params in timeline.PARAMS.items():
        row = next((line for line in doc.splitlines() if line.startswith(f"| {kind} |")), None)
        assert row is not None, kind
        for p in params:
            assert p in row, (kind, p)


def test_corrupting_a_frame_truncated_to_nothing_is_harmless():
    scn = _scn({"seed": 1, "events": [{"kind": "wrong_dlc", "start_s": 0.1, "duration_s": 0.01, "dlc": 0},
                                      {"kind": "corrupt", "start_s": 0.1, "duration_s": 0.01}]})
    sim, dem, env = _run(scn)
    assert sim.injector.counts.truncated == 50 and dem.corrupt == 50  # a wrong-DLC ENVELOPE is corrupt, not unknown


def test_each_injected_event_is_listed_beside_what_was_detected_and_when():
    scn = _scn({"seed": 2, "events": [{"kind": "signal_loss", "start_s": 0.1, "duration_s": 0.02},
                                      {"kind": "drop", "start_s": 0.2, "duration_s": 0.005},
                                      {"kind": "flood", "start_s": 0.3, "duration_s": 0.01, "per_frame": 3}]})
    _, dem, _ = _run(scn)
    los, drop, flood = compare.detections(scn, dem.store.arrays(), dem.report())
    assert los["detected"] and los["first_flags"] == ["LOS"] and los["latency_samples"] == 0
    assert "REACQUIRED" in los["flags"]
    # 25 frames (50 samples) dropped: seen at the first sample after the gap
    assert drop["first_gap_samples"] == 50 and drop["counted_by"] == {"frames_lost": 25}
    assert flood["detected"] and flood["counted_by"] == {"unknown_frames": 150} and flood["latency_samples"] is None
