"""Driving a node over the bus: CONTROL frames out, the acknowledgement read from the node's
HEARTBEAT (``HbCtlSeq`` echoes the last CONTROL applied, ``HbState`` says what it did).

:class:`Controller` is what ``hil control`` and ``hil bench --source board`` use to start and
stop a sample source they did not launch (a real board, or the stand-in one). It picks its first
sequence number after the one the node last applied (read from its heartbeat), so an echo left
from an earlier session is never taken as this command's.

Time is passed in (:class:`Clock`): the machine's clock (:class:`RealClock`) live, a simulated
one in tests. The conformance suite (:mod:`hil.board.conformance`) runs on the same clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

from hil.errors import HilError, UsageError
from hil.protocol import wire

MAX_FRAMES_PER_WAIT = 4096
#: the state a node reports once it has applied each command (None: the state does not change)
ACK_STATE = {"START": "RUNNING", "STOP": "STOPPED", "RESET": "READY", "CONFIGURE": None, "NOP": None}


class Clock(Protocol):
    """How time passes for whoever drives the bus: the only way it learns the time or lets time go by."""

    def monotonic_ns(self) -> int:
        """Now, for deadlines (how long to wait)."""

    def wall_ns(self) -> int:
        """Now, on the clock the bus stamps received frames with (``Frame.t_ns``)."""

    def wait(self, bus, timeout_s: float) -> list:
        """Wait up to ``timeout_s`` for a frame on ``bus``, then take every frame already queued
        (up to :data:`MAX_FRAMES_PER_WAIT`); [] if none came."""

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass (off the bus meanwhile)."""


class RealClock:
    """:class:`Clock` on this machine: waiting blocks on the bus (which stamps frames with the wall
    clock), deadlines run on the monotonic clock."""

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def wall_ns(self) -> int:
        return time.time_ns()

    def wait(self, bus, timeout_s: float) -> list:
        return bus.drain(timeout_s, max_frames=MAX_FRAMES_PER_WAIT)

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


class NoAcknowledgement(HilError):
    """The node did not say it applied the command in time."""

    exit_code = 1


@dataclass(frozen=True)
class Heartbeat:
    """What a node's last HEARTBEAT said."""

    node: str
    state: str
    faults: int
    ctl_seq: int
    counter: int
    uptime_s: float
    t_ns: int


_HEARTBEAT_IDS = {wire.frame_id(wire.heartbeat_name(n)): n for n in wire.NODE_IDS}


def heartbeat_of(f) -> Heartbeat | None:
    """The HEARTBEAT a frame carries, or None (another id, or a payload the DBC cannot decode)."""
    node = _HEARTBEAT_IDS.get(f.frame_id)
    d = None if node is None else wire.decode(f.frame_id, f.data)
    if d is None:
        return None
    v = d[1]
    return Heartbeat(node, wire.STATE_NAMES.get(int(v["HbState"]), "?"), int(v["HbFaults"]), int(v["HbCtlSeq"]),
                     int(v["HbCounter"]), float(v["HbUptime"]), f.t_ns)


class Controller:
    """Sends CONTROL to ``target`` (a DBC node name, or ALL) on ``bus`` and waits for it to be applied."""

    def __init__(self, bus, clock: Clock, target: str = "BOARD"):
        if target != "ALL" and target not in wire.NODE_IDS:
            raise UsageError(f"target: expected ALL or one of {', '.join(wire.NODE_IDS)}, but got {target!r}")
        self.bus, self.clock, self.target = bus, clock, target
        self.heartbeats: dict[str, Heartbeat] = {}
        self.seq: int | None = None
        self.frames_seen = 0

    def listen(self, seconds: float) -> dict[str, Heartbeat]:
        """Read the bus for ``seconds``; the latest heartbeat of every node heard."""
        end = self.clock.monotonic_ns() + int(seconds * 1e9)
        while (left := (end - self.clock.monotonic_ns()) / 1e9) > 0:
            self._take(self.clock.wait(self.bus, min(left, 0.02)))
        return dict(self.heartbeats)

    def _take(self, frames) -> None:
        self.frames_seen += len(frames)
        for f in frames:
            hb = heartbeat_of(f)
            if hb is not None:
                self.heartbeats[hb.node] = hb

    def find(self, timeout_s: float) -> Heartbeat:
        """Wait for the target's heartbeat (``target`` ALL: any node's); NoAcknowledgement if none."""
        end = self.clock.monotonic_ns() + int(timeout_s * 1e9)
        while self.clock.monotonic_ns() < end:
            self._take(self.clock.wait(self.bus, 0.02))
            hb = self._target_heartbeat()
            if hb is not None:
                return hb
        raise NoAcknowledgement(f"{self.target}: expected its HEARTBEAT on the bus within {timeout_s:g} s, "
                                f"but heard {', '.join(sorted(self.heartbeats)) or 'no heartbeat'} ({self.frames_seen} frames)")

    def _target_heartbeat(self) -> Heartbeat | None:
        if self.target == "ALL":
            return next(iter(self.heartbeats.values()), None)
        return self.heartbeats.get(self.target)

    def send(self, command: str, sample_rate_hz: float = 0.0, duration_s: float = 0.0, flags: int = 0, address: str | None = None) -> int:
        """Send one CONTROL frame; its sequence number (one after the last the target applied).
        ``address``: the frame's CtlTarget when it is not the target itself (ALL: every node acts
        on it; the acknowledgement is still the target's)."""
        if self.seq is None:
            hb = self._target_heartbeat()
            self.seq = ((hb.ctl_seq if hb is not None else 0) + 1) & 0xFF
        else:
            self.seq = (self.seq + 1) & 0xFF
        self.bus.send(wire.frame_id(wire.CONTROL),
                      wire.control_payload(command, address or self.target, self.seq, sample_rate_hz, duration_s, flags), False)
        return self.seq

    def acknowledged(self, command: str, seq: int, timeout_s: float) -> Heartbeat:
        """Wait until the target's heartbeat echoes ``seq`` (and, for START/STOP/RESET, reports the
        state the command leads to); NoAcknowledgement naming what it said instead."""
        want = ACK_STATE[command]
        end = self.clock.monotonic_ns() + int(timeout_s * 1e9)
        while self.clock.monotonic_ns() < end:
            self._take(self.clock.wait(self.bus, 0.02))
            hb = self._target_heartbeat()
            if hb is not None and hb.ctl_seq == seq and (want is None or hb.state == want):
                return hb
        hb = self._target_heartbeat()
        got = f"HbCtlSeq {hb.ctl_seq}, state {hb.state}" if hb is not None else "no heartbeat"
        raise NoAcknowledgement(f"{self.target}: expected HbCtlSeq {seq}" + (f" and state {want}" if want else "")
                                + f" within {timeout_s:g} s of {command}, but got {got}")

    def command(self, command: str, timeout_s: float = 2.0, **fields) -> Heartbeat:
        """Send ``command`` and wait for its acknowledgement."""
        return self.acknowledged(command, self.send(command, **fields), timeout_s)
