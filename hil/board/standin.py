"""The stand-in board: the board firmware (firmware_stub/, compiled for this machine) on a bus.

It behaves like the TMS320F28335 on the bench's bus: it waits READY, obeys CONTROL, sends
HEARTBEAT_BOARD and the STATUS_BOARD pages at 10 Hz and, while running, streams ENVELOPE frames
packed by the generated C. The ADC codes it "converts" come from a scenario's resolver model
(hil.core.resolver), sampled at the configured rate. Optionally it runs the on-board float32
tracking loop and publishes its estimates as ESTIMATE_k (slot k), so the bench can compare the
board's float32 against the host's float64.

Deliberate faults (:class:`BoardFaults`) make it a broken board, to show that the conformance suite
catches each kind of breakage. They act outside the firmware (on the sample timer and on the
frames it sent), as a faulty board or a faulty driver would.

:class:`StandInBoard` is a :class:`hil.live.node.Node`: ``update(now_ns, frames)`` hands the
frames heard to the firmware, sets the firmware's microsecond clock to ``now_ns`` (monotonic ns
since the first update), runs its main loop once and takes the sample interrupts due by then.
No clock is read here: live, :func:`hil.live.runner.run_node` passes the monotonic clock in and
wakes the board on a frame or every ``wake_period_ns``; tests pass made-up time. Unlike the
Python nodes, the board's HEARTBEAT_BOARD and STATUS_BOARD come from the firmware (board.c), on
its own clock, so the node's housekeeping is never used and nothing extra is sent at exit.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np

from hil.board.ffi import BoardFirmware
from hil.board.float32 import board_runs, coefficients, thresholds
from hil.core.resolver import sample
from hil.errors import UsageError, expect
from hil.live.node import Node
from hil.protocol import wire
from hil.scenario import Scenario, inject
from hil.scenario import faults as fault_timeline

log = logging.getLogger(__name__)

#: at most this much sampling is caught up in one step after a stall (the rest is caught up later)
MAX_CATCH_UP_S = 0.05
#: the resolver model is evaluated this many samples ahead at a time (it is deterministic per
#: sample range, so blocks change nothing but the cost: one noise chunk per block, not per step)
MODEL_BLOCK = 4096
#: with no frame to wake it, the board is stepped this often (board.c asks for a poll every 10 ms
#: at least; ENVELOPE frames then leave in bursts of about this length, ~5 at 10 kHz)
WAKE_PERIOD_NS = 500_000


@dataclass(frozen=True)
class BoardFaults:
    """Ways to break the contract on purpose (all off by default).

    rate_factor: the sample timer runs at configured rate x factor (wrong rate).
    skip_every:  every Nth ENVELOPE frame is dropped after packing (counter gaps); 0 = off.
    envelope_dlc: ENVELOPE frames are sent truncated/padded to this DLC (bad DLC); None = off.
    ignore_stop: STOP frames never reach the firmware (control not obeyed).
    bad_crc:     every ENVELOPE's CRC byte is inverted (a board with the wrong CRC or Data ID).
    """

    rate_factor: float = 1.0
    skip_every: int = 0
    envelope_dlc: int | None = None
    ignore_stop: bool = False
    bad_crc: bool = False

    def __post_init__(self):
        expect(isinstance(self.rate_factor, (int, float)) and math.isfinite(self.rate_factor) and self.rate_factor > 0,
               "rate_factor", self.rate_factor, "a factor > 0")
        expect(isinstance(self.skip_every, int) and self.skip_every >= 0, "skip_every", self.skip_every, "an integer >= 0")
        expect(self.envelope_dlc is None or (isinstance(self.envelope_dlc, int) and 0 <= self.envelope_dlc <= 8),
               "envelope_dlc", self.envelope_dlc, "a classic CAN DLC 0..8")
        expect(isinstance(self.bad_crc, bool), "bad_crc", self.bad_crc, "true or false")

    @property
    def any(self) -> bool:
        return self != BoardFaults()


@dataclass
class BoardCounters:
    frames_out: int = 0
    envelopes_out: int = 0
    estimates_out: int = 0  # ESTIMATE_k (CAN FD, packed here from the loop's output)
    board_estimates_out: int = 0  # ESTIMATE_BOARD (classic, sent by the firmware itself)
    frames_in: int = 0
    samples: int = 0
    runs: int = 0
    dropped_by_fault: int = 0


class StandInBoard(Node):
    """The firmware plus a resolver model, as a node. One per process (the firmware's HAL is global).

    The firmware owns the board's state, heartbeat and status: the :class:`Node` attributes for
    those (``state``, ``faults``, ...) are not the board's. The deliberate faults are ``board_faults``.
    """

    node = "BOARD"

    def __init__(self, scenario: Scenario, demodulator: str | None = None, estimate_slot: int | None = None,
                 faults: BoardFaults = BoardFaults(), wake_period_ns: int = WAKE_PERIOD_NS):
        super().__init__(fd=False)  # the eCAN is classic CAN; only the on-board estimates are CAN FD
        expect(isinstance(wake_period_ns, int) and wake_period_ns > 0, "wake_period_ns", wake_period_ns, "a period > 0 ns")
        self.scenario = scenario
        self.board_faults = faults
        self.wake_period_ns = wake_period_ns
        adc = scenario.resolver.adc
        # the board always converts: use the scenario's ADC model, enabled
        self.resolver = dataclasses.replace(scenario.resolver, adc=dataclasses.replace(adc, enabled=True))
        wire.check_envelope_adc(adc, must_be_enabled=False)
        self.demodulator = demodulator
        self.loop_config = None
        if demodulator is not None:
            if demodulator not in scenario.demodulators:
                raise UsageError(f"demodulator: expected one of {', '.join(scenario.demodulators)}, but got {demodulator!r}")
            cfg = scenario.demodulators[demodulator]
            if not board_runs(cfg):
                raise UsageError(f"demodulator {demodulator}: expected a type2 or order-3 type3 loop (the board's float32 loops), but got {cfg.kind}")
            self.loop_config = cfg
        expect(estimate_slot is None or (isinstance(estimate_slot, int) and 0 <= estimate_slot < wire.MAX_ESTIMATE_SLOTS),
               "estimate_slot", estimate_slot, f"a slot 0..{wire.MAX_ESTIMATE_SLOTS - 1}")
        expect(estimate_slot is None or demodulator is not None, "estimate_slot", estimate_slot, "a demodulator as well (the loop it carries)")
        self.estimate_slot = estimate_slot
        self.fw = BoardFirmware()
        self.counters = BoardCounters()
        self._t0_ns: int | None = None
        self._last_ns: int | None = None  # the last update
        self._sampling = False
        self._run_start_ns = 0
        self._run_rate_hz = 0
        self._done = 0  # samples taken in the current run
        self._loop_rate_hz = 0
        self._envelope_index = 0  # ENVELOPE frames the firmware sent in this process (for skip_every)
        self._first_estimate = True
        self._block = None  # (first sample index, rate, Samples) of the model block in hand
        self._faults = fault_timeline.of(scenario)  # [faults]: signal faults only (the bus is the board's own)
        self._envelope_id = wire.frame_id("ENVELOPE")
        self._board_estimate_id = wire.frame_id("ESTIMATE_BOARD")
        self._control_id = wire.frame_id("CONTROL")

    def close(self) -> None:
        self.fw.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- the node ------------------------------------------------------------------------------------
    def update(self, now_ns: int, frames: list) -> list[tuple[int, bytes, bool]]:
        """The frames heard since the last update reach the eCAN (classic CAN only), then the board
        runs to ``now_ns``: the frames to send, (id, data, fd)."""
        for f in frames:
            if not (f.fd or f.error or f.remote or f.extended):
                self.receive(f.frame_id, f.data)
        return self.step(now_ns)

    def next_wakeup_ns(self) -> int:
        """A period after the last update (at once before the first)."""
        return 0 if self._last_ns is None else self._last_ns + self.wake_period_ns

    def final_status(self, now_ns: int) -> list:
        """Nothing: the firmware sends its own heartbeat and status, and a board going away says
        nothing more."""
        return []

    def report(self) -> dict:
        return self.summary()

    # --- one step of the board's life --------------------------------------------------------------
    def receive(self, frame_id: int, data: bytes) -> None:
        """A frame from the bus into the eCAN's receive mailbox (the firmware reads it at the next step)."""
        self.counters.frames_in += 1
        if self.board_faults.ignore_stop and frame_id == self._control_id and len(data) == 8 and data[0] == wire.COMMANDS["STOP"]:
            return
        self.fw.receive(frame_id, data)

    def autostart(self) -> None:
        """Apply a START as if the bench had sent one (``hil board --autostart``)."""
        self.fw.receive(self._control_id, wire.control_payload("START", "BOARD", seq=0))

    def step(self, now_ns: int) -> list[tuple[int, bytes, bool]]:
        """Advance the board to ``now_ns`` (monotonic ns): returns the frames to send (id, data, fd)."""
        if self._t0_ns is None:
            self._t0_ns = now_ns
        self._last_ns = now_ns
        self.fw.set_time_us((now_ns - self._t0_ns) // 1000)
        self.fw.poll()
        estimates = self._sample(now_ns)
        out = []
        for fid, data in self.fw.sent():
            if fid == self._envelope_id:
                self._envelope_index += 1
                f = self.board_faults
                if f.skip_every and self._envelope_index % f.skip_every == 0:
                    self.counters.dropped_by_fault += 1
                    continue
                if f.bad_crc and data:
                    data = bytes([data[0] ^ 0xFF]) + data[1:]
                if f.envelope_dlc is not None:
                    data = (data + bytes(8))[: f.envelope_dlc]
                self.counters.envelopes_out += 1
            elif fid == self._board_estimate_id:
                self.counters.board_estimates_out += 1
            out.append((fid, data, False))
        out += estimates
        self.counters.frames_out += len(out)
        return out

    def _sample(self, now_ns: int) -> list[tuple[int, bytes, bool]]:
        if not self.fw.sampling:
            self._sampling = False
            return []
        if not self._sampling:  # a run has just started: sample 0 is taken now
            self._sampling = True
            self._run_start_ns = now_ns
            self._run_rate_hz = self.fw.sample_rate_hz
            self._done = 0
            self._first_estimate = True
            self.counters.runs += 1
            if self.loop_config is not None and self._loop_rate_hz != self._run_rate_hz:
                # the board's coefficients are for one rate: the host discretises again (a real board
                # would carry a table per rate, generated by `hil firmware coefficients`)
                self.fw.set_loop(coefficients(self.loop_config, self._run_rate_hz))
                self.fw.set_detection(thresholds(self.scenario.detection))  # the scenario's [detection], as the PC's loops
                self._loop_rate_hz = self._run_rate_hz
        timer_hz = self._run_rate_hz * self.board_faults.rate_factor
        due = int((now_ns - self._run_start_ns) * timer_hz // 1_000_000_000) + 1 - self._done
        due = min(due, max(2, int(MAX_CATCH_UP_S * timer_hz)))
        due -= due % 2  # whole frames, so each step's estimates pair up with its frames
        if due <= 0:
            return []
        code_s, code_c = self._codes(self._done, due, self._run_rate_hz)
        n, th, om = self.fw.run_samples(code_s, code_c)
        first = self._done
        self._done += n
        self.counters.samples += n
        if self.estimate_slot is None or n < 2:
            return []
        name = wire.estimate_name(self.estimate_slot)
        fid = wire.frame_id(name)
        out = []
        for j in range(0, n - 1, 2):
            status = wire.EST_FLAGS["VALID"]
            if self._first_estimate:
                status |= wire.EST_FLAGS["REINIT"]
                self._first_estimate = False
            codes = np.concatenate([code_s[j:j + 2], code_c[j:j + 2]])
            if np.any(codes == 0) or np.any(codes == 4095):
                status |= wire.EST_FLAGS["ADC_CLIP"]
            out.append((fid, wire.estimate_payload(first + j, status, th[j:j + 2].astype(float), om[j:j + 2].astype(float)), True))
        self.counters.estimates_out += len(out)
        return out

    def _codes(self, start: int, n: int, rate_hz: int) -> tuple[np.ndarray, np.ndarray]:
        """ADC codes of samples [start, start + n) of the model at ``rate_hz``."""
        b = self._block
        if b is None or b[1] != rate_hz or start < b[0] or start + n > b[0] + b[2].code_s.size:
            s = sample(self.resolver, self.scenario.trajectory, start, max(n, MODEL_BLOCK), float(rate_hz))
            # the scenario's signal faults, as the simulator applies them: a board whose resolver misbehaves
            s = inject.apply_signal(self._faults, s, float(rate_hz), self.resolver.adc)
            b = self._block = (start, rate_hz, s)
        i = start - b[0]
        return b[2].code_s[i:i + n], b[2].code_c[i:i + n]

    def summary(self) -> dict:
        """The board's figures. ``send_errors`` is the bus's to count (the board never sees a send
        fail): :func:`hil.live.runner.run_node` puts the bus's count in its report, in this place."""
        c = self.counters
        return {"frames_out": c.frames_out, "envelopes_out": c.envelopes_out, "estimates_out": c.estimates_out,
                "board_estimates_out": c.board_estimates_out,
                "frames_in": c.frames_in, "samples": c.samples, "runs": c.runs, "send_errors": None,
                "dropped_by_fault": c.dropped_by_fault, "faults": dataclasses.asdict(self.board_faults),
                "demodulator": self.demodulator, "estimate_slot": self.estimate_slot, "scenario": self.scenario.name}
