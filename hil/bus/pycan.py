"""python-can, imported here and nowhere else: the bus, python-can's configuration layers, and its
log-file formats (candump .log, Vector .asc, .blf, .csv, .trc).

:class:`Bus` speaks (frame id, payload bytes) and :class:`~hil.bus.interface.Frame`, so nothing
else sees a python-can object. Receive timestamps are integer nanoseconds of the wall clock (the
backend's own timestamp: the kernel's for SocketCAN and udp_multicast, the sender's for the
virtual bus). The socket receive buffer is enlarged where the interface has a socket: at 10 kHz the
default ~200 KiB holds a few hundred frames, tens of milliseconds.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from pathlib import Path

import can
import can.util

from hil.bus import interface, sockets
from hil.bus.interface import BusConfig, Frame
from hil.errors import HilError, UsageError

log = logging.getLogger(__name__)

VALID_INTERFACES = frozenset(can.VALID_INTERFACES)
#: what a backend raises when its interface goes away (SocketCAN: ENETDOWN / ENODEV as CanOperationError)
DOWN_ERRORS = (can.CanError, OSError, ValueError)


class BusError(HilError):
    """The bus could not be opened or a frame could not be sent."""


def layered_config() -> dict:
    """python-can's configuration below the command line: the ``CAN_*`` environment variables,
    then its config file; each key from the first source that has it."""
    layered = {}
    for cfg in (can.util.load_environment_config(), can.util.load_file_config()):
        for k, v in cfg.items():
            layered.setdefault(k, v)
    return layered


def versions() -> dict:
    return {"python-can": can.__version__}


def _raw_socket(bus) -> socket.socket | None:
    """The receiving socket of a python-can bus, where it has one."""
    # python-can keeps its sockets in backend attributes; only these two backends have one
    sock = getattr(bus, "socket", None)  # socketcan
    if isinstance(sock, socket.socket):
        return sock
    mc = getattr(bus, "_multicast", None)  # udp_multicast
    sock = getattr(mc, "_socket", None)
    return sock if isinstance(sock, socket.socket) else None


class Bus:
    """A python-can bus that speaks frames (:class:`~hil.bus.interface.BusLike`). Use as a context
    manager; ``close()`` is idempotent."""

    def __init__(self, config: BusConfig, receive_own_messages: bool = False, filters: list[int] | None = None,
                 receive: bool = True):
        self.config = config
        kwargs = {"interface": config.interface, "channel": config.channel}
        if config.interface in ("socketcan", "virtual", "udp_multicast"):
            kwargs["fd"] = config.fd
        elif config.fd:
            kwargs["fd"] = True
        if config.bitrate and config.interface not in ("socketcan", "virtual", "udp_multicast"):
            kwargs["bitrate"] = config.bitrate
            if config.fd and config.data_bitrate:
                kwargs["data_bitrate"] = config.data_bitrate
        if receive_own_messages and config.interface in ("virtual", "socketcan"):
            kwargs["receive_own_messages"] = True
        # Kernel filters where the backend has them (SocketCAN); elsewhere python-can would filter
        # in Python after unpacking anyway, and its recv(0) gives up at the first non-matching
        # frame, so the ids are checked here instead.
        self._accept = None
        if filters and config.interface == "socketcan":
            kwargs["can_filters"] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in filters]
        elif filters:
            self._accept = frozenset(filters)
        try:
            self._bus = can.Bus(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise BusError(f"bus: expected to open {config.describe()}, but got {type(e).__name__}: {e}") from None
        self.rcvbuf_bytes = 0
        sock = _raw_socket(self._bus)
        if sock is not None and config.interface == "udp_multicast":
            # Linux delivers a group's datagrams to every socket bound to the port unless
            # IP_MULTICAST_ALL is off: without this, a channel (group) would hear the others.
            try:
                sock.setsockopt(socket.IPPROTO_IP, sockets.IP_MULTICAST_ALL, 0)
            except OSError as e:
                log.warning("IP_MULTICAST_ALL not cleared (%s): this bus hears every group on its port", e)
        if sock is not None and not receive and config.interface == "udp_multicast":
            # a send-only bus leaves its group: a socket nobody reads would fill with every frame
            # sent to the group (its own included) and push the host into UDP memory pressure
            sockets.leave_group(sock, config.channel)
        if sock is not None:
            self.rcvbuf_bytes = sockets.enlarge_receive_buffer(sock) if receive else 0
            log.info("%s: receive buffer %d bytes", config.describe(), self.rcvbuf_bytes)
        self._rx_sock = sock if receive else None
        self._rx_dropped_at_close: int | None = None
        self.send_errors = 0
        self._closed = False

    def send(self, frame_id: int, data: bytes, fd: bool = False) -> bool:
        """Send one frame; False (and counted in ``send_errors``) when the backend refused it."""
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=fd, bitrate_switch=fd)
        try:
            self._bus.send(msg)
            return True
        except can.CanError as e:
            self.send_errors += 1
            if self.send_errors in (1, 10, 100, 1000):
                log.warning("send of 0x%x failed (%d so far): %s", frame_id, self.send_errors, e)
            return False

    def recv(self, timeout_s: float | None) -> Frame | None:
        """The next (accepted) frame, or None after ``timeout_s`` seconds (0: do not wait)."""
        msg = self._bus.recv(timeout_s)
        if self._accept is not None:
            end = None
            while msg is not None and msg.arbitration_id not in self._accept:
                if timeout_s is None:
                    left = None
                else:
                    end = end or time.monotonic() + timeout_s
                    left = max(end - time.monotonic(), 0.0)
                msg = self._bus.recv(left)
        if msg is None:
            return None
        t_ns = int(msg.timestamp * 1e9) if msg.timestamp else time.time_ns()
        return Frame(msg.arbitration_id, bytes(msg.data), bool(msg.is_fd), t_ns, bool(msg.is_extended_id),
                     bool(msg.bitrate_switch), bool(msg.is_error_frame), bool(msg.is_remote_frame))

    def drain(self, timeout_s: float, max_frames: int = 512) -> list[Frame]:
        """Wait up to ``timeout_s`` for a frame, then take every frame already queued (up to ``max_frames``)."""
        return interface.drain(self.recv, timeout_s, max_frames)

    def fileno(self) -> int:
        try:
            return self._bus.fileno()
        except (NotImplementedError, AttributeError):
            return -1

    def rx_dropped(self) -> int | None:
        """Frames the kernel dropped for this bus's receive socket (:func:`hil.bus.sockets.socket_drops`); None
        without one (virtual bus, send-only)."""
        if self._closed:
            return self._rx_dropped_at_close
        return sockets.socket_drops(self._rx_sock) if self._rx_sock is not None else None

    def close(self) -> None:
        if not self._closed:
            self._rx_dropped_at_close = self.rx_dropped()
            self._closed = True
            self._bus.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- python-can log files ------------------------------------------------------------------------

#: file suffixes python-can's Logger and LogReader handle that we test and document
LOG_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".trc")


def check_log_suffix(path) -> None:
    suffix = Path(path).suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise UsageError(f"log file: expected a name ending in one of {', '.join(LOG_SUFFIXES)}, but got {str(path)!r}")


def write_log(path, frames, channel: str = "can0") -> int:
    """Write frames (objects with frame_id, data, fd, brs, extended, t_ns) to a python-can log
    file whose format follows the suffix. Returns the number written."""
    check_log_suffix(path)
    n = 0
    with can.Logger(str(path)) as w:
        for f in frames:
            w.on_message_received(can.Message(timestamp=f.t_ns / 1e9, arbitration_id=f.frame_id, is_extended_id=f.extended,
                                              is_fd=f.fd, bitrate_switch=f.brs, data=bytes(f.data), channel=channel))
            n += 1
    return n


def read_log(path):
    """Frames of a python-can log file, in file order (receive time rounded to integer ns)."""
    check_log_suffix(path)
    if not Path(path).is_file():
        raise UsageError(f"log file: expected an existing file, but got {str(path)!r}")
    # ASC files hold times relative to a start written in the header (to the millisecond):
    # read them as absolute times, like the other formats
    extra = {"relative_timestamp": False} if Path(path).suffix.lower() == ".asc" else {}
    try:
        for m in can.LogReader(str(path), **extra):
            if m.is_error_frame or m.is_remote_frame:
                continue
            yield Frame(m.arbitration_id, bytes(m.data), bool(m.is_fd), int(round(m.timestamp * 1e9)), bool(m.is_extended_id), bool(m.bitrate_switch))
    except (ValueError, OSError, struct.error, can.CanError) as e:
        raise UsageError(f"log file: expected a readable {Path(path).suffix} file, but got an error in {str(path)!r}: {e}") from None
