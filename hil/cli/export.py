"""``hil export REC.mcap -o FILE.log|.asc|.blf``: the recording's frames in python-can's log
formats, so candump/canplayer, Vector tools and python-can read our recordings. It writes as it
reads, one batch at a time: a recording of any size exports in bounded memory, and a damaged one
as far as it is intact (with warnings)."""

from __future__ import annotations

import json
import sys

import numpy as np

from hil.analysis import replay
from hil.bus import pycan
from hil.cli.common import POSITIVE_SECONDS, SECONDS, output_file
from hil.recording import framebatch, mcap_io


def add_subparser(sub) -> None:
    p = sub.add_parser("export", help="write a recording's frames as candump .log, .asc, .blf (python-can formats)")
    p.add_argument("recording", help="MCAP file")
    p.add_argument("-o", "--output", required=True, help=f"output file; the format follows the suffix ({', '.join(pycan.LOG_SUFFIXES)})")
    p.add_argument("--start", type=SECONDS, default=0.0, help="skip this many seconds from the first frame")
    p.add_argument("--duration", type=POSITIVE_SECONDS, help="export this many seconds")
    p.add_argument("--ids")
    p.add_argument("--messages")
    p.add_argument("--log-channel", default="can0", help="channel name written into the log (default can0)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def frames_of(fr):
    return (fr.frame(k) for k in range(len(fr)))


def selected_frames(batches, start_s: float = 0.0, duration_s: float | None = None, ids=None):
    """The frames of streamed batches from ``start_s`` after the recording's first frame, for
    ``duration_s``, with an id in ``ids`` (``hil.analysis.replay.select`` on the whole recording),
    a batch at a time: what is written never has to be held."""
    t0 = None
    for cols in batches:
        if cols[0].size == 0:
            continue
        fr = framebatch.from_columns([cols])
        if t0 is None:
            t0 = int(fr.t_ns[0])
        m = fr.t_ns >= t0 + int(start_s * 1e9)
        if duration_s is not None:
            m &= fr.t_ns < t0 + int((start_s + duration_s) * 1e9)
        if ids is not None:
            m &= np.isin(fr.id, list(ids))
        yield from frames_of(fr.select(m))


def run(args) -> int:
    pycan.check_log_suffix(args.output)  # before reading a long recording
    output_file("--output", args.output)
    ids = replay.parse_ids(args.ids, args.messages)
    f, batches = mcap_io.stream_recording(args.recording)  # not MCAP: an error before the output is made
    n = pycan.write_log(args.output, selected_frames(batches, args.start, args.duration, ids), args.log_channel)
    out = {"recording": args.recording, "output": args.output, "frames": n, "warnings": f.warnings}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for w in f.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{n} frames from {args.recording} to {args.output}")
    return 0
