"""``hil info REC.mcap [--json]``: what a recording holds: duration, channels, message counts,
metadata, attachments, sequence gaps, the bus measured, and whether the logger finished the file.
It reads the file once: a recording of any size is described, one whose frames are too large to
hold is not decoded (a warning says so), and a damaged one is described as far as it is intact."""

from __future__ import annotations

import json

import numpy as np

from hil.cli.common import DEFAULT_BITRATE, DEFAULT_DATA_BITRATE, add_measured_bus_arguments, bus_text, number
from hil.cli.progress import megabytes, progress_bar
from hil.protocol import busload, wire
from hil.recording import framebatch, mcap_io
from hil.recording import reader as recording


def add_subparser(sub) -> None:
    p = sub.add_parser("info", help="duration, channels, message counts, metadata, attachments and gaps of a recording")
    p.add_argument("recording", help="MCAP file")
    p.add_argument("--gap-ms", type=number("a time in ms > 0 and at most 3.6e6", 0.0, 3.6e6, lo_open=True), default=50.0,
                   help="report arrival gaps longer than this (default 50 ms)")
    add_measured_bus_arguments(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


#: arrival gaps listed, at most (the first ones)
MAX_GAPS = 20


class _Stream:
    """What hil info takes of every frame as the file is read, a chunk's batches at a time: first
    and last receive time, the first MAX_GAPS arrival gaps over ``gap_ns`` (from the newest frame
    so far: a batch in time order continues the last), and the bus measured
    (:class:`hil.protocol.busload.MeasuredBus`)."""

    def __init__(self, gap_ns: float, bus: busload.MeasuredBus):
        self.gap_ns, self.bus = gap_ns, bus
        self.t_min = self.t_max = None
        self.gaps: list = []  # (time of the frame before the gap, gap ns), in arrival order

    def visit(self, batches: list) -> None:
        cols = framebatch.joined(batches)
        if cols is None:
            return
        t, ids, fl, ln = cols
        framebatch.add_to_bus(self.bus, t, ids, fl, ln)
        lo, hi = int(t.min()), int(t.max())
        if len(self.gaps) < MAX_GAPS:
            # in time order throughout (the common case): one difference over the chunk's frames;
            # else batch by batch, each sorted, as the newest time so far moves on
            for ts in ([t] if bool(np.all(np.diff(t) >= 0)) else [np.sort(b[0]) for b in batches]):
                if len(self.gaps) >= MAX_GAPS:
                    break
                seq = ts if self.t_max is None else np.concatenate([np.array([self.t_max], np.int64), ts])
                dt = np.diff(seq)
                self.gaps.extend((int(seq[k]), int(dt[k])) for k in np.flatnonzero(dt > self.gap_ns)[:MAX_GAPS - len(self.gaps)])
                self.t_max = int(ts[-1]) if self.t_max is None else max(self.t_max, int(ts[-1]))
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)


def info(path: str, gap_ms: float = 50.0, bitrate: float = DEFAULT_BITRATE, data_bitrate: float = DEFAULT_DATA_BITRATE,
         progress=None) -> dict:
    """What the recording holds, in one pass: counts, times, gaps and the bus are taken chunk by
    chunk as the file is read, so any size is described; the frames decoding needs are kept
    (only those: :func:`hil.recording.reader.selection`) and the envelope decoded where they fit
    the memory budget (:func:`hil.recording.mcap_io.memory_budget_bytes`). ``progress(done,
    total)``: bytes of the file read."""
    seen = _Stream(gap_ms * 1e6, busload.MeasuredBus(bitrate, data_bitrate, wire.bench_internal_ids()))
    budget = mcap_io.memory_budget_bytes()
    f = mcap_io.read_channels(path, recording.selection(), progress, visit=seen.visit, over_budget="drop")
    warnings = list(f.warnings)
    out = {"path": str(path), "complete": f.complete, "warnings": warnings, "frames": f.frame_count,
           "topics": dict(sorted(f.topics.items())), "metadata": f.metadata,
           "attachments": {k: len(v) for k, v in f.attachments.items()}}
    if seen.t_min is None:
        return out
    t_min, t_max = seen.t_min, seen.t_max
    out["start_ns"], out["end_ns"] = t_min, t_max
    out["duration_s"] = (t_max - t_min) / 1e9
    by = {}
    for i, n in f.counts.by_id().items():
        m = wire.lookup(i)
        by[m.name if m else f"0x{i:03x} (not in the DBC)"] = n
    out["messages"] = by
    out["arrival_gaps"] = [{"after_s": (t0 - t_min) / 1e9, "gap_ms": g / 1e6} for t0, g in seen.gaps]
    out["bus"] = recording.beside_budget(seen.bus.result(), f.metadata)
    if f.channels is None:
        why = (f"not decoded: holding the frames decoding reads needs more than {f.over_budget / 1e6:.0f} MB, over the memory "
               f"budget of {budget / 1e6:.0f} MB (half this machine's memory); counts and gaps were streamed")
        warnings.append(f"envelope {why}")
        out["envelope"] = {"error": why}
        return out
    out.update(_decoded(f, warnings))
    return out


