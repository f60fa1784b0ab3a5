"""What every node shares: state, faults, CONTROL handling, HEARTBEAT and STATUS frames.

A node is driven by ``update(now_ns, frames) -> [(frame_id, payload, fd), ...]`` with
``now_ns`` from the monotonic clock, then ``after_send(now_ns, wall_ns)`` once the frames are out.
No clock is read inside a node: the same code runs live, in tests with made-up time, and on replay.

Waking: a node with ``poll_period_ns > 0`` is ``paced`` while ``polling()`` says so: the runner
sleeps to the next tick of a fixed grid and hands it every frame queued, instead of waking on each
frame heard. On this machine a wake-up costs about as much CPU as handling a frame, so a node that
can wait (the logger always, the demodulator within its latency budget) ticks.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from typing import NamedTuple, Protocol

from hil.bus.interface import Frame
from hil.errors import UsageError
from hil.protocol import wire

log = logging.getLogger(__name__)

STATUS_PERIOD_NS = 100_000_000  # HEARTBEAT and STATUS pages at 10 Hz

class Out(NamedTuple):
    """A frame a node wants sent."""

    frame_id: int
    data: bytes
    fd: bool


class NodeLike(Protocol):
    """What the runner (:mod:`hil.live.runner`) drives. :class:`Node` implements it for the bench's
    nodes; the stand-in board is one too."""

    node: str  # DBC node name
    finished: bool  # the runner stops when it turns true
    paced: bool  # wake on its own schedule (next_wakeup_ns), not on every frame heard
    drain_on_stop: bool  # on Ctrl-C / SIGTERM, hand it what is already queued before the final status
    quiet: bool  # set by the runner while draining: send nothing
    next_status_ns: int | None
    rx_dropped: int | None  # set by the runner: the bus's receive-buffer drops

    def update(self, now_ns: int, frames: list[Frame]) -> list[Out]: ...

    def after_send(self, now_ns: int, wall_ns: int) -> None: ...

    def next_wakeup_ns(self) -> int: ...

    def final_status(self, now_ns: int) -> list[Out]: ...

    def report(self) -> dict: ...


class Node(ABC):
    node = "NODE"  # DBC node name
    drain_on_stop = False
    spin_ns = 0  # a paced node: how much of each wait the runner spins instead of sleeping (0: none)

    def __init__(self, fd: bool = True, poll_period_ns: int = 0):
        if poll_period_ns < 0:
            raise UsageError(f"poll period: expected 0 (wake on every frame) or a positive period, but got {poll_period_ns!r} ns")
        self.poll_period_ns = int(poll_period_ns)
        self._next_poll_ns: int | None = None
        self.fd = fd
        self.state = "READY"
        self.faults = 0
        self.ctl_seq = 0
        self.hb_counter = 0
        self.boot_ns: int | None = None
        self.next_status_ns: int | None = None
        self.unknown_frames = 0
        self.rx_dropped: int | None = None  # frames the receive buffer overflowed by (set by the runner)
        self.control_frames = 0
        self.finished = False
        self.quiet = False  # True: no HEARTBEAT/STATUS (while draining at stop)
        self._control_id = wire.frame_id(wire.CONTROL)
        self._control_bytes = wire.message(wire.CONTROL).length
        self._hb_id = wire.frame_id(wire.heartbeat_name(self.node))
        self._st_id = wire.frame_id(wire.status_name(self.node))

    # --- to override -----------------------------------------------------------------------
    @abstractmethod
    def update(self, now_ns: int, frames: list[Frame]) -> list[Out]:
        """Take the frames heard since the last call; return the frames to send now."""

    @abstractmethod
    def report(self) -> dict:
        """What the node did, for the command's JSON report."""

    def status_values(self) -> dict:
        return {}

    def on_control(self, command: str, values: dict, now_ns: int) -> None:
        pass

    def polling(self) -> bool:
        """Whether a node with a poll period wakes on its tick grid now (default: always)."""
        return True

    @property
    def paced(self) -> bool:
        return self.poll_period_ns > 0 and self._next_poll_ns is not None and self.polling()

    def next_wakeup_ns(self) -> int:
        t = self.next_status_ns if self.next_status_ns is not None else 0
        return min(t, self._next_poll_ns) if self.paced else t

    def advance_poll(self, now_ns: int) -> None:
        """Move the tick grid past ``now_ns`` (call from ``update``); a node more than a period
        behind starts the grid again rather than waking in a burst."""
        if self.poll_period_ns <= 0:
            return
        nxt = self._next_poll_ns
        if nxt is None or nxt <= now_ns:
            nxt = (nxt if nxt is not None else now_ns) + self.poll_period_ns
            self._next_poll_ns = nxt if nxt > now_ns else now_ns + self.poll_period_ns

    def after_send(self, now_ns: int, wall_ns: int) -> None:
        pass

    # --- shared ----------------------------------------------------------------------------
    def handle_control(self, frame, now_ns: int) -> bool:
        """Apply a CONTROL frame addressed to this node (or to all); True if it was one (a CONTROL
        frame of another length than the DBC's 8 bytes is one, but is ignored and not counted: its
        command would be read from a payload missing signals, and the recording reader ignores it too)."""
        if frame.frame_id != self._control_id:
            return False
        got = wire.decode(frame.frame_id, frame.data) if len(frame.data) == self._control_bytes else None
        if got is None:
            log.debug("%s: CONTROL of %d bytes ignored", self.node, len(frame.data))
            return True
        self.control_frames += 1
        v = got[1]
        target = int(v["CtlTarget"])
        if target not in (0, wire.NODE_IDS.get(self.node, -1)):
            return True
        names = {c: n for n, c in wire.COMMANDS.items()}
        command = names.get(int(v["CtlCommand"]), "NOP")
        self.ctl_seq = int(v["CtlSeq"])
        log.info("%s: CONTROL %s seq %d", self.node, command, self.ctl_seq)
        self.on_control(command, v, now_ns)
        return True

    def housekeeping(self, now_ns: int) -> list:
        """HEARTBEAT and STATUS pages when they are due."""
        if self.boot_ns is None:
            self.boot_ns = now_ns
            self.next_status_ns = now_ns
        if self.quiet or now_ns < self.next_status_ns:
            return []
        self.next_status_ns += STATUS_PERIOD_NS
        if self.next_status_ns <= now_ns:  # we were away for more than a period: do not burst
            self.next_status_ns = now_ns + STATUS_PERIOD_NS
        self.hb_counter += 1
        if self.rx_dropped:
            self.faults |= wire.FAULTS["RX_OVERFLOW"]
        out = [Out(self._hb_id, wire.heartbeat_payload(self.node, self.state, self.faults, self.ctl_seq, self.hb_counter,
                                                        (now_ns - self.boot_ns) * 1e-9), False)]
        values = {"StRxDropped": self.rx_dropped or 0, **self.status_values()}
        out += [Out(self._st_id, p, False) for p in wire.status_payloads(self.node, values)]
        return out

    def final_status(self, now_ns: int) -> list:
        """One last HEARTBEAT + STATUS, whatever the schedule (sent at exit)."""
        self.next_status_ns = now_ns
        return self.housekeeping(now_ns)
