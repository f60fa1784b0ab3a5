"""The udp_multicast socket filter (``hil.bus.pycan._udp_kernel_filter``): the kernel drops the
datagrams of the ids a bus filters out, exactly those the bulk reader would drop from their first
bytes, and passes everything else, so a bus reads the same frames with it as without.

Real sockets on 127.0.0.1 (unicast, loopback only): the filter runs in the kernel as it would on
a multicast group's socket."""

import socket
import time

import can
from can.interfaces.udp_multicast import utils

from hil.bus import pycan, sockets
from hil.bus.interface import BusConfig
from hil.live import bench

ACCEPT = frozenset((0x05, 0x80, 0x123, 0x701))


def _packed(fid: int, n: int = 8, fd: bool = False, **kw) -> bytes:
    return utils.pack_message(can.Message(timestamp=1.5, arbitration_id=fid, data=bytes(range(n)), is_fd=fd, bitrate_switch=fd, **kw))


def _frames() -> list[tuple[bytes, bool]]:
    """(python-can's datagram of a frame, whether the kernel should drop it), by how each was made."""
    out = []
    for fid in (0x05, 0x7F, 0x80, 0xAB, 0xFF, 0x100, 0x123, 0x124, 0x701, 0x725, 0x7FF):  # every msgpack width of an id
        for n, fd in ((0, False), (8, False), (64, True)):
            out.append((_packed(fid, n, fd, is_extended_id=False), fid not in ACCEPT))
    out += [
        (_packed(0x701, is_extended_id=True), False),  # an accepted id's number, extended: the bus judges it
        (_packed(0x1ABCDEF, is_extended_id=True), True),
        (_packed(0x123, channel="vcan0", is_extended_id=False), False),
        (_packed(0x124, channel="vcan0", is_extended_id=False), True),
        (_packed(0x124, is_error_frame=True, is_extended_id=False), True),
        (_packed(0x124, 0, is_remote_frame=True, is_extended_id=False), True),
    ]
    return out


def _cases() -> list[tuple[bytes, bool]]:
    """The frames, and datagrams python-can did not pack: the kernel passes those."""
    out = _frames()
    head = _packed(0x124, is_extended_id=False)
    out += [(b"", False), (b"\x8b", False), (b"not python-can's", False), (bytes(100), False),
            (head[:39], False),  # cut inside the id key: too short to judge
            (head[:1] + b"\xaa" + head[2:], False),  # another head
            (head[:22] + b"X" + head[23:], False)]  # another key where the id's belongs
    return out


def _socket(kernel_filter):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, pycan._SO_TIMESTAMPNS, 1)  # as python-can's bus does: the bulk reader reads its time
    if kernel_filter:
        assert sockets.attach_filter(s, pycan._udp_kernel_filter(ACCEPT))
    return s


def _received(s) -> list[bytes]:
    got = []
    s.setblocking(False)
    while True:
        try:
            got.append(s.recv(4096))
        except BlockingIOError:
            return got


def _send(datagrams, *socks) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for d in datagrams:
            for s in socks:
                tx.sendto(d, s.getsockname())
    time.sleep(0.05)  # loopback delivery is synchronous; a margin for a loaded machine


def test_the_kernel_drops_exactly_the_laid_out_datagrams_of_ids_not_accepted():
    cases = _cases()
    with _socket(True) as filtered, _socket(False) as plain:
        _send([d for d, _ in cases], filtered, plain)
        assert _received(plain) == [d for d, _ in cases]  # nothing lost on the way
        assert _received(filtered) == [d for d, drop in cases if not drop]
    assert sum(drop for _, drop in cases) >= 20 and sum(not drop for _, drop in cases) >= 20


def test_a_bus_reads_the_same_frames_with_the_kernel_filter_as_without():
    frames = [d for d, _ in _frames()]
    with _socket(True) as filtered, _socket(False) as plain:
        _send(frames, filtered, plain)
        anc = socket.CMSG_SPACE(pycan._TIMESPEC.size)
        a = pycan._udp_reader(filtered, anc, True)(10_000, ACCEPT)
        b = pycan._udp_reader(plain, anc, True)(10_000, ACCEPT)
    strip = [(f.frame_id, f.data, f.fd, f.extended, f.brs) for f in a]
    assert strip == [(f.frame_id, f.data, f.fd, f.extended, f.brs) for f in b] and len(strip) >= 10


def test_the_bench_watch_ids_fit_a_filter_and_too_many_ids_get_none():
    assert pycan._udp_kernel_filter(frozenset(bench.WATCHED_IDS)) is not None
    assert pycan._udp_kernel_filter(frozenset(range(pycan._BPF_MAX_IDS + 1))) is None


def test_a_kernel_filtered_bus_does_not_claim_a_drop_count(monkeypatch):
    # the kernel counts the filter's drops with the overflows: the count means nothing then
    attached = []
    monkeypatch.setattr(pycan.sockets, "attach_filter", lambda sock, prog: attached.append(prog) or True)
    monkeypatch.setattr(pycan, "_bulk_reader", lambda bus, config, sock: (lambda n, accept: []))

    class _Fake:
        def __init__(self, **kw):
            self._multicast = type("M", (), {"_socket": socket.socket(socket.AF_INET, socket.SOCK_DGRAM)})()

        def shutdown(self):
            self._multicast._socket.close()

    monkeypatch.setattr(pycan.can, "Bus", lambda **kw: _Fake(**kw))
    cfg = BusConfig("udp_multicast", "239.74.163.9", fd=True)
    with pycan.Bus(cfg, filters=[0x701], kernel_filter=True) as b:
        assert attached and b.rx_dropped() is None
    with pycan.Bus(cfg, filters=[0x701]) as b:
        assert b.rx_dropped() == 0
