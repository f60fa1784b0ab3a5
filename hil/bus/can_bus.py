"""The bus: python-can, imported here and nowhere else.

Bus selection follows python-can's conventions, in this order: command-line arguments
(``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``), then the ``CAN_INTERFACE`` /
``CAN_CHANNEL`` / ``CAN_BITRATE`` environment variables, then python-can's config file
(``~/can.conf`` and friends), then the default, SocketCAN ``vcan0``.

:class:`Bus` is a thin wrapper that speaks in (frame id, payload bytes) and :class:`Frame`, so the
nodes never see a python-can object. Receive timestamps are integer nanoseconds of the wall clock
(the backend's own timestamp: the kernel's for SocketCAN and udp_multicast, the sender's for the
virtual bus). The socket receive buffer is enlarged where the interface has a socket: at 10 kHz the
default ~200 KiB holds a few hundred frames, tens of milliseconds.
"""

from __future__ import annotations

import argparse
import logging
import select
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import can.util

from hil.errors import HilError, UsageError

log = logging.getLogger(__name__)

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNELS = {"socketcan": "vcan0", "virtual": "hil", "udp_multicast": "239.74.163.2"}
#: requested receive buffer; SO_RCVBUFFORCE (root) bypasses net.core.rmem_max
RCVBUF_BYTES = 64 << 20
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


class BusError(HilError):
    """The bus could not be opened or a frame could not be sent."""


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


def add_bus_arguments(parser, fd_default: bool = False) -> None:
    """The shared bus flags (python-can style) for every node command."""
    g = parser.add_argument_group("bus (python-can: arguments > CAN_INTERFACE/CAN_CHANNEL > can.conf > socketcan vcan0)")
    g.add_argument("-i", "--interface", help="python-can interface: socketcan, virtual, udp_multicast, ... (default socketcan)")
    g.add_argument("-c", "--channel", help="channel: vcan0, can0, a virtual bus name, a multicast group (default per interface)")
    g.add_argument("-b", "--bitrate", type=int, help="nominal bit rate, bit/s (hardware interfaces)")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bit rate, bit/s (hardware interfaces)")
    g.add_argument("--fd", action=argparse.BooleanOptionalAction, default=fd_default,
                   help=f"CAN FD (needed for TRUTH/ESTIMATE at full rate; default {'on' if fd_default else 'off'})")
    g.add_argument("--internal-channel", metavar="CH",
                   help="second channel of the same interface for the bench-internal CAN FD streams (TRUTH, ESTIMATE), "
                        "keeping them off the board's classic bus (default: the same bus)")
    g.add_argument("--reconnect", action="store_true",
                   help="survive the interface going down: reopen it with exponential backoff (0.05 s doubling to 2 s) "
                        "instead of failing; the report says how often and for how long it was down")


def config_from_args(args) -> BusConfig:
    """Resolve the bus from parsed arguments, the environment, python-can's config file, the default."""
    given = {k: v for k, v in (("interface", getattr(args, "interface", None)), ("channel", getattr(args, "channel", None))) if v}
    source = "arguments" if "interface" in given else "default"
    layered = {}
    for cfg in (can.util.load_environment_config(), can.util.load_file_config()):
        for k, v in cfg.items():
            layered.setdefault(k, v)
    if "interface" not in given:
        if layered.get("interface") or layered.get("bustype"):
            given["interface"] = layered.get("interface") or layered.get("bustype")
            source = "environment/config file"
        else:
            given["interface"] = DEFAULT_INTERFACE
    if "channel" not in given and layered.get("channel"):  # python-can: each key from the first source that has it
        given["channel"] = layered["channel"]
    interface = str(given["interface"])
    if interface not in can.VALID_INTERFACES:
        raise UsageError(f"--interface: expected one of {', '.join(sorted(can.VALID_INTERFACES))}, but got {interface!r}")
    channel = str(given.get("channel") or DEFAULT_CHANNELS.get(interface, "0"))
    bitrate = getattr(args, "bitrate", None) or _int_or_none(layered.get("bitrate"))
    return BusConfig(interface, channel, bitrate, bool(getattr(args, "fd", False)), getattr(args, "data_bitrate", None), source,
                     getattr(args, "internal_channel", None), bool(getattr(args, "reconnect", False)))


