"""python-can, imported here and nowhere else: the bus, python-can's configuration layers, and its
log-file formats (candump .log, Vector .asc, .blf, .csv, .trc).

:class:`Bus` speaks (frame id, payload bytes) and :class:`~hil.bus.interface.Frame`, so nothing
else sees a python-can object. Receive timestamps are integer nanoseconds of the wall clock (the
backend's own timestamp: the kernel's for SocketCAN and udp_multicast, the sender's for the
virtual bus). The socket receive buffer is enlarged where the interface has a socket: at 10 kHz the
default ~200 KiB holds a few hundred frames, tens of milliseconds.

Receiving in bulk (:meth:`Bus.drain`): on udp_multicast and SocketCAN the socket python-can opened
is read here, every queued datagram in a loop of non-blocking ``recvmsg`` calls, each decoded
straight into a :class:`~hil.bus.interface.Frame`: no python-can ``Message`` per frame, and a frame
whose id the bus filters out is dropped from its first bytes, before it is decoded. python-can's
per-frame path cost ~7 us a datagram here, this one ~1-3 us, and a datagram in the layout hil's
senders use has its payload sliced out by a template learnt once per id and length, with no
msgpack map (docs/live-bench.md). ``recv`` stays
python-can's own, and tests hold the two equal. Anything the fast decoder does not recognise (a
datagram not laid out as python-can's packer lays it out, a frame its check would refuse) goes
through python-can's own decoder, which accepts or raises as it would have.
"""

from __future__ import annotations

import io
import logging
import math
import re
import select
import socket
import struct
import time
import zlib
from pathlib import Path

import can
import can.util
from can.io import blf as _blf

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
                 receive: bool = True, kernel_filter: bool = False):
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
        self._bulk = _bulk_reader(self._bus, config, self._rx_sock)
        # ``kernel_filter``: on udp_multicast the filtered-out ids are dropped in the kernel too (a
        # socket filter), not read and dropped here. The kernel counts those drops with the
        # overflows, so this bus's rx_dropped is then unknown (None): for a bus whose own losses
        # nothing checks (the bench's watch bus)
        self._kernel_filtered = False
        if kernel_filter and self._accept is not None and self._bulk is not None and config.interface == "udp_multicast":
            prog = _udp_kernel_filter(self._accept)
            self._kernel_filtered = prog is not None and sockets.attach_filter(self._rx_sock, prog)
        self._udp_send = _udp_sender(self._bus, config, sock) if sock is not None and config.interface == "udp_multicast" else None

    def send(self, frame_id: int, data: bytes, fd: bool = False) -> bool:
        """Send one frame; False (and counted in ``send_errors``) when the backend refused it."""
        return self.send_many(((frame_id, data, fd),)) == 1

    def send_many(self, frames) -> int:
        """Send the (frame id, payload, fd) frames in order; how many were sent. Each one the
        backend refuses is counted in ``send_errors`` and the rest are still sent. One call for a
        tick's frames: a call per frame through the bus layers was ~1/5 of what a live
        demodulator's send cost above the socket."""
        udp, sent = self._udp_send, 0
        for frame_id, data, fd in frames:
            try:
                if udp is None or not udp(frame_id, data, fd):
                    self._bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=fd, bitrate_switch=fd))
                sent += 1
            except (can.CanError, OSError) as e:
                self.send_errors += 1
                if self.send_errors in (1, 10, 100, 1000):
                    log.warning("send of 0x%x failed (%d so far): %s", frame_id, self.send_errors, e)
        return sent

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
        """Wait up to ``timeout_s`` for a frame, then take every frame already queued (up to ``max_frames``):
        in bulk from the socket where the backend has one python-can lets us read (udp_multicast,
        SocketCAN; see the module's description), else frame by frame through :meth:`recv`."""
        if self._bulk is None:
            return interface.drain(self.recv, timeout_s, max_frames)
        frames = self._bulk(max_frames, self._accept)
        if frames or (timeout_s is not None and timeout_s <= 0):
            return frames
        end = None if timeout_s is None else time.monotonic() + timeout_s
        sock = self._rx_sock
        while True:  # wait for an accepted frame, as recv does: a datagram filtered out is no frame
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                return []
            ready, _, _ = select.select([sock], [], [], left)
            if not ready:
                return []
            frames = self._bulk(max_frames, self._accept)
            if frames:
                return frames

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
        if self._kernel_filtered:
            return None  # the kernel's count holds what the socket filter dropped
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


# --- sending python-can's udp_multicast datagrams without a Message per frame ----------------------

def _udp_sender(bus, config: BusConfig, sock: socket.socket):
    """``send(frame_id, data, fd) -> bool``: the datagram python-can's udp_multicast sends for that
    frame, sent on its socket without a ``can.Message`` and a msgpack map per frame (a third of a
    demodulator node's time at 10 kHz went there). python-can packs a frame we send (no timestamp,
    no channel, a standard id) the same way for every payload of one (id, FD, length) but for the
    payload bytes, so each such key's datagram is made once by python-can's own packer, split around
    the payload, and checked against the packer with a third payload. False: not sent (a key whose
    datagram does not split so, or a frame the backend would refuse: python-can's path then sends
    it, or says why not). None where the socket or its destination are not where python-can kept
    them."""
    dest = getattr(getattr(bus, "_multicast", None), "_send_destination", None)
    if not (isinstance(dest, tuple) and len(dest) == 2):
        return None
    sendto = sock.sendto
    split: dict = {}  # (id, fd, length) -> (prefix, suffix), or None where it does not split

    def send(frame_id: int, data: bytes, fd: bool) -> bool:
        if fd and not config.fd:
            return False  # python-can refuses it, with its reason
        key = (frame_id, fd, len(data))
        t = split.get(key, False)
        if t is False:
            t = split[key] = _udp_template(frame_id, fd, len(data)) if 0 <= frame_id < 0x800 and len(data) <= 64 else None
        if t is None:
            return False
        sendto(t[0] + bytes(data) + t[1], dest)
        return True

    return send


