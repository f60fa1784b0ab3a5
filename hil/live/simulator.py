"""``SimulatorNode``: plays a scenario's envelope samples as ENVELOPE frames, paced at the scenario's
sample rate against the monotonic clock; TRUTH for every ``truth_every``-th frame (CAN FD); obeys
CONTROL (START, STOP, CONFIGURE, RESET).

Frame j carries samples 2j and 2j+1 and is due when its second sample has been taken:
t_start + (2j + 1) / sample_rate. The pacing error of a frame is how late it left against that
schedule (measured after the send returns). Samples come from :func:`hil.core.resolver.sample` in
blocks, as ADC codes: the ENVELOPE frame carries 12-bit codes, so the scenario's ADC must be on.
The resolver model is the offline one, whole (docs/resolver-model.md: pole pairs, spatial
harmonics, the carrier's lag and the ADC's sample instant), and TRUTH carries its truth: the
electrical angle and speed, p times the trajectory's (hil-3 carries +-21 474 rad/s unsaturated).

Faults (the scenario's ``[faults]`` section, :mod:`hil.scenario.faults`): signal-level faults are
applied to each block of samples, bus-level faults to the outgoing ENVELOPE frames (frames held
back by a delay or a reordering are sent when due, and at the end of the run at the latest).

Keeping time (docs/live-bench.md, "Performance"): a block's ENVELOPE payloads are packed when the
block is made, all at once (:func:`hil.protocol.wire.envelope_payload_rows`, the same bytes as
:func:`~hil.protocol.wire.envelope_payload`), and the next block is made right after a send, while
the node would sleep anyway, ``PREFETCH_FRAMES`` frames before it is needed: sending a frame is
then a slice and a send. A block is one chunk of the resolver's noise, aligned to it: the noise of
a chunk is drawn whole (:meth:`hil.core.resolver.Resolver.noise`), so a block of a quarter chunk
drew it four times, and making a block takes about as long (~0.5 ms after a sleep) whatever its
size: each one makes the frames after it late, and fewer blocks make fewer late frames. The runner
sleeps to each frame's due time with a timer slack of 1 us (:func:`hil.live.runner.run_node`);
``spin_us`` > 0 spins the last part of each wait instead, for a machine whose sleeps wake late
(measured here: 7 us late at the median, p99 32 us when idle, and a spin of 60 us cost 0.15 of a
core in the bench for no better p99). A frame sent more than a frame period late is an overrun:
counted (``overruns``) and flagged (PACING_OVERRUN).
"""

from __future__ import annotations

import dataclasses
import logging

from hil.core.resolver import NOISE_CHUNK, sample
from hil.errors import UsageError
from hil.live.node import Node, Out
from hil.live.runner import MAX_SPIN_NS
from hil.live.stats import Durations
from hil.protocol import wire
from hil.scenario import faults, inject

log = logging.getLogger(__name__)

#: samples made at a time, from a multiple of it: one chunk of the resolver's noise (~0.5 ms of
#: work after a sleep, more than two frame periods at 10 kHz, once every 0.4 s)
BLOCK_SAMPLES = NOISE_CHUNK
PREFETCH_FRAMES = 32  # make the next block this many frames before the current one runs out
MAX_BURST_FRAMES = 64  # frames sent per update when catching up after a stall
#: the STATUS pages' pacing figures are of the last this many frames (0.2 s at 10 kHz, two STATUS
#: periods): their percentiles took 0.19 ms after a sleep over 8192, 0.05 over 1024, in the time
#: of the frame due next
STATUS_RECENT_FRAMES = 1024


