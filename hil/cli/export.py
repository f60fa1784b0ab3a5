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
from hil.cli.progress import progress_bar
from hil.cli.report import megabytes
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
        yield fr.select(m)


def run(args) -> int:
    if args.output.lower().endswith(".mf4"):
        return _run_mf4(args)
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
    """ASAM MDF4: the bus in the CAN bus-logging layout with the DBC attached, written a batch at a
    time, then the decoded estimates, truth and fault flags as channel groups of their own."""
    from hil.bus import mdf
    from hil.recording import reader

    mdf.require()
    output_file("--output", args.output)
    ids = replay.parse_ids(args.ids, args.messages)
    f, batches = mcap_io.stream_recording(args.recording)
    first = None
    w = None
    try:
        for fr in selected_batches(_merged(batches, MF4_BATCHES), args.start, args.duration, ids):
            if len(fr) == 0:
                continue
            if w is None:
                first = int(fr.t_ns[0])
                w = mdf.MF4Writer(args.output, resources.dbc_path(), first, framebatch.FLAG_FD, framebatch.FLAG_BRS,
                                  framebatch.FLAG_EXTENDED)
            w.write_frames(fr.t_ns, fr.id, fr.flags, fr.length, fr.data)
        if w is None:
            raise UsageError(f"recording: expected frames to export, but {args.recording!r} has none in the selection")
        decoded = _decoded_groups(w, _load_decoded(reader, args.recording))
        w.close()
    except BaseException:
        if w is not None:
            w.abort()
        raise
    out = {"recording": args.recording, "output": args.output, "frames": w.frames, "decoded_groups": decoded, "warnings": f.warnings}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for warning in f.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"{w.frames} frames from {args.recording} to {args.output} (ASAM MDF4 bus logging, DBC attached; decoded: "
          f"{', '.join(decoded) or 'none'})")
    return 0


#: recorded batches (~1000 frames each) taken together for one MF4 write: the per-call costs are
#: paid once per ~128 k frames
MF4_BATCHES = 128


def _merged(batches, n: int):
    """The columns of ``n`` consecutive batches at a time as one batch's (the payloads stay one
    concatenation in frame order, which is all :func:`hil.recording.framebatch.from_columns` reads)."""
    group = []
    for cols in batches:
        if cols[0].size:
            group.append(cols)
        if len(group) == n:
            yield tuple(np.concatenate([c[k] for c in group]) for k in range(5))
            group = []
    if group:
        yield tuple(np.concatenate([c[k] for c in group]) for k in range(5))


def _load_decoded(reader, path):
    """The recording decoded (for :func:`_decoded_groups`), or the UsageError that says why not."""
    try:
        return reader.load(path, truth="frames")[1]
    except UsageError as e:
        return e


def _decoded_groups(w, run) -> list[str]:
    """Channel groups a user plots without a DBC: each demodulator's position, velocity and flags,
    and the truth where the recording has TRUTH frames (never assumed)."""
    if isinstance(run, UsageError):  # the bus is exported all the same; say why nothing is decoded
        print(f"warning: decoded channels left out: {run}", file=sys.stderr)
        return []
    names = []
    # on the sample-time axis (counter x period, as the report reads it), from the receive time of
    # the first envelope sample: the decoded channels line up with the bus frames they came from
    period_ns = 1e9 / run.sample_rate_hz
    t0 = (int(run.t_ns[0]) - int(run.sample_index[0] * period_ns)) if run.t_ns is not None and run.t_ns.size else w.start_ns
    at = lambda k: t0 + np.round(np.asarray(k, np.int64) * period_ns).astype(np.int64)  # noqa: E731
    for name, st in run.estimates.items():
        if st.sample_index.size == 0:
            continue
        ch = {"position": _wire_values(st.theta_rad, "rad"), "velocity": _wire_values(st.omega_rad_s, "rad/s"),
              "sample_index": (_index(st.sample_index), "")}
        if st.alpha_rad_s2 is not None:
            ch["acceleration"] = _wire_values(st.alpha_rad_s2, "rad/s^2")
        if st.status is not None:
            ch["status"] = (np.asarray(st.status).astype(np.uint8), "")
        w.add_group(f"hil.{name}", at(st.sample_index), ch, comment=f"demodulator {name}: estimates as the ESTIMATE frames carry them")
        names.append(name)
    tr = run.truth
    if tr is not None and tr.sample_index.size:
        w.add_group("hil.truth", at(tr.sample_index), {"theta": _wire_values(tr.theta_rad, "rad"), "omega": _wire_values(tr.omega_rad_s, "rad/s"),
                                           "sample_index": (_index(tr.sample_index), "")}, comment=f"truth: {run.truth_source}")
        names.append("truth")
    return names


def _wire_values(col, unit: str) -> tuple:
    """A decoded column as the frames carry it where it is made from them (raw integers and their
    LSB: :class:`hil.recording.model.Pairs`), else its float64 values."""
    if isinstance(col, Pairs) and col.scale is not None and col.offset == 0 and len(col):
        raw = col.raw(0, len(col))
        if raw.size and -(1 << 31) <= int(raw.min()) and int(raw.max()) < (1 << 31):
            return raw.astype(np.int32), unit, col.scale
    return np.asarray(col, np.float64), unit


def _index(sample_index) -> np.ndarray:
    k = np.asarray(sample_index, np.int64)
    return k.astype(np.uint32) if k.size and 0 <= int(k.min()) and int(k.max()) < (1 << 32) else k
