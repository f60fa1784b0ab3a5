"""``DemodulatorNode``: decodes ENVELOPE frames by the DBC and runs every configured demodulator
(:func:`hil.core.demodulators.build_demodulator`, unchanged, with the scenario's ``[correction]``)
on each frame as it arrives; publishes one ESTIMATE_k frame per demodulator per envelope frame
(every ``estimate_every``-th), with each sample's position, velocity and acceleration.

Acceptance: :class:`hil.protocol.sequence.Sequence`, the state machine the recording reader
runs too, so this node's counts and ``hil report``'s agree. A frame with a wrong DLC or E2E CRC is
corrupt (counted, never demodulated); an intact one in order is processed; one behind is a
duplicate or out of order (dropped); one ahead is held until the next frame confirms the jump,
then the frames in between are lost: every demodulator coasts through the missing samples
(``demod.coast(n)``: the loop model propagated with no input, at most
``detection.coast_max_samples``, beyond which it holds and re-acquires from atan2), and the frame
is processed (GAP flag, and COAST when the loop model was propagated). The sender's STATUS
(StFramesSent, StFramesLost of STATUS_SIM / STATUS_BOARD), where this node hears it, confirms a
held last frame and counts the frames it sent after the last one received as lost.
Faults: each demodulator runs the scenario's ``[detection]`` table; the detector's per-sample
flags go out in EstFaults (OR of the frame's two samples, bits ``wire.EST_FAULTS``) and are
counted per demodulator (samples flagged, and onsets: samples where a flag rises) in the report.

Waking: on every frame heard (``poll_period_ns = 0``), or, while RUNNING and fed, on a tick grid
(``poll_period_ns > 0``, :class:`hil.live.node.Node`), like a DSP task on a timer interrupt: each
frame waits at most one period, and the CPU a wake-up costs is shared by the frames of a tick.
Before START, after STOP, or ``IDLE_NS`` after the last ENVELOPE frame, it wakes on the next frame,
so a START or the first frame of a stream is taken at once.

Latency: from the frame's receive timestamp (wall clock, the backend's) to the end of the
sends that follow its processing (its ESTIMATE frames), in ns.

A tick's frames are handled together (docs/live-bench.md, "Performance"): their CRCs by
:mod:`hil.protocol.e2e`'s table, the ones in order through the sequence check at once
(:meth:`hil.protocol.sequence.Sequence.offer_in_order`), every demodulator over all their samples
in one compiled call (:class:`hil.core.demodulators.DemodulatorBank`), and their ESTIMATE
payloads packed in one go by the DBC's layout (:func:`hil.protocol.wire.record_dtype`). Each step
is bit-identical to its one-frame-at-a-time reference (the sequence check's ``offer``, each
demodulator's ``process``, :func:`hil.protocol.wire.estimate_payload`), which the tests hold.

The node keeps what it received (sample indices, ADC codes) and its in-process float64 estimates,
so the bench can show they equal an offline run of the same samples, bit for bit.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import NamedTuple

import numpy as np

from hil.core import faults as core_faults
from hil.core import kernels
from hil.core.demodulators import DemodulatorBank, build_demodulator
from hil.errors import UsageError
from hil.live.node import Node, Out
from hil.live.stats import Durations
from hil.protocol import e2e, sequence, wire

log = logging.getLogger(__name__)

IDLE_NS = 100_000_000  # periodic waking stops this long after the last ENVELOPE frame
#: from this many ENVELOPE frames in one update on, their CRCs are checked together with numpy
#: (~20 us a call whatever the count; the same table in plain Python costs ~1 us a frame)
BATCH_CRC_FRAMES = 32
#: latencies are added to their statistics this many at a time
LATENCY_BATCH = 256
#: the ENVELOPE signals an intact frame is read into, in this order
ENVELOPE_FIELDS = ("EnvCounter", "Sin0", "Sin1", "Cos0", "Cos1")
#: the ESTIMATE_k signals, in the order they are packed (the DBC's: by start bit)
ESTIMATE_FIELDS = wire.ESTIMATE_FIELDS
#: the senders whose STATUS counts the ENVELOPE frames they produced
SENDERS = ("SIM", "BOARD")


class Received(NamedTuple):
    """An intact ENVELOPE frame as offered to the sequence check (its decoded contents)."""

    counter: int  # EnvCounter
    code_s: tuple  # its two ADC codes per channel
    code_c: tuple
    t_ns: int  # receive time


class Accepted(NamedTuple):
    """An ENVELOPE frame that passed the sequence check, waiting to be demodulated."""

    index: int  # full sample index of its first sample
    counter: int  # EstCounter of its ESTIMATE frames: the sample index (the packer keeps its low 16 bits)
    code_s: tuple  # its two ADC codes per channel
    code_c: tuple
    status: int  # EstStatus bits for its ESTIMATE frames
    t_ns: int  # receive time (latency is measured from it)
    missing: int  # samples missing before it (a gap to coast through first)


class _Store:
    """Growing per-sample arrays: sample index and codes (rows of ``ints``), and the estimates of
    demodulator p (``est[0, p]`` theta, ``est[1, p]`` omega, ``flags[p]``), laid out as the
    compiled tick writes them (:meth:`hil.core.demodulators.DemodulatorBank.process_codes`),
    and its accelerations (``alpha[p]``)."""

    def __init__(self, names, capacity: int):
        self.n = 0
        self.names = list(names)
        self.ints = np.empty((3, capacity), np.int64)
        self.est = np.empty((2, len(self.names), capacity))
        self.flags = np.empty((len(self.names), capacity), np.uint16)
        self.alpha = np.empty((len(self.names), capacity))

    index = property(lambda self: self.ints[0])
    code_s = property(lambda self: self.ints[1])
    code_c = property(lambda self: self.ints[2])

    def _grow(self, need: int) -> None:
        cap = max(need, 2 * self.ints.shape[1])
        for attr in ("ints", "est", "flags", "alpha"):
            a = getattr(self, attr)
            b = np.empty(a.shape[:-1] + (cap,), a.dtype)
            b[..., :self.n] = a[..., :self.n]
            setattr(self, attr, b)

    def room(self, m: int) -> slice:
        """Where the next ``m`` samples go (grown to hold them); they count once :meth:`commit`
        says so: a run interrupted (Ctrl-C) between the two leaves no half-written samples."""
        if self.n + m > self.ints.shape[1]:
            self._grow(self.n + m)
        return slice(self.n, self.n + m)

    def commit(self, m: int) -> None:
        self.n += m

    def arrays(self) -> dict:
        out = {"sample_index": self.ints[0, :self.n], "code_s": self.ints[1, :self.n], "code_c": self.ints[2, :self.n]}
        for p, k in enumerate(self.names):
            out[f"theta_rad.{k}"] = self.est[0, p, :self.n]
            out[f"omega_rad_s.{k}"] = self.est[1, p, :self.n]
            out[f"flags.{k}"] = self.flags[p, :self.n]
            out[f"alpha_rad_s2.{k}"] = self.alpha[p, :self.n]
        return out


class _Scratch:
    """The compiled tick's outputs that are read at once and not kept (reused, grown as needed)."""

    def __init__(self, n_demods: int):
        self.p = n_demods
        self.frames = 0
        self._grow(64)

    def _grow(self, frames: int) -> None:
        self.frames = frames
        self.valid = np.empty(frames, np.bool_)
        self.fields = np.empty((frames, len(ENVELOPE_FIELDS)), np.int64)
        self.ints = np.empty((3, 2 * frames), np.int64)
        self.est = np.empty((2, self.p, 2 * frames))
        self.flags = np.empty((self.p, 2 * frames), np.uint16)
        self.fixed = np.empty((2, self.p, 2 * frames), np.int64)
        self.pair_flags = np.empty((self.p, frames), np.uint16)
        self.clip = np.empty(frames, np.uint8)
        self.rows = np.arange(frames, dtype=np.int64)

    def fit(self, frames: int) -> _Scratch:
        if frames > self.frames:
            self._grow(max(frames, 2 * self.frames))
        return self