def _udp_template(frame_id: int, fd: bool, n: int) -> tuple[bytes, bytes] | None:
    """(prefix, suffix): the datagram python-can's udp_multicast packer makes of a standard-id frame
    ``frame_id`` of ``n`` payload bytes (no timestamp, no channel, bit-rate switch as ``fd``) is
    prefix + payload + suffix for every payload, checked with three; None where it is not."""
    from can.interfaces.udp_multicast import utils

    def packed(payload: bytes) -> bytes:
        return utils.pack_message(can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False, is_fd=fd, bitrate_switch=fd))
    a, b = packed(bytes(n)), packed(b"\xff" * n)
    if len(a) != len(b):
        return None
    diff = [k for k in range(len(a)) if a[k] != b[k]]
    if n == 0:
        at = a.rfind(b"\xc4\x00")  # msgpack's empty bin: python-can's data of an empty frame
        if at < 0:
            return None
        return a[:at + 2], a[at + 2:]
    if len(diff) != n or diff[-1] - diff[0] != n - 1:
        return None
    pre, post = a[:diff[0]], a[diff[0] + n:]
    probe = bytes((7 * k + 3) & 0xFF for k in range(n))
    return (pre, post) if pre + probe + post == packed(probe) else None


# --- receiving in bulk from python-can's sockets --------------------------------------------------

_TIMESPEC = struct.Struct("@ll")  # struct timespec of an SO_TIMESTAMPNS control message
_SO_TIMESTAMPNS = 35  # SOL_SOCKET option (asm-generic/socket.h), what python-can's backends turn on
#: the bytes python-can's udp_multicast packer puts first (a map of 11 keys, "timestamp" as a
#: float64) and the key that follows the 8 bytes of the time: the frame id comes right after it
_UDP_HEAD = b"\x8b\xa9timestamp\xcb"
_UDP_ID_KEY = b"\xaearbitration_id"
_UDP_MAX_DATAGRAM = 4096  # what python-can's udp_multicast reads a datagram into
_FD_LENGTHS_MAX = 64
_UDP_LAYOUTS_MAX = 8192  # the layouts a bulk reader learns: 2048 standard ids at a few lengths each


def _udp_layout_is_known() -> bool:
    """Whether python-can's udp_multicast packer lays a frame out as the fast decoder reads it
    (checked once, against python-can itself: another version may lay it out otherwise)."""
    from can.interfaces.udp_multicast import utils

    for fid in (0x05, 0xAB, 0x123, 0x1ABCDEF):
        probe = utils.pack_message(can.Message(timestamp=1.5, arbitration_id=fid, is_extended_id=fid > 0x7FF, data=b"\x01"))
        if not probe.startswith(_UDP_HEAD) or probe[_UDP_KEY_AT:_UDP_KEY_AT + _UDP_KEY_BYTES] != _udp_id_key(fid):
            return False
    return True


def _udp_id_key(fid: int) -> bytes:
    """The bytes from the frame-id key on of a python-can udp_multicast datagram of frame id ``fid``
    (the key, the id as msgpack packs it, then what follows it: the next key, "is_extended_id"), as
    many as the widest id takes: equal for two datagrams exactly when their ids are equal."""
    if fid < 0x80:
        enc = bytes([fid])
    else:
        width = 1 if fid < 0x100 else 2 if fid < 0x10000 else 4
        enc = bytes([{1: 0xCC, 2: 0xCD, 4: 0xCE}[width]]) + fid.to_bytes(width, "big")
    return (_UDP_ID_KEY + enc + b"\xaeis_extended_id")[:_UDP_KEY_BYTES]


_UDP_KEY_BYTES = len(_UDP_ID_KEY) + 5  # the key and a uint32 id (5 bytes): the widest an 11- or 29-bit id takes
_UDP_KEY_AT = len(_UDP_HEAD) + 8

# classic BPF (linux/filter.h): a UDP socket's filter sees the datagram from its UDP header on
_BPF_LD_W, _BPF_LD_H, _BPF_LD_B, _BPF_LD_LEN = 0x20, 0x28, 0x30, 0x80  # BPF_LD | width | BPF_ABS; BPF_LD | BPF_W | BPF_LEN
_BPF_JEQ, _BPF_JGE, _BPF_RET = 0x15, 0x35, 0x06  # BPF_JMP | BPF_JEQ / BPF_JGE | BPF_K; BPF_RET | BPF_K
_BPF_PASS, _BPF_DROP = 0xFFFFFFFF, 0
_UDP_HEADER_BYTES = 8
_BPF_MAX_IDS = 500  # 5 instructions an id, within the kernel's 4096


