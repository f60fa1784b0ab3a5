"""``hil export REC.mcap -o FILE.log|.asc|.blf``: the recording's frames in python-can's log
formats, so candump/canplayer, Vector tools and python-can read our recordings."""

from __future__ import annotations

import json

from hil.analysis import replay
from hil.bus import pycan
from hil.cli.common import POSITIVE_SECONDS, SECONDS
from hil.recording import mcap_io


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


def run(args) -> int:
    pycan.check_log_suffix(args.output)  # before reading a long recording
    f = mcap_io.read_recording(args.recording)
    sel = replay.select(f.frames, args.start, args.duration, replay.parse_ids(args.ids, args.messages))
    n = pycan.write_log(args.output, frames_of(sel), args.log_channel)
    out = {"recording": args.recording, "output": args.output, "frames": n, "warnings": f.warnings}
    print(json.dumps(out, indent=2) if args.json else f"{n} frames from {args.recording} to {args.output}")
    return 0
