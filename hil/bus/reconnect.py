"""Surviving the interface going down and coming back: :class:`ReconnectingBus`."""

from __future__ import annotations

import logging
import time

from hil.bus import interface
from hil.bus.pycan import DOWN_ERRORS, BusError
from hil.errors import UsageError

log = logging.getLogger(__name__)


class ReconnectingBus:
    """A :class:`Bus` (or :class:`BusPair`) that survives its interface going down and coming back.

    ``opener()`` opens the bus (e.g. ``lambda: open_bus(config)``); the first open must succeed
    (a bus that never opened is the user's error, :class:`BusError`). When a receive raises
    (the interface went down), the bus is closed and reopened with exponential backoff:
    ``backoff_s``, doubling up to ``backoff_max_s``, reset after a success. While it is down,
    ``recv``/``drain`` sleep until the next attempt or their timeout, whichever comes first
    (never a busy loop), and ``send`` returns False and counts the frame in ``dropped_sends``.
    ``clock`` and ``sleep`` are passed in so tests run on made-up time.
    """

    def __init__(self, opener, backoff_s: float = 0.05, backoff_max_s: float = 2.0, clock=time.monotonic, sleep=time.sleep):
        if not 0 < backoff_s <= backoff_max_s:
            raise UsageError(f"backoff_s: expected 0 < backoff_s <= backoff_max_s = {backoff_max_s}, but got {backoff_s!r}")
        self._opener, self._clock, self._sleep = opener, clock, sleep
        self.backoff_s, self.backoff_max_s = float(backoff_s), float(backoff_max_s)
        self._delay = self.backoff_s
        self.bus = opener()
        self.outages = 0  # times the bus went down
        self.reconnects = 0
        self.failed_attempts = 0
        self.dropped_sends = 0
        self._rx_dropped_before: int | None = None  # receive drops of the buses closed by outages
        self.down_s = 0.0  # total time spent down (closed outages)
        self._down_since: float | None = None
        self._next_try = 0.0
        self._proven = True  # the bus carried a frame since it was (re)opened

    @property
    def up(self) -> bool:
        return self.bus is not None

    def _went_down(self, e: Exception) -> None:
        log.warning("bus down (%s: %s); reconnecting with backoff from %g s", type(e).__name__, e, self.backoff_s)
        try:
            self.bus.close()
        except DOWN_ERRORS:
            pass
        self._rx_dropped_before = interface.sum_or_none((self._rx_dropped_before, self.bus.rx_dropped()))
        self.bus = None
        self.outages += 1
        now = self._clock()
        self._down_since = now
        # back to the shortest delay only if the bus worked since it was reopened: an interface
        # that opens but fails at once (link down) keeps backing off
        self._delay = self.backoff_s if self._proven else min(2 * self._delay, self.backoff_max_s)
        self._next_try = now + self._delay

    def _try_reopen(self) -> bool:
        now = self._clock()
        if now < self._next_try:
            return False
        try:
            self.bus = self._opener()
        except (BusError, *DOWN_ERRORS) as e:
            self.failed_attempts += 1
            self._delay = min(2 * self._delay, self.backoff_max_s)
            self._next_try = now + self._delay
            log.debug("reopen failed (%s); next attempt in %g s", e, self._delay)
            return False
        self.reconnects += 1
        self.down_s += now - self._down_since
        self._down_since = None
        self._proven = False
        log.warning("bus back after %.3g s", self.down_s)
        return True

    def send(self, frame_id: int, data: bytes, fd: bool = False) -> bool:
        if self.bus is None and not self._try_reopen():
            self.dropped_sends += 1
            return False
        try:
            ok = self.bus.send(frame_id, data, fd)
            self._proven = self._proven or ok
            return ok
        except DOWN_ERRORS as e:
            self._went_down(e)
            self.dropped_sends += 1
            return False

    def send_many(self, frames) -> int:
        return interface.send_each(self.send, frames)  # each frame may find the bus down, or bring it back

    def recv(self, timeout_s: float | None):
        if self.bus is None and not self._try_reopen():
            wait = self._next_try - self._clock()
            if timeout_s is not None:
                wait = min(wait, timeout_s)
            if wait > 0:
                self._sleep(wait)
            return None
        try:
            f = self.bus.recv(timeout_s)
        except DOWN_ERRORS as e:
            self._went_down(e)
            return None
        if f is not None:
            self._proven = True
        return f

    def drain(self, timeout_s: float, max_frames: int = 512) -> list:
        return interface.drain(self.recv, timeout_s, max_frames)

    @property
    def send_errors(self) -> int:
        return (self.bus.send_errors if self.bus is not None else 0) + self.dropped_sends

    def fileno(self) -> int:
        return self.bus.fileno() if self.bus is not None else -1

    def rx_dropped(self) -> int | None:
        """Receive drops over every bus this one has opened (outages included)."""
        return interface.sum_or_none((self._rx_dropped_before, self.bus.rx_dropped() if self.bus is not None else None))

    def status(self) -> dict:
        return {"up": self.up, "outages": self.outages, "reconnects": self.reconnects, "failed_attempts": self.failed_attempts,
                "dropped_sends": self.dropped_sends, "down_s": self.down_s}

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