def _udp_kernel_filter(accept) -> list[tuple[int, int, int, int]] | None:
    """The socket filter that drops in the kernel exactly the datagrams the bulk reader drops from
    their first bytes: laid out as python-can packs a frame (the map's head, the id key where it
    belongs) and carrying none of ``accept``'s ids (:func:`_udp_id_key`). Everything else passes, to
    be decoded and judged as without it. None for more than ``_BPF_MAX_IDS`` ids."""
    if len(accept) > _BPF_MAX_IDS:
        return None
    at = _UDP_HEADER_BYTES
    prog = [(_BPF_LD_LEN, 0, 0, 0), (_BPF_JGE, 1, 0, at + _UDP_KEY_AT + _UDP_KEY_BYTES), (_BPF_RET, 0, 0, _BPF_PASS)]
    for off, want in ((0, _UDP_HEAD), (_UDP_KEY_AT, _UDP_ID_KEY)):
        k = 0
        while k < len(want):  # in loads of 4, 2 and 1 bytes (big-endian, as BPF loads them): unequal passes
            w = 4 if len(want) - k >= 4 else 2 if len(want) - k >= 2 else 1
            ld = {4: _BPF_LD_W, 2: _BPF_LD_H, 1: _BPF_LD_B}[w]
            prog += [(ld, 0, 0, at + off + k), (_BPF_JEQ, 1, 0, int.from_bytes(want[k:k + w], "big")), (_BPF_RET, 0, 0, _BPF_PASS)]
            k += w
    tail = at + _UDP_KEY_AT + len(_UDP_ID_KEY)  # the id's 5 bytes (_UDP_KEY_BYTES in all)
    for fid in sorted(accept):
        key = _udp_id_key(fid)[len(_UDP_ID_KEY):]
        prog += [(_BPF_LD_W, 0, 0, tail), (_BPF_JEQ, 0, 3, int.from_bytes(key[:4], "big")),
                 (_BPF_LD_B, 0, 0, tail + 4), (_BPF_JEQ, 0, 1, key[4]), (_BPF_RET, 0, 0, _BPF_PASS)]
    return prog + [(_BPF_RET, 0, 0, _BPF_DROP)]


def _frame_of(msg, t_ns: int) -> Frame:
    return Frame(msg.arbitration_id, bytes(msg.data), bool(msg.is_fd), t_ns or time.time_ns(), bool(msg.is_extended_id),
                 bool(msg.bitrate_switch), bool(msg.is_error_frame), bool(msg.is_remote_frame))


def _timestamp_ns(ancdata) -> int:
    """Receive time (ns) from the one SO_TIMESTAMPNS control message python-can asked the kernel for."""
    if len(ancdata) != 1:
        raise can.CanOperationError("Only requested a single extra field but got a different amount")
    level, kind, raw = ancdata[0]
    if level != socket.SOL_SOCKET or kind != _SO_TIMESTAMPNS:
        raise can.CanOperationError("received control message type that was not requested")
    sec, ns = _TIMESPEC.unpack_from(raw)
    if not 0 <= ns < 1_000_000_000:
        raise can.CanOperationError(f"Timestamp nanoseconds field was out of range: {ns} not less than 1e9")
    return sec * 1_000_000_000 + ns


def _bulk_reader(bus, config: BusConfig, sock: socket.socket | None):
    """``read(max_frames, accept) -> [Frame]``: every frame queued on the receiving socket of a
    python-can ``bus``, without waiting; None where there is no such socket to read (the virtual bus,
    a send-only bus, a backend other than udp_multicast and SocketCAN, a layout not recognised)."""
    if sock is None:
        return None
    if config.interface == "udp_multicast":
        mc = getattr(bus, "_multicast", None)
        if not getattr(mc, "timestamp_nanosecond", False) or not _udp_layout_is_known():
            return None
        return _udp_reader(sock, socket.CMSG_SPACE(_TIMESPEC.size), config.fd)
    if config.interface == "socketcan":
        return _socketcan_reader(sock)
    return None


