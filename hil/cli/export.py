"""``hil export REC.mcap -o FILE.log|.asc|.blf``: the recording's frames in python-can's log
formats, so candump/canplayer, Vector tools and python-can read our recordings. It writes as it
reads, one batch at a time: a recording of any size exports in bounded memory, and a damaged one
as far as it is intact (with warnings)."""

from __future__ import annotations

import json
import sys

import numpy as np

from hil import resources
from hil.analysis import replay
from hil.bus import pycan
from hil.cli.common import POSITIVE_SECONDS, SECONDS, output_file
from hil.cli.progress import megabytes, progress_bar
from hil.errors import UsageError
from hil.recording import framebatch, mcap_io
from hil.recording.model import Pairs


def add_subparser(sub) -> None:
    p = sub.add_parser("export", help="write a recording's frames as candump .log, .asc, .blf (python-can formats)")
    p.add_argument("recording", help="MCAP file")
    p.add_argument("-o", "--output", required=True,
                   help=f"output file; the format follows the suffix ({', '.join(pycan.LOG_SUFFIXES)}, or .mf4: ASAM MDF4, extra hil[mdf])")
    p.add_argument("--start", type=SECONDS, default=0.0, help="skip this many seconds from the first frame")
    p.add_argument("--duration", type=POSITIVE_SECONDS, help="export this many seconds")
    p.add_argument("--ids")
    p.add_argument("--messages")
    p.add_argument("--log-channel", default="can0", help="channel name written into the log (default can0)")
    p.add_argument("--compression", choices=("none", "deflate"),
                   help=".mf4 only: the data blocks as they are (none, the default: fastest, read by every MDF4 tool) or "
                        "deflated (about 40 %% smaller, 1.2-1.4x the time)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def frames_of(fr):
    return (fr.frame(k) for k in range(len(fr)))


def selected_frames(batches, start_s: float = 0.0, duration_s: float | None = None, ids=None):
    """The frames of streamed batches from ``start_s`` after the recording's first frame, for
    ``duration_s``, with an id in ``ids`` (``hil.analysis.replay.select`` on the whole recording),
    a batch at a time: what is written never has to be held."""
    for fr in selected_batches(batches, start_s, duration_s, ids):
        yield from frames_of(fr)


def selected_batches(batches, start_s: float = 0.0, duration_s: float | None = None, ids=None):
    """As :func:`selected_frames`, a :class:`~hil.recording.framebatch.Frames` batch at a time."""
    window = Window(start_s, duration_s, ids)
    for cols in batches:
        if cols[0].size == 0:
            continue
        fr = framebatch.from_columns([cols])
        m = window.mask(fr.t_ns, fr.id)
        yield fr if m is None else fr.select(m)


class Window:
    """``--start``/``--duration`` (seconds after the recording's first frame, the first frame this
    sees) and ``--ids`` over a recording's frames, a batch at a time."""

    def __init__(self, start_s: float = 0.0, duration_s: float | None = None, ids=None):
        self.start_ns = int(start_s * 1e9)
        self.end_ns = None if duration_s is None else int((start_s + duration_s) * 1e9)
        self.ids = None if ids is None else np.asarray(sorted(ids), np.uint32)
        self.t0: int | None = None

    def mask(self, t_ns: np.ndarray, frame_id: np.ndarray) -> np.ndarray | None:
        """Which of these frames are in the window (None: all of them)."""
        if t_ns.size == 0:
            return None
        if self.t0 is None:
            self.t0 = int(t_ns[0])
        m = None
        if self.start_ns > 0:
            m = t_ns >= self.t0 + self.start_ns
        if self.end_ns is not None:
            m = (t_ns < self.t0 + self.end_ns) if m is None else m & (t_ns < self.t0 + self.end_ns)
        if self.ids is not None:
            m = np.isin(frame_id, self.ids) if m is None else m & np.isin(frame_id, self.ids)
        return m


def run(args) -> int:
    if args.output.lower().endswith(".mf4"):
        return _run_mf4(args)
    if args.compression is not None:
        raise UsageError(f"--compression: expected an .mf4 output to compress, but got {args.output!r} "
                         f"({', '.join(pycan.LOG_SUFFIXES)} are written as python-can writes them)")
    pycan.check_log_suffix(args.output)  # before reading a long recording
    output_file("--output", args.output)
    ids = replay.parse_ids(args.ids, args.messages)
    with progress_bar("export", args.json, unit="MB") as p:
        f, batches = mcap_io.stream_recording(args.recording, megabytes(p))  # not MCAP: an error before the output is made
        n = pycan.write_log(args.output, selected_frames(batches, args.start, args.duration, ids), args.log_channel)
    out = {"recording": args.recording, "output": args.output, "frames": n, "warnings": f.warnings}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for w in f.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{n} frames from {args.recording} to {args.output}")
    return 0


def _run_mf4(args) -> int:
    """ASAM MDF4: the bus in the CAN bus-logging layout with the DBC attached, then the decoded
    estimates, truth and fault flags as channel groups of their own, from one read of the
    recording: its frames are written a chunk at a time as the read sorts out what decoding needs."""
    from hil.bus import mdf
    from hil.recording import reader

    mdf.require()
    output_file("--output", args.output)
    ids = replay.parse_ids(args.ids, args.messages)
    window = Window(args.start, args.duration, ids)
    w = None

    def visit(batches) -> None:
        nonlocal w
        for t, fid, fl, ln, payload in batches:
            start = framebatch.payload_starts(ln)
            m = window.mask(t, fid)
            if m is not None:
                t, fid, fl, ln, start = t[m], fid[m], fl[m], ln[m], start[m]
            if t.size == 0:
                continue
            if w is None:
                w = mdf.MF4Writer(args.output, resources.dbc_path(), int(t[0]), framebatch.FLAG_FD, framebatch.FLAG_BRS,
                                  framebatch.FLAG_EXTENDED, args.compression or "none")
            w.write_frames(t, fid, fl, ln, payload, start)

    try:
        with progress_bar("export", args.json, unit="MB") as p:
            try:
                rec = reader.read(args.recording, megabytes(p), visit=visit)
            except reader.TooLarge as e:
                if w is None:
                    raise
                rec, run = None, e  # every frame is written: the decoded channels are what is left out
        f_warnings = [] if rec is None else rec.warnings
        if rec is not None:
            try:
                run = reader.decode(rec, None, "frames")
            except UsageError as e:
                run = e
        if w is None:
            raise UsageError(f"recording: expected frames to export, but {args.recording!r} has none in the selection")
        decoded = _decoded_groups(w, run)
        w.close()
    except BaseException:
        if w is not None:
            w.abort()
        raise
    out = {"recording": args.recording, "output": args.output, "frames": w.frames, "decoded_groups": decoded, "warnings": f_warnings}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for warning in f_warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"{w.frames} frames from {args.recording} to {args.output} (ASAM MDF4 bus logging, DBC attached; decoded: "
          f"{', '.join(decoded) or 'none'})")
    return 0


