"""A bench recording decoded into a :class:`~hil.recording.model.Run`.

The frames come from the recording's ``/can/frames`` batches through
:mod:`hil.recording.mcap_io`; here they are decoded by the DBC
with numpy (:mod:`hil.protocol.columns`), ENVELOPE's E2E CRC checked for all of them at once
(:mod:`hil.protocol.e2e`), sequence-checked, and matched with the scenario the recording carries as
an attachment (which gives the exact truth for every sample).

The sequence check is the live demodulator's own (:class:`hil.protocol.sequence.Sequence`), fed
what the demodulator is fed in the order it came: the ENVELOPE frames, the CONTROL frames it obeys
(START, RESET, STOP, CONFIGURE, for DEMOD or all) and the sender's STATUS pages with its frame
counts. So the counts here (received, processed, lost, duplicated, out of order, corrupt,
unconfirmed, reordered) are the ones a demodulator that heard the same frames reports. The 8-bit
EnvCounter is unwrapped by receive time at the recording's sample rate, and near the first TRUTH
frame's 32-bit index when nothing else says where the stream starts; ESTIMATE's 16-bit counters
are unwrapped against the previous one.

A recording made with the ENVELOPE layout before the E2E protection (a 16-bit sample counter, no
CRC), or with another layout of TRUTH or ESTIMATE (hil-2's velocity range), carries that DBC as its
attachment: it is refused with a one-line error, not mis-decoded.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from hil import scenario as scenario_mod
from hil.core import kernels
from hil.core.resolver import electrical
from hil.errors import TooLarge, UsageError
from hil.protocol import busload, columns, counters, e2e, sequence, wire
from hil.recording import framebatch
from hil.recording.framebatch import Frames
from hil.recording.model import Arange, Column, Pairs, Run, Stepped, Stream, trajectory_columns

#: what decoding reads from a recording: ENVELOPE (every standard frame of its id, for the
#: sequence check), the frames the sequence check obeys (CONTROL, the senders' STATUS) in their
#: order among the ENVELOPE frames, TRUTH, the ESTIMATE streams (receive times only for slot 0's
#: latency; the bytes their signals cover) and ESTIMATE_BOARD. Every other frame is counted, by
#: id, and not held.
_ACCELERATIONS = ("EstAcceleration0", "EstAcceleration1")
_HEAD = ("EstCounter", "EstStatus", "EstFaults")  # an ESTIMATE frame's bytes before its estimates


def _estimate_rows(msg: str, accelerations: bool, status: bool) -> dict:
    """How an ESTIMATE stream's rows are held (framebatch.Channel's keep, skip and side)."""
    leave_out = () if accelerations else _ACCELERATIONS
    keep = wire.covered_bytes(msg, leave_out)
    if status:
        return {"keep": keep}
    counter = wire.covered_bytes(msg, tuple(s.name for s in wire.message(msg).signals if s.name != "EstCounter"))
    return {"keep": keep, "skip": wire.first_byte(msg, leave_out + _HEAD), "side": counter}


def selection(estimates: bool | str = True, accelerations: bool = True, status: bool = True, latency: bool = True) -> framebatch.Selection:
    """The channels :func:`decode` reads (``estimates`` False: none of the ESTIMATE streams;
    ``"placing"``: of each stream only what places a run with no TRUTH frame (its first whole
    frame, in the counts) and its counters (held apart, as steps where they step evenly), its rows
    one byte, an hour's 54 MB: for a reader that takes the estimates chunk by chunk afterwards
    (:func:`stream_estimates`);
    ``accelerations`` False: their rows end before the accelerations, an hour's 444 MB less, for
    a command that shows none; ``status`` False: their rows start at the estimates, without the
    status and faults, the counters held apart for decoding (:func:`load` lets them go after),
    an hour's 216 MB less; ``latency`` False: no estimate receive times, so no latency, an hour's
    144 MB less)."""
    fid = wire.frame_id
    ch = [framebatch.Channel(wire.ENVELOPE, (fid(wire.ENVELOPE),), wire.message(wire.ENVELOPE).length),
          framebatch.Channel("EVENTS", (fid(wire.CONTROL), fid(wire.status_name("SIM")), fid(wire.status_name("BOARD"))), 8,
                             ordered=True),
          framebatch.Channel(wire.TRUTH, (fid(wire.TRUTH),), wire.message(wire.TRUTH).length, times=False, meta=False)]
    if estimates == "placing":
        for k in range(wire.MAX_ESTIMATE_SLOTS):
            rows = _estimate_rows(wire.estimate_name(k), accelerations, False)
            ch.append(framebatch.Channel(wire.estimate_name(k), (fid(wire.estimate_name(k)),), wire.message(wire.estimate_name(k)).length,
                                         times=False, meta=False, keep=rows["skip"] + 1, skip=rows["skip"], side=rows["side"]))
    elif estimates:
        ch += [framebatch.Channel(wire.estimate_name(k), (fid(wire.estimate_name(k)),), wire.message(wire.estimate_name(k)).length,
                                  times=k == 0 and latency, meta=False, **_estimate_rows(wire.estimate_name(k), accelerations, status))
               for k in range(wire.MAX_ESTIMATE_SLOTS)]
    if estimates:
        ch.append(framebatch.Channel("ESTIMATE_BOARD", (fid("ESTIMATE_BOARD"),), wire.message("ESTIMATE_BOARD").length, meta=False,
                                     **({"keep": 1, "times": False} if estimates == "placing" else {})))
    return framebatch.Selection(tuple(ch), anchor=wire.ENVELOPE)


class Recording:
    """What a recording file holds, before decoding: its metadata, attachments, warnings, and
    the frames decoding reads (``channels``: one :class:`Frames` per channel of
    :func:`selection`, with ``counts`` of every frame by id). Made from a file by :func:`load`
    (which reads only those channels) or from frames held whole (``frames``; the channels are
    then taken from them). ``frames`` of a loaded recording reads the whole file again when asked
    for: nothing on the way to a report or a replay needs it."""

    def __init__(self, path: str, frames: Frames | None = None, metadata: dict | None = None, attachments: dict | None = None,
                 warnings: list | None = None, complete: bool = True, channels: dict | None = None, counts=None):
        if frames is None and channels is None:
            raise ValueError("a Recording needs its frames or its channels")
        self.path = path
        self._frames = frames
        self.metadata = {} if metadata is None else metadata
        self.attachments = {} if attachments is None else attachments
        self.warnings = [] if warnings is None else warnings
        self.complete = complete
        self._channels, self._counts = channels, counts

    @property
    def frames(self) -> Frames:
        if self._frames is None:
            from hil.recording import mcap_io

            self._frames = mcap_io.read_recording(self.path).frames
        return self._frames

    @property
    def channels(self) -> dict:
        if self._channels is None:
            self._channels, self._counts = framebatch.channels_of(self._frames, selection())
        return self._channels

    @property
    def counts(self) -> framebatch.Counts:
        if self._counts is None:
            self._channels, self._counts = framebatch.channels_of(self._frames, selection())
        return self._counts

    def held_bytes(self) -> int:
        """What the read holds, as its memory budget counts it: the channels' columns (side bytes
        held as steps as the bytes they stand for) and the attachments."""
        cols = [c for f in self.channels.values() for c in (f.t_ns, f.flags, f.length, f.data, f.before) if c is not None]
        cols += [f.id for f in self.channels.values() if f.id.ndim and f.id.strides[0]]  # one id a channel: no column
        sides = [f.side.n * f.side.width if isinstance(f.side, framebatch.Steps) else f.side.nbytes
                 for f in self.channels.values() if f.side is not None]
        return sum(c.nbytes for c in cols) + sum(sides) + sum(len(v) for v in self.attachments.values())

    def scenario_text(self) -> tuple[str, str] | None:
        for name, data in self.attachments.items():
            if name.endswith(".toml"):
                return name, data.decode("utf-8", "replace")
        return None

    def slots(self) -> list[str]:
        text = self.metadata.get("scenario", {}).get("demodulator_slots", "")
        out = {}
        for item in filter(None, text.split(",")):
            k, _, name = item.partition("=")
            out[int(k)] = name
        return [out[k] for k in sorted(out)]

    def slot_names(self, scn) -> list[str]:
        """The name of each ESTIMATE_k stream, k = 0 .. MAX_ESTIMATE_SLOTS - 1: the demodulator
        the recording says ran in slot k (:meth:`slots`), else the k-th of ``scn`` (a scenario or
        None), else ``slot{k}``."""
        slots = self.slots() or (list(scn.demodulators) if scn is not None else [])
        return [slots[k] if k < len(slots) else f"slot{k}" for k in range(wire.MAX_ESTIMATE_SLOTS)]

    def control(self) -> Frames:
        """The CONTROL frames decoding read (among the other events), in their order."""
        ev = self.channels["EVENTS"]
        return ev.select(ev.id == wire.frame_id(wire.CONTROL))

    def starts(self) -> int:
        """How many START commands the recording holds (a second START resets the demodulator)."""
        ctl = self.control()
        if len(ctl) == 0:
            return 0
        cmd = columns.raw_columns(wire.CONTROL, ctl.data[:, :8], ("CtlCommand",))["CtlCommand"]
        return int(np.count_nonzero(cmd == wire.COMMANDS["START"]))

    def overrides(self) -> list[str]:
        import json

        text = self.metadata.get("scenario", {}).get("overrides", "")
        return json.loads(text) if text else []

    def scenario(self, overrides: list[str] | None = None, held: bool = True):
        """The scenario the recording was made with, then ``overrides`` on top; None when it carries
        none. The effective scenario is in the metadata as JSON (file plus the run's overrides);
        older files have only the TOML attachment and the list of overrides. ``held`` False: for a
        caller that holds no per-sample result of the whole run (decoding, whose arrays the read's
        budget bounds; a replay that keeps no estimates): the run's length is then not held to the
        memory budget that a simulated or replayed run held whole is
        (:data:`hil.scenario.loader.BYTES_PER_SAMPLE`)."""
        import json
        import tomllib

        found = self.scenario_text()
        text = found[1] if found else ""
        data_json = self.metadata.get("scenario", {}).get("data_json")
        if data_json:
            data = json.loads(data_json)
        elif found is not None:
            try:
                data = scenario_mod.apply_overrides(tomllib.loads(text), self.overrides())
            except tomllib.TOMLDecodeError as e:
                raise UsageError(f"{self.path}: attachment {found[0]}: expected a scenario TOML, but got an error: {e}") from None
        else:
            return None
        return scenario_mod.from_dict(scenario_mod.apply_overrides(data, list(overrides or [])), None, text, held=held)


def _standard(frames: Frames) -> np.ndarray:
    return (frames.flags & (framebatch.FLAG_EXTENDED | framebatch.FLAG_ERROR)) == 0


def _rows(fr: Frames, name: str) -> np.ndarray:
    """A channel's payload rows, at least as wide as the bytes message ``name``'s signals cover
    (zero padded)."""
    width = wire.covered_bytes(name)
    d = fr.data
    if d.shape[1] < width:
        d = np.pad(d, ((0, 0), (0, width - d.shape[1])))
    return d


def check_envelope_layout(rec: Recording) -> None:
    """UsageError when the recording carries a DBC whose ENVELOPE is not this one's (the layout
    before the E2E protection: a 16-bit sample counter in bytes 0-1, no CRC), or that lays any
    other message decoding reads out otherwise (:func:`hil.protocol.wire.other_layout`: hil-2's
    velocity scale)."""
    dbc = rec.attachments.get("hil.dbc")
    if dbc is None:
        return
    text = dbc.decode("utf-8", "replace")
    if not wire.envelope_layout_matches(text):
        raise UsageError(f"{rec.path}: uses the old ENVELOPE layout (a 16-bit sample counter, no CRC, by its attached hil.dbc); "
                         "expected the E2E-protected layout of this hil (docs/wire-integrity.md)")
    # the rest of what decoding reads: hil-2 carried velocities at 1e-6 rad/s (+-2147 rad/s) and no
    # acceleration; read by today's scales they would be ten times too large
    other = wire.other_layout(text)
    if other is not None:
        raise UsageError(f"{rec.path}: uses an old wire layout ({other}, by its attached hil.dbc); "
                         f"expected {wire.dbc_version()}'s (protocols/README.md)")


@dataclass
class EnvelopeSequence:
    """What the sequence check made of a recording's ENVELOPE frames (the last run of it)."""

    position: np.ndarray  # positions, among the recording's ENVELOPE frames, of the frames processed, in order (or a Column)
    frame: np.ndarray  # their full frame indices (or a Column)
    counts: dict  # hil.protocol.sequence.Sequence.summary()
    runs: int  # runs begun by START / RESET / CONFIGURE (0: none seen)


