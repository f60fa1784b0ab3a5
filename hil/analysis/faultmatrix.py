"""The fault matrix: each fault kind injected in a short in-process run, and what the bench made of it.

A case runs the real nodes without a bus and without a clock (``update(now_ns, frames)`` with made-up
time, 1 ms steps): the :class:`~hil.live.simulator.SimulatorNode` with the case's ``[faults]`` event,
the :class:`~hil.live.demodulator.DemodulatorNode`, and the :class:`~hil.live.logger.LoggerNode`
writing a real MCAP file, which is read back to compare the frames sent on the "bus" with the
frames recorded. Deterministic: the same case gives the same row.

Per case: what detected it (detector flags with their first sample, and the node's counters),
whether the counts ``hil report`` computes from the recording are the node's (the same sequence
check, :mod:`hil.protocol.sequence`, over the recorded frames), the detection latency (samples and ms from the injection start to the first flag or the first
ESTIMATE frame marked GAP / OUT_OF_ORDER / COAST), the estimates (max |position error| during the
fault and after it, and the re-acquire time: from the end of the fault to the last sample whose
error exceeds ``settle_rad``), frames lost, and data lost (frames sent minus frames recorded).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from hil import offline, scenario
from hil.bus.interface import Frame
from hil.core import faults as core_faults
from hil.live.demodulator import DemodulatorNode
from hil.live.logger import LoggerNode
from hil.live.simulator import SimulatorNode
from hil.protocol import counters, wire
from hil.recording import mcap_io, reader

BASE = "bench-default"
START_S = 0.3
STEP_NS = 1_000_000
T0_NS = 10 * 1_000_000_000
SETTLE_RAD = 0.01  # re-acquired: position error back under 10 mrad (clean-run type3 error < 1 mrad)

#: (row name, event without start_s, run duration s); start_s is START_S for every case
CASES = [
    ("signal_loss", {"kind": "signal_loss", "duration_s": 0.02, "level": 0.0}, 0.6),
    ("amplitude_mismatch", {"kind": "amplitude_mismatch", "duration_s": 2.0, "gain_c": 0.8}, 2.6),
    ("dc_offset", {"kind": "dc_offset", "duration_s": 0.05, "offset_s_v": 0.5}, 0.6),
    ("phase_drift", {"kind": "phase_drift", "duration_s": 0.05, "rate_rad_s": 10.0}, 0.6),
    ("noise_burst", {"kind": "noise_burst", "duration_s": 0.02, "std_v": 0.5}, 0.6),
    ("adc_clipping", {"kind": "adc_clipping", "duration_s": 0.02, "gain": 1.5}, 0.6),
    ("drop_burst_coasted", {"kind": "drop", "duration_s": 0.005}, 0.6),
    ("drop_burst_held", {"kind": "drop", "duration_s": 0.02}, 0.6),
    ("drop_random", {"kind": "drop", "duration_s": 0.1, "probability": 0.1}, 0.6),
    ("duplicate", {"kind": "duplicate", "duration_s": 0.01}, 0.6),
    ("reorder", {"kind": "reorder", "duration_s": 0.01}, 0.6),
    ("delay", {"kind": "delay", "duration_s": 0.01, "delay_s": 0.002}, 0.6),
    ("corrupt", {"kind": "corrupt", "duration_s": 0.01, "bits": 1}, 0.6),
    ("wrong_dlc", {"kind": "wrong_dlc", "duration_s": 0.01, "dlc": 6}, 0.6),
    ("unknown_id", {"kind": "unknown_id", "duration_s": 0.01}, 0.6),
    ("flood", {"kind": "flood", "duration_s": 0.1, "per_frame": 20}, 0.6),
]
CASE_NAMES = [c[0] for c in CASES]


def case_scenario(event: dict, duration_s: float, seed: int = 1):
    base = scenario.load(BASE, [f"scenario.duration_s={duration_s}", "metrics.start_s=0.1"])
    data = {**base.data, "faults": {"seed": seed, "events": [{**event, "start_s": START_S}]}}
    return scenario.from_dict(data, None, "")


def _wrap(x):
    return np.abs(math.pi - np.mod(math.pi - x, 2 * math.pi))


def run_case(name: str, event: dict, duration_s: float, workdir: Path) -> dict:
    scn = case_scenario(event, duration_s)
    sim = SimulatorNode(scn, truth_every=10)
    dem = DemodulatorNode(scn)
    path = workdir / f"{name}.mcap"
    rec = mcap_io.Recorder(path, decoded="none")
    log = LoggerNode(rec, records_own=False)
    sent = 0
    sent_ids: dict[int, int] = {}
    est_frames = []
    t = T0_NS
    try:
        while not sim.finished:
            bus = [Frame(i, d, fd, t) for i, d, fd in sim.update(t, [])]
            sim.after_send(t, t)
            out = dem.update(t, bus)
            dem.after_send(t, t)
            bus += [Frame(i, d, fd, t) for i, d, fd in out]
            est_frames += [(i, d) for i, d, _ in out if i == wire.frame_id(wire.estimate_name(1))]
            log.update(t, bus)
            sent += len(bus)
            for f in bus:
                sent_ids[f.frame_id] = sent_ids.get(f.frame_id, 0) + 1
            t += STEP_NS
    finally:
        rec.close()
    recorded = mcap_io.read_recording(path).frames
    rec_ids: dict[int, int] = {}
    for i in np.asarray(recorded.id).tolist():
        rec_ids[i] = rec_ids.get(i, 0) + 1
    path.unlink()
    return _row(name, scn, event, sim, dem, est_frames, sent, sent_ids, len(recorded), rec_ids, recording_counts(recorded, scn))


def recording_counts(frames, scn) -> dict:
    """What ``hil report`` counts in a recording of these frames, in the node's report's names."""
    c = reader.envelope_sequence(frames, scn.sample_rate_hz).counts
    return {f"frames_{k}": v for k, v in c.items()} | {"unknown_frames": reader.id_counts(frames)["unknown_frames"]}


#: the node's counters a row shows (the demodulator's report), in this order
COUNTERS = ("frames_lost", "frames_duplicated", "frames_out_of_order", "frames_reordered", "frames_corrupt", "frames_unconfirmed",
            "unknown_frames", "coasted_samples", "held_samples")


def _row(name, scn, event, sim, dem, est_frames, sent, sent_ids, n_recorded, rec_ids, rec_counts) -> dict:
    fs = scn.sample_rate_hz
    i0 = int(round(START_S * fs))
    i1 = int(round((START_S + event["duration_s"]) * fs))
    store = dem.store.arrays()
    idx = store["sample_index"]
    truth = offline.simulate_with_faults(scn, 0, scn.n_samples)
    r = dem.report()
    demods = {}
    for n in scn.demodulators:
        fl = store[f"flags.{n}"].astype(np.int64)
        after = idx >= i0
        first = {}
        for flag, bit in core_faults.FLAGS.items():
            hit = np.flatnonzero(after & ((fl & bit) != 0))
            if hit.size:
                first[flag] = int(idx[hit[0]] - i0)
        err = _wrap(truth.theta_rad[idx] - store[f"theta_rad.{n}"])
        during = (idx >= i0) & (idx < i1)
        post = idx >= i1
        bad = np.flatnonzero(post & (err > SETTLE_RAD))
        demods[n] = {
            "first_flag_samples": first,
            "max_err_during_rad": float(err[during].max()) if during.any() else None,
            "max_err_after_rad": float(err[post].max()) if post.any() else None,
            "reacquire_ms": float((idx[bad[-1]] + 1 - i1) / fs * 1e3) if bad.size else 0.0,
        }
    # the first ESTIMATE (type3 slot) at or after the start that says something went wrong
    mark = wire.EST_FLAGS["GAP"] | wire.EST_FLAGS["OUT_OF_ORDER"] | wire.EST_FLAGS["COAST"]
    wire_latency = None
    last = -2
    for fid, data in est_frames:
        v = wire.decode(fid, data)[1]
        full = counters.nearest(v["EstCounter"], last + wire.SAMPLES_PER_ENVELOPE, 16)
        last = full
        if full >= i0 and (int(v["EstStatus"]) & mark or int(v["EstFaults"])):
            wire_latency = int(full - i0)
            break
    t3 = demods.get("type3", next(iter(demods.values())))
    det_flags = sorted(t3["first_flag_samples"], key=t3["first_flag_samples"].get)
    lat = min([*t3["first_flag_samples"].values(), *([wire_latency] if wire_latency is not None else [])], default=None)
    counted = {k: r[k] for k in COUNTERS}
    node_counts = {k: r[k] for k in rec_counts}
    return {
        "case": name, "event": {**event, "start_s": START_S}, "duration_s": scn.duration_s,
        "injected": sim.injector.counts.as_dict() if sim.injector is not None else None,
        "detected_flags": det_flags, "counters": counted,
        "detected": bool(det_flags) or any(counted[k] for k in counted),
        "recording_counts": rec_counts, "counts_agree": rec_counts == node_counts,
        "latency_samples": lat, "latency_ms": None if lat is None else lat / fs * 1e3,
        "wire_latency_samples": wire_latency,
        "demodulators": demods,
        "envelope_sent": sim.frames_sent, "envelope_received": r["frames_received"],
        "frames_sent": sent, "frames_recorded": n_recorded, "data_lost": sent - n_recorded,
        "ids_not_recorded": {f"0x{i:03x}": c - rec_ids.get(i, 0) for i, c in sent_ids.items() if c != rec_ids.get(i, 0)},
    }


def matrix(cases: list | None = None, progress=None) -> list[dict]:
    """Rows of the fault matrix (every case by default, or the named ones); ``progress(done,
    total)`` after each."""
    chosen = [c for c in CASES if cases is None or c[0] in cases]
    rows = []
    with tempfile.TemporaryDirectory(prefix="hil-faults-") as d:
        for n, e, dur in chosen:
            rows.append(run_case(n, e, dur, Path(d)))
            if progress is not None:
                progress(len(rows), len(chosen))
    return rows


def _fmt(x, spec=".3g"):
    return "-" if x is None else format(x, spec)


def markdown(rows: list[dict]) -> str:
    """docs/fault-matrix.md."""
    out = ["# Fault matrix", "",
           "Generated by `hil faults matrix --out docs/fault-matrix.md` (do not edit by hand); every row is",
           "checked by tests/test_fault_matrix.py. Scenario: `bench-default` (constant 2 pi rad/s, 10 kHz, 12-bit",
           f"ADC), each fault injected at t = {START_S} s; in-process nodes (simulator, demodulator, logger to MCAP),",
           "1 ms steps of made-up time. Estimates are the type III PLL's (all three in `--json`).",
           "",
           "- detected by: detector flags (EstFaults, in order of first appearance) and the demodulator's",
           "  counters (frames lost / duplicated / out of order / reordered / corrupt (DLC or E2E CRC) /",
           "  unconfirmed / unknown, samples coasted / held).",
           "- node = report: every count `hil report` computes from the recording equals the node's.",
           "- latency: samples (ms) from the injection start to the first flag, or to the first ESTIMATE frame",
           "  marked GAP / OUT_OF_ORDER / COAST; `-` = counted on arrival only (no estimate is affected).",
           f"- re-acquire: from the end of the fault to the last sample with |position error| > {SETTLE_RAD} rad.",
           "- data lost: frames put on the bus minus frames in the MCAP recording.",
           "",
           "| fault | event | detected by | latency | max err during (rad) | max err after (rad) | re-acquire (ms) | frames lost "
           "| corrupt | data lost | node = report |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ev = ", ".join(f"{k}={v}" for k, v in r["event"].items() if k not in ("kind", "start_s"))
        c = r["counters"]
        by = list(r["detected_flags"]) + [f"{k}={v}" for k, v in c.items() if v]
        t3 = r["demodulators"]["type3"]
        lat = "-" if r["latency_samples"] is None else f"{r['latency_samples']} ({r['latency_ms']:.2f} ms)"
        out.append(f"| {r['case']} | {r['event']['kind']}: {ev} | {', '.join(by) or 'not detected'} | {lat} | "
                   f"{_fmt(t3['max_err_during_rad'])} | {_fmt(t3['max_err_after_rad'])} | {_fmt(t3['reacquire_ms'], '.1f')} | "
                   f"{c['frames_lost']} | {c['frames_corrupt']} | {r['data_lost']} | {'yes' if r['counts_agree'] else 'NO'} |")
    out.append("")
    return "\n".join(out)


def checks(row: dict) -> list[tuple[str, str | None]]:
    """What every row must show, as (check, None when it holds or the reason it does not): the
    fault is detected, nothing put on the bus is missing from the recording, and ``hil report``
    counts from the recording what the node counted."""
    c = row["counters"]
    return [
        ("detected", None if row["detected"] else f"no detector flag and no counter moved (counters {c})"),
        ("recording complete", None if row["data_lost"] == 0 and not row["ids_not_recorded"] else
         f"{row['data_lost']} of {row['frames_sent']} frames sent are not in the recording (by id: {row['ids_not_recorded']})"),
        ("node = report", None if row["counts_agree"] else
         f"the recording counts {row['recording_counts']}, the node {({k: c.get(k) for k in row['recording_counts']})}"),
    ]


def as_json(rows: list[dict]) -> dict:
    return {"base_scenario": BASE, "start_s": START_S, "settle_rad": SETTLE_RAD, "rows": rows}
