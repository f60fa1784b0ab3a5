"""``DemodulatorNode``: decodes ENVELOPE frames by the DBC and runs every configured demodulator
(:func:`hil.core.demodulators.build_demodulator`, unchanged) on each frame as it arrives;
publishes one ESTIMATE_k frame per demodulator per envelope frame (every ``estimate_every``-th).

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

The node keeps what it received (sample indices, ADC codes) and its in-process float64 estimates,
so the bench can show they equal an offline run of the same samples, bit for bit.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import NamedTuple

import numpy as np

from hil.core import faults as core_faults
from hil.core.demodulators import build_demodulator
from hil.errors import UsageError
from hil.live.node import Node, Out
from hil.live.stats import Durations
from hil.protocol import e2e, sequence, wire

log = logging.getLogger(__name__)

IDLE_NS = 100_000_000  # periodic waking stops this long after the last ENVELOPE frame
#: from this many ENVELOPE frames in one update on, their CRCs are checked together with numpy
#: (~20 us a call whatever the count; cantools' scalar CRC costs ~6 us a frame)
BATCH_CRC_FRAMES = 4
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
    """Growing per-sample arrays: index, codes, and estimates per demodulator."""

    def __init__(self, names, capacity: int):
        self.n = 0
        self.names = list(names)
        self.index = np.empty(capacity, np.int64)
        self.code_s = np.empty(capacity, np.int64)
        self.code_c = np.empty(capacity, np.int64)
        self.theta = {n: np.empty(capacity) for n in self.names}
        self.omega = {n: np.empty(capacity) for n in self.names}
        self.flags = {n: np.empty(capacity, np.uint16) for n in self.names}

    def _grow(self, need: int) -> None:
        cap = max(need, 2 * self.index.size)
        for attr in ("index", "code_s", "code_c"):
            a = getattr(self, attr)
            b = np.empty(cap, a.dtype)
            b[:self.n] = a[:self.n]
            setattr(self, attr, b)
        for d in (self.theta, self.omega, self.flags):
            for k, a in d.items():
                b = np.empty(cap, a.dtype)
                b[:self.n] = a[:self.n]
                d[k] = b

    def reserve(self, m: int) -> slice:
        if self.n + m > self.index.size:
            self._grow(self.n + m)
        s = slice(self.n, self.n + m)
        self.n += m
        return s

    def arrays(self) -> dict:
        out = {"sample_index": self.index[:self.n], "code_s": self.code_s[:self.n], "code_c": self.code_c[:self.n]}
        for k in self.names:
            out[f"theta_rad.{k}"] = self.theta[k][:self.n]
            out[f"omega_rad_s.{k}"] = self.omega[k][:self.n]
            out[f"flags.{k}"] = self.flags[k][:self.n]
        return out


class DemodulatorNode(Node):
    node = "DEMOD"

    def __init__(self, scn, estimate_every: int = 1, fd: bool = True, keep: bool = True, warm_up: bool = True,
                 poll_period_ns: int = 0):
        super().__init__(fd, poll_period_ns)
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
        self.demods = [build_demodulator(scn.demodulators[n], scn.sample_rate_hz, n, scn.detection) for n in self.slots]
        if warm_up:  # compile the kernels now (numba), not on the first live frame
            z = np.zeros(2)
            for d in self.demods:
                d.process(z + 0.1, z + 1.0)
        self._est_ids = [wire.frame_id(wire.estimate_name(k)) for k in range(len(self.slots))]
        self._env_id = wire.frame_id(wire.ENVELOPE)
        self._sender_ids = {wire.frame_id(wire.status_name(n)): n for n in SENDERS}
        self.keep = keep
        self._capacity = max(scn.n_samples, 1024)
        self._reset_run()

    def _reset_run(self, expected_sample: int | None = None) -> None:
        for d in self.demods:
            d.reset()
        self.seq = sequence.Sequence(wire.SAMPLES_PER_ENVELOPE * 1e9 / self.scn.sample_rate_hz, wire.envelope_counter_bits(),
                                     None if expected_sample is None else expected_sample // wire.SAMPLES_PER_ENVELOPE)
        self.processed = 0  # frames demodulated
        self.estimates_sent = 0
        self.batches = 0
        self._flags = wire.EST_FLAGS["REINIT"]
        self.latency = Durations()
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
                    demods = [build_demodulator(self.scn.demodulators[n], rate, n, self.scn.detection) for n in self.slots]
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
        envelope = [f.frame_id == self._env_id and not f.extended for f in frames]
        valid = iter(self._intact([f for f, e in zip(frames, envelope) if e]))
        batch = []  # accepted ENVELOPE frames, processed together (bit-identical to one at a time)
        for f, is_env in zip(frames, envelope):
            if is_env:
                self._offer(f, next(valid), batch)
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

    @staticmethod
    def _intact(frames: list) -> list:
        """Per ENVELOPE frame: DLC 8, classic, and its E2E CRC right."""
        if len(frames) < BATCH_CRC_FRAMES:
            return [not f.fd and wire.envelope_valid(f.data) for f in frames]
        whole = [i for i, f in enumerate(frames) if len(f.data) == e2e.PAYLOAD_BYTES and not f.fd]
        ok = [False] * len(frames)
        if whole:
            rows = np.frombuffer(b"".join(frames[i].data for i in whole), dtype=np.uint8).reshape(-1, e2e.PAYLOAD_BYTES)
            for i, v in zip(whole, e2e.valid_rows(rows, np.full(len(whole), e2e.PAYLOAD_BYTES), wire.envelope_data_id()).tolist()):
                ok[i] = v
        return ok

    def _offer(self, f, valid: bool, batch: list) -> None:
        """One ENVELOPE frame through the sequence check; what it releases joins the batch."""
        item = None
        counter = 0
        if valid:
            counter, cs, cc = wire.envelope_codes(f.data)
            item = Received(counter, cs, cc, f.t_ns)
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
                self._process_run(batch[start:i], out)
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

    def _process_run(self, batch: list, out: list) -> None:
        """Demodulate a run of frames without gaps. Live, a run is usually one frame (two
        samples), so the per-frame Python work is kept small: one ADC conversion for both
        channels, the estimates turned into Python floats once, the EstFaults byte by table."""
        if not batch:
            return
        m = len(batch)
        codes = np.array([[c for b in batch for c in b.code_s], [c for b in batch for c in b.code_c]], dtype=np.int64)
        ys, yc = self.adc.to_volts(codes)
        store = self.store
        if store is not None:
            sl = store.reserve(2 * m)
            store.index[sl] = [i for b in batch for i in (b.index, b.index + 1)]
            store.code_s[sl] = codes[0]
            store.code_c[sl] = codes[1]
        every = self.estimate_every
        send = [i for i in range(m) if (self.processed + i) % every == 0] if self.fd else []
        for d, fid in zip(self.demods, self._est_ids):
            e = d.process(ys, yc)
            if store is not None:
                store.theta[d.name][sl] = e.theta_rad
                store.omega[d.name][sl] = e.omega_rad_s
                store.flags[d.name][sl] = e.flags
            fl = e.flags.tolist()
            self._count_flags(d.name, e.flags, any(fl))
            if send:
                th, om = e.theta_rad.tolist(), e.omega_rad_s.tolist()
                for i in send:
                    j = 2 * i
                    b = batch[i]
                    out.append(Out(fid, wire.estimate_payload(b.counter, b.status, th[j:j + 2], om[j:j + 2],
                                                              wire.est_faults_of(fl[j] | fl[j + 1])), True))
        self.estimates_sent += len(send) * len(self.demods)
        self.processed += m
        self.batches += 1
        self._pending.extend(b.t_ns for b in batch)

    def after_send(self, now_ns: int, wall_ns: int) -> None:
        for t in self._pending:
            self.latency.add(wall_ns - t)
        self._pending = []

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
