"""``hil info REC.mcap [--json]``: what a recording holds: duration, channels, message counts,
metadata, attachments, sequence gaps, and whether the logger finished the file."""

from __future__ import annotations

import json

import numpy as np

from hil.cli.common import number
from hil.protocol import wire
from hil.recording import mcap_io
from hil.recording import reader as recording


def add_subparser(sub) -> None:
    p = sub.add_parser("info", help="duration, channels, message counts, metadata, attachments and gaps of a recording")
    p.add_argument("recording", help="MCAP file")
    p.add_argument("--gap-ms", type=number("a time in ms > 0 and at most 3.6e6", 0.0, 3.6e6, lo_open=True), default=50.0,
                   help="report arrival gaps longer than this (default 50 ms)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def info(path: str, gap_ms: float = 50.0) -> dict:
    f = mcap_io.read_recording(path)
    fr = f.frames
    out = {"path": str(path), "complete": f.complete, "warnings": list(f.warnings), "frames": len(fr),
           "topics": dict(sorted(f.topics.items())), "metadata": f.metadata,
           "attachments": {k: len(v) for k, v in f.attachments.items()}}
    if len(fr):
        t = fr.t_ns
        out["start_ns"], out["end_ns"] = int(t.min()), int(t.max())
        out["duration_s"] = (int(t.max()) - int(t.min())) / 1e9
        ids, counts = np.unique(fr.id, return_counts=True)
        by = {}
        for i, n in zip(ids.tolist(), counts.tolist()):
            m = wire.lookup(i)
            by[m.name if m else f"0x{i:03x} (not in the DBC)"] = n
        out["messages"] = by
        dt = np.diff(np.sort(t))
        big = np.flatnonzero(dt > gap_ms * 1e6)
        out["arrival_gaps"] = [{"after_s": (int(np.sort(t)[k]) - int(t.min())) / 1e9, "gap_ms": float(dt[k] / 1e6)} for k in big[:20]]
        rec = recording.Recording(f.path, fr, f.metadata, f.attachments, f.warnings, f.complete)
        try:
            run = recording.decode(rec)
            out["envelope"] = {k: v for k, v in run.frame_stats.items()} | {"samples": run.n_samples, "sample_rate_hz": run.sample_rate_hz,
                                                                          "contiguous": run.contiguous()}
            out["demodulators"] = list(run.estimates)
        except Exception as e:  # noqa: BLE001 - info describes what is there, it does not judge
            out["envelope"] = {"error": str(e)}
    return out


def run(args) -> int:
    r = info(args.recording, args.gap_ms)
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
    if r.get("demodulators"):
        print(f"demodulators: {', '.join(r['demodulators'])}")
    for g in r.get("arrival_gaps", []):
        print(f"  arrival gap of {g['gap_ms']:.1f} ms after {g['after_s']:.3f} s")
    print("metadata:")
    for name, d in r["metadata"].items():
        for k, v in d.items():
            if k != "data_json":
                print(f"  {name}.{k} = {v}")
    print("attachments: " + ", ".join(f"{k} ({v} bytes)" for k, v in r["attachments"].items()))
    return 0