def _udp_reader(sock: socket.socket, anc_bytes: int, fd: bool):
    """The bulk reader of a udp_multicast socket (python-can's datagrams: msgpack maps)."""
    import msgpack  # python-can's udp_multicast packs with it: installed wherever that backend works
    from can.interfaces.udp_multicast import utils

    unpackb = msgpack.unpackb
    recvmsg = sock.recvmsg
    dontwait = socket.MSG_DONTWAIT

    def decode(data: bytes, t_ns: int) -> Frame | None:
        try:
            d = unpackb(data, raw=False)
            fid, payload, is_fd, ext = d["arbitration_id"], d["data"], d["is_fd"], d["is_extended_id"]
            brs, rtr, err, esi, dlc = d["bitrate_switch"], d["is_remote_frame"], d["is_error_frame"], d["error_state_indicator"], d["dlc"]
        except Exception:  # noqa: BLE001 - not a map python-can packed: its own decoder says what it is
            d = None
        # the frames python-can's check passes as they are: anything else is python-can's to judge
        if (d is not None and type(payload) is bytes and type(fid) is int and rtr is False and err is False
                and type(is_fd) is bool and type(ext) is bool and type(brs) is bool and type(esi) is bool
                and 0 <= fid < (0x20000000 if ext else 0x800) and dlc == len(payload)
                and (len(payload) <= _FD_LENGTHS_MAX if is_fd else len(payload) <= 8 and not brs and not esi)):
            if is_fd and not fd:
                return None  # python-can: a bus without CAN FD ignores FD frames
            return Frame(fid, payload, is_fd, t_ns or time.time_ns(), ext, brs)
        try:
            msg = utils.unpack_message(data, replace={"timestamp": t_ns * 1e-9}, check=True)
        except Exception as e:
            raise can.CanOperationError("could not unpack received message") from e
        if msg.is_fd and not fd:
            return None
        return _frame_of(msg, t_ns)

    keys: dict = {}  # accepted ids -> the bytes that carry them (_udp_id_key), per filter
    # (the id's bytes, datagram length, its last bytes: fd, bit-rate switch, error state) -> (the
    # template's bytes from the id on to the payload, where the payload starts, its length, frame
    # id, fd), learnt from the first such datagram python-can's decoder took as a frame; None where
    # that one was not laid out as hil's senders and python-can's own (no channel) pack a frame
    layouts: dict = {}
    blank = _udp_template(0x100, False, 0)
    tail = len(blank[1]) if blank is not None else 0  # 0: no layout learnt (a packer we cannot split)

    def learn(key: tuple, data: bytes, f: Frame) -> None:
        if key in layouts or len(layouts) >= _UDP_LAYOUTS_MAX or f.extended:
            return
        n = len(f.data)
        t = _udp_template(f.frame_id, f.fd, n) if f.brs == f.fd else None
        if (t is None or len(t[1]) != tail or len(t[0]) + n + tail != len(data) or data[-tail:] != t[1]
                or data[_UDP_KEY_AT:len(t[0])] != t[0][_UDP_KEY_AT:]):
            layouts[key] = None
            return
        layouts[key] = (t[0][_UDP_KEY_AT:], len(t[0]), n, f.frame_id, f.fd)

    def read(max_frames: int, accept) -> list[Frame]:
        frames: list[Frame] = []
        wanted = None
        if accept is not None:
            wanted = keys.get(accept)
            if wanted is None:
                wanted = keys[accept] = frozenset(_udp_id_key(i) for i in accept)
        head, at, stop, id_key, n_key = _UDP_HEAD, _UDP_KEY_AT, _UDP_KEY_AT + _UDP_KEY_BYTES, _UDP_ID_KEY, len(_UDP_ID_KEY)
        while len(frames) < max_frames:
            try:
                data, ancdata, _flags, _addr = recvmsg(_UDP_MAX_DATAGRAM, anc_bytes, dontwait)
            except BlockingIOError:
                break
            # a datagram laid out as python-can packs one, whose id is not accepted, is dropped
            # here (its first 32 bytes read); one not laid out so is decoded whole, then filtered
            if wanted is not None and data[at:stop] not in wanted and data.startswith(head) and data[at:at + n_key] == id_key:
                continue
            t_ns = _timestamp_ns(ancdata)
            # a datagram that is its id's and length's template but for the sender's timestamp
            # (not read: the kernel's is) and the payload is that frame, with no msgpack map
            key = (data[at:stop], len(data), data[-tail:]) if tail and data.startswith(head) else None
            lay = layouts.get(key) if key is not None else None
            if lay is not None and data.startswith(lay[0], at):
                # learnt from a frame this bus took: never an FD one on a bus without CAN FD
                f = Frame(lay[3], data[lay[1]:lay[1] + lay[2]], lay[4], t_ns or time.time_ns(), False, lay[4])
            else:
                f = decode(data, t_ns)
                if key is not None and f is not None and not f.error and not f.remote:
                    learn(key, data, f)
            if f is not None and (accept is None or f.frame_id in accept):
                frames.append(f)
        return frames

    return read


def _socketcan_reader(sock: socket.socket):
    """The bulk reader of a SocketCAN raw socket (struct can_frame / canfd_frame, python-can's
    filters already applied by the kernel), decoded as python-can's ``capture_message`` decodes."""
    from can.interfaces.socketcan import constants
    from can.interfaces.socketcan.socketcan import RECEIVED_ANCILLARY_BUFFER_SIZE, dissect_can_frame

    recvmsg = sock.recvmsg
    dontwait = socket.MSG_DONTWAIT
    eff, rtr_flag, err_flag, brs_flag = constants.CAN_EFF_FLAG, constants.CAN_RTR_FLAG, constants.CAN_ERR_FLAG, constants.CANFD_BRS
    mtu_fd = constants.CANFD_MTU

    def read(max_frames: int, accept) -> list[Frame]:
        frames: list[Frame] = []
        while len(frames) < max_frames:
            try:
                cf, ancdata, _flags, _addr = recvmsg(mtu_fd, RECEIVED_ANCILLARY_BUFFER_SIZE, dontwait)
            except BlockingIOError:
                break
            can_id, _dlc, flags, data = dissect_can_frame(cf)
            t_ns = _timestamp_ns(ancdata)
            ext = bool(can_id & eff)
            fid = can_id & (0x1FFFFFFF if ext else 0x7FF)
            if accept is not None and fid not in accept:
                continue
            is_fd = len(cf) == mtu_fd
            rtr = bool(can_id & rtr_flag)
            frames.append(Frame(fid, b"" if rtr else bytes(data), is_fd, t_ns or time.time_ns(), ext,
                                bool(is_fd and flags & brs_flag), bool(can_id & err_flag), rtr))
        return frames

    return read


# --- python-can log files ------------------------------------------------------------------------
#
# python-can's readers trust their input: a size read from a BLF file is allocated as it stands, a
# text "line" is as long as the file, a timestamp is any float, an id or a payload any length. So a
# log is read here through a guard (_TextLines, _BlfSource) that bounds what one record can make us
# hold, and each frame python-can gives back is checked before anyone sees it (LogFile). Whatever
# python-can raises on damaged input becomes one UsageError naming the frame (and line).

#: file suffixes python-can's Logger and LogReader handle that we test and document
LOG_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".trc")
#: formats python-can reads and writes without CAN FD
CLASSIC_ONLY_SUFFIXES = (".csv", ".trc")
#: receive times are int64 ns from the Unix epoch: 0 up to 2**63 - 1 ns, 2262-04-11T23:47:16Z
T_NS_LIMIT = 2**63
T_RANGE = "a receive time from 0 to 9223372036.854775807 s after 1970 (int64 ns: up to 2262-04-11)"
#: a text log line at most (characters): a CAN FD frame's line is under 1 KiB in every format here
MAX_LINE_CHARS = 64 * 1024
#: a BLF object at most (container, inflated container, object inside): Vector's and python-can's
#: writers fill containers to 128 KiB, so this is 128 times that and what one object can cost
MAX_BLF_OBJECT_BYTES = 16 * 1024 * 1024
#: an ASC line that is meant to be a frame: timestamp, channel (or CANFD), then Rx or Tx somewhere
_ASC_FRAMELIKE = re.compile(r"\s*\S+\s+(\d+|CANFD)\s.*\b(Rx|Tx)\b", re.IGNORECASE)
#: payload lengths a CAN FD frame can have (a classic frame: 0 to 8)
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))


