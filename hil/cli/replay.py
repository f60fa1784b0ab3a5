"""``hil replay REC.mcap --offline [--set k=v]``: re-run the demodulators on a recording and compare
them with what was recorded live (and the truth); ``hil replay REC.mcap -c vcan0``: put the
recorded frames back on a bus with their original timing, like canplayer."""

from __future__ import annotations

import json
import sys

from hil.analysis import replay, report
from hil.bus import pair
from hil.cli.common import (
    POSITIVE_SECONDS,
    SECONDS,
    add_bus_arguments,
    add_set_argument,
    add_truth_arguments,
    config_from_args,
    held_or_streamed,
    number,
    truth_from_args,
)
from hil.cli.progress import megabytes, progress_bar
from hil.core.metrics import Window
from hil.errors import UsageError
from hil.recording import mcap_io
from hil.recording import reader as recording


def add_subparser(sub) -> None:
    p = sub.add_parser("replay", help="re-run demodulators on a recording (--offline) or replay its frames onto a bus")
    p.add_argument("recording", help="MCAP file")
    p.add_argument("--offline", action="store_true", help="re-run the demodulators offline and compare (no bus)")
    p.add_argument("--process", action="store_true", help="offline: always feed the frames through the live demodulator node")
    add_set_argument(p)
    add_truth_arguments(p)
    g = p.add_argument_group("onto a bus")
    g.add_argument("--rate", type=number("a speed factor from 0 to 1000", 0.0, 1000.0), default=1.0,
                   help="speed factor (2: twice as fast; 0: as fast as possible)")
    g.add_argument("--loop", type=number("a count from 1 to 1000000", 1, 1_000_000, integer=True), default=1, help="play the selection this many times")
    g.add_argument("--start", type=SECONDS, default=0.0, help="skip this many seconds from the first frame")
    g.add_argument("--duration", type=POSITIVE_SECONDS, help="play this many seconds")
    g.add_argument("--ids", help="only these frame ids, e.g. 0x100,0x010")
    g.add_argument("--messages", help="only these DBC messages, e.g. ENVELOPE,CONTROL")
    add_bus_arguments(p, fd_default=True)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _offline(args) -> int:
    cmd = args.commanded_speed
    # the process path has no other way to read it than whole
    held, got = held_or_streamed(lambda foresee: _held(args, foresee), lambda: _streamed(args), can_stream=not args.process)
    if got is not None:
        res, rows, r = got
    else:
        rec, r = held
        scn = rec.scenario(args.overrides, held=False)  # offline() holds the length to the budget where it keeps estimates
        w = scn.window if scn is not None else Window()
        with progress_bar("replay", args.json, unit="block") as p:
            res = replay.offline(rec, r, args.overrides, force_process=args.process, keep=False, window=w, commanded_rad_s=cmd, progress=p,
                                 meanwhile=lambda: replay.recorded_scan(r, w, cmd))
        with progress_bar("compare", args.json, unit="block") as p:
            rows = replay.ab_table(r, res, w, cmd, progress=p)
    out = {"recording": args.recording, "overrides": args.overrides, "path": res.path, "identical": res.identical,
           "compared_samples": res.compared_frames, "truth": r.truth_source, "metrics": rows, "warnings": r.warnings}
    if args.json:
        print(json.dumps(out, indent=2, default=float))
        return 0
    print(f"{args.recording}: replayed offline ({res.path} path){' with ' + ' '.join(args.overrides) if args.overrides else ''}")
    for w_ in r.warnings:
        print(f"warning: {w_}")
    with_truth = r.truth is not None
    if with_truth:
        print(f"{'demodulator':14}{'':10}{'pos AVG':>12}{'pos STD':>12}{'vel AVG':>12}{'vel STD':>12}   same as recorded")
    else:
        print(f"truth: {r.truth_source}: velocity estimates (Table 4), no errors")
        print(f"{'demodulator':14}{'':10}{'vel AVG':>12}{'vel STD':>12}   same as recorded")
    for name, row in rows.items():
        for which in ("recorded", "replayed"):
            m = row[which]
            if m is None:
                continue
            same = "" if which == "recorded" else ("yes" if row["identical"] else ("new" if row["identical"] is None else "no"))
            errors = f"{m['pos_avg']:12.4g}{m['pos_std']:12.4g}" if with_truth else ""
            print(f"{name:14}{which:10}{errors}{m['vel_avg']:12.4g}{m['vel_std']:12.4g}   {same}")
    return 0


def _held(args, foresee: bool = False) -> tuple:
    with progress_bar("read", args.json, unit="MB") as p:
        # the replay compares angles, speeds and accelerations with the recorded ones: not their
        # status, nor when they were received
        return recording.load(args.recording, None, truth_from_args(args), progress=megabytes(p), status=False, latency=False,
                              foresee=foresee)


def _streamed(args) -> tuple | None:
    """A recording too long to hold: the run without its estimates, then replayed as they are
    read, chunk by chunk (:func:`hil.analysis.replay.streamed`), where the run allows it; else
    None."""
    with progress_bar("read", args.json, unit="MB") as p:
        rec, r = recording.load(args.recording, None, truth_from_args(args), progress=megabytes(p), estimates="placing", latency=False)
    scn = rec.scenario(args.overrides, held=False)  # nothing of the run held per sample but what the read holds
    got = None
    if scn is not None and report.streamable(rec, r):
        if not args.json:
            print("note: the recording's estimates do not fit the memory budget: replaying them as they are read", file=sys.stderr)
        with progress_bar("replay", args.json, unit="MB") as p:
            got = replay.streamed(args.recording, rec, r, scn, scn.window, args.commanded_speed, progress=megabytes(p))
    return None if got is None else (*got, r)


def _bus(args) -> int:
    ids = replay.parse_ids(args.ids, args.messages)
    with progress_bar("read", args.json, unit="MB") as p:
        if ids is None or any(not 0 <= i < 2048 for i in ids):
            f = mcap_io.read_recording(args.recording, progress=megabytes(p))
            frames, t0 = f.frames, None
        else:  # only the ids asked for are read
            f = mcap_io.read_channels(args.recording, replay.id_selection(ids), megabytes(p))
            frames, t0 = f.channels["SELECTED"], f.counts.first_t_ns
    for w in f.warnings:
        print(f"warning: {w}")
    sel = replay.select(frames, args.start, args.duration, ids, t0_ns=t0)
    if len(sel) == 0:
        raise UsageError(f"replay: expected frames to play, but the selection from {args.recording!r} is empty")
    cfg = config_from_args(args)
    with pair.open_bus(cfg) as bus:
        r = replay.to_bus(bus, sel, args.rate, args.loop)
    r["bus"] = cfg.as_dict()
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(f"replayed {r['sent']} frames onto {cfg.describe()} ({r['send_errors']} send errors), "
              f"{args.loop} loop(s) at x{args.rate:g}; late p99 {r.get('late_p99_us', 0):.0f} us")
    return 0


def run(args) -> int:
    return _offline(args) if args.offline else _bus(args)