def _events(ev: Frames) -> list:
    """(ENVELOPE frames before it, kind, arguments) of the frames the sequence check obeys, in
    recording order: CONTROL commands for the demodulator (target ALL or DEMOD: "control",
    (command, rate Hz)) and the senders' STATUS pages 0 (StFramesSent) and 2 (StFramesLost)
    ("sender", (node, sent, lost))."""
    if len(ev) == 0:
        return []
    ok = ev.length == 8
    rows = _rows(ev, wire.CONTROL)[:, :8]
    ctl_id = wire.frame_id(wire.CONTROL)
    names = {c: n for n, c in wire.COMMANDS.items()}
    demod = wire.NODE_IDS["DEMOD"]
    by_id = {wire.frame_id(wire.status_name(n)): n for n in ("SIM", "BOARD")}
    out = []
    ctl = np.flatnonzero(ok & (ev.id == ctl_id))
    if ctl.size:
        v = columns.raw_columns(wire.CONTROL, rows[ctl], ("CtlCommand", "CtlTarget", "CtlSampleRateHz"))
        out += [(int(g), "control", (names.get(int(c)), float(r)), int(ev.before[g]))
                for g, c, tgt, r in zip(ctl, v["CtlCommand"], v["CtlTarget"], v["CtlSampleRateHz"]) if int(tgt) in (0, demod) and int(c) in names]
    for fid, node in by_id.items():
        st = np.flatnonzero(ok & (ev.id == fid))
        if not st.size:
            continue
        name = wire.status_name(node)
        page = rows[st, 0]
        for pg, sig in ((wire.STATUS_PAGES["TX"], "StFramesSent"), (wire.STATUS_PAGES["LOSS"], "StFramesLost")):
            at = st[page == pg]
            if not at.size:
                continue
            lay = columns._signal(name, sig)
            vals = columns.raw_signal(name, rows[at], sig).astype(np.int64) * lay.scale + lay.offset
            for g, v in zip(at.tolist(), vals.tolist()):
                out.append((g, "sender", (node, int(v) if sig == "StFramesSent" else None, int(v) if sig == "StFramesLost" else None),
                            int(ev.before[g])))
    out.sort()  # recording order (positions in the channel)
    return [(j, kind, arg, int(ev.t_ns[g])) for g, kind, arg, j in out]