class DemodulatorNode(Node):
    node = "DEMOD"

    def __init__(self, scn, estimate_every: int = 1, fd: bool = True, keep: bool = True, warm_up: bool = True,
                 poll_period_ns: int = 0, batched: bool = True):
        super().__init__(fd, poll_period_ns)
        self.batched = batched  # a tick's ENVELOPE frames in order through the sequence check together (False: one by one)
        self._last_envelope_ns: int | None = None
        wire.check_envelope_adc(scn.resolver.adc)
        if len(scn.demodulators) > wire.MAX_ESTIMATE_SLOTS:
            raise UsageError(f"demodulators: expected at most {wire.MAX_ESTIMATE_SLOTS} (ESTIMATE_0..7), but got {len(scn.demodulators)}")
        if estimate_every < 1:
            raise UsageError(f"estimate_every: expected an integer >= 1, but got {estimate_every!r}")
        self.scn = scn
        self.adc = scn.resolver.adc
        self.estimate_every = estimate_every
        self.slots = list(scn.demodulators)  # slot k = k-th demodulator in file order
        self.demods = [build_demodulator(scn.demodulators[n], scn.sample_rate_hz, n, scn.detection, scn.correction) for n in self.slots]
        self._est_ids = [wire.frame_id(wire.estimate_name(k)) for k in range(len(self.slots))]
        self._est_struct, fields = wire.row_struct(wire.estimate_name(0))  # every ESTIMATE_k has one layout
        if fields != ESTIMATE_FIELDS:
            raise UsageError(f"dbc: expected ESTIMATE_0's signals in the order {', '.join(ESTIMATE_FIELDS)}, but got {', '.join(fields)}")
        self._est_faults_list = wire.est_faults_table().tolist()
        self._env_id = wire.frame_id(wire.ENVELOPE)
        self._unpack_envelope = wire.unpacker(wire.ENVELOPE, ENVELOPE_FIELDS)
        self._decode_rows = wire.envelope_decoder(ENVELOPE_FIELDS)
        self._data_id = wire.envelope_data_id()
        self._env_bytes = wire.message(wire.ENVELOPE).length
        self._scratch = _Scratch(len(self.slots))
        # the compiled tick's parameters: code columns (sin0, sin1, cos0, cos1), first sample (set
        # per run), the ADC's mid-scale code and rails; the ADC's and the DBC's LSBs
        self._ispec = np.array([1, 2, 3, 4, 0, 1 << (self.adc.bits - 1), 0, self.adc.max_code], dtype=np.int64)
        self._fspec = np.array([self.adc.lsb_v, wire.angle_lsb_rad(), wire.velocity_lsb_rad_s()])
        self._acc_lsb = wire.acceleration_lsb_rad_s2()
        self._sender_ids = {wire.frame_id(wire.status_name(n)): n for n in SENDERS}
        self.keep = keep
        self._capacity = max(scn.n_samples, 1024)
        self._reset_run()
        if warm_up:  # compile the kernels now (numba), for the array types the live path passes, not on the first live frame
            self._warm_up()
            self._reset_run()

    def _warm_up(self) -> None:
        """One frame through every compiled path (its estimates into the store and into scratch)."""
        z = np.zeros(2)
        for d in self.demods:
            d.process(z + 0.1, z + 1.0)
        frame = np.array([[0, 2100, 2100, 2900, 2900]], dtype=np.int64)
        for store in (self.store, None):
            self.store = store
            self._process_run([wire.EST_FLAGS["VALID"]], 0, frame, np.zeros(1, np.int64), [0], [])
        self._decode_rows(np.frombuffer(bytes(self._env_bytes), np.uint8), self._scratch.valid[:1], self._scratch.fields[:1])  # read-only, as live

    def _reset_run(self, expected_sample: int | None = None) -> None:
        for d in self.demods:
            d.reset()
        self.bank = DemodulatorBank(self.demods, acceleration=True)  # EstAcceleration0/1
        self.seq = sequence.Sequence(wire.SAMPLES_PER_ENVELOPE * 1e9 / self.scn.sample_rate_hz, wire.envelope_counter_bits(),
                                     None if expected_sample is None else expected_sample // wire.SAMPLES_PER_ENVELOPE)
        self.processed = 0  # frames demodulated
        self.estimates_sent = 0
        self.batches = 0
        self._flags = wire.EST_FLAGS["REINIT"]
        self._latency = Durations()
        self._latencies: list[int] = []  # measured, not yet in self._latency (added LATENCY_BATCH at a time)
        self._pending: list[int] = []
        self.store = _Store(self.slots, self._capacity) if self.keep else None  # this run's samples only
        self.first_index: int | None = None
        self.coasted_samples = 0  # missing samples the loops were propagated through
        self.held_samples = 0  # missing samples beyond coast_max_samples (held, then re-acquired)
        self.fault_samples = {n: dict.fromkeys(core_faults.FLAGS, 0) for n in self.slots}
        self.fault_onsets = {n: dict.fromkeys(core_faults.FLAGS, 0) for n in self.slots}
        self._last_flags = dict.fromkeys(self.slots, 0)
        self.fault_samples_any = 0  # samples with any detector flag, summed over the demodulators
        self.fault_flags_seen = 0  # OR of every flag seen

    # --- the sequence check's counts (hil.protocol.sequence.Counts), as this node reports them ---
    @property
    def expected(self) -> int | None:
        """The next sample index expected (None: none yet); set it to join a stream mid-run."""
        e = self.seq.expected
        return None if e is None else e * wire.SAMPLES_PER_ENVELOPE

    @expected.setter
    def expected(self, sample_index: int | None) -> None:
        self.seq.expected = None if sample_index is None else int(sample_index) // wire.SAMPLES_PER_ENVELOPE

    def counts(self) -> dict:
        """ENVELOPE frames received, processed, lost, duplicated, out of order, corrupt,
        unconfirmed, reordered (:meth:`hil.protocol.sequence.Sequence.summary`)."""
        return self.seq.summary()

    received = property(lambda self: self.counts()["received"])
    lost = property(lambda self: self.counts()["lost"])
    duplicated = property(lambda self: self.counts()["duplicated"])
    out_of_order = property(lambda self: self.counts()["out_of_order"])
    corrupt = property(lambda self: self.counts()["corrupt"])
    unconfirmed = property(lambda self: self.counts()["unconfirmed"])
    reordered = property(lambda self: self.counts()["reordered"])

    def on_control(self, command: str, v: dict, now_ns: int) -> None:
        if command in ("START", "RESET"):  # a new run: sample indices start again at 0
            self._reset_run(0 if command == "START" else None)
            self.state = "RUNNING" if command == "START" else "READY"
        elif command == "STOP":
            self.state = "STOPPED"
            self.seq.stop()
        elif command == "CONFIGURE":
            rate = float(v["CtlSampleRateHz"])
            if not self.seq.configure_allowed():  # RUNNING with frames processed (the reader applies the same rule)
                self.faults |= wire.FAULTS["CONFIG_ERROR"]
            elif rate and rate != self.scn.sample_rate_hz:
                try:
                    demods = [build_demodulator(self.scn.demodulators[n], rate, n, self.scn.detection, self.scn.correction)
                              for n in self.slots]
                except UsageError as e:
                    log.warning("DEMOD: CONFIGURE %g Hz refused: %s", rate, e)
                    self.faults |= wire.FAULTS["CONFIG_ERROR"]
                    return
                self.scn = dataclasses.replace(self.scn, sample_rate_hz=rate)
                self.demods = demods
                self._reset_run()

    def polling(self) -> bool:
        """Tick only while RUNNING and fed: before START, after STOP or IDLE_NS after the last
        ENVELOPE frame, wake on the next frame."""
        return (self.state == "RUNNING" and self._last_envelope_ns is not None
                and self._next_poll_ns - self._last_envelope_ns < IDLE_NS)

    def update(self, now_ns: int, frames: list) -> list:
        out = []
        env_id = self._env_id
        envelope = [f.frame_id == env_id and not f.extended for f in frames]
        if self.batched and frames and all(envelope):  # a tick of a stream: nothing but ENVELOPE frames
            self._envelopes(frames, out)
            self._last_envelope_ns = now_ns
            self.advance_poll(now_ns)
            out += self.housekeeping(now_ns)
            return out
        env_frames = [f for f, e in zip(frames, envelope) if e]
        valid = self._intact(env_frames)
        decoded = iter(zip(valid, self._decode(env_frames, valid)))
        batch = []  # accepted ENVELOPE frames, processed together (bit-identical to one at a time)
        for f, is_env in zip(frames, envelope):
            if is_env:
                self._offer(f, *next(decoded), batch)
            elif f.frame_id == self._control_id and not f.extended:
                self._process(batch, out)
                batch = []
                self.handle_control(f, now_ns)
            elif f.frame_id in self._sender_ids and not f.extended:
                self._sender_status(f, batch)
            elif not f.error and wire.unknown_id(f.frame_id, f.extended):  # foreign traffic (StUnknownFrames)
                self.unknown_frames += 1
        self._process(batch, out)
        if any(envelope):
            self._last_envelope_ns = now_ns
        self.advance_poll(now_ns)
        out += self.housekeeping(now_ns)
        return out

    def _intact(self, frames: list) -> list:
        """Per ENVELOPE frame: DLC 8, classic, and its E2E CRC right (the table CRC of
        :mod:`hil.protocol.e2e`, tested equal to cantools')."""
        if len(frames) < BATCH_CRC_FRAMES:
            data_id = self._data_id
            return [not f.fd and e2e.valid_payload(f.data, data_id) for f in frames]
        whole = [i for i, f in enumerate(frames) if len(f.data) == e2e.PAYLOAD_BYTES and not f.fd]
        ok = [False] * len(frames)
        if whole:
            rows = np.frombuffer(b"".join(frames[i].data for i in whole), dtype=np.uint8).reshape(-1, e2e.PAYLOAD_BYTES)
            for i, v in zip(whole, e2e.valid_rows(rows, np.full(len(whole), e2e.PAYLOAD_BYTES), self._data_id).tolist()):
                ok[i] = v
        return ok

    def _decode(self, frames: list, valid: list) -> list:
        """(EnvCounter, sin0, sin1, cos0, cos1) of each intact frame, None for the others."""
        unpack = self._unpack_envelope
        return [unpack(f.data) if ok else None for f, ok in zip(frames, valid)]

    def _envelopes(self, frames: list, out: list) -> None:
        """A tick's ENVELOPE frames: CRCs and signals of all of them in one compiled call; the
        leading ones the sequence check takes in order at once, as one run; whatever follows (a
        gap, a late or a stray frame) frame by frame."""
        m = len(frames)
        size = self._env_bytes
        if any(f.fd or len(f.data) != size for f in frames):  # a frame of another length: the general path judges it
            valid = self._intact(frames)
            self._in_order(frames, valid, self._decode(frames, valid), None, out)
            return
        sc = self._scratch.fit(m)
        self._decode_rows(np.frombuffer(b"".join([f.data for f in frames]), np.uint8), sc.valid[:m], sc.fields[:m])
        valid = sc.valid[:m].tolist()
        self._in_order(frames, valid, None, sc.fields[:m], out)

    def _in_order(self, frames: list, valid: list, rows, fields, out: list) -> None:
        """Frames with their validity and decoded signals (``rows``, tuples, or ``fields``, an array):
        the leading run in order at once, the rest one by one."""
        counters = [r[0] if r is not None else 0 for r in rows] if fields is None else fields[:, 0].tolist()
        first = self.seq.expected
        taken = self.seq.offer_in_order([f.t_ns for f in frames], counters, valid)
        if taken:
            run = self._scratch.rows[:taken] if all(valid[:taken]) else np.flatnonzero(valid[:taken])
            if fields is None:
                fields = np.array([r if r is not None else (0,) * len(ENVELOPE_FIELDS) for r in rows], dtype=np.int64)
            if run.size:
                self._process_run(self._run_status(first * wire.SAMPLES_PER_ENVELOPE, run.size), first * wire.SAMPLES_PER_ENVELOPE,
                                  fields, run, [frames[i].t_ns for i in run.tolist()], out)
        if taken < len(frames):
            if rows is None:
                rows = [tuple(r) if ok else None for r, ok in zip(fields[taken:].tolist(), valid[taken:])]
                rows = [None] * taken + rows
            batch: list = []
            for f, ok, r in zip(frames[taken:], valid[taken:], rows[taken:]):
                self._offer(f, ok, r, batch)
            self._process(batch, out)

    def _run_status(self, first_index: int, m: int) -> list:
        """EstStatus of ``m`` frames released in order with no gap, the first at sample
        ``first_index`` (what :meth:`_accepted` gives each of them; ADC_CLIP is added from the codes)."""
        if self.state == "READY":
            self.state = "RUNNING"
        if self.first_index is None:
            self.first_index = first_index
        valid = wire.EST_FLAGS["VALID"]
        status = [valid] * m
        status[0] |= self._flags
        self._flags = 0
        return status

    def _offer(self, f, valid: bool, row, batch: list) -> None:
        """One ENVELOPE frame (``row``: its decoded signals, None when not intact) through the
        sequence check; what it releases joins the batch."""
        item = None
        counter = 0
        if valid:
            counter = row[0]
            item = Received(counter, row[1:3], row[3:5], f.t_ns)
        late = self.seq.counts.out_of_order
        releases = self.seq.offer(f.t_ns, counter, valid, item)
        if self.seq.counts.out_of_order != late:
            self._flags |= wire.EST_FLAGS["OUT_OF_ORDER"]
        batch += [self._accepted(r) for r in releases]

    def _sender_status(self, f, batch: list) -> None:
        """A STATUS page of the sender: its count of frames produced, for the sequence check (whole
        pages only, as the reader takes them)."""
        got = wire.decode(f.frame_id, f.data) if len(f.data) == wire.message(wire.status_name(self._sender_ids[f.frame_id])).length else None
        if got is None:
            return
        v = got[1]
        page = int(v.get("StPage", -1))
        node = self._sender_ids[f.frame_id]
        before = self.seq.realigned
        if page == wire.STATUS_PAGES["TX"] and "StFramesSent" in v:
            released = self.seq.sender_report(node, sent=int(v["StFramesSent"]), t_ns=f.t_ns)
        elif page == wire.STATUS_PAGES["LOSS"] and "StFramesLost" in v:
            released = self.seq.sender_report(node, lost=int(v["StFramesLost"]), t_ns=f.t_ns)
        else:
            return
        moved = (self.seq.realigned - before) * wire.SAMPLES_PER_ENVELOPE
        if moved:  # joined mid-run: the sender's count placed the stream; what this run stored moves with it
            if self.store is not None:
                self.store.index[:self.store.n] += moved
            self.first_index = None if self.first_index is None else self.first_index + moved
            batch[:] = [b._replace(index=b.index + moved, counter=b.counter + moved) for b in batch]
        batch += [self._accepted(r) for r in released]

    def _accepted(self, r: sequence.Release) -> Accepted:
        """A frame the sequence check released, as the demodulators take it."""
        e: Received = r.item
        idx = r.frame * wire.SAMPLES_PER_ENVELOPE
        flags = self._flags
        if r.missing:
            flags |= wire.EST_FLAGS["GAP"]
            self.faults |= wire.FAULTS["RX_LOSS"]
        if self.state == "READY":
            self.state = "RUNNING"
        if self.first_index is None:
            self.first_index = idx
        cs, cc = e.code_s, e.code_c
        if 0 in cs or 0 in cc or 4095 in cs or 4095 in cc:
            flags |= wire.EST_FLAGS["ADC_CLIP"]
        self._flags = 0
        return Accepted(idx, idx, cs, cc, flags | wire.EST_FLAGS["VALID"], e.t_ns, r.missing * wire.SAMPLES_PER_ENVELOPE)

    def _process(self, batch: list, out: list) -> None:
        """Demodulate the accepted frames, in runs without gaps; coast through each gap first."""
        start = 0
        for i in range(1, len(batch) + 1):
            if i == len(batch) or batch[i].missing:
                if batch[start].missing:
                    batch[start] = self._coast(batch[start])
                run = batch[start:i]
                fields = np.array([(0, *b.code_s, *b.code_c) for b in run], dtype=np.int64)
                self._process_run([b.status for b in run], run[0].index, fields, np.arange(len(run), dtype=np.int64),
                                  [b.t_ns for b in run], out)
                start = i

    def _coast(self, b: Accepted) -> Accepted:
        """Propagate every demodulator through the samples missing before frame ``b``."""
        n = b.missing
        coasted = 0
        for d in self.demods:
            started = d.started
            e = d.coast(n)
            coasted = min(n, d.detection.coast_max_samples) if started else 0
            self._count_flags(d.name, e.flags)
        self.coasted_samples += coasted
        self.held_samples += n - coasted
        return b._replace(status=b.status | (wire.EST_FLAGS["COAST"] if coasted else 0))

    def _count_flags(self, name: str, flags: np.ndarray, any_flag: bool | None = None) -> None:
        if not flags.size:
            return
        if any_flag is None:
            any_flag = bool(flags.any())
        if self._last_flags[name] == 0 and not any_flag:  # the usual case: nothing to count
            return
        f = flags.astype(np.int64)
        prev = np.concatenate(([self._last_flags[name]], f[:-1]))
        rising = f & ~prev
        for flag, bit in core_faults.FLAGS.items():
            self.fault_samples[name][flag] += int(np.count_nonzero(f & bit))
            self.fault_onsets[name][flag] += int(np.count_nonzero(rising & bit))
        self._last_flags[name] = int(f[-1])
        self.fault_samples_any += int(np.count_nonzero(f))
        self.fault_flags_seen |= int(np.bitwise_or.reduce(f))

    def _process_run(self, status: list, first_index: int, fields: np.ndarray, rows: np.ndarray, t_ns: list, out: list) -> None:
        """Demodulate a run of frames without gaps, the first at sample ``first_index``: ``status``
        their EstStatus bits, ``fields[rows]`` their decoded signals (ENVELOPE_FIELDS), ``t_ns``
        their receive times. One compiled call (ADC codes to volts, every demodulator over all the
        run's samples, the estimates into the store and as the DBC's fixed-point counts), then one
        ``struct`` call per ESTIMATE frame."""
        m = rows.size
        if not m:
            return
        n = 2 * m
        sc = self._scratch.fit(m)
        store = self.store
        if store is not None:  # the estimates are written straight into the store
            sl = store.room(n)
            ints, est, flags = store.ints[:, sl], store.est[:, :, sl], store.flags[:, sl]
        else:
            ints, est, flags = sc.ints[:, :n], sc.est[:, :, :n], sc.flags[:, :n]
        self._ispec[4] = first_index
        flagged = self.bank.process_codes(fields, rows, self._ispec, self._fspec, ints, est, flags, sc.fixed[:, :, :n],
                                          sc.pair_flags[:, :m], sc.clip[:m])
        if store is not None:
            store.alpha[:, sl] = self.bank.alpha
            store.commit(n)
        clip = sc.clip[:m].tolist()
        if 1 in clip:  # a code at a rail: ADC_CLIP on its frame
            status = [s | (wire.EST_FLAGS["ADC_CLIP"] if c else 0) for s, c in zip(status, clip)]
        if flagged or any(self._last_flags.values()):
            for p, name in enumerate(self.slots):
                self._count_flags(name, flags[p])
        every = self.estimate_every
        send = ([i for i in range(m) if (self.processed + i) % every == 0] if every > 1 else range(m)) if self.fd else ()
        if send:
            accel = np.empty(self.bank.alpha.shape, np.int64)  # as wire.acceleration_raw, compiled (tested)
            kernels.saturated_counts(self.bank.alpha, self._acc_lsb, accel)
            self._estimates(first_index, status, send, sc.fixed[:, :, :n], sc.pair_flags[:, :m] if flagged else None, out, accel)
        self.estimates_sent += len(send) * len(self.demods)
        self.processed += m
        self.batches += 1
        self._pending += t_ns

    def _estimates(self, first_index: int, status: list, send, fixed, pair_flags, out: list, accel) -> None:
        """The ESTIMATE_k frames of frames ``send`` of a run (positions in it), every demodulator's:
        ``fixed`` the run's estimates as the DBC's raw counts (angle, velocity), ``accel`` the
        accelerations' raw counts (P, 2 m), ``pair_flags``
        each frame's OR of its samples' detector flags (None: none set); each payload one
        ``struct`` call laid out by the DBC (:func:`hil.protocol.wire.row_struct`): the same bytes
        as :func:`hil.protocol.wire.estimate_payload` frame by frame (tested). Demodulator by
        demodulator, frame by frame within each, as they were always sent."""
        pack = self._est_struct.pack
        angles, speeds = fixed.tolist()
        if pair_flags is None:
            faults = [[0] * len(status)] * len(angles)
        else:
            table = self._est_faults_list
            faults = [[table[f] for f in row] for row in pair_flags.tolist()]
        counters = [(first_index + 2 * i) & 0xFFFF for i in range(len(status))]
        for fid, a, v, f, g in zip(self._est_ids, angles, speeds, faults, accel.tolist()):
            for i in send:
                j = 2 * i
                out.append(Out(fid, pack(counters[i], status[i], f[i], a[j], v[j], a[j + 1], v[j + 1], g[j], g[j + 1]), True))

    def after_send(self, now_ns: int, wall_ns: int) -> None:
        if self._pending:
            self._latencies += [wall_ns - t for t in self._pending]
            self._pending = []
            if len(self._latencies) >= LATENCY_BATCH:
                self._flush_latencies()

    def _flush_latencies(self) -> None:
        if self._latencies:
            self._latency.add_many(self._latencies)
            self._latencies = []

    @property
    def latency(self) -> Durations:
        """Latency of every frame processed so far (ns)."""
        self._flush_latencies()
        return self._latency

    def status_values(self) -> dict:
        p50, p99, p999 = self.latency.percentiles_s(recent_only=True)
        c = self.counts()
        return {"StFramesSent": self.estimates_sent, "StSampleRateHz": self.scn.sample_rate_hz,
                "StFramesReceived": c["received"], "StUnknownFrames": self.unknown_frames,
                "StFramesLost": c["lost"], "StFramesDuplicated": c["duplicated"],
                "StFramesOutOfOrder": c["out_of_order"], "StFramesCorrupt": c["corrupt"],
                "StFramesUnconfirmed": c["unconfirmed"], "StFramesReordered": c["reordered"],
                "StLatencyP50": p50, "StLatencyP99": p99, "StLatencyP999": p999,
                "StFaultSamples": self.fault_samples_any, "StFaultFlags": self.fault_flags_seen,
                "StFaultOnsets": sum(sum(d.values()) for d in self.fault_onsets.values())}

    def report(self) -> dict:
        counts = {f"frames_{k}": v for k, v in self.counts().items()}  # frames_received, frames_lost, ...
        return {"node": self.node, "state": self.state, "slots": self.slots, **counts, "batches": self.batches,
                "unknown_frames": self.unknown_frames, "estimates_sent": self.estimates_sent,
                "first_sample_index": self.first_index, "estimate_every": self.estimate_every,
                "coasted_samples": self.coasted_samples, "held_samples": self.held_samples,
                "fault_samples": {n: {f: c for f, c in d.items() if c} for n, d in self.fault_samples.items()},
                "fault_onsets": {n: {f: c for f, c in d.items() if c} for n, d in self.fault_onsets.items()},
                "latency": self.latency.summary()}
