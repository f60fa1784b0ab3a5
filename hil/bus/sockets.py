"""Socket-level facts python-can does not report: the receive buffer's size and its drop count,
multicast group membership, a socket filter, and whether the kernel has SocketCAN at all."""

from __future__ import annotations

import ctypes
import logging
import socket
import struct

log = logging.getLogger(__name__)

#: requested receive buffer; SO_RCVBUFFORCE (root) bypasses net.core.rmem_max
RCVBUF_BYTES = 64 << 20
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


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


def receive_buffer_forced() -> bool:
    """Whether this process may force a receive buffer past net.core.rmem_max (SO_RCVBUFFORCE:
    root, CAP_NET_ADMIN): asked of a socket of its own, never bound, that sends nothing."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 1 << 16)
    except OSError:
        return False
    return True


def leave_group(sock: socket.socket, group: str) -> None:
    try:
        if ":" in group:
            req = socket.inet_pton(socket.AF_INET6, group) + struct.pack("@I", 0)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_LEAVE_GROUP, req)
        else:
            req = socket.inet_pton(socket.AF_INET, group) + struct.pack("@I", socket.INADDR_ANY)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP, req)
    except OSError as e:
        log.warning("could not leave multicast group %s (%s): this send-only bus will queue what it hears", group, e)


SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)  # asm-generic/socket.h
_SOCK_FILTER = struct.Struct("=HBBI")  # struct sock_filter: code, jt, jf, k
_BPF_MAXINSNS = 4096


def attach_filter(sock: socket.socket, program: list[tuple[int, int, int, int]]) -> bool:
    """Attach a classic BPF socket filter (``program``: (code, jt, jf, k) instructions) to
    ``sock``: the kernel runs it on each datagram before queueing it and drops those it returns
    0 for, so the process neither wakes for them nor reads them. Note the kernel counts each
    datagram the filter drops in the socket's drop count too (:func:`socket_drops`), with the
    overflows. True when attached; False where the kernel refuses (with a warning)."""
    if not 0 < len(program) <= _BPF_MAXINSNS:
        raise ValueError(f"program: expected 1..{_BPF_MAXINSNS} instructions, but got {len(program)}")
    code = ctypes.create_string_buffer(b"".join(_SOCK_FILTER.pack(*insn) for insn in program))
    fprog = struct.pack("@HP", len(program), ctypes.addressof(code))  # struct sock_fprog (the kernel copies the program)
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError as e:
        log.warning("socket filter not attached (%s): frames filtered out are dropped after they are read", e)
        return False
    return True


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