def _decoded(f, warnings: list) -> dict:
    """The envelope's statistics and the demodulators; a scenario the recording carries that does
    not decode is left out (with a warning) rather than losing the frames' description."""
    rec = recording.Recording(f.path, None, f.metadata, f.attachments, f.warnings, f.complete, f.channels, f.counts)
    has_scenario = "scenario" in f.metadata or rec.scenario_text() is not None
    try:
        run = recording.decode(rec)
    except Exception as e:  # noqa: BLE001 - info describes what is there, it does not judge
        if not has_scenario:
            return {"envelope": {"error": str(e)}}
        bare = recording.Recording(f.path, None, {k: v for k, v in f.metadata.items() if k != "scenario"},
                                   {k: v for k, v in f.attachments.items() if not k.endswith(".toml")}, f.warnings, f.complete,
                                   f.channels, f.counts)
        try:
            run = recording.decode(bare)
        except Exception:  # noqa: BLE001 - the first error is the one that says what is wrong
            return {"envelope": {"error": str(e)}}
        warnings.append(f"the recording's scenario is not usable ({type(e).__name__}: {e}): decoded without it")
    return {"envelope": dict(run.frame_stats) | {"samples": run.n_samples, "sample_rate_hz": run.sample_rate_hz,
                                                 "contiguous": run.contiguous()},
            "demodulators": list(run.estimates)}


def run(args) -> int:
    with progress_bar("read", args.json, unit="MB") as p:
        r = info(args.recording, args.gap_ms, args.bitrate, args.data_bitrate, megabytes(p))
    if args.json:
        print(json.dumps(r, indent=2, default=str))
        return 0
    print(f"{r['path']}: {'complete' if r['complete'] else 'TRUNCATED (no summary)'}, {r['frames']} frames"
          + (f", {r['duration_s']:.3f} s" if "duration_s" in r else ""))
    for w in r["warnings"]:
        print(f"  warning: {w}")
    print("channels:")
    for topic, n in r["topics"].items():
        print(f"  {topic:28} {n:>10} messages")
    if r.get("messages"):
        print("frames by message:")
        for name, n in r["messages"].items():
            print(f"  {name:28} {n:>10}")
    env = r.get("envelope", {})
    if "samples" in env:
        print(f"envelope: {env['samples']} samples at {env['sample_rate_hz']:g} Hz; lost {env['lost']}, duplicated {env['duplicated']}, "
              f"out of order {env['out_of_order']} frames")
    elif "error" in env:
        print(f"envelope: {env['error']}")
    if r.get("demodulators"):
        print(f"demodulators: {', '.join(r['demodulators'])}")
    for g in r.get("arrival_gaps", []):
        print(f"  arrival gap of {g['gap_ms']:.1f} ms after {g['after_s']:.3f} s")
    if "bus" in r:
        print(bus_text(r["bus"]))
    print("metadata:")
    for name, d in r["metadata"].items():
        for k, v in d.items():
            if k != "data_json":
                print(f"  {name}.{k} = {v}")
    print("attachments: " + ", ".join(f"{k} ({v} bytes)" for k, v in r["attachments"].items()))
    return 0