def _int_or_none(v):
    try:
        return int(v) if v is not None else None
    except (TypeError, ValueError):
        return None


def socketcan_available(channel: str = "vcan0") -> tuple[bool, str]:
    """(True, "") when a SocketCAN socket can be bound to ``channel``, else (False, why)."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return False, "this Python has no AF_CAN (not Linux)"
    try:
        s = socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        return False, f"the kernel has no SocketCAN ({e.strerror})"
    try:
        s.bind((channel,))
    except OSError as e:
        return False, f"no SocketCAN interface {channel!r} ({e.strerror}; try `hil vcan up`)"
    finally:
        s.close()
    return True, ""


def _raw_socket(bus) -> socket.socket | None:
    """The receiving socket of a python-can bus, where it has one."""
    sock = getattr(bus, "socket", None)  # socketcan
    if isinstance(sock, socket.socket):
        return sock
    mc = getattr(bus, "_multicast", None)  # udp_multicast
    sock = getattr(mc, "_socket", None)
    return sock if isinstance(sock, socket.socket) else None


def enlarge_receive_buffer(sock: socket.socket, n_bytes: int = RCVBUF_BYTES) -> int:
    """Ask for ``n_bytes`` of receive buffer (forced as root, else capped by rmem_max); returns
    what the kernel granted (it reports double the usable size)."""
    for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, n_bytes)
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _leave_group(sock: socket.socket, group: str) -> None:
    try:
        if ":" in group:
            req = socket.inet_pton(socket.AF_INET6, group) + struct.pack("@I", 0)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_LEAVE_GROUP, req)
        else:
            req = socket.inet_pton(socket.AF_INET, group) + struct.pack("@I", socket.INADDR_ANY)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP, req)
    except OSError as e:
        log.warning("could not leave multicast group %s (%s): this send-only bus will queue what it hears", group, e)


class Bus:
    """A python-can bus that speaks frames. Use as a context manager; ``close()`` is idempotent."""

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
                sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            except OSError as e:
                log.warning("IP_MULTICAST_ALL not cleared (%s): this bus hears every group on its port", e)
        if sock is not None and not receive and config.interface == "udp_multicast":
            # a send-only bus leaves its group: a socket nobody reads would fill with every frame
            # sent to the group (its own included) and push the host into UDP memory pressure
            _leave_group(sock, config.channel)
        if sock is not None:
            self.rcvbuf_bytes = enlarge_receive_buffer(sock, RCVBUF_BYTES) if receive else 0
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
        first = self.recv(timeout_s)
        if first is None:
            return []
        frames = [first]
        while len(frames) < max_frames:
            f = self.recv(0.0)
            if f is None:
                break
            frames.append(f)
        return frames

    def fileno(self) -> int:
        try:
            return self._bus.fileno()
        except (NotImplementedError, AttributeError):
            return -1

    def rx_dropped(self) -> int | None:
        """Frames the kernel dropped for this bus's receive socket (:func:`socket_drops`); None
        without one (virtual bus, send-only)."""
        if self._closed:
            return self._rx_dropped_at_close
        return socket_drops(self._rx_sock) if self._rx_sock is not None else None

    def close(self) -> None:
        if not self._closed:
            self._rx_dropped_at_close = self.rx_dropped()
            self._closed = True
            self._bus.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _sum_or_none(values) -> int | None:
    vals = [v for v in values if v is not None]
    return sum(vals) if vals else None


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
        return _sum_or_none((self.main.rx_dropped(), self.internal.rx_dropped()))

    def close(self) -> None:
        self.main.close()
        self.internal.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_bus(config: BusConfig, receive_own_messages: bool = False, filters: list[int] | None = None,
             internal_ids=(), receive_internal: bool = False):
    """The bus of ``config``; with an internal channel, a :class:`BusPair` that sends the frames
    with ids in ``internal_ids`` there (and reads it when ``receive_internal``); with
    ``config.reconnect``, wrapped in a :class:`ReconnectingBus` (the first open must succeed)."""
    if config.reconnect:
        return ReconnectingBus(lambda: _open(config, receive_own_messages, filters, internal_ids, receive_internal))
    return _open(config, receive_own_messages, filters, internal_ids, receive_internal)


def _open(config: BusConfig, receive_own_messages: bool, filters, internal_ids, receive_internal: bool):
    internal = config.internal()
    main = Bus(config, receive_own_messages, filters)
    if internal is None:
        return main
    try:
        other = Bus(internal, receive_own_messages, None, receive=receive_internal)
    except BusError:
        main.close()
        raise
    return BusPair(main, other, internal_ids, receive_internal)


def versions() -> dict:
    return {"python-can": can.__version__}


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


# --- python-can log files (candump .log, Vector .asc, .blf, ...) ---------------------------------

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


# --- surviving the interface going down and up ---------------------------------------------------

#: what a backend raises when its interface goes away (SocketCAN: ENETDOWN / ENODEV as CanOperationError)
_DOWN_ERRORS = (can.CanError, OSError, ValueError)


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
        except _DOWN_ERRORS:
            pass
        self._rx_dropped_before = _sum_or_none((self._rx_dropped_before, rx_dropped(self.bus)))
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
        except (BusError, *_DOWN_ERRORS) as e:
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
        except _DOWN_ERRORS as e:
            self._went_down(e)
            self.dropped_sends += 1
            return False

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
        except _DOWN_ERRORS as e:
            self._went_down(e)
            return None
        if f is not None:
            self._proven = True
        return f

    def drain(self, timeout_s: float, max_frames: int = 512) -> list:
        first = self.recv(timeout_s)
        if first is None:
            return []
        frames = [first]
        while len(frames) < max_frames and self.bus is not None:
            f = self.recv(0.0)
            if f is None:
                break
            frames.append(f)
        return frames

    @property
    def send_errors(self) -> int:
        return (getattr(self.bus, "send_errors", 0) if self.bus is not None else 0) + self.dropped_sends

    def fileno(self) -> int:
        return self.bus.fileno() if self.bus is not None else -1

    def rx_dropped(self) -> int | None:
        """Receive drops over every bus this one has opened (outages included)."""
        return _sum_or_none((self._rx_dropped_before, rx_dropped(self.bus) if self.bus is not None else None))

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


# --- receive-buffer overflow -----------------------------------------------------------------------

SO_MEMINFO = getattr(socket, "SO_MEMINFO", 55)  # Linux >= 4.12
SK_MEMINFO_DROPS = 8  # index of sk_drops in the SO_MEMINFO array (linux/sock_diag.h)


def socket_drops(sock: socket.socket) -> int | None:
    """Packets the kernel dropped for ``sock`` because its receive buffer was full: the socket's
    own drop count (sk_drops, read with SO_MEMINFO), the same for a UDP socket and a SocketCAN raw
    socket. python-can's SocketCAN receive path takes one control message per frame (the
    timestamp), so the per-frame SO_RXQ_OVFL count is out of reach; this is the counter that
    option reports. None where the kernel does not answer."""
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 64)
    except OSError:
        return None
    words = struct.unpack(f"{len(raw) // 4}I", raw[:len(raw) // 4 * 4])
    return int(words[SK_MEMINFO_DROPS]) if len(words) > SK_MEMINFO_DROPS else None


def rx_dropped(bus) -> int | None:
    """Frames the receive buffer(s) of ``bus`` (:class:`Bus`, :class:`BusPair` or
    :class:`ReconnectingBus`) overflowed by since it opened, where the backend has a socket
    (SocketCAN, udp_multicast); None for python-can's virtual bus (an unbounded queue)."""
    f = getattr(bus, "rx_dropped", None)
    return f() if callable(f) else None