def check_log_suffix(path) -> None:
    suffix = Path(path).suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise UsageError(f"log file: expected a name ending in one of {', '.join(LOG_SUFFIXES)}, but got {str(path)!r}")


def write_log(path, frames, channel: str = "can0") -> int:
    """Write frames (objects with frame_id, data, fd, brs, extended, t_ns) to a python-can log
    file whose format follows the suffix. Returns the number written."""
    check_log_suffix(path)
    suffix = Path(path).suffix.lower()
    n = 0
    with can.Logger(str(path)) as w:
        for f in frames:
            if f.fd and suffix in CLASSIC_ONLY_SUFFIXES:
                # python-can's TRC writer drops CAN FD frames with a log line, its CSV has no FD
                # column (the frame would read back as a classic frame of up to 64 bytes)
                w.stop()
                Path(path).unlink(missing_ok=True)
                raise UsageError(f"log file: expected classic CAN frames only for a {suffix} file (python-can has no CAN FD in it), "
                                 f"but frame {n + 1} (id 0x{f.frame_id:x}) is CAN FD")
            w.on_message_received(can.Message(timestamp=f.t_ns / 1e9, arbitration_id=f.frame_id, is_extended_id=f.extended,
                                              is_fd=f.fd, bitrate_switch=f.brs, data=bytes(f.data), channel=channel))
            n += 1
    return n


def read_log(path) -> LogFile:
    """The frames of a python-can log file (:class:`LogFile`: iterate it once, in file order)."""
    return LogFile(path)