#: ENVELOPE frames offered to the sequence check per call: its output for them (three int64
#: arrays) is held only until it is folded into runs
SPAN = 1 << 18


class _Accepted:
    """The (position, frame) of the processed ENVELOPE frames of one run, as arrays or, for the
    stretches where both count up by one (every frame in order), as (position, frame, count)."""

    def __init__(self):
        self.parts: list = []

    def add(self, items: np.ndarray, frames: np.ndarray) -> None:
        n = int(items.size)
        if n == 0:
            return
        if int(items[-1]) - int(items[0]) == n - 1 and int(frames[-1]) - int(frames[0]) == n - 1 \
                and (n < 3 or (bool(np.all(np.diff(items) == 1)) and bool(np.all(np.diff(frames) == 1)))):
            last = self.parts[-1] if self.parts else None
            if isinstance(last, tuple) and len(last) == 3 and last[0] + last[2] == int(items[0]) and last[1] + last[2] == int(frames[0]):
                self.parts[-1] = (last[0], last[1], last[2] + n)
            else:
                self.parts.append((int(items[0]), int(frames[0]), n))
        else:
            self.parts.append((items.astype(np.int64), frames.astype(np.int64)))

    def shift(self, d: int) -> None:
        """The sequence was moved by ``d`` frames (a sender's count placed it)."""
        self.parts = [(p[0], p[1] + d, p[2]) if len(p) == 3 else (p[0], p[1] + d) for p in self.parts]

    @property
    def count(self) -> int:
        return sum(p[2] if len(p) == 3 else int(p[0].size) for p in self.parts)

    def result(self) -> tuple:
        if len(self.parts) == 1 and len(self.parts[0]) == 3:
            a, f, n = self.parts[0]
            return Arange(a, n), Arange(f, n)
        pos = [np.arange(p[0], p[0] + p[2], dtype=np.int64) if len(p) == 3 else p[0] for p in self.parts]
        fr = [np.arange(p[1], p[1] + p[2], dtype=np.int64) if len(p) == 3 else p[1] for p in self.parts]
        z = np.zeros(0, np.int64)
        return (np.concatenate(pos) if pos else z), (np.concatenate(fr) if fr else z.copy())


def _quiet(seq: sequence.Sequence) -> bool:
    """The state in which a sender's STATUS changes nothing but the sender's count: placed,
    nothing held, a frame expected."""
    return seq.placed and seq.held is None and seq.expected is not None


