"""The live demodulator's counts and ``hil report``'s, computed from the recording of the same
run, are the same numbers, for every bus fault kind the simulator injects (and all of them at
once): received, processed, lost, duplicated, out of order, corrupt, unconfirmed, reordered and
unknown, in the node's report, in its final STATUS_DEMOD pages and in the report's frame_stats.
Both run one sequence check (hil.protocol.sequence); these runs show it is fed the same frames
in the same order. Made-up time (1 ms steps), seeded faults: exact counts, no tolerance."""

import numpy as np
import pytest

from hil.analysis import faultmatrix, report
from hil.bus import config
from hil.bus.interface import Frame
from hil.live.demodulator import DemodulatorNode
from hil.live.logger import LoggerNode
from hil.live.simulator import SimulatorNode
from hil.protocol import sequence, wire
from hil.recording import reader
from hil.recording.session import recorder_for
from hil.scenario.faults import BUS_KINDS

MS = 1_000_000
T0 = 10 * 1_000_000_000
COUNTS = sequence.COUNT_KEYS + ("unknown",)
#: STATUS_DEMOD signal of each count
STATUS_OF = {"received": "StFramesReceived", "processed": None, "lost": "StFramesLost", "duplicated": "StFramesDuplicated",
             "out_of_order": "StFramesOutOfOrder", "corrupt": "StFramesCorrupt", "unconfirmed": "StFramesUnconfirmed",
             "reordered": "StFramesReordered", "unknown": "StUnknownFrames"}


def _run(scn, path, tamper=None):
    """Simulator, demodulator and logger on one made-up bus; ``tamper(frames, t)`` may change what
    the simulator put on it. The simulator's final STATUS goes out at its end, as the runner sends it."""
    sim = SimulatorNode(scn, truth_every=10)
    dem = DemodulatorNode(scn, warm_up=False)
    with recorder_for(path, config.BusConfig("virtual", "counts"), scn) as rec:
        log = LoggerNode(rec, records_own=False)
        t = T0
        while not sim.finished:
            bus = [Frame(i, d, fd, t) for i, d, fd in sim.update(t, [])]
            sim.after_send(t, t)
            if tamper is not None:
                bus = tamper(bus, t)
            out = dem.update(t, bus)
            dem.after_send(t, t)
            log.update(t, bus + [Frame(i, d, fd, t) for i, d, fd in out])
            t += MS
        last = [Frame(i, d, fd, t) for i, d, fd in sim.final_status(t)]
        dem.update(t, last)
        log.update(t, last)
        status = {}
        for i, d, _ in dem.final_status(t + MS):
            if i == wire.frame_id(wire.status_name("DEMOD")):
                status.update(wire.decode(i, d)[1])
    return sim, dem, status


def _node_counts(dem) -> dict:
    return {**dem.counts(), "unknown": dem.unknown_frames}


def _report_counts(path) -> dict:
    rec, run = reader.load(path)
    fs = report.summary(run, rec.scenario().window)["frame_stats"]
    return {k: fs[k] for k in sequence.COUNT_KEYS} | {"unknown": fs["unknown_frames"]}


def _assert_agree(dem, status, path) -> dict:
    node, rep = _node_counts(dem), _report_counts(path)
    assert node == rep
    assert all(v >= 0 for v in node.values()), node  # never a negative count ("lost -4357" before)
    assert {k: int(status[s]) for k, s in STATUS_OF.items() if s} == {k: node[k] for k, s in STATUS_OF.items() if s}
    return node


@pytest.mark.parametrize("kind", BUS_KINDS)
def test_node_and_report_count_the_same_for_each_bus_fault(kind, tmp_path):
    name, event, duration_s = next(c for c in faultmatrix.CASES if c[1]["kind"] == kind)
    scn = faultmatrix.case_scenario(event, duration_s)
    sim, dem, status = _run(scn, tmp_path / f"{name}.mcap")
    c = _assert_agree(dem, status, tmp_path / f"{name}.mcap")
    n = sim.injector.counts
    sent = sim.frames_sent
    # and the counts say what the injector did
    expect = {"drop": {"lost": n.dropped}, "duplicate": {"duplicated": n.duplicated}, "reorder": {"reordered": n.reordered},
              "corrupt": {"corrupt": n.corrupted, "lost": n.corrupted}, "wrong_dlc": {"corrupt": n.truncated, "lost": n.truncated},
              "unknown_id": {"unknown": n.foreign}, "flood": {"unknown": n.foreign}}.get(kind, {})
    assert {k: c[k] for k in expect} == expect
    assert c["received"] == sent - n.dropped + n.duplicated
    # every frame sent is demodulated, counted lost, or came too late (out of order: it arrived, it is not lost)
    assert c["processed"] + c["lost"] + c["out_of_order"] == sent


