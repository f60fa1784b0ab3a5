"""``hil import FILE.log -o REC.mcap [--scenario S]``: a python-can log (for example a candump log
taken from a real board) into an MCAP recording that replay and report accept.

The log is streamed into the recording (:class:`hil.bus.pycan.LogFile`: one text line or one BLF
container in memory at a time, then batches of ``BATCH_FRAMES``), so a bad frame is found only when
it is reached: then the partial recording is removed and nothing is left behind. The output is
checked before any of that. A log that ends inside an object (a cut BLF file) is imported up to
there with a warning and exit 0, as ``hil info`` reads a truncated MCAP; docs/import.md. On a
terminal a bar on stderr shows how much of the file has been read (not with ``--json``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hil import scenario
from hil.bus import config, pycan
from hil.cli.common import add_set_argument, output_file
from hil.cli.progress import megabytes, progress_bar
from hil.errors import UsageError
from hil.recording.session import recorder_for

#: frames handed to the recorder at once (it gathers them into /can/frames records itself)
BATCH_FRAMES = 256


def add_subparser(sub) -> None:
    p = sub.add_parser("import", help="a candump .log / .asc / .blf / .csv / .trc file into an MCAP recording")
    p.add_argument("log", help=f"python-can log file ({', '.join(pycan.LOG_SUFFIXES)}), or an ASAM MDF4 bus logging file (.mf4, extra hil[mdf])")
    p.add_argument("-o", "--output", required=True, help="MCAP file to write (a name that is taken gets -1, -2, ...: the real one is printed)")
    p.add_argument("--scenario", help="the scenario the log was taken with (gives truth and the demodulator slots)")
    add_set_argument(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


class _MF4Log:
    """An .mf4 file's CAN data frames with the interface of :class:`hil.bus.pycan.LogFile`."""

    def __init__(self, path):
        from hil.bus import mdf
        from hil.bus.interface import Frame
        from hil.recording import framebatch
        from hil.recording.framebatch import FIXED_BYTES_PER_FRAME
        from hil.resources import memory_budget_bytes

        mdf.require()
        if not Path(path).is_file():
            raise UsageError(f"log file: expected an existing regular file, but got {str(path)!r}")
        self._cols = mdf.read_frames(path, framebatch.FLAG_FD, framebatch.FLAG_BRS, framebatch.FLAG_EXTENDED,
                                     memory_budget_bytes() // (FIXED_BYTES_PER_FRAME + 64))
        self._frame = Frame
        self._fd_bit, self._brs_bit, self._ext_bit = framebatch.FLAG_FD, framebatch.FLAG_BRS, framebatch.FLAG_EXTENDED
        self.skipped = {"error_frames": 0, "remote_frames": 0}
        self.warnings: list[str] = []
        self.truncated = False
        self.size_bytes = Path(path).stat().st_size
        self._done = 0  # frames yielded

    @property
    def bytes_read(self) -> int:
        """The share of the file's bytes its frames so far stand for (asammdf read them all at once)."""
        n = self._cols[0].size
        return self.size_bytes * self._done // n if n else self.size_bytes

    def __iter__(self):
        t, ids, flags, length, data = self._cols
        for k in range(t.size):
            self._done = k
            fl = int(flags[k])
            yield self._frame(int(ids[k]), bytes(data[k, :int(length[k])]), bool(fl & self._fd_bit), int(t[k]),
                              bool(fl & self._ext_bit), bool(fl & self._brs_bit))


def run(args) -> int:
    log = _MF4Log(args.log) if args.log.lower().endswith(".mf4") else pycan.read_log(args.log)  # exists, with a known suffix
    path = output_file("--output", args.output, "an MCAP file name")
    scn = scenario.load(args.scenario, args.overrides) if args.scenario else None
    cfg = config.BusConfig("import", Path(args.log).name, source="file")
    rec = recorder_for(path, cfg, scn, overrides=args.overrides)
    try:
        with rec, progress_bar("import", args.json, unit="MB") as bar:
            p = megabytes(bar)
            batch = []
            for frame in log:
                batch.append(frame)
                if len(batch) == BATCH_FRAMES:
                    rec.write_batch(batch)
                    batch = []
                    if p is not None:
                        p(log.bytes_read, log.size_bytes)
            rec.write_batch(batch)
            if p is not None:
                p(log.size_bytes, log.size_bytes)
        if rec.frames == 0:
            skipped = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in log.skipped.items() if n)
            raise UsageError(f"log file: expected at least one CAN data frame, but {args.log!r} has none"
                             + (f" (skipped {skipped})" if skipped else ""))
    except BaseException:
        rec.path.unlink(missing_ok=True)  # a partial or empty import is no recording
        raise
    for w in log.warnings:
        print(f"warning: {w}", file=sys.stderr)
    out = {"log": args.log, "output": str(rec.path), "frames": rec.frames, "skipped": log.skipped,
           "truncated": log.truncated, "warnings": log.warnings, "scenario": scn.name if scn else None}
    skipped = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in log.skipped.items() if n)
    human = f"{rec.frames} frames from {args.log} to {rec.path}" + (f" (skipped {skipped})" if skipped else "") \
        + (" (TRUNCATED log: see the warning)" if log.truncated else "")
    print(json.dumps(out, indent=2) if args.json else human)
    return 0
