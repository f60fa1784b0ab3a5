"""Replaying recordings.

Offline replay re-runs the demodulators on a recording's envelope samples, by sample counter, and
compares what they give with the estimates recorded live and with the truth. It is process replay
in openpilot's sense: the recorded frames go, in arrival order, through the same
:class:`~hil.live.demodulator.DemodulatorNode` that ran live (so gaps, duplicates and late frames
are handled exactly as they were), and its ESTIMATE frames are compared with the recorded ones,
raw integer for raw integer. A clean recording (every frame once, in order) takes a fast path: the
core's batch demodulation over all samples, which gives bit-identical estimates (the core's
block-size invariance, tested) at tens of millions of samples per second.

The fast path runs a block at a time: each block of envelope samples is demodulated, compared with
the recorded estimates and added to the metrics (:class:`hil.analysis.report.Tables`), so with
``keep=False`` (what ``hil replay`` asks) an hour's replayed estimates are never held; the
demodulators of a long run then run in processes of their own (forked: they read the run the
parent decoded), one each.

Bus replay (:func:`to_bus`) re-emits recorded frames with their original timing, like canplayer.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from hil.analysis import forking, report
from hil.analysis.report import compare, velocity_stats
from hil.core.demodulators import DemodulatorBank, build_demodulator
from hil.errors import UsageError
from hil.protocol import wire
from hil.recording import framebatch
from hil.recording.framebatch import Frames
from hil.recording.model import Pairs, Run, Stream, blocks, same_index
from hil.recording.reader import Recording

#: samples per block of the fast path
REPLAY_BLOCK = 1 << 16


@dataclass
class Replayed:
    run: Run  # the run with the *replayed* estimates (none kept: ``keep=False``)
    path: str  # "batch", "process" or "streamed" (:func:`streamed`)
    identical: dict  # name -> True/False (raw equality with the recorded estimates), absent for new ones
    compared_frames: dict  # name -> recorded estimate samples compared
    metrics: dict | None = None  # keep=False: name -> the replayed stream's Table 2 metrics (Table 4 without truth)
    alpha: dict | None = None  # keep=True: name -> the replayed acceleration estimates (rad/s^2), per sample of its stream


def _process(scn, rec: Recording, chunk: int = 64) -> dict:
    """Feed the recorded ENVELOPE and CONTROL frames, in their order, through a fresh
    DemodulatorNode; its in-process estimates."""
    from hil.bus.interface import Frame
    from hil.live.demodulator import DemodulatorNode

    node = DemodulatorNode(scn, estimate_every=1, fd=True, keep=True, warm_up=False)
    env, ctl = rec.channels[wire.ENVELOPE], rec.control()
    at = np.searchsorted(ctl.before, np.arange(len(env) + 1), side="left")  # CONTROL frames before ENVELOPE frame j: ctl[:at[j]]

    def frame(fr: Frames, k: int) -> Frame:
        n, fl = int(fr.length[k]), int(fr.flags[k])
        return Frame(int(fr.id[k]), bytes(fr.data[k, :n]), bool(fl & 2), int(fr.t_ns[k]), bool(fl & 1), bool(fl & 4), bool(fl & 8))

    batch, c = [], 0
    for j in range(len(env) + 1):
        while c < at[j]:
            batch.append(frame(ctl, c))
            c += 1
        if j < len(env):
            batch.append(frame(env, j))
        if len(batch) >= chunk or (j == len(env) and batch):
            node.update(batch[-1].t_ns, batch)
            batch = []
    a = node.store.arrays()
    return {"sample_index": a["sample_index"], **{n: (a[f"theta_rad.{n}"], a[f"omega_rad_s.{n}"], a[f"alpha_rad_s2.{n}"]) for n in node.slots}}


def _compare(new: Stream, recorded: Stream) -> tuple[bool, int]:
    """(raw equality with the recorded estimates at their samples, samples compared)."""
    lsb_a, lsb_v = wire.angle_lsb_rad(), wire.velocity_lsb_rad_s()
    new_idx, rec_idx = np.asarray(new.sample_index), np.asarray(recorded.sample_index)
    pos = np.searchsorted(new_idx, rec_idx)
    pos = np.clip(pos, 0, max(new_idx.size - 1, 0))
    ok = new_idx[pos] == rec_idx
    got_a = wire.angle_raw(np.asarray(new.theta_rad)[pos[ok]])
    got_v = wire.velocity_raw(np.asarray(new.omega_rad_s)[pos[ok]])
    rec_a = np.rint(np.asarray(recorded.theta_rad)[ok] / lsb_a).astype(np.int64)
    rec_v = np.rint(np.asarray(recorded.omega_rad_s)[ok] / lsb_v).astype(np.int64)
    return bool(ok.all() and np.array_equal(got_a, rec_a) and np.array_equal(got_v, rec_v)), int(ok.sum())


def _recorded_raw(col, a: int, b: int, lsb: float) -> np.ndarray:
    """The recorded estimates a..b-1 as the integers on the wire: the frames' own where the column
    is made from them (:class:`hil.recording.model.Pairs`), else rint(value / LSB), which is that
    integer again (|raw| < 2^31: the error of value / LSB is far below a half)."""
    if isinstance(col, Pairs) and col.scale is not None:
        return col.raw(a, b)
    return np.rint(np.asarray(col[a:b]) / lsb).astype(np.int64)


def _batch_group(scn, names: list, run: Run, keep: bool, window, commanded_rad_s, progress=None) -> dict:
    """The demodulators ``names`` over the run's samples a block at a time, in one compiled call
    per block (:class:`hil.core.demodulators.DemodulatorBank`, bit-identical to each one's own
    ``process``, which is block-size invariant): each compared with the recorded stream of its
    name block by block (raw integer for raw integer, the quantisation compiled:
    :func:`hil.protocol.wire.estimate_raw`) where that stream has the run's samples, and,
    without ``keep``, its metrics added as it goes. Returns {name: {"identical", "compared",
    "metrics", "theta", "omega", "flags"}}."""
    demods = [build_demodulator(scn.demodulators[n], scn.sample_rate_hz, n, scn.detection, scn.correction) for n in names]
    n = run.n_samples
    recorded = {nm: run.estimates.get(nm) for nm in names}
    inline = {nm: r is not None and same_index(r.sample_index, run.sample_index) for nm, r in recorded.items()}
    # the recorded accelerations are compared too, where the frames carry them
    with_alpha = {nm: inline[nm] and recorded[nm].alpha_rad_s2 is not None for nm in names}
    bank = DemodulatorBank(demods, acceleration=keep or any(with_alpha.values()))
    lsb_a, lsb_v, lsb_acc = wire.angle_lsb_rad(), wire.velocity_lsb_rad_s(), wire.acceleration_lsb_rad_s2()
    tables = None if keep else {nm: report.Tables(run, window, commanded_rad_s) for nm in names}
    truth = run.truth if (tables is not None and run.truth is not None and same_index(run.truth.sample_index, run.sample_index)) else None
    out = {nm: ({"theta": np.empty(n), "omega": np.empty(n), "flags": np.empty(n, np.uint16), "alpha": np.empty(n)} if keep else {})
           for nm in names}
    same = dict.fromkeys(names, True)
    spans = list(blocks(n, REPLAY_BLOCK))
    for i, (a, b) in enumerate(spans):
        th, om, fl = bank.process(np.asarray(run.y_s[a:b]), np.asarray(run.y_c[a:b]))
        angle, rate = wire.estimate_raw(th, om)
        tt = (np.asarray(truth.theta_rad[a:b]), np.asarray(truth.omega_rad_s[a:b])) if truth is not None else ()
        for p, nm in enumerate(names):
            if keep:
                o = out[nm]
                o["theta"][a:b], o["omega"][a:b], o["flags"][a:b], o["alpha"][a:b] = th[p], om[p], fl[p], bank.alpha[p]
            if inline[nm] and same[nm]:
                same[nm] = (np.array_equal(angle[p], _recorded_raw(recorded[nm].theta_rad, a, b, lsb_a))
                            and np.array_equal(rate[p], _recorded_raw(recorded[nm].omega_rad_s, a, b, lsb_v))
                            and (not with_alpha[nm] or np.array_equal(wire.acceleration_raw(bank.alpha[p]),
                                                                      _recorded_raw(recorded[nm].alpha_rad_s2, a, b, lsb_acc))))
            if tables is not None:
                tables[nm].add(a, th[p], om[p], *tt)
        if progress is not None:
            progress(i + 1, len(spans))
    for nm in names:
        if inline[nm]:
            out[nm]["identical"], out[nm]["compared"] = same[nm], n
        if tables is not None:
            out[nm]["metrics"] = tables[nm].metrics() if run.truth is not None else tables[nm].velocity()
    return out


#: processes the fast path's demodulators of a long run may use
WORKERS = forking.WORKERS


def offline(rec: Recording, run: Run, overrides: list[str] | None = None, force_process: bool = False, keep: bool = True,
            window=None, commanded_rad_s: float | None = None, progress=None, meanwhile=None) -> Replayed:
    """Re-run the demodulators (the recorded configuration, then ``overrides``) on the recording.

    ``keep`` False: the replayed estimates are not kept (``Replayed.run`` has none); instead
    ``Replayed.metrics`` holds each one's Table 2 metrics over ``window`` (Table 4 velocity
    statistics, about ``commanded_rad_s``, where the run has no truth), what :func:`ab_table`
    needs. ``progress(done, total)``: the blocks demodulated (of the first demodulator, on the
    fast path). ``meanwhile()``: work of the caller's that this process does while a forked
    replay worker is still demodulating (the groups are uneven: the first, here, ends first), if
    the replay forks one (:func:`recorded_scan`, say)."""
    scn = rec.scenario(overrides, held=False)
    if scn is None:
        raise UsageError(f"{rec.path}: expected the scenario the recording was made with (attachment), but it has none; "
                         "import it with --scenario")
    if window is None:
        window = scn.window
    metrics = None
    fast = not force_process and run.clean() and rec.starts() <= 1
    if keep or not fast:
        rec.scenario(overrides)  # every sample's estimates held (kept, or the live node's store): the run's length is held to the budget
    if fast:
        names = list(scn.demodulators)
        idx = run.sample_index
        stream = not keep and run.n_samples > report.SMALL and (run.truth is None or same_index(run.truth.sample_index, idx)) and all(
            same_index(s.sample_index, idx) for n, s in run.estimates.items() if n in scn.demodulators)
        # a long run's demodulators in as many processes as there are cores (at most two groups:
        # each group decodes the envelope and the truth once for all of its demodulators)
        k = min(WORKERS, 2, len(names)) if stream else 1
        groups = [names[i * len(names) // k:(i + 1) * len(names) // k] for i in range(k)]
        jobs = [(scn, g, run, not stream, window, commanded_rad_s, progress if i == 0 else None) for i, g in enumerate(groups)]
        results = None
        if len(jobs) > 1:
            DemodulatorBank([build_demodulator(c, scn.sample_rate_hz, None, scn.detection, scn.correction)
                             for c in scn.demodulators.values()]).process(
                np.zeros(2), np.ones(2))  # load the compiled kernels here once, not in every child
            results = forking.forked(_batch_group, jobs, meanwhile)
        if results is None:
            results = [_batch_group(*job) for job in jobs]
        got = {nm: r for res in results for nm, r in res.items()}
        streams = {} if stream else {n: Stream(idx, r["theta"], r["omega"], r["flags"]) for n, r in got.items()}
        alpha = None if stream else {n: r["alpha"] for n, r in got.items()}
        if stream:
            metrics = {n: r["metrics"] for n, r in got.items() if r["metrics"] is not None}
        path = "batch"
    else:
        out = _process(scn, rec)
        pidx = out.pop("sample_index")
        streams = {n: Stream(pidx, th, om) for n, (th, om, _al) in out.items()}
        alpha = {n: al for n, (_th, _om, al) in out.items()}
        got = {}
        path = "process"
    identical, compared = {}, {}
    for name, recorded in run.estimates.items():
        r = got.get(name)
        if r is not None and "identical" in r:
            identical[name], compared[name] = r["identical"], r["compared"]
        elif name in streams:
            identical[name], compared[name] = _compare(streams[name], recorded)
    replayed = dataclasses.replace(run, estimates=streams, latency_ns=None, warnings=list(run.warnings))
    if not keep and metrics is None:  # held after all (a short run, or one the blocks cannot follow): its metrics now
        metrics = compare(replayed, window) if run.truth is not None else velocity_stats(replayed, window, commanded_rad_s)
        replayed = dataclasses.replace(replayed, estimates={})
    return Replayed(replayed, path, identical, compared, metrics, alpha if keep else None)


#: blocks the streamed replay's demodulators may run ahead of the recorded estimates read
REPLAY_AHEAD = 4


def _put(q: queue.Queue, item, stop: threading.Event) -> bool:
    """Put ``item`` on ``q`` as soon as there is room, unless ``stop`` is set first (False)."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.05)
            return True
        except queue.Full:
            continue
    return False