def envelope_sequence(frames, sample_rate_hz: float | None, anchor_frame: int | None = None) -> EnvelopeSequence:
    """Run the demodulator's sequence check (:class:`hil.protocol.sequence.Sequence`) over a
    recording's frames (a :class:`Frames` of them all, or the channels of :func:`selection`), in
    their order: ENVELOPE frames (intact: classic, DLC 8, CRC right), the CONTROL frames the
    demodulator obeys, the senders' STATUS counts. A START, RESET or a CONFIGURE that changes the
    rate begins a new run, as in the node; the last run with frames processed is what is
    returned. ``sample_rate_hz`` None: the counter alone unwraps (no time).

    The frames go through the state machine's vectorised path (:meth:`Sequence.offer_many`), a
    span at a time. A sender's STATUS splits a span only where it can change something: between
    two of them, while the stream is in order and placed, the spans are offered whole and the
    STATUS applied after (a STATUS then only updates the sender's count); the state is kept
    before, and if the counts show the span was not all in order, it is offered again the exact
    way, split at every STATUS."""
    ch = frames if isinstance(frames, dict) else framebatch.channels_of(frames, selection(estimates=False))[0]
    env = ch[wire.ENVELOPE]
    n_env = len(env)
    payload = _rows(env, wire.ENVELOPE)[:, :e2e.PAYLOAD_BYTES]
    valid = np.empty(n_env, bool)
    for a in range(0, n_env, SPAN):
        b = min(n_env, a + SPAN)
        valid[a:b] = e2e.valid_rows(payload[a:b], env.length[a:b], wire.envelope_data_id()) & ((env.flags[a:b] & framebatch.FLAG_FD) == 0)
    counter = columns.raw_signal(wire.ENVELOPE, payload, "EnvCounter")
    t = env.t_ns
    events = _events(ch["EVENTS"])

    rate = sample_rate_hz
    bits = wire.envelope_counter_bits()

    def period(r):
        return None if r is None else wire.SAMPLES_PER_ENVELOPE * 1e9 / r

    seq = sequence.Sequence(period(rate), bits, None, anchor_frame)
    done = None  # (accepted, counts) of the last finished run with frames processed
    acc = _Accepted()
    runs = 0
    k = 0

    def offer(j: int) -> None:
        """The ENVELOPE frames k .. j-1, a span at a time."""
        nonlocal k
        while k < j:
            e = min(j, k + SPAN)
            items, fr, _missing = seq.offer_many(t[k:e], counter[k:e], valid[k:e], k)
            acc.add(items, fr)
            k = e

    def finish():
        nonlocal done, acc
        if acc.count:
            done = (acc, seq.summary())
        acc = _Accepted()

    def sender(arg, t_ns):
        node, sent, lost = arg
        before = seq.realigned
        rel = seq.sender_report(node, sent=sent, lost=lost, t_ns=t_ns)
        if seq.realigned != before:  # the sender's count placed a stream joined mid-run: this run's frames move
            acc.shift(seq.realigned - before)
        if rel:
            acc.add(np.array([r.item for r in rel], np.int64), np.array([r.frame for r in rel], np.int64))

    i = 0
    while i < len(events):
        j, kind, arg, t_ns = events[i]
        if kind == "sender" and _quiet(seq):
            # the STATUS frames up to the next CONTROL (or a span's worth), taken together
            last = i
            while last + 1 < len(events) and events[last + 1][1] == "sender" and events[last + 1][0] - k <= SPAN:
                last += 1
            jl = events[last][0]
            if last > i and jl > k:
                kept, kept_acc, k0 = copy.deepcopy(seq), _Accepted(), k
                kept_acc.parts = list(acc.parts)  # its parts are never changed in place
                c0 = dataclasses.replace(seq.counts)
                offer(jl)
                c = seq.counts
                n_valid = int(np.count_nonzero(valid[k0:jl]))
                clean = seq.held is None and c.processed - c0.processed == n_valid and all(
                    getattr(c, f) == getattr(c0, f) for f in ("lost", "duplicated", "out_of_order", "unconfirmed", "reordered"))
                if clean:
                    # quiet, a STATUS only sets its sender's count: the last of each node's pages is
                    # the state they all leave (an hour's 72 000 one by one were 0.45 s)
                    final = {}
                    for _j, _kind, a, tn in events[i:last + 1]:
                        final[(a[0], a[1] is None)] = (a, tn)
                    for a, tn in final.values():
                        sender(a, tn)
                    i = last + 1
                    continue
                seq, acc, k = kept, kept_acc, k0  # not all in order: the exact way, split at every STATUS
        offer(j)
        if kind == "sender":
            sender(arg, t_ns)
            i += 1
            continue
        cmd, new_rate = arg
        if cmd in ("START", "RESET"):
            finish()
            runs += 1
            seq.restart(0 if cmd == "START" else None)
        elif cmd == "STOP":
            seq.stop()
        elif cmd == "CONFIGURE" and new_rate and new_rate != rate and seq.configure_allowed():
            finish()
            runs += 1
            rate = new_rate
            seq = sequence.Sequence(period(rate), bits, None, anchor_frame)
        i += 1
    offer(n_env)
    if acc.count or done is None:
        pos, fr = acc.result()
        return EnvelopeSequence(pos, fr, seq.summary(), runs)
    pos, fr = done[0].result()
    return EnvelopeSequence(pos, fr, done[1], runs)


#: where a recording's truth comes from (``decode(truth=...)``), besides a scenario the caller gives
TRUTH_MODES = ("frames", "scenario", "none")


def read(path, progress=None, estimates: bool | str = True, visit=None, work=None, take=None, accelerations: bool = True,
         status: bool = True, latency: bool = True, foresee: bool = False) -> Recording:
    """Read what decoding needs of a recording file (truncated files too, with warnings): only
    the channels of :func:`selection` (``estimates`` False leaves the ESTIMATE streams out,
    ``accelerations`` False their accelerations, ``status`` False their status and faults,
    ``latency`` False their receive times);
    ``progress(done, total)`` is called as the file is read (bytes). ``visit(batches)``: every
    chunk's frame batches, in file order, from the same read
    (:func:`hil.recording.mcap_io.read_channels`); the read then goes to the end whatever
    decoding needs, and a recording whose channels are too large to hold is a
    :class:`~hil.errors.TooLarge` only once every frame was visited (without a visit, as soon
    as they are). ``work`` and ``take``: per-chunk work
    in the reading threads and its results in file order (as ``read_channels`` runs them).
    ``foresee``: too large as soon as the part read says so (``read_channels``), for a caller that
    can read it another way."""
    from hil.recording import mcap_io

    f = mcap_io.read_channels(path, selection(estimates, accelerations, status, latency), progress, visit=visit,
                              over_budget="raise" if visit is None else "drop", work=work, take=take, foresee=foresee)
    if f.channels is None:
        raise TooLarge(f"recording: expected one whose decoded channels fit the memory budget of {mcap_io.memory_budget_bytes() / 1e6:.0f} "
                         f"MB (half this machine's memory), but decoding {str(path)!r} needs {f.over_budget / 1e6:.0f} MB")
    rec = Recording(f.path, None, f.metadata, f.attachments, list(f.warnings), f.complete, f.channels, f.counts)
    if rec.counts.total == 0:
        raise UsageError(f"recording: expected CAN frames in {str(path)!r}, but it has none{' (' + f.warnings[0] + ')' if f.warnings else ''}")
    return rec


def load(path, overrides: list[str] | None = None, truth="frames", progress=None, estimates: bool | str = True,
         bus_bitrates: tuple[float, float] | None = None, accelerations: bool = True, status: bool = True,
         latency: bool = True, foresee: bool = False) -> tuple[Recording, Run]:
    """Read (:func:`read`) and decode (:func:`decode`) a recording file. ``bus_bitrates``
    (nominal, data phase): every frame read is measured on the way (``Run.bus``, as ``hil info``
    measures it, beside the DBC's budget). ``status`` False: the estimate streams carry no
    status; ``latency`` False: the run has no latency; ``estimates`` ``"placing"``: the run has
    no estimate streams, but is placed as it would be with them (:func:`selection`); ``foresee``
    as :func:`read`."""
    bus = None if bus_bitrates is None else busload.MeasuredBus(*bus_bitrates, wire.bench_internal_ids())
    # the bus measured chunk by chunk in the threads that read them, merged here in order
    rec = read(path, progress, estimates, work=None if bus is None else framebatch.bus_work(bus), take=None if bus is None else bus.merge,
               accelerations=accelerations, status=status, latency=latency, foresee=foresee)
    if estimates == "placing":  # their counts and first frames are taken: their rows are another read's
        rec.channels.update({c.name: framebatch._empty(c) for c in selection("placing").channels if c.name.startswith("ESTIMATE")})
    run = decode(rec, overrides, truth)
    if bus is not None:
        run.bus = beside_budget(bus.result(), rec.metadata)
    for k in range(wire.MAX_ESTIMATE_SLOTS):  # slot 0's receive times and the counters held apart were for decoding: let them go
        name = wire.estimate_name(k)
        if name in rec.channels and (rec.channels[name].t_ns is not None or rec.channels[name].side is not None):
            rec.channels[name] = dataclasses.replace(rec.channels[name], t_ns=None, side=None)
    return rec, run


