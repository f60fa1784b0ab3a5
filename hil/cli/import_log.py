"""``hil import FILE.log -o REC.mcap [--scenario S]``: a python-can log (for example a candump log
taken from a real board) into an MCAP recording that replay and report accept."""

from __future__ import annotations

import json
from pathlib import Path

from hil import scenario
from hil.bus import config, pycan
from hil.cli.common import add_set_argument
from hil.recording.session import recorder_for


def add_subparser(sub) -> None:
    p = sub.add_parser("import", help="a candump .log / .asc / .blf file into an MCAP recording")
    p.add_argument("log", help=f"python-can log file ({', '.join(pycan.LOG_SUFFIXES)})")
    p.add_argument("-o", "--output", required=True, help="MCAP file to write")
    p.add_argument("--scenario", help="the scenario the log was taken with (gives truth and the demodulator slots)")
    add_set_argument(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    scn = scenario.load(args.scenario, args.overrides) if args.scenario else None
    frames = list(pycan.read_log(args.log))  # read it all first: a bad file writes nothing
    cfg = config.BusConfig("import", Path(args.log).name, source="file")
    with recorder_for(Path(args.output), cfg, scn, overrides=args.overrides) as rec:
        for i in range(0, len(frames), 256):
            rec.write_batch(frames[i:i + 256])
    out = {"log": args.log, "output": args.output, "frames": len(frames), "scenario": scn.name if scn else None}
    print(json.dumps(out, indent=2) if args.json else f"{len(frames)} frames from {args.log} to {args.output}")
    return 0
