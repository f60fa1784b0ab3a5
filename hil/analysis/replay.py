"""Replaying recordings.

Offline replay re-runs the demodulators on a recording's envelope samples, by sample counter, and
compares what they give with the estimates recorded live and with the truth. It is process replay
in openpilot's sense: the recorded frames go, in arrival order, through the same
:class:`~hil.live.demodulator.DemodulatorNode` that ran live (so gaps, duplicates and late frames
are handled exactly as they were), and its ESTIMATE frames are compared with the recorded ones,
raw integer for raw integer. A clean recording (every frame once, in order) takes a fast path: the
core's batch demodulation over all samples, which gives bit-identical estimates (the core's
block-size invariance, tested) at tens of millions of samples per second.

Bus replay (:func:`to_bus`) re-emits recorded frames with their original timing, like canplayer.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from hil import offline as offline_mod
from hil.analysis.report import compare, velocity_stats
from hil.errors import UsageError
from hil.protocol import columns, wire
from hil.recording.framebatch import Frames
from hil.recording.model import Run, Stream
from hil.recording.reader import Recording


@dataclass
class Replayed:
    run: Run  # the run with the *replayed* estimates
    path: str  # "batch" or "process"
    identical: dict  # name -> True/False (raw equality with the recorded estimates), absent for new ones
    compared_frames: dict  # name -> recorded estimate samples compared


def _clean(run: Run) -> bool:
    f = run.frame_stats
    return run.contiguous() and f.get("lost", 0) == 0 and f.get("duplicated", 0) == 0 and f.get("out_of_order", 0) == 0


def _starts(frames: Frames) -> int:
    """How many START commands the recording holds (a second START resets the demodulator)."""
    m = frames.id == wire.frame_id(wire.CONTROL)
    if not m.any():
        return 0
    cmd = columns.raw_columns(wire.CONTROL, frames.payloads(m, 8))["CtlCommand"]
    return int(np.count_nonzero(cmd == wire.COMMANDS["START"]))


def _process(scn, frames: Frames, chunk: int = 64) -> dict:
    """Feed the recorded frames through a fresh DemodulatorNode; its in-process estimates."""
    from hil.live.demodulator import DemodulatorNode

    node = DemodulatorNode(scn, estimate_every=1, fd=True, keep=True, warm_up=False)
    env, ctl = wire.frame_id(wire.ENVELOPE), wire.frame_id(wire.CONTROL)
    keep = np.flatnonzero((frames.id == env) | (frames.id == ctl))
    batch = []
    for k in keep:
        batch.append(frames.frame(k))
        if len(batch) >= chunk:
            node.update(int(frames.t_ns[k]), batch)
            batch = []
    if batch:
        node.update(int(frames.t_ns[keep[-1]]), batch)
    a = node.store.arrays()
    return {"sample_index": a["sample_index"], **{n: (a[f"theta_rad.{n}"], a[f"omega_rad_s.{n}"]) for n in node.slots}}


def offline(rec: Recording, run: Run, overrides: list[str] | None = None, force_process: bool = False) -> Replayed:
    """Re-run the demodulators (the recorded configuration, then ``overrides``) on the recording."""
    scn = rec.scenario(overrides)
    if scn is None:
        raise UsageError(f"{rec.path}: expected the scenario the recording was made with (attachment), but it has none; "
                         "import it with --scenario")
    if not force_process and _clean(run) and _starts(rec.frames) <= 1:
        est = offline_mod.demodulate_all(scn, run)  # a Run carries y_s, y_c like Samples
        idx = run.sample_index
        streams = {n: Stream(idx, e.theta_rad, e.omega_rad_s, e.flags) for n, e in est.items()}
        path = "batch"
    else:
        out = _process(scn, rec.frames)
        idx = out.pop("sample_index")
        streams = {n: Stream(idx, th, om) for n, (th, om) in out.items()}
        path = "process"
    identical, compared = {}, {}
    lsb_a, lsb_v = wire.angle_lsb_rad(), wire.velocity_lsb_rad_s()
    for name, recorded in run.estimates.items():
        new = streams.get(name)
        if new is None:
            continue
        pos = np.searchsorted(new.sample_index, recorded.sample_index)
        pos = np.clip(pos, 0, max(new.sample_index.size - 1, 0))
        ok = new.sample_index[pos] == recorded.sample_index
        got_a = wire.angle_raw(new.theta_rad[pos[ok]])
        got_v = wire.velocity_raw(new.omega_rad_s[pos[ok]])
        rec_a = np.rint(recorded.theta_rad[ok] / lsb_a).astype(np.int64)
        rec_v = np.rint(recorded.omega_rad_s[ok] / lsb_v).astype(np.int64)
        identical[name] = bool(ok.all() and np.array_equal(got_a, rec_a) and np.array_equal(got_v, rec_v))
        compared[name] = int(ok.sum())
    replayed = dataclasses.replace(run, estimates=streams, latency_ns=None, warnings=list(run.warnings))
    return Replayed(replayed, path, identical, compared)


def ab_table(run: Run, replayed: Replayed, window, commanded_rad_s: float | None = None) -> dict:
    """Metrics of the recorded (live) estimates and of the replayed ones, side by side: the
    Table 2 errors where the run has truth, else the Table 4 velocity statistics."""
    if run.truth is not None:
        live, new = compare(run, window), compare(replayed.run, window)
    else:
        live = velocity_stats(run, window, commanded_rad_s)
        new = velocity_stats(replayed.run, window, commanded_rad_s)
    rows = {}
    for name in list(dict.fromkeys(list(live) + list(new))):
        rows[name] = {"recorded": live.get(name), "replayed": new.get(name), "identical": replayed.identical.get(name)}
    return rows


# --- onto a bus -------------------------------------------------------------------------------

def select(frames: Frames, start_s: float = 0.0, duration_s: float | None = None, ids=None) -> Frames:
    """Frames from ``start_s`` after the first frame, for ``duration_s``, with an id in ``ids``."""
    if len(frames) == 0:
        return frames
    t0 = int(frames.t_ns[0])
    m = frames.t_ns >= t0 + int(start_s * 1e9)
    if duration_s is not None:
        m &= frames.t_ns < t0 + int((start_s + duration_s) * 1e9)
    if ids is not None:
        m &= np.isin(frames.id, list(ids))
    return frames.select(m)


def to_bus(bus, frames: Frames, rate: float = 1.0, loops: int = 1, clock=time.monotonic_ns, sleep=time.sleep) -> dict:
    """Send ``frames`` with their recorded spacing divided by ``rate`` (``rate`` 0: as fast as
    possible), ``loops`` times. Returns counts and the pacing error (how late frames left)."""
    if rate < 0:
        raise UsageError(f"--rate: expected a rate >= 0 (0: as fast as possible), but got {rate!r}")
    if loops < 1:
        raise UsageError(f"--loop: expected a count >= 1, but got {loops!r}")
    sent = errors = 0
    late_ns = []
    n = len(frames)
    if n == 0:
        return {"sent": 0, "send_errors": 0, "loops": loops}
    rel = (frames.t_ns - frames.t_ns[0]).astype(np.int64)
    span = int(rel[-1]) + (int(np.median(np.diff(rel))) if n > 1 else 0)
    start = clock()
    for lp in range(loops):
        for k in range(n):
            if rate > 0:
                due = start + int((lp * span + int(rel[k])) / rate)
                now = clock()
                if due > now:
                    sleep((due - now) / 1e9)
                else:
                    late_ns.append(now - due)
            f = frames.frame(k)
            ok = bus.send(f.frame_id, f.data, f.fd)
            sent += ok
            errors += not ok
    late = np.asarray(late_ns if late_ns else [0])
    return {"sent": sent, "send_errors": errors, "loops": loops, "frames_per_loop": n,
            "late_p99_us": float(np.percentile(late, 99) / 1e3), "late_max_us": float(late.max() / 1e3)}


def parse_ids(text: str | None, messages: str | None) -> set | None:
    """``--ids 0x100,0x200`` and/or ``--messages ENVELOPE,CONTROL`` -> a set of frame ids (None: all)."""
    ids = set()
    if text:
        for item in text.split(","):
            try:
                ids.add(int(item, 0))
            except ValueError:
                raise UsageError(f"--ids: expected frame ids like 0x100,0x200, but got {item!r}") from None
    if messages:
        for name in messages.split(","):
            try:
                ids.add(wire.frame_id(name.strip()))
            except KeyError:
                names = ", ".join(m.name for m in wire.database().messages)
                raise UsageError(f"--messages: expected DBC message names ({names}), but got {name!r}") from None
    return ids or None