@dataclass
class EstimateChunk:
    """One chunk's frames of an ESTIMATE stream, decoded as :func:`decode` decodes the stream:
    each frame's EstCounter, and its estimates in sample order (two samples a frame) as columns
    over the chunk's rows, with their integers on the wire (``raw``: field -> int64 array)."""

    counter: np.ndarray
    theta: Pairs
    omega: Pairs
    alpha: Pairs
    raw: dict
    t_ns: np.ndarray | None = None  # each frame's receive time, where it was read

    def __len__(self) -> int:
        return len(self.theta)

    @classmethod
    def of(cls, rows: np.ndarray, msg: str, t_ns: np.ndarray | None = None) -> EstimateChunk:
        cols = {f: _pairs(rows, msg, s0, s1) for f, (s0, s1) in
                (("theta", ("EstPosition0", "EstPosition1")), ("omega", ("EstVelocity0", "EstVelocity1")), ("alpha", _ACCELERATIONS))}
        return cls(columns.raw_signal(msg, rows, "EstCounter"), **cols, raw={f: c.raw(0, len(c)) for f, c in cols.items()}, t_ns=t_ns)


def stream_estimates(path, progress=None, latency: bool = False):
    """``(file, chunks)``: the recording's ESTIMATE_k streams chunk by chunk, in file order, each
    a dict slot k -> :class:`EstimateChunk` (the slots it has frames of), decoded in the threads
    that read them, a few chunks held at a time (:func:`hil.recording.mcap_io.stream_channels`):
    for a reader that compares them with what it computes as it goes, and never holds them
    whole. ``latency``: slot 0's receive times too, as decoding reads them for the latency.
    ``file`` fills in as ``chunks`` is consumed."""
    from hil.recording import mcap_io

    names = [wire.estimate_name(k) for k in range(wire.MAX_ESTIMATE_SLOTS)]
    sel = framebatch.Selection(tuple(framebatch.Channel(n, (wire.frame_id(n),), wire.message(n).length, times=k == 0 and latency,
                                                        meta=False, keep=wire.covered_bytes(n)) for k, n in enumerate(names)))

    def work(got: dict) -> dict:
        return {k: EstimateChunk.of(got[msg].data, msg, got[msg].t_ns) for k, msg in enumerate(names) if msg in got}

    return mcap_io.stream_channels(path, sel, progress, work)


class EstimateBuffer:
    """One ESTIMATE stream as it is read, chunk after chunk (:class:`EstimateChunk`), its frames
    checked to be one per envelope frame in turn (what decoding asks before it gives a stream the
    run's own sample indices); its samples ``a .. b - 1`` as the wire's integers or as values,
    until they are let go."""

    def __init__(self, first_sample: int, n_samples: int):
        self.first, self.n = first_sample, n_samples
        self.parts: list = []  # (first sample, EstimateChunk)
        self.hi = 0  # samples pushed

    def push(self, chunk: EstimateChunk) -> bool:
        """False (and nothing pushed) where the chunk's frames are not the envelope's next frames in turn."""
        m0 = self.hi // wire.SAMPLES_PER_ENVELOPE
        want = (self.first + wire.SAMPLES_PER_ENVELOPE * (m0 + np.arange(chunk.counter.size, dtype=np.int64))) & 0xFFFF
        if self.hi + len(chunk) > self.n or not np.array_equal(chunk.counter, want):
            return False
        self.parts.append((self.hi, chunk))
        self.hi += len(chunk)
        return True

    def take(self, field: str, a: int, b: int, raw: bool) -> np.ndarray:
        got = []
        for s, c in self.parts:
            lo, hi = max(a, s) - s, min(b, s + len(c)) - s
            if hi > lo:
                r = c.raw[field][lo:hi]
                got.append(r if raw else getattr(c, field).values(r))
        return got[0] if len(got) == 1 else np.concatenate(got)

    def drop(self, upto: int) -> None:
        """Let go of the chunks wholly before sample ``upto``."""
        while self.parts and self.parts[0][0] + len(self.parts[0][1]) <= upto:
            self.parts.pop(0)


def beside_budget(bus: dict, metadata: dict) -> dict:
    """The measured bus (:meth:`hil.protocol.busload.MeasuredBus.result`) beside the DBC's budget
    for the run the recording says it is (its sample rate and demodulator slots; TRUTH and
    ESTIMATE at the bench's default decimation). A recording that does not say (an imported log)
    has no budget to stand beside."""
    scn = metadata.get("scenario", {})
    try:
        rate = float(scn["sample_rate_hz"])
        slots = len([x for x in str(scn["demodulator_slots"]).split(",") if x])  # "0=type2,1=type3,2=atan"
    except (KeyError, TypeError, ValueError):
        return bus
    if not (math.isfinite(rate) and rate > 0 and 0 <= slots <= wire.MAX_ESTIMATE_SLOTS):
        return bus
    return busload.beside_budget(bus, busload.stream_loads(rate, slots))


class _Signal(Column):
    """The raw value of one signal in each payload row, decoded a slice at a time (for signals
    that are not whole bytes, where :func:`hil.protocol.columns.raw_signal` has no view)."""

    dtype = np.dtype(np.int64)

    def __init__(self, rows: np.ndarray, name: str, signal: str):
        super().__init__(rows.shape[0])
        self.rows, self.name, self.signal = rows, name, signal
        lay = columns._signal(name, signal)
        # 8-byte rows (ENVELOPE's) as one little-endian word each: a shift and a mask, as the DBC lays it out
        self.word = rows.view("<u8")[:, 0] if rows.shape[1] == 8 and rows.strides[1] == 1 and lay.start + lay.length <= 64 else None
        self.shift, self.mask, self.signed, self.bits = np.uint64(lay.start), np.uint64((1 << lay.length) - 1), lay.signed, lay.length

    def _decode(self, w: np.ndarray) -> np.ndarray:
        v = ((w >> self.shift) & self.mask).astype(np.int64)
        if self.signed:
            v = np.where(v >= (1 << (self.bits - 1)), v - (1 << self.bits), v)
        return v

    def _range(self, a, b):
        if self.word is not None:
            return self._decode(self.word[a:b])
        return columns.raw_columns(self.name, self.rows[a:b], (self.signal,))[self.signal]

    def _take(self, k):
        if self.word is not None:
            return self._decode(self.word[k])
        return columns.raw_columns(self.name, self.rows[k], (self.signal,))[self.signal]