def _decoded_groups(w, run) -> list[str]:
    """Channel groups a user plots without a DBC: each demodulator's position, velocity,
    acceleration and status flags, and the truth where the recording has TRUTH frames (never
    assumed), as ``hil.<name>.<channel>``. Streams on the same samples (every demodulator that
    answered every envelope frame, and the truth at every sample) share one group, one time
    channel and one ``hil.sample_index``: a raster, as a measurement tool writes one, and a
    third of the bytes of a group each."""
    if isinstance(run, UsageError):  # the bus is exported all the same; say why nothing is decoded
        print(f"warning: decoded channels left out: {run}", file=sys.stderr)
        return []
    # on the sample-time axis (counter x period, as the report reads it), from the receive time of
    # the first envelope sample: the decoded channels line up with the bus frames they came from
    period_ns = 1e9 / run.sample_rate_hz
    t0 = (int(run.t_ns[0]) - int(run.sample_index[0] * period_ns)) if run.t_ns is not None and run.t_ns.size else w.start_ns
    def at(k):
        return Sliced(len(k), lambda a, b: t0 + np.round(np.asarray(k[a:b], np.int64) * period_ns).astype(np.int64))
    members = []  # (name, sample index, channels, what it is)
    for name, st in run.estimates.items():
        if st.sample_index.size == 0:
            continue
        ch = {"position": _wire_values(st.theta_rad, "rad"), "velocity": _wire_values(st.omega_rad_s, "rad/s")}
        if st.alpha_rad_s2 is not None:
            ch["acceleration"] = _wire_values(st.alpha_rad_s2, "rad/s^2")
        if st.status is not None:
            ch["status"] = (Sliced(len(st.status), lambda a, b, c=st.status: np.asarray(c[a:b]).astype(np.uint8)), "")
        members.append((name, st.sample_index, ch, f"demodulator {name}: estimates as the ESTIMATE frames carry them"))
    tr = run.truth
    if tr is not None and tr.sample_index.size:
        members.append(("truth", tr.sample_index, {"theta": _wire_values(tr.theta_rad, "rad"), "omega": _wire_values(tr.omega_rad_s, "rad/s")},
                        f"truth: {run.truth_source}"))
    rasters: list[list] = []
    for m in members:
        same = next((r for r in rasters if _same_samples(r[0][1], m[1])), None)
        if same is None:
            rasters.append([m])
        else:
            same.append(m)
    for r in rasters:
        k = r[0][1]
        if len(r) == 1:
            name, _k, ch, comment = r[0]
            w.add_group(f"hil.{name}", at(k), {**ch, "sample_index": (_index(k), "")}, comment=comment)
            continue
        ch = {f"{name}.{c}": v for name, _k, chans, _c in r for c, v in chans.items()}
        w.add_group("hil", at(k), {**ch, "sample_index": (_index(k), "")}, comment="; ".join(m[3] for m in r))
    return [m[0] for m in members]


