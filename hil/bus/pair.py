"""Opening buses: the bus of a :class:`~hil.bus.config.BusConfig`, the board's bus paired with the
bench-internal one (:class:`BusPair`), reconnecting when asked, and in-process virtual buses."""

from __future__ import annotations

import select
from dataclasses import dataclass, field

from hil.bus import interface
from hil.bus.interface import BusConfig, Frame
from hil.bus.pycan import Bus, BusError
from hil.bus.reconnect import ReconnectingBus


class BusPair:
    """The board's bus plus the bench-internal bus, used like one :class:`Bus`: frames whose id is
    in ``internal_ids`` are sent on the internal bus; ``drain`` reads the internal bus too only
    when ``receive_internal`` (the logger)."""

    def __init__(self, main: Bus, internal: Bus, internal_ids, receive_internal: bool):
        self.main, self.internal = main, internal
        self.internal_ids = frozenset(internal_ids)
        self.receive_internal = receive_internal
        self.config = main.config
        self.rcvbuf_bytes = main.rcvbuf_bytes

    @property
    def send_errors(self) -> int:
        return self.main.send_errors + self.internal.send_errors

    def send(self, frame_id: int, data: bytes, fd: bool = False) -> bool:
        return (self.internal if frame_id in self.internal_ids else self.main).send(frame_id, data, fd)

    def send_many(self, frames) -> int:
        ids, internal = self.internal_ids, 0
        for f in frames:  # a loop, not sum() of a generator: this runs every tick
            if f[0] in ids:
                internal += 1
        if internal == 0:
            return self.main.send_many(frames)
        if internal == len(frames):  # a PC node's tick: its ESTIMATE frames are internal traffic
            return self.internal.send_many(frames)
        return interface.send_each(self.send, frames)  # both channels: one by one, in order

    def drain(self, timeout_s: float, max_frames: int = 512) -> list[Frame]:
        if not self.receive_internal:
            return self.main.drain(timeout_s, max_frames)
        frames = self.main.drain(0.0, max_frames) + self.internal.drain(0.0, max_frames)
        if frames or timeout_s <= 0:
            return frames
        fds = [b.fileno() for b in (self.main, self.internal)]
        if min(fds) >= 0:
            ready, _, _ = select.select(fds, [], [], timeout_s)
            if not ready:
                return []
        else:  # no file descriptors (virtual bus): wait on the main bus, then look at the other
            frames = self.main.drain(timeout_s / 2, max_frames)
        return frames + self.main.drain(0.0, max_frames) + self.internal.drain(0.0, max_frames)

    def rx_dropped(self) -> int | None:
        return interface.sum_or_none((self.main.rx_dropped(), self.internal.rx_dropped()))

    def close(self) -> None:
        self.main.close()
        self.internal.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_bus(config: BusConfig, receive_own_messages: bool = False, filters: list[int] | None = None,
             internal_ids=(), receive_internal: bool = False, kernel_filter: bool = False):
    """The bus of ``config``; with an internal channel, a :class:`BusPair` that sends the frames
    with ids in ``internal_ids`` there (and reads it when ``receive_internal``, with the same
    ``filters``); with ``config.reconnect``, wrapped in a :class:`ReconnectingBus` (the first open
    must succeed). ``kernel_filter``: :class:`~hil.bus.pycan.Bus`'s (its receive drops are then
    unknown)."""
    def opened():
        return _open(config, receive_own_messages, filters, internal_ids, receive_internal, kernel_filter)
    return ReconnectingBus(opened) if config.reconnect else opened()


def _open(config: BusConfig, receive_own_messages: bool, filters, internal_ids, receive_internal: bool, kernel_filter: bool):
    internal = config.internal()
    main = Bus(config, receive_own_messages, filters, kernel_filter=kernel_filter)
    if internal is None:
        return main
    try:
        other = Bus(internal, receive_own_messages, filters if receive_internal else None, receive=receive_internal,
                    kernel_filter=kernel_filter)
    except BusError:
        main.close()
        raise
    return BusPair(main, other, internal_ids, receive_internal)


@dataclass
class VirtualBusFactory:
    """Buses on one python-can virtual channel, for nodes run in one process (tests, fallback)."""

    channel: str = "hil"
    fd: bool = True
    opened: list = field(default_factory=list)

    def __call__(self) -> Bus:
        b = Bus(BusConfig("virtual", self.channel, fd=self.fd, source="in-process"))
        self.opened.append(b)
        return b

    def close_all(self) -> None:
        for b in self.opened:
            b.close()