def _signal(rows: np.ndarray, name: str, signal: str, first_byte: int = 0):
    lay = columns._signal(name, signal)
    if lay.start % 8 == 0 and lay.length in (8, 16, 32, 64):
        return columns.raw_signal(name, rows, signal, first_byte)
    if first_byte:  # rows that start past byte 0 are only read so for whole-byte signals (the estimates)
        raise ValueError(f"{name}.{signal}: not a whole-byte signal, in rows from payload byte {first_byte}")
    return _Signal(rows, name, signal)


def _pairs(rows: np.ndarray, name: str, s0: str, s1: str, frames=None, first: int = 0, n: int | None = None, physical=True,
           first_byte: int = 0) -> Pairs:
    """Signals ``s0`` and ``s1`` of each frame, in sample order (two samples a frame), as a column
    (``first_byte``: the payload byte the rows start at)."""
    a, b = _signal(rows, name, s0, first_byte), _signal(rows, name, s1, first_byte)
    lay = columns._signal(name, s0)
    n = (len(frames) if frames is not None else rows.shape[0] - first) if n is None else n
    if physical:
        return Pairs(a, b, n, frames, first, lay.scale, lay.offset)
    return Pairs(a, b, n, frames, first)


def decode(rec: Recording, overrides: list[str] | None = None, truth="frames") -> Run:
    """Decode a recording into a :class:`Run` (envelope, truth, estimates, statistics).

    Truth is explicit, never assumed: ``truth="frames"`` takes the recorded TRUTH frames (where
    the recording also carries its scenario and the frames agree with its trajectory, the
    trajectory gives the truth at every sample, exactly); without TRUTH frames the run has no
    truth. ``"scenario"`` takes the attached scenario's trajectory, a :class:`~hil.scenario.Scenario`
    that one's, both because the caller named them; ``"none"`` gives no truth.

    The run's long columns (envelope volts, receive times, estimates, the truth from a
    trajectory, gap-free sample indices) are :class:`hil.recording.model.Column` objects over
    the frames' payload rows, computed where they are read.
    """
    ch = rec.channels
    scn = rec.scenario(overrides, held=False)  # what decoding holds, the read's budget bounds
    if isinstance(truth, str) and truth not in TRUTH_MODES:
        raise UsageError(f"truth: expected one of {', '.join(TRUTH_MODES)} or a scenario, but got {truth!r}")
    if truth == "scenario" and scn is None:
        raise UsageError(f"truth: expected a scenario attached to {rec.path} to take its trajectory as truth, but it has none")
    model = scn if truth == "scenario" else (truth if not isinstance(truth, str) else None)
    warnings = list(rec.warnings)
    check_envelope_layout(rec)
    # envelope
    env = ch[wire.ENVELOPE]
    if len(env) == 0:
        raise UsageError(f"{rec.path}: expected ENVELOPE frames (0x{wire.frame_id(wire.ENVELOPE):03x}), but the recording has none")
    env_rows = _rows(env, wire.ENVELOPE)
    # truth (32-bit counters) says where a stream without START starts (the 8-bit counter cannot)
    tr = ch[wire.TRUTH]
    tframes = _TruthFrames(_rows(tr, wire.TRUTH)) if len(tr) else None
    anchor = _anchor_frame(rec.counts, tframes)
    rate = scn.sample_rate_hz if scn is not None else _metadata_rate(rec, warnings)
    es = envelope_sequence(ch, rate, anchor)
    if es.runs > 1:
        warnings.append(f"the recording holds {es.runs} runs (START / RESET): the last one with envelope frames is decoded")
    accepted = es.position
    n_acc = len(accepted)
    # samples of the processed frames, in order: frame j carries samples 2j and 2j + 1
    if isinstance(es.frame, Arange):
        k0 = Stepped(wire.SAMPLES_PER_ENVELOPE * es.frame.start, n_acc, wire.SAMPLES_PER_ENVELOPE)
        idx = Arange(k0.start, 2 * n_acc)
    else:
        k0 = es.frame * wire.SAMPLES_PER_ENVELOPE
        idx = np.stack([k0, k0 + 1], axis=1).ravel()
    if isinstance(accepted, Arange):  # every frame from one on, in order: the columns are the channel's own
        first, frames_at = accepted.start, None
        env_t = env.t_ns[first:first + n_acc]
    else:
        first, frames_at = 0, accepted
        env_t = env.t_ns[accepted]
    y_s = _pairs(env_rows, wire.ENVELOPE, "Sin0", "Sin1", frames_at, first, n_acc)
    y_c = _pairs(env_rows, wire.ENVELOPE, "Cos0", "Cos1", frames_at, first, n_acc)
    t_env = Pairs(env_t, env_t, n_acc)
    if rate is None:
        rate = _rate_from_times(k0, env_t)
        warnings.append(f"no scenario in the recording: sample rate {rate:.6g} Hz estimated from arrival times")
    stats = {**es.counts, "first_index": int(k0[0]) if n_acc else None, "last_index": int(k0[-1]) if n_acc else None}
    truth_stream, source = None, "none"
    if model is not None:  # a model the caller named: its trajectory at every sample
        th, om = trajectory_columns(model.trajectory, idx, rate, model.resolver.pole_pairs)
        truth_stream = Stream(idx, th, om)
        source = f"scenario {model.name} ({'attached' if truth == 'scenario' else 'given'}), named as truth"
    elif truth == "frames" and tframes is not None:
        agrees = False
        if scn is not None:  # the attached trajectory, where the TRUTH frames vouch for it, gives every sample exactly
            dev = tframes.deviation(scn.trajectory, scn.sample_rate_hz, scn.resolver.pole_pairs)
            agrees = not (dev is not None and dev > 2 * wire.angle_lsb_rad())
            if not agrees:
                warnings.append(f"recorded TRUTH differs from the scenario's trajectory by up to {dev:.3g} rad: "
                                "truth from the TRUTH frames alone")
        if agrees:
            th, om = trajectory_columns(scn.trajectory, idx, scn.sample_rate_hz, scn.resolver.pole_pairs)
            truth_stream, source = Stream(idx, th, om), f"TRUTH frames (every sample from scenario {scn.name}, which they match)"
        else:
            truth_rec = tframes.samples()
            order = np.argsort(truth_rec[0], kind="stable")
            truth_stream = Stream(truth_rec[0][order], truth_rec[1][order], truth_rec[2][order])
            source = "TRUTH frames"
    elif truth == "frames":
        warnings.append("no TRUTH frames: no truth, so no estimation errors (--truth scenario takes the attached scenario's "
                        "trajectory as truth, where that is what the rotor did)" if scn is not None else
                        "no TRUTH frames: no truth, so no estimation errors")
    # estimates, per slot
    slot_names = rec.slot_names(scn)
    estimates = {}
    lat = []
    k_first = int(k0[0]) if n_acc else None
    for k in range(wire.MAX_ESTIMATE_SLOTS):
        name = slot_names[k]
        est = ch.get(wire.estimate_name(k))
        if est is None or len(est) == 0:
            continue
        msg = wire.estimate_name(k)
        rows = est.data  # exactly the bytes kept (the channel's ``keep``): with the accelerations, or read without them
        if est.side is None:
            at, counter = 0, columns.raw_signal(msg, rows, "EstCounter")
        else:  # read without the status (selection(status=False)): the rows start at the estimates, the counters apart
            at, counter = _estimate_rows(msg, True, False)["skip"], _side_counter(msg, est.side)
        ek, si = _estimate_index(counter, k_first, k0, idx)
        estimates[name] = Stream(si, _pairs(rows, msg, "EstPosition0", "EstPosition1", first_byte=at),
                                 _pairs(rows, msg, "EstVelocity0", "EstVelocity1", first_byte=at),
                                 None if at else _pairs(rows, msg, "EstStatus", "EstStatus", physical=False),
                                 alpha_rad_s2=_pairs(rows, msg, *_ACCELERATIONS, first_byte=at)
                                 if at + rows.shape[1] >= wire.covered_bytes(msg) else None)
        if k == 0 and est.t_ns is not None:  # bus-observed latency: estimate frame time minus its envelope frame's time
            lat = _latency(est.t_ns, ek, k0, env_t)
    # the board's own loop (ESTIMATE_BOARD, classic CAN): one sample every BOARD_ESTIMATE_EVERY frames
    eb = ch.get("ESTIMATE_BOARD")
    if eb is not None and len(eb):
        r, ph = columns.raw_and_physical("ESTIMATE_BOARD", _rows(eb, "ESTIMATE_BOARD"))
        ek = counters.unwrap(r["EbCounter"], 16, k_first)
        order = np.argsort(ek, kind="stable")
        estimates["board" if "board" not in estimates else "ESTIMATE_BOARD"] = Stream(ek[order], ph["EbPosition"][order], ph["EbVelocity"][order],
                                    r["EbFlags"][order].astype(np.uint8), eb.t_ns[order])
    stats.update(counts_by_id(rec.counts))
    lat = (lat if lat.dtype == np.int32 else np.asarray(lat, dtype=np.int64)) if len(lat) else None
    return Run(rate, idx, y_s, y_c, t_env, truth_stream, estimates, stats, lat,
               rec.metadata, rec.scenario_text()[1] if rec.scenario_text() else "", warnings, source)


