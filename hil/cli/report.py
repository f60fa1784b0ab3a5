"""``hil report REC.mcap [--out DIR] [--json]``: the Table-2-style comparison of the demodulators
in a recording, frame statistics, latency, figures and a Markdown summary that links them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hil.analysis import report
from hil.cli.common import (
    SECONDS,
    add_measured_bus_arguments,
    add_set_argument,
    add_truth_arguments,
    bus_text,
    held_or_streamed,
    input_file,
    metrics_table,
    output_dir,
    truth_from_args,
    velocity_table,
)
from hil.cli.progress import megabytes, progress_bar
from hil.core.metrics import Window
from hil.recording import reader as recording


def add_subparser(sub) -> None:
    p = sub.add_parser("report", help="Table 2 comparison, frame statistics, latency and figures of a recording")
    p.add_argument("recording", help="MCAP file")
    p.add_argument("--out", type=Path, help="directory for summary.md, summary.json and figures (default: next to the recording)")
    p.add_argument("--start-s", type=SECONDS, help="metric window start in sample time (default: the scenario's)")
    p.add_argument("--no-figures", action="store_true", help="numbers only")
    add_set_argument(p)
    add_truth_arguments(p)
    add_measured_bus_arguments(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    cmd = args.commanded_speed
    src = input_file("recording", args.recording, "an MCAP recording")
    out = output_dir("--out", args.out or src.with_suffix(""))
    held, got = held_or_streamed(lambda foresee: _held(args, foresee), lambda: _streamed(args))
    if held is not None:
        rec, r = held
        w = _window(args, rec)
    else:
        rec, r, w = got
    with progress_bar("report", args.json, unit="block") as p:
        if args.no_figures:
            s = report.summary(r, w, cmd, progress=p)
        else:
            s = report.write(r, out, w, title=f"Report: {Path(args.recording).name}", commanded_rad_s=cmd, progress=p)
    if args.json:
        print(json.dumps(s, indent=2, default=float))
        return 0
    print(f"{args.recording}: {s['samples']} samples, {s['duration_s']:.3f} s at {s['sample_rate_hz']:g} Hz; metrics from {w.start_s:g} s")
    for warning in s["warnings"]:
        print(f"warning: {warning}")
    if s["metrics"]:
        print(metrics_table(s["metrics"]))
    if r.truth is None or cmd is not None:  # what needs no truth: the paper's Table 4
        print(f"truth: {s['truth']}; velocity estimates from {w.start_s:g} s after the first sample received (sample "
              f"{s['window']['from_sample']})")
        print(velocity_table(s["without_truth"]["velocity"], cmd))
    f = s["frame_stats"]
    print(f"frames: {f.get('received')} envelope received, lost {f.get('lost')}, duplicated {f.get('duplicated')}, "
          f"out of order {f.get('out_of_order')}, corrupt {f.get('corrupt')}, unconfirmed {f.get('unconfirmed')}, "
          f"reordered {f.get('reordered')}; {f.get('frames_total')} frames in all, {f.get('unknown_frames')} not in the DBC")
    if s.get("bus"):
        print(bus_text(s["bus"]))
    lat = s["latency"]
    if lat.get("count"):
        print(f"latency (envelope on the bus to estimate on the bus): p50 {lat['p50_us']:.0f} us, p99 {lat['p99_us']:.0f} us, "
              f"p99.9 {lat['p999_us']:.0f} us, max {lat['max_us']:.0f} us")
    if "files" in s:
        print(f"report: {s['files']['summary']}")
    return 0


def _window(args, rec) -> Window:
    scn = rec.scenario(args.overrides, held=False)  # the report scans the run a block at a time
    w = scn.window if scn is not None else Window()
    if args.start_s is not None:
        w = Window(start_s=args.start_s, end_s=w.end_s, settle_pos_rad=w.settle_pos_rad, settle_vel_rad_s=w.settle_vel_rad_s)
    return w


def _held(args, foresee: bool = False) -> tuple:
    with progress_bar("read", args.json, unit="MB") as p:
        return recording.load(args.recording, args.overrides, truth_from_args(args), progress=megabytes(p), foresee=foresee,
                              bus_bitrates=(args.bitrate, args.data_bitrate), accelerations=False, status=False)  # it shows neither


def _streamed(args) -> tuple | None:
    """A recording whose estimates are too long to hold: the run without them, then its scan made
    as they are read again, chunk by chunk (:func:`hil.analysis.report.streamed`), where the run
    allows it; else None."""
    with progress_bar("read", args.json, unit="MB") as p:
        rec, r = recording.load(args.recording, args.overrides, truth_from_args(args), progress=megabytes(p), estimates="placing",
                                bus_bitrates=(args.bitrate, args.data_bitrate), latency=False)
    if not report.streamable(rec, r):
        return None
    if not args.json:
        print("note: the recording's estimates do not fit the memory budget: reporting them as they are read", file=sys.stderr)
    w = _window(args, rec)
    with progress_bar("scan", args.json, unit="block") as p:
        if not report.streamed(args.recording, rec, r, w, args.commanded_speed, progress=p, figures=not args.no_figures):
            return None
    return rec, r, w