class SimulatorNode(Node):
    node = "SIM"
    paced = True  # the runner sleeps until the next frame is due instead of waking on every frame heard

    def __init__(self, scn, truth_every: int = 10, autostart: bool = True, fd: bool = True, node: str = "SIM",
                 exit_when_done: bool = True, spin_us: float = 0.0):
        self.node = node
        super().__init__(fd)
        wire.check_envelope_adc(scn.resolver.adc)
        if truth_every < 0:
            raise UsageError(f"truth_every: expected an integer >= 0 (0 = no TRUTH), but got {truth_every!r}")
        if not 0 <= spin_us <= MAX_SPIN_NS / 1e3:  # NaN too
            raise UsageError(f"spin_us: expected 0 (sleep to each frame) to {MAX_SPIN_NS / 1e3:g} us, but got {spin_us!r}")
        self._spin_max_ns = int(spin_us * 1e3)
        self.scn = scn
        self.truth_every = truth_every if fd else 0
        self.autostart = autostart
        self.exit_when_done = exit_when_done
        self._env_id = wire.frame_id(wire.ENVELOPE)
        self._truth_id = wire.frame_id(wire.TRUTH)
        self._configure(scn.sample_rate_hz, scn.duration_s)
        self.frames_sent = 0
        self.next_frame = 0  # frames of this run produced so far (the next one's index)
        self.truth_sent = 0
        self.pacing = Durations(recent=STATUS_RECENT_FRAMES)
        self.overruns = 0  # frames sent more than a frame period after they were due
        self._pending: list[int] = []
        self._next_block = None  # the block after the current one, made ahead of time
        self.t_start_ns: int | None = None
        self.runs = 0
        self._faults = faults.of(scn)
        self.injector: inject.BusInjector | None = None

    def _configure(self, rate_hz: float, duration_s: float) -> None:
        if rate_hz != self.scn.sample_rate_hz or duration_s != self.scn.duration_s:
            self.scn = dataclasses.replace(self.scn, sample_rate_hz=float(rate_hz), duration_s=float(duration_s))
        self.rate_hz = float(rate_hz)
        self.n_frames = self.scn.n_samples // wire.SAMPLES_PER_ENVELOPE if duration_s > 0 else None
        self._block = None
        self._next_block = None
        self.period_ns = wire.SAMPLES_PER_ENVELOPE * 1e9 / self.rate_hz
        self.spin_ns = int(min(self._spin_max_ns, self.period_ns / 4))  # at most a quarter of a period

    def _start(self, now_ns: int) -> None:
        self.state = "RUNNING"
        self.t_start_ns = now_ns
        self.next_frame = 0
        self.frames_sent = 0
        self.truth_sent = 0
        self.pacing = Durations(recent=STATUS_RECENT_FRAMES)
        self.overruns = 0
        self._block = None
        self._next_block = None
        self.runs += 1
        self._faults = faults.of(self.scn)
        self.injector = inject.BusInjector(self._faults, self.rate_hz) if self._faults.bus_events else None
        log.info("SIM: start, %s frames at %g Hz", self.n_frames, self.rate_hz)

    def due_ns(self, j: int) -> int:
        return self.t_start_ns + int(round((wire.SAMPLES_PER_ENVELOPE * j + 1) * 1e9 / self.rate_hz))

    def on_control(self, command: str, v: dict, now_ns: int) -> None:
        if command == "START" and self.state != "RUNNING":
            self._start(now_ns)
        elif command == "STOP" and self.state == "RUNNING":
            self.state = "STOPPED"
        elif command == "CONFIGURE":
            if self.state == "RUNNING":
                self.faults |= wire.FAULTS["CONFIG_ERROR"]
                return
            rate = float(v["CtlSampleRateHz"]) or self.rate_hz
            dur = float(v["CtlDuration"])
            self._configure(rate, dur if dur > 0 else 0.0)
            if self.fd:
                self.truth_every = self.truth_every if int(v["CtlFlags"]) & wire.CTL_FLAG_TRUTH else 0
        elif command == "RESET":
            self.state = "READY"
            self.faults = 0
            self.frames_sent = 0
            self.next_frame = 0
            self.pacing = Durations(recent=STATUS_RECENT_FRAMES)
            self.overruns = 0

    def _make_block(self, first: int):
        """(samples, their ENVELOPE payloads one after the other) of the block from sample ``first``."""
        b = sample(self.scn.resolver, self.scn.trajectory, first, BLOCK_SAMPLES, self.rate_hz)
        b = inject.apply_signal(self._faults, b, self.rate_hz, self.scn.resolver.adc)
        return b, wire.envelope_payload_rows(first // wire.SAMPLES_PER_ENVELOPE, b.code_s, b.code_c)

    def _samples(self, j: int):
        """(the block holding frame j's two samples, frame j's offset in it, the block's payloads)."""
        first = wire.SAMPLES_PER_ENVELOPE * j
        for blk in (self._block, self._next_block):
            if blk is not None and blk[0].sample_index[0] <= first and first + 1 <= blk[0].sample_index[-1]:
                break
        else:
            blk = self._make_block(first - first % BLOCK_SAMPLES)
        if blk is not self._block:
            self._block, self._next_block = blk, None
        b, rows = blk
        return b, first - int(b.sample_index[0]), rows

    def update(self, now_ns: int, frames: list) -> list:
        for f in frames:
            self.handle_control(f, now_ns)  # everything else on the bus is someone else's business
        if self.autostart and self.state == "READY" and self.runs == 0:
            self._start(now_ns)
        out = []
        env = [] if self.injector is not None else None  # (j, frame) for the bus-fault injector
        if self.state == "RUNNING":
            sent = 0
            while sent < MAX_BURST_FRAMES and (self.n_frames is None or self.next_frame < self.n_frames):
                due = self.due_ns(self.next_frame)
                if due > now_ns:
                    break
                j = self.next_frame
                b, i, rows = self._samples(j)
                frame = Out(self._env_id, rows[4 * i:4 * i + 8], False)  # 8 bytes a frame; i (even) samples into the block
                if env is None:
                    out.append(frame)
                else:
                    env.append((j, frame))
                if self.truth_every and j % self.truth_every == 0:
                    out.append(Out(self._truth_id, wire.truth_payload(2 * j, b.theta_rad[i:i + 2], b.omega_rad_s[i:i + 2]), True))
                    self.truth_sent += 1
                self._pending.append(due)
                self.next_frame += 1
                sent += 1
            if env is not None:
                out = self.injector.apply(env) + out
                if self.n_frames is not None and self.next_frame >= self.n_frames:
                    out = self.injector.flush() + out
            if self.n_frames is not None and self.next_frame >= self.n_frames and sent == 0:
                self.state = "STOPPED"
        out += self.housekeeping(now_ns)
        if self.state == "STOPPED" and self.exit_when_done:
            self.finished = True
        return out

    def after_send(self, now_ns: int, wall_ns: int) -> None:
        for due in self._pending:
            late = now_ns - due
            self.pacing.add(late)
            if late > self.period_ns:
                self.overruns += 1
                self.faults |= wire.FAULTS["PACING_OVERRUN"]
        self.frames_sent += len(self._pending)
        self._pending = []
        self._prefetch()

    def _prefetch(self) -> None:
        """Make the next block now, after a send (the node would sleep until the next frame is due),
        when the current one has PREFETCH_FRAMES frames or fewer left."""
        b = self._block
        if self.state != "RUNNING" or b is None or self._next_block is not None:
            return
        first = int(b[0].sample_index[0]) + BLOCK_SAMPLES
        left = (first - wire.SAMPLES_PER_ENVELOPE * self.next_frame) // wire.SAMPLES_PER_ENVELOPE
        if left <= PREFETCH_FRAMES and (self.n_frames is None or first < wire.SAMPLES_PER_ENVELOPE * self.n_frames):
            self._next_block = self._make_block(first)

    def next_wakeup_ns(self) -> int:
        t = self.next_status_ns if self.next_status_ns is not None else 0
        if self.state == "RUNNING" and (self.n_frames is None or self.next_frame < self.n_frames):
            t = min(t, self.due_ns(self.next_frame))
        elif self.state == "RUNNING":
            t = 0  # finish now
        return t

    def status_values(self) -> dict:
        p50, p99 = self.pacing.percentiles_s((50, 99), recent_only=True)
        # StFramesSent: the frames of this update included, which leave before this STATUS page (a
        # receiver joining mid-run takes its place in the stream from it: docs/wire-integrity.md)
        return {"StFramesSent": self.next_frame, "StSampleRateHz": self.rate_hz,
                "StFramesReceived": self.control_frames, "StUnknownFrames": self.unknown_frames,
                "StPacingErrP50": max(p50, 0.0), "StPacingErrP99": max(p99, 0.0),
                "StPacingErrMax": max(self.pacing.max_s(recent_only=True), 0.0)}

    def report(self) -> dict:
        return {"node": self.node, "state": self.state, "sample_rate_hz": self.rate_hz, "frames_sent": self.frames_sent,
                "frames_expected": self.n_frames, "truth_sent": self.truth_sent, "faults": self.faults,
                "injected": {"events": self._faults.as_dict()["events"] if self.runs else [],
                             "bus": self.injector.counts.as_dict() if self.injector is not None else None},
                "pacing_error": {**self.pacing.summary(), "overruns": self.overruns}}