def _one_line(text: str, limit: int = 200) -> str:
    """An exception's text as part of a one-line message: whitespace runs as one space, no control
    characters (a garbage file's bytes end up in python-can's messages), at most ``limit`` characters."""
    text = " ".join("".join(c if c.isprintable() else " " for c in str(text)).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Damaged(Exception):
    """What a guard found wrong before python-can saw it: LogFile makes it a UsageError with the
    file and the position (an Exception none of python-can's readers catches)."""

    def __init__(self, expected: str, got: str):
        super().__init__(expected, got)
        self.expected, self.got = expected, got


class _TextLines:
    """The lines of a text log, for python-can's text readers (which iterate their file): counted
    (errors name the line), at most MAX_LINE_CHARS each (a file without newlines would otherwise be
    one line of its whole size), UTF-8 with a byte that is not read as U+FFFD (no number parses it,
    and a Windows-1252 comment in a Vector file does not stop the import).

    With ``framelike`` (a pattern) and ``records`` (how many messages the reader gave so far), a
    line that matches but gave no message is counted in ``unread``: python-can's ASC reader passes
    over any line it does not recognise (events, comments, statistics), a damaged frame line too."""

    def __init__(self, f, framelike: re.Pattern | None = None, records=None):
        # universal newlines, as python-can opens a text log itself
        self._f = io.TextIOWrapper(f, encoding="utf-8", errors="replace")
        self.line = 0
        self._framelike = framelike
        self._records = records
        self._pending: tuple[int, int] | None = None  # (line, records then) of the last frame-like line
        self.unread = 0
        self.first_unread = 0

    def __iter__(self):
        return self

    def _settle(self) -> None:
        if self._pending is not None and self._records() == self._pending[1]:
            self.unread += 1
            self.first_unread = self.first_unread or self._pending[0]
        self._pending = None

    def __next__(self) -> str:
        self._settle()
        text = self._f.readline(MAX_LINE_CHARS + 1)
        if not text:
            raise StopIteration
        self.line += 1
        if len(text) > MAX_LINE_CHARS:
            raise _Damaged(f"lines of at most {MAX_LINE_CHARS} characters", "got a longer one")
        if self._framelike is not None and self._framelike.match(text):
            self._pending = (self.line, self._records())
        return text

    def close(self) -> None:
        self._f.close()


_BASE = _blf.OBJ_HEADER_BASE_STRUCT  # signature, header size, header version, object size, object type
_CONTAINER = _blf.LOG_CONTAINER_STRUCT  # compression method, uncompressed size
_HEADER_REST = {1: _blf.OBJ_HEADER_V1_STRUCT.size, 2: _blf.OBJ_HEADER_V2_STRUCT.size}
#: the bytes python-can unpacks after the object header, by object type
_BODY = {_blf.CAN_MESSAGE: _blf.CAN_MSG_STRUCT.size, _blf.CAN_MESSAGE2: _blf.CAN_MSG_STRUCT.size,
         _blf.CAN_ERROR_EXT: _blf.CAN_ERROR_EXT_STRUCT.size, _blf.CAN_FD_MESSAGE: _blf.CAN_FD_MSG_STRUCT.size,
         _blf.CAN_FD_MESSAGE_64: _blf.CAN_FD_MSG_64_STRUCT.size}

#: the least size of an object python-can parses, by (header version, type): base header, the rest
#: of the header, the body it unpacks (an object of another version it skips: the base header only)
_LEAST = {(v, t): _BASE.size + rest + body for v, rest in _HEADER_REST.items() for t, body in _BODY.items()}


class _BlfSource:
    """A BLF file as python-can's BLFReader reads it (``read(n)``), checked object by object first.

    python-can allocates what a size field says (a flipped bit: gigabytes; a size below the header:
    the rest of the file), inflates a container without a bound (deflate expands up to ~1000-fold),
    yields the same frame forever from an object of size 0, and drops half an object at the end
    of a cut file without a word. Here every object's size must cover its layout and be at most
    MAX_BLF_OBJECT_BYTES; containers are inflated here, to at most that, and handed over
    uncompressed; the objects inside them (which may span containers) are walked as python-can
    walks them, with the same checks. A file that ends inside an object sets ``truncated``.
    """

    def __init__(self, f, file_size: int):
        self._f = f
        self._size = file_size
        self._buf = b""
        self._off = 0
        self._carry = b""  # bytes of the inner object stream after its last complete object
        self._eof = False
        self.truncated: str | None = None
        self.warnings: list[str] = []
        head = f.read(_blf.FILE_HEADER_STRUCT.size)
        if len(head) < _blf.FILE_HEADER_STRUCT.size or head[:4] != b"LOGG":
            raise _Damaged(f"a BLF file (a header of {_blf.FILE_HEADER_STRUCT.size}+ bytes starting with LOGG)",
                           f"got {file_size} bytes starting with {head[:4]!r}")
        fields = _blf.FILE_HEADER_STRUCT.unpack(head)
        header_size, declared_size = fields[1], fields[10]
        if not len(head) <= header_size <= min(file_size, 65536):
            raise _Damaged(f"a BLF header size from {len(head)} to {min(file_size, 65536)} bytes", f"got {header_size}")
        if declared_size > file_size:
            self.truncated = f"its header says {declared_size} bytes but it has {file_size}"
        # the writer puts the file's size in the header when it finishes: then the file is whole,
        # and an object that runs past its end has a damaged size (not a file cut short)
        self._whole = declared_size == file_size
        self._buf = head + f.read(header_size - len(head))
        self._pos = header_size

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            raise _Damaged("python-can to read a bounded number of bytes", "it asked for the rest of the file")
        parts = []
        while n > 0:
            if self._off == len(self._buf) and not self._next_container():
                break
            piece = self._buf[self._off:self._off + n]
            self._off += len(piece)
            n -= len(piece)
            parts.append(piece)
        return b"".join(parts)

    def close(self) -> None:
        self._f.close()

    def _next_container(self) -> bool:
        """Load the next log container (uncompressed) into the buffer; False at the end of the file."""
        while not self._eof:
            start = self._pos
            head = self._f.read(_BASE.size)
            if len(head) < _BASE.size:
                if head:
                    self.truncated = f"it ends inside the object header at byte {start}"
                return self._finish()
            sig, _, _, obj_size, obj_type = _BASE.unpack(head)
            if sig != b"LOBJ":
                raise _Damaged(f"a BLF object (LOBJ) at byte {start}", f"got {sig!r}")
            least = _BASE.size + (_CONTAINER.size if obj_type == _blf.LOG_CONTAINER else 0)
            if not least <= obj_size <= MAX_BLF_OBJECT_BYTES:
                raise _Damaged(f"an object size from {least} to {MAX_BLF_OBJECT_BYTES} bytes at byte {start}", f"got {obj_size}")
            want = obj_size - _BASE.size
            body = self._f.read(min(want, max(self._size - start - _BASE.size, 0)))
            short = len(body) < want
            if short and self._whole:
                raise _Damaged(f"an object inside the file at byte {start} (the header says the file is whole, {self._size} bytes)",
                               f"its size says {obj_size} bytes and {len(body) + _BASE.size} are there")
            self._pos = start + obj_size + (0 if short else len(self._f.read(obj_size % 4)))  # python-can's padding rule
            if short:
                self.truncated = f"it ends inside the object at byte {start} ({obj_size} bytes declared, {len(body) + _BASE.size} there)"
            if obj_type != _blf.LOG_CONTAINER:
                if short:
                    return self._finish()
                continue  # python-can reads only containers at the top level
            if len(body) < _CONTAINER.size:
                self.truncated = f"it ends inside the container header at byte {start}"
                return self._finish()
            method, _ = _CONTAINER.unpack_from(body)
            packed = body[_CONTAINER.size:]
            if method == _blf.ZLIB_DEFLATE:
                z = zlib.decompressobj()
                data = z.decompress(packed, MAX_BLF_OBJECT_BYTES + 1)
                if len(data) > MAX_BLF_OBJECT_BYTES:
                    raise _Damaged(f"a container that inflates to at most {MAX_BLF_OBJECT_BYTES} bytes at byte {start}", "it inflates to more")
                if short and z.eof and z.unused_data:
                    # the size points past the end of the file, but the stream ended well before: a damaged size, not a cut file
                    raise _Damaged(f"the container at byte {start} to end where its size ({obj_size}) says",
                                   f"its zlib stream ends {len(z.unused_data)} bytes before the file does")
                if not short and not z.eof:
                    raise _Damaged(f"the container at byte {start} to hold a whole zlib stream", "it ends inside one")
            elif method == _blf.NO_COMPRESSION:
                data = packed
            else:
                self.warnings.append(f"container at byte {start} skipped: compression method {method} is neither 0 nor zlib (2)")
                continue
            if short:
                self._eof = True
            self._walk(data, start)
            size = _BASE.size + _CONTAINER.size + len(data)
            self._buf = _BASE.pack(b"LOBJ", _BASE.size, 1, size, _blf.LOG_CONTAINER) + _CONTAINER.pack(_blf.NO_COMPRESSION, len(data)) \
                + data + bytes(size % 4)
            self._off = 0
            return True
        return self._finish()

    def _walk(self, data: bytes, container_at: int) -> None:
        """Check the objects in a container as python-can's ``_parse_data`` will meet them: an
        object starts within 8 bytes (padding) of the last one's end; its size covers the header
        its version has and the body its type has, and is at most MAX_BLF_OBJECT_BYTES. What is left
        (the start of an object the next container continues) is carried, as python-can carries it."""
        buf = self._carry + data if self._carry else data
        pos, n = 0, len(buf)
        find, unpack, least_of, base = buf.find, _BASE.unpack_from, _LEAST, _BASE.size
        while True:
            at = find(b"LOBJ", pos, pos + 8)
            if at < 0:
                if pos + 8 > n:
                    break
                raise _Damaged(f"a BLF object within 8 bytes of the last one's end in the container at byte {container_at}", "found none")
            if at + base > n:
                break
            _, header_size, version, obj_size, obj_type = unpack(buf, at)
            least = least_of.get((version, obj_type)) or (base + _HEADER_REST.get(version, 0))
            if not least <= obj_size <= MAX_BLF_OBJECT_BYTES:
                raise _Damaged(f"a size from {least} to {MAX_BLF_OBJECT_BYTES} bytes for an object of type {obj_type} "
                               f"in the container at byte {container_at}", f"got {obj_size}")
            if obj_type == _blf.CAN_FD_MESSAGE_64 and version in _HEADER_REST and header_size != base + _HEADER_REST[version]:
                # python-can finds this object's payload from the header size
                raise _Damaged(f"a header size of {base + _HEADER_REST[version]} for a CAN FD object "
                               f"in the container at byte {container_at}", f"got {header_size}")
            if at + obj_size > n:
                break
            pos = at + obj_size
        self._carry = buf[pos:]

    def _finish(self) -> bool:
        self._eof = True
        # what python-can leaves after the last object is padding (zeros) or the start of a cut one
        if self._carry.strip(b"\0") and self.truncated is None:
            self.truncated = f"its last object is cut ({len(self._carry)} bytes of it there)"
        return False


class LogFile:
    """The frames of a python-can log file (candump .log, Vector .asc and .blf, python-can's .csv,
    PEAK .trc), as :class:`~hil.bus.interface.Frame` with receive times in integer ns, streamed:
    one text line, or one BLF container, in memory at a time.

    Iterate once. Every frame is checked (receive time 0 to 2**63 - 1 ns, an 11- or 29-bit id, a
    payload length classic CAN or CAN FD can have, agreeing with the DLC); one that is not, or
    anything python-can raises on damaged input, is a :class:`UsageError` naming the frame (the
    n-th record python-can gave, error and remote frames counted) and, in a text file, the line.
    Error and remote frames are counted in ``skipped``, not yielded. After the iteration,
    ``warnings`` says what was read but is not whole: a file that ends inside an object (read up
    to there, as ``hil info`` reads a truncated MCAP), records python-can skipped with a log line.
    """

    def __init__(self, path):
        check_log_suffix(path)
        self.path = Path(path)
        try:
            is_file = self.path.is_file()
        except OSError as e:  # a name the system refuses (too long, say) names no file
            raise UsageError(f"log file: expected an existing regular file, but got {str(path)!r} ({e.strerror})") from None
        if not is_file:
            raise UsageError(f"log file: expected an existing regular file, but got {str(path)!r}")
        self.suffix = self.path.suffix.lower()
        self.frames = 0  # data frames yielded
        self.records = 0  # messages python-can gave (frames, error frames, remote frames)
        self.skipped = {"error_frames": 0, "remote_frames": 0}
        self.warnings: list[str] = []
        self.truncated = False
        self._lines: _TextLines | None = None
        self.size_bytes = 0  # the file's size, once the iteration has opened it
        self._file = None

    @property
    def bytes_read(self) -> int:
        """How far into the file python-can's reader has got (for a progress bar: read ahead by at
        most a buffer), ``size_bytes`` once the iteration is over."""
        f = self._file
        return f.tell() if f is not None and not f.closed else self.size_bytes

    def _where(self, frame: int) -> str:
        line = f" (line {self._lines.line})" if self._lines is not None else ""
        return f"frame {frame}{line} of {str(self.path)!r}"

    def _reader(self, f):
        if self.suffix == ".blf":
            return can.BLFReader(f)
        if self.suffix == ".asc":
            self._lines = _TextLines(f, _ASC_FRAMELIKE, lambda: self.records)
            # ASC files hold times relative to a start written in the header (to the millisecond):
            # read them as absolute times, like the other formats
            return can.ASCReader(self._lines, relative_timestamp=False)
        self._lines = _TextLines(f)
        return {".log": can.CanutilsLogReader, ".csv": can.CSVReader, ".trc": can.TRCReader}[self.suffix](self._lines)

    def __iter__(self):
        try:
            f = open(self.path, "rb")
            size = self.size_bytes = self.path.stat().st_size
        except OSError as e:
            raise UsageError(f"log file: expected a readable file, but got {str(self.path)!r} ({e.strerror})") from None
        noted = _PythonCanLog(self)
        source = None
        self._file = f
        try:
            with noted:
                try:
                    if self.suffix == ".blf":
                        f = source = _BlfSource(f, size)
                    messages = iter(self._reader(f))
                    while True:
                        try:
                            m = next(messages)
                        except StopIteration:
                            break
                        self.records += 1
                        frame = self._frame(m)
                        if frame is not None:
                            self.frames += 1
                            yield frame
                except _Damaged as e:
                    # the BLF guard runs between containers: the frames before were all read
                    at = f"of {str(self.path)!r} (after frame {self.records})" if source is not None else f"at {self._where(self.records + 1)}"
                    raise UsageError(f"log file: expected {e.expected} {at}, but {e.got}") from None
                except HilError:
                    raise
                except Exception as e:  # noqa: BLE001 - see below
                    # python-can's readers raise, on damaged input, what the parsing at hand raised
                    # (mutated files give ValueError, IndexError, KeyError, AttributeError,
                    # TypeError, OverflowError, struct.error, zlib.error, BLFParseError, ...): all
                    # are one message, at the frame being read
                    raise UsageError(f"log file: expected a readable {self.suffix} file, but got {type(e).__name__} "
                                     f"at {self._where(self.records + 1)}: {_one_line(e)}") from None
        finally:
            f.close()
        if self._lines is not None and self._lines.unread:
            self.warnings.append(f"{self.path}: {self._lines.unread} line(s) look like frames (a channel, Rx or Tx) but python-can "
                                 f"read no frame from them (first: line {self._lines.first_unread}): damaged, or events it does not read")
        if source is not None:
            self.warnings.extend(f"{self.path}: {w}" for w in source.warnings)
            if source.truncated:
                self.truncated = True
                self.warnings.append(f"{self.path}: truncated: {source.truncated}; read {self.frames} frames, the rest is missing")
        self.warnings.extend(noted.summary())

    def _frame(self, m) -> Frame | None:
        if m.is_error_frame or m.is_remote_frame:
            self.skipped["error_frames" if m.is_error_frame else "remote_frames"] += 1
            return None
        ts, fid, fd, dlc = m.timestamp, m.arbitration_id, m.is_fd, m.dlc
        data = bytes(m.data) if m.data is not None else b""
        n = len(data)
        # the common frame in one test; anything else is judged (and named) by _checked
        if (type(ts) is float and 0.0 <= ts * 1e9 < T_NS_LIMIT and type(fid) is int and 0 <= fid <= (0x1FFFFFFF if m.is_extended_id else 0x7FF)
                and dlc == n and (n in FD_LENGTHS if fd else n <= 8) and (fd or not m.bitrate_switch)):
            return Frame(fid, data, bool(fd), int(round(ts * 1e9)), bool(m.is_extended_id), bool(m.bitrate_switch))
        return self._checked(m, data)

    def _checked(self, m, data: bytes) -> Frame:
        """The frame ``m`` after every check, each failure its own message."""
        where = self._where(self.records)
        ts = m.timestamp
        t_ns = float(ts) * 1e9 if isinstance(ts, float | int) else math.nan
        if not (math.isfinite(t_ns) and 0 <= t_ns < T_NS_LIMIT):
            raise UsageError(f"log file: expected {T_RANGE} at {where}, but got {ts!r} s")
        fid, ext, fd = m.arbitration_id, bool(m.is_extended_id), bool(m.is_fd)
        if not (isinstance(fid, int) and 0 <= fid <= (0x1FFFFFFF if ext else 0x7FF)):
            bits = "a 29-bit extended id (0 to 0x1fffffff)" if ext else "an 11-bit standard id (0 to 0x7ff)"
            raise UsageError(f"log file: expected {bits} at {where}, but got {f'{fid:#x}' if isinstance(fid, int) else repr(fid)}")
        n, dlc = len(data), m.dlc
        dlc_len = can.util.dlc2len(dlc) if isinstance(dlc, int) and 0 <= dlc <= 15 else None
        if fd:
            # python-can gives an FD frame's DLC as the length, or (TRC) as the DLC code
            ok = n in FD_LENGTHS and (dlc == n or dlc_len == n)
            expected = "a CAN FD payload (0-8, 12, 16, 20, 24, 32, 48 or 64 bytes) agreeing with its DLC"
        else:
            # a classic DLC of 9 to 15 means 8 bytes; python-can's ASC reader gives it as 12 to 64
            ok = n <= 8 and (dlc == n or (n == 8 and (dlc_len is not None and dlc_len >= 8 or dlc in FD_LENGTHS)))
            expected = "a classic CAN payload (0 to 8 bytes) agreeing with its DLC"
            if self.suffix in CLASSIC_ONLY_SUFFIXES:
                expected += f" (python-can's {self.suffix} has no CAN FD)"
        if not ok:
            raise UsageError(f"log file: expected {expected} at {where}, but got {n} bytes with DLC {dlc!r}")
        if m.bitrate_switch and not fd:
            raise UsageError(f"log file: expected a bit-rate switch only on a CAN FD frame at {where}, but got it on a classic frame")
        return Frame(fid, data, fd, int(round(t_ns)), ext, bool(m.bitrate_switch))


class _PythonCanLog(logging.Filter):
    """While a log is read: what python-can's readers log at WARNING and up (a TRC line it could not
    parse and skipped, an ASC DLC that disagrees with the length, a BLF object of an unknown header
    version) is counted, with the first one and where it was, instead of printed line by line."""

    LOGGERS = ("can", "can.io.asc", "can.io.blf", "can.io.canutils", "can.io.csv", "can.io.trc")

    def __init__(self, log_file: LogFile):
        super().__init__()
        self._log_file = log_file
        self.count = 0
        self.first = ""

    def filter(self, record) -> bool:
        if record.levelno < logging.WARNING:
            return True
        if not self.count:
            self.first = f"at {self._log_file._where(self._log_file.records + 1)}: {_one_line(record.getMessage())}"
        self.count += 1
        return False

    def __enter__(self):
        for name in self.LOGGERS:
            logging.getLogger(name).addFilter(self)
        return self

    def __exit__(self, *exc):
        for name in self.LOGGERS:
            logging.getLogger(name).removeFilter(self)

    def summary(self) -> list[str]:
        if not self.count:
            return []
        return [f"{self._log_file.path}: python-can skipped or questioned {self.count} record(s) (first {self.first})"]
