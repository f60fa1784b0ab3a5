"""What every bus in the project is: a :class:`Frame`, the :class:`BusConfig` that names a bus, and
the :class:`BusLike` interface.

Nodes, the runner and the bench see only these. :class:`hil.bus.pycan.Bus` (python-can),
:class:`hil.bus.pair.BusPair` (the board's bus plus the bench-internal bus) and
:class:`hil.bus.reconnect.ReconnectingBus` implement it, as python-can's backends implement
``BusABC``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable


@dataclass(slots=True)
class Frame:
    """One received (or to-be-sent) frame. ``t_ns``: receive time, wall-clock integer ns."""

    frame_id: int
    data: bytes
    fd: bool = False
    t_ns: int = 0
    extended: bool = False
    brs: bool = False
    error: bool = False
    remote: bool = False


@dataclass(frozen=True)
class BusConfig:
    interface: str
    channel: str
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    source: str = "default"  # where the interface came from: arguments, environment/config file, default
    internal_channel: str | None = None  # bus for the bench-internal CAN FD streams; None: this bus
    reconnect: bool = False  # survive the interface going down: reopen with backoff (ReconnectingBus)

    def internal(self) -> BusConfig | None:
        """The config of the bench-internal bus (same interface, other channel), or None."""
        if not self.internal_channel or self.internal_channel == self.channel:
            return None
        return BusConfig(self.interface, self.internal_channel, self.bitrate, self.fd, self.data_bitrate, self.source)

    def describe(self) -> str:
        s = f"{self.interface}:{self.channel}" + (f"+{self.internal_channel}" if self.internal() else "")
        if self.bitrate:
            s += f" @ {self.bitrate / 1e6:g} Mbit/s"
        return s + (" (CAN FD)" if self.fd else "")

    def as_dict(self) -> dict:
        d = {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate, "fd": self.fd,
             "data_bitrate": self.data_bitrate, "source": self.source, "internal_channel": self.internal_channel}
        if self.reconnect:
            d["reconnect"] = True
        return d


@runtime_checkable
class BusLike(Protocol):
    """A bus that speaks :class:`Frame` (a context manager; ``close()`` is idempotent)."""

    @property
    def send_errors(self) -> int:
        """Frames the backend refused (or that could not be sent while the bus was down)."""

    def send(self, frame_id: int, data: bytes, fd: bool = False) -> bool:
        """Send one frame; False when it was not sent."""

    def send_many(self, frames: Sequence[tuple[int, bytes, bool]]) -> int:
        """Send (frame id, payload, fd) frames in order, as :meth:`send` would one by one; how many
        were sent. A node's tick sends two to a few hundred, so one call takes them all."""

    def drain(self, timeout_s: float, max_frames: int = 512) -> list[Frame]:
        """Wait up to ``timeout_s`` for a frame, then take every frame already queued (up to ``max_frames``)."""

    def fileno(self) -> int:
        """A file descriptor that becomes readable when a frame arrives, or -1."""

    def rx_dropped(self) -> int | None:
        """Frames the receive buffer(s) overflowed by since the bus opened; None where the backend
        has no socket to ask (python-can's virtual bus: an unbounded queue)."""

    def close(self) -> None: ...

    def __enter__(self): ...

    def __exit__(self, *exc): ...


def drain(recv, timeout_s: float, max_frames: int) -> list[Frame]:
    """:meth:`BusLike.drain` for a bus with ``recv(timeout_s) -> Frame | None``: wait for the first
    frame, then take what is queued without waiting."""
    first = recv(timeout_s)
    if first is None:
        return []
    frames = [first]
    while len(frames) < max_frames:
        f = recv(0.0)
        if f is None:
            break
        frames.append(f)
    return frames


def send_each(send, frames: Sequence[tuple[int, bytes, bool]]) -> int:
    """:meth:`BusLike.send_many` for a bus with only ``send(frame_id, data, fd) -> bool``."""
    return sum(bool(send(fid, data, fd)) for fid, data, fd in frames)


def sum_or_none(values) -> int | None:
    """The sum of the values that are not None; None when all are (no counter to read)."""
    vals = [v for v in values if v is not None]
    return sum(vals) if vals else None