def test_node_and_report_count_the_same_with_every_bus_fault_at_once(tmp_path):
    events = [{"kind": "drop", "start_s": 0.10, "duration_s": 0.05, "probability": 0.2},
              {"kind": "duplicate", "start_s": 0.12, "duration_s": 0.05, "probability": 0.3},
              {"kind": "reorder", "start_s": 0.15, "duration_s": 0.05, "probability": 0.3},
              {"kind": "delay", "start_s": 0.20, "duration_s": 0.01, "delay_s": 0.002},
              {"kind": "corrupt", "start_s": 0.18, "duration_s": 0.05, "probability": 0.2, "bits": 3},
              {"kind": "wrong_dlc", "start_s": 0.25, "duration_s": 0.005, "dlc": 3},
              {"kind": "unknown_id", "start_s": 0.26, "duration_s": 0.01},
              {"kind": "flood", "start_s": 0.27, "duration_s": 0.02, "per_frame": 5},
              {"kind": "drop", "start_s": 0.38, "duration_s": 0.02}]  # the last 100 frames of the run
    base = faultmatrix.case_scenario({"kind": "drop", "duration_s": 0.001}, 0.4)
    from hil import scenario
    scn = scenario.from_dict({**base.data, "faults": {"seed": 5, "events": events}}, None, "")
    sim, dem, status = _run(scn, tmp_path / "all.mcap")
    c = _assert_agree(dem, status, tmp_path / "all.mcap")
    n = sim.injector.counts
    assert c["corrupt"] == n.corrupted + n.truncated and c["unknown"] == n.foreign
    assert c["lost"] >= 100 and c["processed"] + c["lost"] + c["out_of_order"] == sim.frames_sent  # the last 100: lost
    assert c["duplicated"] > 0 and c["reordered"] > 0 and c["out_of_order"] > 0


def test_a_recording_missing_its_last_frames_counts_them_lost(tmp_path):
    """The logger stopped early (or the file lost its tail): the simulator's final STATUS, still in
    the recording, says how many frames it sent; those after the last one recorded are lost."""
    scn = faultmatrix.case_scenario({"kind": "drop", "duration_s": 0.001, "probability": 1e-9}, 0.3)
    path = tmp_path / "clean.mcap"
    sim, dem, _ = _run(scn, path)
    rec, run = reader.load(path)
    assert run.frame_stats["lost"] == dem.lost == 0
    env = np.flatnonzero(rec.frames.id == wire.frame_id(wire.ENVELOPE))
    cut = 37
    keep = np.ones(len(rec.frames), bool)
    keep[env[-cut:]] = False  # the last 37 ENVELOPE frames never recorded; the final STATUS_SIM still is
    short = reader.Recording(rec.path, rec.frames.select(keep), rec.metadata, rec.attachments)
    got = reader.decode(short)
    assert got.frame_stats["lost"] == cut and got.frame_stats["processed"] == sim.frames_sent - cut


def test_a_flood_of_a_known_id_is_counted_by_id_not_as_unknown(tmp_path):
    hb = wire.frame_id(wire.heartbeat_name("SIM"))

    def flood(bus, t):
        return bus + [Frame(hb, bytes(8), False, t)] * 3

    scn = faultmatrix.case_scenario({"kind": "drop", "duration_s": 0.001, "probability": 1e-9}, 0.2)
    path = tmp_path / "flood.mcap"
    _, dem, status = _run(scn, path, flood)
    c = _assert_agree(dem, status, path)
    assert c["unknown"] == 0
    _, run = reader.load(path)
    assert run.frame_stats["frames_by_id"][f"0x{hb:03x}"] >= 3 * 200  # 3 per 1 ms step for 0.2 s, and the real ones


def _stream(rng, n=3000, period_ns=200_000):
    """A stream a sequence check may meet: drops and drop bursts (some longer than 256 frames),
    duplicates, swaps, corrupt frames and CRC-passing strays with random counters; jittered times."""
    out, t, j = [], T0, 0
    while j < n:
        r = rng.random()
        t += int(period_ns + rng.normal(0, period_ns / 10))
        if r < 0.02:
            j += int(rng.integers(1, 400))
            continue
        if r < 0.04:
            out.append((t, j % 256, True))
        if r < 0.06 and j + 1 < n:
            out += [(t, (j + 1) % 256, True), (t, j % 256, True)]
            j += 2
            continue
        if r < 0.10:
            out.append((t, int(rng.integers(0, 256)), bool(rng.random() < 0.2)))
        if r < 0.12:
            out.append((t, j % 256, False))
            j += 1
            continue
        out.append((t, j % 256, True))
        j += 1
    return out


@pytest.mark.parametrize("seed", range(12))
def test_the_reader_s_vectorised_path_is_the_node_s_frame_by_frame_path(seed):
    """offer_many (the reader: numpy over stretches in order) releases exactly what offer (the
    node: one frame at a time) does, with the same counts, cut into pieces anywhere."""
    rng = np.random.default_rng(seed)
    s = _stream(rng)
    t, c, v = (np.array([x[i] for x in s]) for i in range(3))
    expected = 0 if seed % 2 else None  # with START, and joining with none
    one = sequence.Sequence(200_000.0, 8, expected)
    rel = [(r.item, r.frame, r.missing) for i, x in enumerate(s) for r in one.offer(int(x[0]), int(x[1]), bool(x[2]), i)]
    many = sequence.Sequence(200_000.0, 8, expected)
    cuts = sorted({0, len(s), *rng.integers(0, len(s), 6).tolist()})
    got = []
    for lo, hi in zip(cuts, cuts[1:]):
        items, frames, missing = many.offer_many(t[lo:hi], c[lo:hi], v[lo:hi], lo)
        got += list(zip(items.tolist(), frames.tolist(), missing.tolist()))
    assert got == rel and many.summary() == one.summary()
    k = one.counts  # every frame ends in exactly one class; lost is never negative
    assert k.received == k.corrupt + k.processed + k.duplicated + k.out_of_order + k.unconfirmed + (one.held is not None)
    assert k.lost >= 0 and all(np.diff([f for _, f, _ in rel]) > 0)