def _same_samples(a, b) -> bool:
    """Whether two streams' sample indices are the same samples."""
    return a is b or (len(a) == len(b) and bool(np.array_equal(np.asarray(a), np.asarray(b))))


class Sliced:
    """A column made a slice at a time (``fn(a, b)``): what MF4Writer.add_group takes, so the
    next slice is made while the one before is written."""

    def __init__(self, n: int, fn):
        self.n, self.fn = int(n), fn

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, key: slice) -> np.ndarray:
        a, b, _ = key.indices(self.n)
        return self.fn(a, b)


def _wire_values(col, unit: str) -> tuple:
    """A decoded column as the frames carry it where it is made from them (raw integers and their
    LSB: :class:`hil.recording.model.Pairs`), else its float64 values."""
    if isinstance(col, Pairs) and col.scale is not None and col.offset == 0 and len(col):
        if np.can_cast(np.result_type(col.a.dtype, col.b.dtype), np.int32):  # every value fits, by the signal's type
            return Sliced(len(col), lambda a, b: col.raw(a, b).astype(np.int32)), unit, col.scale
        raw = col.raw(0, len(col))
        if raw.size and -(1 << 31) <= int(raw.min()) and int(raw.max()) < (1 << 31):
            return raw.astype(np.int32), unit, col.scale
    return Sliced(len(col), lambda a, b: np.asarray(col[a:b], np.float64)), unit


def _index(sample_index):
    """The sample index as uint32 where every value fits (the first and last bound it: it counts up)."""
    k = sample_index
    if len(k) and 0 <= int(k[0]) and int(k[-1]) < (1 << 32) and (not isinstance(k, np.ndarray) or bool(np.all(np.diff(k) >= 0))):
        return Sliced(len(k), lambda a, b: np.asarray(k[a:b]).astype(np.uint32))
    return np.asarray(k, np.int64)