def _side_counter(msg: str, side) -> np.ndarray | framebatch.Steps:
    """EstCounter of each frame from the bytes held apart (:attr:`Frames.side`): the steps
    themselves where they were held as steps and are the counter's raw value."""
    if isinstance(side, framebatch.Steps):
        if columns.fills_bytes(msg, "EstCounter", 0, side.width):
            return side
        side = side.rows()
    return columns.raw_signal(msg, side, "EstCounter")


def _estimate_index(counter: np.ndarray | framebatch.Steps, k_first: int | None, k0, idx):
    """(first sample index of each estimate frame, sample index of each estimate sample): the
    16-bit EstCounter unwrapped against the previous one (the first near the envelope's first
    sample). Where that is every envelope frame's index in turn (the demodulator answered each
    one), the envelope's own index columns are returned, not copies; a counter held as
    :class:`~hil.recording.framebatch.Steps` is asked that without being written out."""
    if isinstance(counter, framebatch.Steps):
        if (isinstance(k0, Stepped) and counter.n == len(k0) and counter.n and counters.nearest(counter.first, k_first, 16) == k0.start
                and (counter.n < 2 or counter.step == k0.step)):
            return k0, idx
        counter = counter.values()
    n = int(counter.size)
    if (isinstance(k0, Stepped) and n == len(k0) and n and counters.nearest(int(counter[0]), k_first, 16) == k0.start
            and kernels.counter_steps_all(counter, k0.step, 16)):
        return k0, idx
    ek = counters.unwrap(counter, 16, k_first)
    return ek, np.stack([ek, ek + 1], axis=1).ravel()


def frame_latency(t_est: np.ndarray, env_t: np.ndarray) -> np.ndarray:
    """Receive time of each estimate frame minus its envelope frame's, frame for frame, in
    integer nanoseconds: int32 where every value fits (an hour's are 72 MB), else int64; the
    difference taken a block at a time."""
    n = len(t_est)
    out = np.empty(n, np.int32)
    for a in range(0, n, SPAN):
        d = np.subtract(t_est[a:a + SPAN], env_t[a:a + SPAN])
        if d.size and (int(d.min()) <= -(1 << 31) or int(d.max()) >= (1 << 31)):
            return np.asarray(t_est, np.int64) - np.asarray(env_t, np.int64)
        out[a:a + SPAN] = d
    return out


def _latency(t_est: np.ndarray, ek, k0, env_t) -> np.ndarray:
    """Receive time of each estimate frame minus its envelope frame's (where that was processed)."""
    if ek is k0:  # one estimate frame per envelope frame, in order
        return frame_latency(t_est, env_t)
    k0a = np.asarray(k0)
    pos = np.searchsorted(k0a, ek)
    pos = np.clip(pos, 0, max(k0a.size - 1, 0))
    ok = k0a[pos] == ek if k0a.size else np.zeros(len(ek), bool)
    return np.asarray(t_est)[ok] - np.asarray(env_t)[pos[ok]]


