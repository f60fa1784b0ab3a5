"""Every row of docs/fault-matrix.md, checked: the matrix is regenerated in-process (deterministic:
made-up time, seeded faults) and each fault kind must be detected the documented way, within the
documented latency, with the documented counts, the same counts in the recording as in the node,
and no data lost; the checked-in file must equal what the command generates."""

from pathlib import Path

import pytest

from hil.analysis import faultmatrix

DOC = Path(__file__).resolve().parent.parent / "docs" / "fault-matrix.md"
FS = 10_000.0  # bench-default sample rate


@pytest.fixture(scope="module")
def rows():
    return {r["case"]: r for r in faultmatrix.matrix()}


def test_the_checked_in_matrix_is_what_the_command_generates(rows):
    assert DOC.read_text() == faultmatrix.markdown(list(rows.values()))


def test_nothing_sent_is_ever_missing_from_the_recording(rows):
    for name, r in rows.items():
        assert r["data_lost"] == 0 and r["ids_not_recorded"] == {}, name
        assert r["frames_sent"] == r["frames_recorded"] > 0, name


def test_every_fault_is_detected(rows):
    assert set(rows) == set(faultmatrix.CASE_NAMES)
    assert all(r["detected"] for r in rows.values())


def test_the_recording_counts_what_the_node_counted(rows):
    for name, r in rows.items():
        assert r["counts_agree"], (name, r["recording_counts"], r["counters"])
        assert all(v >= 0 for v in r["recording_counts"].values()), name  # a count never goes negative


def _t3(r):
    return r["demodulators"]["type3"]


def test_loss_of_signal_is_flagged_at_its_first_sample_and_reacquired(rows):
    r = rows["signal_loss"]
    for n, d in r["demodulators"].items():
        assert d["first_flag_samples"]["LOS"] == 0, n  # within 1 sample: the very sample the signal went
        assert d["first_flag_samples"]["REACQUIRED"] == 200, n  # the sample it came back (20 ms at 10 kHz)
        assert d["reacquire_ms"] <= 1.0, n  # atan2 restart: back under 10 mrad within 1 ms


def test_signal_level_degradations_are_flagged(rows):
    # 0.5 V on sin: the envelope amplitude exceeds 2.95 V (over-range) and the loop is pulled off
    assert rows["dc_offset"]["latency_samples"] <= 10 and {"DOS_OVERRANGE", "LOT"} <= set(rows["dc_offset"]["detected_flags"])
    assert {"CLIP", "DOS_OVERRANGE"} <= set(rows["adc_clipping"]["detected_flags"]) and rows["adc_clipping"]["latency_samples"] <= 10
    assert "LOT" in rows["noise_burst"]["detected_flags"] and rows["noise_burst"]["latency_samples"] <= 10
    # quadrature error growing at 10 rad/s: LOT (0.1 rad) once the error has grown, within the 50 ms window
    assert "LOT" in rows["phase_drift"]["detected_flags"] and rows["phase_drift"]["latency_samples"] < 500
    # mismatch is judged per completed revolution (1 s at 2 pi rad/s): flagged within two revolutions
    m = rows["amplitude_mismatch"]
    assert "DOS_MISMATCH" in m["detected_flags"] and m["latency_samples"] <= 2 * FS


def test_dropped_frames_are_counted_exactly_and_coasted_through(rows):
    c = rows["drop_burst_coasted"]  # 5 ms = 25 frames = 50 samples = coast_max_samples
    assert c["injected"]["dropped"] == c["counters"]["frames_lost"] == 25
    assert (c["counters"]["coasted_samples"], c["counters"]["held_samples"]) == (50, 0)
    assert _t3(c)["max_err_after_rad"] < 1e-3  # the loop model carried the estimate through
    h = rows["drop_burst_held"]  # 20 ms: beyond coasting, held then re-acquired
    assert h["injected"]["dropped"] == h["counters"]["frames_lost"] == 100
    assert h["counters"]["held_samples"] == 150 and "REACQUIRED" in h["detected_flags"]
    assert _t3(h)["max_err_after_rad"] < 1e-3
    d = rows["drop_random"]
    assert d["injected"]["dropped"] == d["counters"]["frames_lost"] > 0
    for r in (c, h, d):
        assert r["envelope_received"] == r["envelope_sent"] - r["injected"]["dropped"]


def test_duplicates_reordering_and_delays_are_counted(rows):
    dup = rows["duplicate"]
    assert dup["counters"]["frames_duplicated"] == dup["injected"]["duplicated"] == 50
    assert dup["counters"]["frames_lost"] == 0 and _t3(dup)["max_err_after_rad"] < 1e-3
    ro = rows["reorder"]  # a frame held back behind its successor: put back in order, nothing dropped
    assert ro["counters"]["frames_reordered"] == ro["injected"]["reordered"] == 25
    assert ro["counters"]["frames_out_of_order"] == ro["counters"]["frames_lost"] == ro["counters"]["coasted_samples"] == 0
    de = rows["delay"]  # a frame 2 ms late arrives after its successors: dropped as out of order
    assert de["injected"]["delayed"] == 50 and de["counters"]["frames_out_of_order"] > 0
    assert de["counters"]["frames_lost"] == 0


def test_bad_payloads_and_foreign_frames_are_counted_not_fatal(rows):
    w = rows["wrong_dlc"]  # a 6-byte ENVELOPE is corrupt (a known id, the wrong DLC), and its samples lost
    assert w["counters"]["frames_corrupt"] == w["injected"]["truncated"] == 50
    assert w["counters"]["frames_lost"] == 50 and w["counters"]["unknown_frames"] == 0
    cor = rows["corrupt"]  # one bit flipped in each of 50 frames: the CRC-8 catches every single-bit error
    assert cor["injected"]["corrupted"] == cor["counters"]["frames_corrupt"] == cor["counters"]["frames_lost"] == 50
    assert cor["counters"]["frames_duplicated"] == cor["counters"]["frames_out_of_order"] == 0  # the sequence never moved
    # no corrupt sample reached a loop: only the coasting and re-acquisition of a 10 ms gap, no LOT
    assert "LOT" not in cor["detected_flags"] and _t3(cor)["max_err_after_rad"] < 1e-3
    u = rows["unknown_id"]
    assert u["counters"]["unknown_frames"] == u["injected"]["foreign"] == 50
    f = rows["flood"]  # 20 foreign frames per envelope frame for 100 ms: no envelope frame lost
    assert f["counters"]["unknown_frames"] == f["injected"]["foreign"] == 10_000
    assert f["counters"]["frames_lost"] == 0 and f["envelope_received"] == f["envelope_sent"]
    assert _t3(f)["max_err_during_rad"] < 1e-3


def test_every_row_passes_the_checks_hil_faults_matrix_exits_on(rows):
    failed = {(name, check): why for name, r in rows.items() for check, why in faultmatrix.checks(r) if why is not None}
    assert failed == {}