def streamed(path, rec: Recording, run: Run, scn, window, commanded_rad_s: float | None = None, progress=None):
    """The fast path of :func:`offline` with ``keep=False`` and :func:`ab_table` in one pass over
    the file's ESTIMATE streams (:func:`hil.recording.reader.stream_estimates`), for a run
    :func:`hil.analysis.report.streamable` says it can take (``run`` decoded without the estimates, ``scn`` the
    scenario to replay): each block of the run is demodulated, compared with the recorded
    estimates (raw integer for raw integer) and added to the replayed metrics as soon as the
    recorded estimates of that block have been read, and the recorded estimates to theirs, then
    let go, so neither is ever held whole (an hour's recorded rows were 1.5 GB). The same
    numbers as ``offline`` then ``ab_table`` (the same blocks: the replay's and the report
    scan's). Returns (Replayed, the ab_table rows), or None where a stream's counters turn out not
    to be the envelope's in turn (the caller then reads the run whole)."""
    from hil.recording import reader

    n, s0 = run.n_samples, run.sample_index.start
    slot_names = rec.slot_names(rec.scenario(held=False))  # as decoding names them
    recorded = {k: slot_names[k] for k in range(wire.MAX_ESTIMATE_SLOTS) if rec.counts.standard[wire.frame_id(wire.estimate_name(k))]}
    names = list(scn.demodulators)
    compared = [nm for nm in names if nm in recorded.values()]
    demods = [build_demodulator(scn.demodulators[nm], scn.sample_rate_hz, nm, scn.detection, scn.correction) for nm in names]
    bank = DemodulatorBank(demods, acceleration=bool(compared))
    truth = run.truth
    replayed = {nm: report.Tables(run, window, commanded_rad_s) for nm in names}
    # the recorded streams' metrics by the report's scan (ab_table's recorded_scan): its blocks, its commanded speed
    scan = report.Scan(run, tuple(recorded.values()), window, None if truth is not None else commanded_rad_s, None, False, False)
    scan.stream()
    bufs = {k: reader.EstimateBuffer(s0, n) for k in recorded}
    by_name = {nm: bufs[k] for k, nm in recorded.items()}
    same = dict.fromkeys(compared, True)
    at = {"replay": 0}  # the next sample the replay's blocks have not compared
    # the demodulators run ahead in a thread of their own (the compiled bank lets go of the GIL),
    # a few blocks ahead at most, while this one reads the recorded estimates they are compared with
    done: queue.Queue = queue.Queue(maxsize=REPLAY_AHEAD)
    stop = threading.Event()

    def demodulate() -> None:
        try:
            for a, b in blocks(n, REPLAY_BLOCK):
                th, om, _fl = bank.process(np.asarray(run.y_s[a:b]), np.asarray(run.y_c[a:b]))
                angle, rate = wire.estimate_raw(th, om)
                accel = [wire.acceleration_raw(bank.alpha[p]) if nm in same else None for p, nm in enumerate(names)]
                tt = (np.asarray(truth.theta_rad[a:b]), np.asarray(truth.omega_rad_s[a:b])) if truth is not None else ()
                for p, nm in enumerate(names):
                    replayed[nm].add(a, th[p], om[p], *tt)
                if not _put(done, (a, b, angle, rate, accel), stop):
                    return
        except BaseException as e:  # noqa: BLE001 - raised again where the blocks are taken
            _put(done, e, stop)

    def ready(upto: int) -> None:
        """Every block of either kind that ends by sample ``upto``."""
        while at["replay"] < n and min(at["replay"] + REPLAY_BLOCK, n) <= upto:
            item = done.get()
            if isinstance(item, BaseException):
                raise item
            a, b, angle, rate, accel = item
            for p, nm in enumerate(names):
                if nm in same and same[nm]:
                    buf = by_name[nm]
                    same[nm] = (np.array_equal(angle[p], buf.take("theta", a, b, True)) and np.array_equal(rate[p], buf.take("omega", a, b, True))
                                and np.array_equal(accel[p], buf.take("alpha", a, b, True)))
            at["replay"] = b
        scanned = scan.add_ready(by_name, upto)
        for buf in bufs.values():
            buf.drop(min(at["replay"], scanned))

    chunks = reader.stream_estimates(path, progress)[1] if bufs else None  # no recorded estimates: nothing to read again
    worker = threading.Thread(target=demodulate, name="replay-demodulate", daemon=True)
    worker.start()
    try:
        for got in chunks or ():
            for k, c in got.items():
                if k in bufs and not bufs[k].push(c):
                    return None  # not one frame per envelope frame in turn: decoding would place it otherwise
            ready(min((b.hi for b in bufs.values()), default=n))
        if any(b.hi != n for b in bufs.values()):
            return None
        ready(n)
    finally:
        if chunks is not None:
            chunks.close()
        stop.set()
        worker.join()
        scan.finish()
    metrics = {nm: (t.metrics() if truth is not None else t.velocity()) for nm, t in replayed.items()}
    metrics = {nm: m for nm, m in metrics.items() if m is not None}
    res = Replayed(dataclasses.replace(run, estimates={}, latency_ns=None, warnings=list(run.warnings)), "streamed",
                   {nm: same[nm] for nm in recorded.values() if nm in same}, {nm: n for nm in recorded.values() if nm in same}, metrics)
    rec_metrics = scan.metrics if truth is not None else scan.velocity
    rows = {}
    for name in dict.fromkeys([nm for nm, m in rec_metrics.items() if m is not None] + list(metrics)):
        rows[name] = {"recorded": rec_metrics.get(name), "replayed": metrics.get(name), "identical": res.identical.get(name)}
    return res, rows