class _TruthFrames:
    """The recorded TRUTH frames (two samples each: the 32-bit index of the first, angles and
    speeds), decoded a block of frames at a time where only a figure of them is needed."""

    def __init__(self, rows: np.ndarray):
        self.rows = rows
        raw = columns.raw_signal(wire.TRUTH, rows, "TruthCounter")
        step = int(counters.unwrap(raw[:2], 32)[-1]) - int(raw[0]) if raw.size > 1 else 0
        # a simulator's TRUTH every k samples counts up by k through the run: its index is that
        # step, not an array (the unwrapping's temporaries were 60 MB an hour)
        if raw.size and step > 0 and kernels.counter_steps_all(raw, step, 32):
            self.index = Stepped(int(raw[0]), raw.size, step)
        else:
            self.index = counters.unwrap(raw.astype(np.int64), 32)

    def _physical(self, signal: str, a: int, b: int) -> np.ndarray:
        lay = columns._signal(wire.TRUTH, signal)
        return columns.raw_signal(wire.TRUTH, self.rows[a:b], signal).astype(np.int64) * lay.scale + lay.offset

    def deviation(self, trajectory, sample_rate_hz: float, pole_pairs: int = 1) -> float | None:
        """The largest angle between the recorded truth (electrical) and ``trajectory`` (mechanical,
        times ``pole_pairs``) at its samples (None: no samples)."""
        worst = None
        n = self.index.size
        for a in range(0, n, SPAN):
            b = min(n, a + SPAN)
            for off, signal in ((0, "TruthTheta0"), (1, "TruthTheta1")):
                th_r, _ = electrical(pole_pairs, *trajectory.evaluate((self.index[a:b] + off) / sample_rate_hz))
                dev = np.abs(math.pi - np.mod(math.pi - (th_r - self._physical(signal, a, b)), 2 * math.pi))
                if dev.size:
                    worst = float(dev.max()) if worst is None else max(worst, float(dev.max()))
        return worst

    def samples(self) -> tuple:
        """(sample index, theta, omega) of every sample: the first of each frame, then the second."""
        n = self.index.size
        return (np.concatenate([self.index, self.index + 1]), np.concatenate([self._physical("TruthTheta0", 0, n), self._physical("TruthTheta1", 0, n)]),
                np.concatenate([self._physical("TruthOmega0", 0, n), self._physical("TruthOmega1", 0, n)]))


def _anchor_frame(counts: framebatch.Counts, truth: _TruthFrames | None) -> int | None:
    """Where the ENVELOPE stream is, for a recording with no START before it: the frame of the
    first TRUTH frame's 32-bit sample index; else of the first whole ESTIMATE_k's 16-bit one (the
    live demodulator's own count, which replay compares with) or ESTIMATE_BOARD's (the board's);
    else none (the first counter is taken as it is). The 8-bit EnvCounter is then unwrapped near it."""
    if truth is not None:
        return int(truth.index[0]) // wire.SAMPLES_PER_ENVELOPE
    fw = counts.first_whole
    est = [fw[wire.estimate_name(k)] for k in range(wire.MAX_ESTIMATE_SLOTS) if wire.estimate_name(k) in fw]
    for found, name, signal, offset in ((min(est) if est else None, wire.estimate_name(0), "EstCounter", 0),
                                        (fw.get("ESTIMATE_BOARD"), "ESTIMATE_BOARD", "EbCounter", 1)):
        if found is not None:
            c = int(columns.raw_signal(name, np.frombuffer(found[1], np.uint8)[None, :], signal)[0])
            return (c - offset) // wire.SAMPLES_PER_ENVELOPE
    return None


def _known_ids():
    return {m.frame_id for m in wire.database().messages}


def id_counts(frames: Frames) -> dict:
    """Frames in all, those that are no DBC message (:func:`hil.protocol.wire.unknown_id`: an id
    the DBC does not define, or a 29-bit one; error frames are neither), and frames per id."""
    err = (frames.flags & framebatch.FLAG_ERROR) != 0
    ext = (frames.flags & framebatch.FLAG_EXTENDED) != 0
    unknown = ~err & (ext | ~np.isin(frames.id, list(_known_ids())))
    ids, n = np.unique(frames.id[~err & ~ext], return_counts=True)
    by_id = {f"0x{int(i):03x}": int(c) for i, c in zip(ids, n)}
    if ext.any():
        by_id["extended"] = int(np.count_nonzero(ext & ~err))
    return {"frames_total": int(len(frames)), "unknown_frames": int(np.count_nonzero(unknown)), "frames_by_id": by_id}


def counts_by_id(c: framebatch.Counts) -> dict:
    """:func:`id_counts` from the counts a read took of every frame (:class:`framebatch.Counts`)."""
    known = _known_ids()
    ids = np.flatnonzero(c.standard)
    by_id = {f"0x{int(i):03x}": int(c.standard[i]) for i in ids}
    by_id.update({f"0x{i:03x}": n for i, n in sorted(c.wide.items())})
    if c.extended_any:
        by_id["extended"] = int(c.extended)
    unknown = c.extended + sum(int(c.standard[i]) for i in ids if int(i) not in known) + sum(c.wide.values())
    return {"frames_total": int(c.total), "unknown_frames": int(unknown), "frames_by_id": by_id}


def _metadata_rate(rec: Recording, warnings: list) -> float | None:
    """The sample rate the recording's metadata states, when it is a rate (> 0, finite); else None
    (a damaged value is a warning: the rate is then estimated from the frames)."""
    meta = rec.metadata.get("scenario", {})
    text = meta.get("sample_rate_hz") if isinstance(meta, dict) else None
    if not text:
        return None
    try:
        rate = float(text)
    except (TypeError, ValueError):
        rate = float("nan")
    if math.isfinite(rate) and rate > 0:
        return rate
    warnings.append(f"metadata scenario.sample_rate_hz is not a rate ({str(text)[:40]!r}): ignored")
    return None


def _rate_from_times(k0: np.ndarray, t_ns: np.ndarray) -> float:
    if k0.size < 2:
        raise UsageError("recording: expected at least two ENVELOPE frames to estimate the sample rate, but got fewer")
    dt_s = (int(t_ns[-1]) - int(t_ns[0])) / 1e9
    rate = float(int(k0[-1]) - int(k0[0])) / dt_s if dt_s > 0 else float("nan")
    if not (math.isfinite(rate) and rate > 0):
        raise UsageError(f"recording: expected ENVELOPE frames spread over time to estimate the sample rate (no scenario in it), "
                         f"but got {k0.size} frames over {dt_s:.6g} s")
    return rate