def recorded_scan(run: Run, window, commanded_rad_s: float | None = None, progress=None) -> None:
    """The long run's scan of the recorded estimates that :func:`ab_table` reads (kept on the
    run, so done once: here, or while a forked replay worker is at work, ``offline``'s
    ``meanwhile``)."""
    report._scan(run, window, report.ANY if run.truth is not None else commanded_rad_s, progress, spectra=False)


def ab_table(run: Run, replayed: Replayed, window, commanded_rad_s: float | None = None, progress=None) -> dict:
    """Metrics of the recorded (live) estimates and of the replayed ones, side by side: the
    Table 2 errors where the run has truth, else the Table 4 velocity statistics (the replayed
    ones as :func:`offline` computed them with ``keep=False``, for the same window).
    ``progress(done, total)``: the blocks of a long run's scan of the recorded estimates."""
    recorded_scan(run, window, commanded_rad_s, progress)
    if run.truth is not None:
        live = compare(run, window)
        new = replayed.metrics if replayed.metrics is not None else compare(replayed.run, window)
    else:
        live = velocity_stats(run, window, commanded_rad_s)
        new = replayed.metrics if replayed.metrics is not None else velocity_stats(replayed.run, window, commanded_rad_s)
    rows = {}
    for name in list(dict.fromkeys(list(live) + list(new))):
        rows[name] = {"recorded": live.get(name), "replayed": new.get(name), "identical": replayed.identical.get(name)}
    return rows


# --- onto a bus -------------------------------------------------------------------------------

def id_selection(ids) -> framebatch.Selection:
    """A read of the standard frames with these (11-bit) ids only, as one channel, SELECTED."""
    return framebatch.Selection((framebatch.Channel("SELECTED", tuple(sorted(int(i) for i in ids)), 8),))


def select(frames: Frames, start_s: float = 0.0, duration_s: float | None = None, ids=None, t0_ns: int | None = None) -> Frames:
    """Frames from ``start_s`` after the first frame (of the recording: ``t0_ns``, when
    ``frames`` are only some of its frames), for ``duration_s``, with an id in ``ids``."""
    if len(frames) == 0:
        return frames
    t0 = int(frames.t_ns[0]) if t0_ns is None else int(t0_ns)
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
