"""The live path's fast ways (docs/live-bench.md, "Performance") against their one-at-a-time
references: the bulk socket reader against python-can's per-frame receive, the demodulator's tick
(every demodulator in one compiled call, the ESTIMATE payloads packed together, the frames in
order taken through the sequence check at once) against one frame at a time and against each
demodulator's own ``process``, the simulator's block of payloads against ``envelope_payload``.
Every comparison is exact (bit for bit, byte for byte) unless a tolerance is stated."""

import os
import shutil
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest

from hil import offline, scenario
from hil.bus import pycan
from hil.bus.interface import BusConfig, Frame
from hil.core import kernels
from hil.core.demodulators import DemodulatorBank, build_demodulator
from hil.errors import UsageError
from hil.live import runner
from hil.live.demodulator import ENVELOPE_FIELDS, DemodulatorNode
from hil.live.simulator import BLOCK_SAMPLES, SimulatorNode
from hil.live.stats import Durations
from hil.protocol import e2e, sequence, wire

ENV = wire.frame_id(wire.ENVELOPE)
MS = 1_000_000
T0 = 10 * 1_000_000_000
PERIOD_NS = 200_000  # a frame period at bench-default's 10 kHz


def _scn(duration_s=0.6, extra=()):
    return scenario.load("bench-default", [f"scenario.duration_s={duration_s}", *extra])


# --- the bulk reader against python-can -------------------------------------------------------

class _FakeSocket:
    """Hands out recorded datagrams as ``recvmsg`` does (then BlockingIOError: nothing queued)."""

    def __init__(self, datagrams):
        self.datagrams = list(datagrams)

    def recvmsg(self, bufsize, ancbufsize=0, flags=0):
        if not self.datagrams:
            raise BlockingIOError
        return self.datagrams.pop(0)


def _timespec(t_ns: int):
    return [(socket.SOL_SOCKET, 35, struct.pack("@ll", t_ns // 1_000_000_000, t_ns % 1_000_000_000))]


def _messages(rng, n):
    import can

    out = []
    for k in range(n):
        kind = rng.integers(0, 10)
        fd = bool(kind >= 6)
        length = int(rng.choice([0, 1, 8, 12, 20, 64])) if fd else int(rng.integers(0, 9))
        ext = bool(kind == 5)
        fid = int(rng.integers(0, 0x1FFFFFFF if ext else 0x800))
        if k % 7 == 0:
            fid = int(rng.choice([0x100, 0x05, 0xAB]))  # ids an accept set holds, in each msgpack width
        if kind == 0:  # an error frame and a remote frame: python-can's own decoder takes these
            out.append(can.Message(arbitration_id=fid, is_error_frame=True, data=b""))
        elif kind == 1:
            out.append(can.Message(arbitration_id=fid, is_remote_frame=True, dlc=3))
        else:
            out.append(can.Message(arbitration_id=fid, is_extended_id=ext, is_fd=fd, bitrate_switch=fd and bool(kind % 2),
                                   data=rng.integers(0, 256, length, dtype=np.uint8).tobytes()))
    return out


@pytest.mark.parametrize("accept", [None, frozenset({0x100, 0x05, 0xAB, 0x7FF})])
@pytest.mark.parametrize("fd", [True, False])
def test_udp_bulk_reader_equals_python_can_on_the_same_datagrams(accept, fd):
    """Random frames (classic, FD, extended, error, remote; ids in each msgpack width), each as
    python-can's udp_multicast packs it, read back by the bulk reader and by python-can's own
    decoder: the same frames (python-can's float timestamp resolves ~0.24 us, the bulk reader's is
    the kernel's exact ns: within 1 us), filtered alike, a non-FD bus dropping FD frames alike."""
    from can.interfaces.udp_multicast import utils

    rng = np.random.default_rng(7)
    msgs = _messages(rng, 400)
    t = [1_765_000_000_000_000_000 + 37 * k + int(rng.integers(0, 999)) for k in range(len(msgs))]
    grams = [(utils.pack_message(m), _timespec(ti), 0, ("127.0.0.1", 43113)) for m, ti in zip(msgs, t)]
    grams.insert(5, (b"\x93\x01\x02\x03", _timespec(t[5]), 0, ("127.0.0.1", 43113)))  # msgpack, but no frame: python-can raises
    read = pycan._udp_reader(_FakeSocket(grams[:5]), 32, fd)
    got = read(10_000, accept)
    with pytest.raises(Exception, match="could not unpack"):
        pycan._udp_reader(_FakeSocket(grams[5:6]), 32, fd)(10_000, accept)
    got += pycan._udp_reader(_FakeSocket(grams[6:]), 32, fd)(10_000, accept)
    want = []
    for data, anc, _, _ in grams[:5] + grams[6:]:
        sec, ns = struct.unpack("@ll", anc[0][2])
        m = utils.unpack_message(data, replace={"timestamp": sec + ns * 1e-9}, check=True)  # what python-can's bus does
        if (m.is_fd and not fd) or (accept is not None and m.arbitration_id not in accept):
            continue
        want.append((pycan._frame_of(m, int(m.timestamp * 1e9)), sec * 1_000_000_000 + ns))
    assert len(got) == len(want) and len(want) > 20
    for g, (w, exact_ns) in zip(got, want):
        assert (g.frame_id, g.data, g.fd, g.extended, g.brs, g.error, g.remote) == (w.frame_id, w.data, w.fd, w.extended, w.brs, w.error, w.remote)
        assert g.t_ns == exact_ns and abs(g.t_ns - w.t_ns) <= 1_000


def test_udp_bulk_reader_decodes_a_known_layout_without_msgpack_and_anything_else_as_python_can(monkeypatch):
    """Datagrams of one id and length in every variation python-can's packer makes (a sender's
    timestamp, a channel, FD without bit-rate switch, the error state, FD and classic of the same
    length, an extended id) in turn: each read as python-can's decoder reads it. Those laid out as hil's senders
    lay them out (any sender timestamp) are decoded without a msgpack map after the first: the
    fast path may only take what it can tell apart byte for byte."""
    import can
    import msgpack
    from can.interfaces.udp_multicast import utils

    maps = []
    real = msgpack.unpackb
    monkeypatch.setattr(msgpack, "unpackb", lambda *a, **k: maps.append(1) or real(*a, **k))
    rng = np.random.default_rng(3)
    plain = dict(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True)
    variants = [dict(plain), dict(plain, timestamp=1.25), dict(plain, channel="vcan0"), dict(plain, bitrate_switch=False),
                dict(plain, error_state_indicator=True), dict(plain, is_fd=False, bitrate_switch=False),
                dict(plain, arbitration_id=0x124), dict(plain, timestamp=-7.5e300), dict(plain, is_extended_id=True)]
    msgs = []
    for k in range(200):
        kw = variants[int(rng.integers(0, len(variants)))] if k % 3 else plain
        n = 8 if not kw["is_fd"] else int(rng.choice([8, 12]))
        msgs.append(can.Message(**kw, data=rng.integers(0, 256, n, dtype=np.uint8).tobytes()))
    grams = [(utils.pack_message(m), _timespec(T0 + k), 0, None) for k, m in enumerate(msgs)]
    for bus_fd in (True, False):
        maps.clear()
        got = pycan._udp_reader(_FakeSocket(grams), 32, bus_fd)(10_000, None)
        maps_read = len(maps)  # before python-can decodes them below
        want = []
        for k, (data, *_) in enumerate(grams):
            m = utils.unpack_message(data, replace={"timestamp": (T0 + k) * 1e-9}, check=True)  # as python-can's bus does
            if m.is_fd and not bus_fd:
                continue
            want.append(pycan._frame_of(m, T0 + k))  # the kernel's receive time, never the sender's
        assert [(g.frame_id, g.data, g.fd, g.extended, g.brs, g.error, g.remote, g.t_ns) for g in got] == \
               [(w.frame_id, w.data, w.fd, w.extended, w.brs, w.error, w.remote, w.t_ns) for w in want]
        # one map for the first datagram of each (id, fd, length) in the template's layout, one
        # for every datagram of any other
        plain = [m for m in msgs if m.channel is None and not m.is_extended_id and m.bitrate_switch == m.is_fd
                 and not m.error_state_indicator and (bus_fd or not m.is_fd)]
        keys = {(m.arbitration_id, m.is_fd, len(m.data)) for m in plain}
        assert maps_read == len(grams) - len(plain) + len(keys) and len(plain) > (100 if bus_fd else 10)


def test_udp_bulk_reader_stops_at_max_frames_and_leaves_the_rest_queued():
    import can
    from can.interfaces.udp_multicast import utils

    grams = [(utils.pack_message(can.Message(arbitration_id=0x100, data=bytes([k]))), _timespec(T0 + k), 0, None) for k in range(10)]
    sock = _FakeSocket(grams)
    read = pycan._udp_reader(sock, 32, True)
    assert [f.data for f in read(4, None)] == [bytes([k]) for k in range(4)]
    assert [f.data for f in read(100, None)] == [bytes([k]) for k in range(4, 10)]


class _SendSocket:
    def __init__(self):
        self.sent = []

    def sendto(self, data, dest):
        self.sent.append((bytes(data), dest))
        return len(data)


@pytest.mark.parametrize("bus_fd", [True, False])
def test_udp_sender_sends_what_python_can_packs(bus_fd):
    """The direct udp_multicast send: for standard ids of each msgpack width, classic and FD
    payloads of every length, each datagram is byte for byte python-can's ``pack_message`` of the
    frame (what its own send puts on the socket), to python-can's destination; an FD frame on a
    classic bus is left to python-can (which refuses it)."""
    import types

    import can
    from can.interfaces.udp_multicast import utils

    dest = ("239.74.163.9", 43113)
    bus = types.SimpleNamespace(_multicast=types.SimpleNamespace(_send_destination=dest))
    sock = _SendSocket()
    send = pycan._udp_sender(bus, BusConfig("udp_multicast", dest[0], fd=bus_fd), sock)
    rng = np.random.default_rng(3)
    want = []
    for fid in (0x00, 0x05, 0x7F, 0x80, 0xFF, 0x100, 0x200, 0x7FF):
        for fd, lengths in ((False, range(9)), (True, (0, 1, 8, 12, 16, 20, 24, 32, 48, 64))):
            for n in lengths:
                for _ in range(2):  # the second of a key goes through its template
                    data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
                    sent = send(fid, data, fd)
                    assert sent == (bus_fd or not fd)
                    if sent:
                        want.append(utils.pack_message(can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=fd,
                                                                   bitrate_switch=fd)))
    assert [g for g, _ in sock.sent] == want and len(want) > 100
    assert {d for _, d in sock.sent} == {dest}


def test_udp_sender_needs_python_can_s_destination():
    import types

    bus = types.SimpleNamespace(_multicast=types.SimpleNamespace())
    assert pycan._udp_sender(bus, BusConfig("udp_multicast", "239.74.163.9"), _SendSocket()) is None


def test_socketcan_bulk_reader_equals_python_can_capture_message():
    """struct can_frame / canfd_frame datagrams (classic, FD with and without BRS, extended,
    remote, error, a classic DLC of 9..15 for 8 bytes) through the bulk reader and through
    python-can's ``capture_message`` on the same socket: the same frames."""
    from can.interfaces.socketcan import constants
    from can.interfaces.socketcan.socketcan import capture_message

    rng = np.random.default_rng(3)
    grams = []
    for k in range(300):
        kind = k % 6
        fd = kind in (1, 2)
        can_id = int(rng.integers(0, 0x800))
        if kind == 3:
            can_id = int(rng.integers(0, 0x20000000)) | constants.CAN_EFF_FLAG
        elif kind == 4:
            can_id |= constants.CAN_RTR_FLAG
        elif kind == 5:
            can_id |= constants.CAN_ERR_FLAG
        length = int(rng.choice([0, 8, 12, 64])) if fd else int(rng.integers(0, 9))
        flags = constants.CANFD_BRS if kind == 2 else 0
        len8 = 12 if (not fd and length == 8 and k % 4 == 0) else 0
        body = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
        cf = struct.pack("=IBB1xB", can_id, length, flags, len8) + body.ljust(64 if fd else 8, b"\0")
        grams.append((cf, _timespec(T0 + 1000 * k + 7), 0, ("vcan0",)))
    got = pycan._socketcan_reader(_FakeSocket(grams))(10_000, None)
    ref = _FakeSocket(grams)
    want = [pycan._frame_of(m, int(round(m.timestamp * 1e9))) for m in (capture_message(ref) for _ in grams)]
    assert len(got) == len(want) == len(grams)
    for g, w in zip(got, want):
        assert (g.frame_id, g.data, g.fd, g.extended, g.brs, g.error, g.remote) == (w.frame_id, w.data, w.fd, w.extended, w.brs, w.error, w.remote)
        assert abs(g.t_ns - w.t_ns) <= 1_000  # python-can's float seconds: ~0.24 us of resolution


_NETNS_PROBE = r"""
import json, sys, time
from hil.bus.interface import BusConfig
from hil.bus.pycan import Bus
cfg = BusConfig("udp_multicast", "239.74.163.9", fd=True)
tx, rx = Bus(cfg), Bus(cfg, filters=[0x100, 0x7FF])
assert rx._bulk is not None
def batch(tag):
    for k in range(300):
        tx.send([0x100, 0x200, 0x7FF][k % 3], bytes([tag, k % 256]) + bytes(k % 7), fd=k % 5 == 0)
time.sleep(0.3)
batch(1)
time.sleep(0.3)
one = []
while (f := rx.recv(0.2)) is not None:
    one.append(f)
batch(1)
time.sleep(0.3)
bulk = rx.drain(0.2, 10_000) + rx.drain(0.0, 10_000)
t0 = time.time_ns()
print(json.dumps({"one": [[f.frame_id, f.data.hex(), f.fd, f.extended, f.brs] for f in one],
                  "bulk": [[f.frame_id, f.data.hex(), f.fd, f.extended, f.brs] for f in bulk],
                  "age_s": [(t0 - f.t_ns) * 1e-9 for f in bulk], "empty": rx.drain(0.05)}))
tx.close(); rx.close()
"""


@pytest.mark.netns
@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("unshare"), reason="needs root and unshare for a private network namespace")
def test_bulk_drain_equals_per_frame_recv_on_udp_multicast_in_a_private_namespace():
    """The same 300 frames sent twice on a real udp_multicast group (in a private namespace):
    received once frame by frame through python-can (``recv``), once in bulk (``drain``), with
    the same filter: the same frames, in order; every bulk receive time within the last 5 s."""
    import json

    from hil.bus import netns

    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    r = subprocess.run(netns.netns_command([sys.executable, "-c", _NETNS_PROBE]), capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["one"] == out["bulk"] and len(out["bulk"]) == 200  # ids 0x100 and 0x7ff: two of every three
    assert all(0 <= a < 5 for a in out["age_s"]) and out["empty"] == []


# --- the demodulators together against each one alone ------------------------------------------

def _signal(n, seed=1):
    rng = np.random.default_rng(seed)
    th = np.cumsum(rng.normal(0.02, 0.02, n))
    amp = np.where((np.arange(n) // 3000) % 5 == 3, 0.1, 2.5)  # loss-of-signal stretches (held, re-acquired)
    return amp * np.sin(th) + rng.normal(0, 0.01, n), amp * np.cos(th) + rng.normal(0, 0.01, n)


def test_bank_equals_each_demodulator_s_own_process():
    """The three demodulators of bench-default, one copy run alone block by block, one copy in a
    bank: the same theta, omega and flags, whatever the block sizes, across coasting, a reset and
    loss of signal (the atan method's held velocities too)."""
    scn = _scn()
    mk = lambda: [build_demodulator(scn.demodulators[n], scn.sample_rate_hz, n, scn.detection) for n in scn.demodulators]
    alone, banked = mk(), mk()
    bank = DemodulatorBank(banked)
    assert bank.one_call
    ys, yc = _signal(60_000)
    rng = np.random.default_rng(2)
    i = 0
    while i < ys.size:
        k = int(rng.integers(1, 40))
        th, om, fl = bank.process(ys[i:i + k], yc[i:i + k])
        for p, d in enumerate(alone):
            e = d.process(ys[i:i + k], yc[i:i + k])
            assert np.array_equal(e.theta_rad, th[p]) and np.array_equal(e.omega_rad_s, om[p]) and np.array_equal(e.flags, fl[p]), (p, i)
        if rng.random() < 0.02:  # a gap: every demodulator coasts itself, banked or not
            for a, b in zip(alone, banked):
                ea, eb = a.coast(9), b.coast(9)
                assert np.array_equal(ea.theta_rad, eb.theta_rad) and np.array_equal(ea.omega_rad_s, eb.omega_rad_s)
        if i and i % 20_000 < k:  # a reset replaces the state arrays: the bank takes them in again
            for d in alone + banked:
                d.reset()
        i += k


def test_bank_from_adc_codes_equals_volts_then_process_then_the_dbc_s_counts():
    """``process_codes`` (the live tick: codes to volts, the bank, fixed-point counts, each frame's
    OR of flags, ADC rails) against Adc.to_volts, each demodulator's process,
    wire.angle_raw / velocity_raw, and the codes themselves."""
    scn = _scn()
    adc = scn.resolver.adc
    mk = lambda: [build_demodulator(scn.demodulators[n], scn.sample_rate_hz, n, scn.detection) for n in scn.demodulators]
    alone, bank = mk(), DemodulatorBank(mk())
    ys, yc = _signal(20_000, seed=4)
    cs, cc = adc.to_codes(ys * 1.25), adc.to_codes(yc * 1.25)  # some at the rails
    P = len(alone)
    ispec = np.array([1, 2, 3, 4, 0, 1 << (adc.bits - 1), 0, adc.max_code], dtype=np.int64)
    fspec = np.array([adc.lsb_v, wire.angle_lsb_rad(), wire.velocity_lsb_rad_s()])
    rng = np.random.default_rng(5)
    f = 0
    while 2 * f < cs.size:
        m = min(int(rng.integers(1, 12)), cs.size // 2 - f)
        fields = np.array([(0, cs[2 * j], cs[2 * j + 1], cc[2 * j], cc[2 * j + 1]) for j in range(f, f + m)], dtype=np.int64)
        rows = np.arange(m, dtype=np.int64)
        ispec[4] = 2 * f
        ints, est = np.empty((3, 2 * m), np.int64), np.empty((2, P, 2 * m))
        flags, fixed = np.empty((P, 2 * m), np.uint16), np.empty((2, P, 2 * m), np.int64)
        pair, clip = np.empty((P, m), np.uint16), np.empty(m, np.uint8)
        flagged = bank.process_codes(fields, rows, ispec, fspec, ints, est, flags, fixed, pair, clip)
        sl = slice(2 * f, 2 * f + 2 * m)
        assert ints[0].tolist() == list(range(sl.start, sl.stop)) and np.array_equal(ints[1], cs[sl]) and np.array_equal(ints[2], cc[sl])
        vs, vc = adc.to_volts(cs[sl]), adc.to_volts(cc[sl])
        for p, d in enumerate(alone):
            e = d.process(vs, vc)
            assert np.array_equal(e.theta_rad, est[0, p]) and np.array_equal(e.omega_rad_s, est[1, p]) and np.array_equal(e.flags, flags[p])
            assert np.array_equal(fixed[0, p], wire.angle_raw(e.theta_rad)) and np.array_equal(fixed[1, p], wire.velocity_raw(e.omega_rad_s))
            assert np.array_equal(pair[p], e.flags[0::2] | e.flags[1::2])
        assert flagged == int(np.count_nonzero(flags))
        rails = np.isin(np.stack([cs[sl], cc[sl]]).reshape(2, m, 2), (0, adc.max_code)).any(axis=(0, 2))
        assert clip.astype(bool).tolist() == rails.tolist()
        f += m


def test_fixed_point_counts_equal_the_dbc_quantisation_at_the_edges():
    lsb_a, lsb_v = wire.angle_lsb_rad(), wire.velocity_lsb_rad_s()
    theta = np.array([[np.pi, -np.pi, 0.5 * lsb_a, 1.5 * lsb_a, -0.5 * lsb_a, -2.5 * lsb_a, 0.0, -0.0, 3.0, -3.0, 1e-300, (2**31 - 0.5) * lsb_a]])
    top = 2**31 * lsb_v  # the int32 range's edge in rad/s (21 474.83648 at 1e-5 rad/s)
    omega = np.array([[1e9, -1e9, 0.5 * lsb_v, 1.5 * lsb_v, -0.5 * lsb_v, top - 0.5 * lsb_v, -top - 0.5 * lsb_v, 0.0, 1.0, -1.0, 1e-300,
                       top - 7 * lsb_v]])
    a, v = wire.estimate_raw(theta, omega)
    assert np.array_equal(a, wire.angle_raw(theta)) and np.array_equal(v, wire.velocity_raw(omega))
    assert [wire._angle1(x) for x in theta[0]] == a[0].tolist() and [wire._vel1(x) for x in omega[0]] == v[0].tolist()


# --- the wire helpers against their references -------------------------------------------------

def test_scalar_table_crc_equals_cantools_and_numpy():
    rng = np.random.default_rng(11)
    rows = rng.integers(0, 256, (3000, 8), dtype=np.uint8)
    did = wire.envelope_data_id()
    ref = e2e.crc_rows(rows, did).tolist()
    for r, c in zip(rows, ref):
        assert e2e.crc_payload(bytes(r), did) == c == wire.envelope_crc(bytes(r))
    good = bytes([ref[0]]) + bytes(rows[0][1:])
    assert e2e.valid_payload(good, did) and wire.envelope_valid(good) and not e2e.valid_payload(good[:7], did)


def test_envelope_payload_rows_equal_envelope_payload_frame_by_frame():
    rng = np.random.default_rng(1)
    cs, cc = rng.integers(0, 4096, 1200), rng.integers(0, 4096, 1200)
    cs[:4], cc[:4] = [0, 4095, 0, 4095], [4095, 0, 0, 4095]
    rows = wire.envelope_payload_rows(250, cs, cc)  # the counter wraps at frame 256
    ref = b"".join(wire.envelope_payload(2 * (250 + i), cs[2 * i:2 * i + 2], cc[2 * i:2 * i + 2]) for i in range(600))
    assert rows == ref
    with pytest.raises(Exception, match="ADC code"):
        wire.envelope_payload_rows(0, [0, 4096], [0, 0])


def test_envelope_decoder_equals_envelope_valid_and_unpack_fast():
    rng = np.random.default_rng(9)
    cs, cc = rng.integers(0, 4096, 800), rng.integers(0, 4096, 800)
    good = np.frombuffer(wire.envelope_payload_rows(3, cs, cc), np.uint8).reshape(-1, 8)
    junk = rng.integers(0, 256, (3000, 8), dtype=np.uint8)
    rows = np.concatenate([good, junk])
    valid, fields = np.empty(len(rows), np.bool_), np.empty((len(rows), len(ENVELOPE_FIELDS)), np.int64)
    wire.envelope_decoder(ENVELOPE_FIELDS)(rows.ravel(), valid, fields)
    for i, r in enumerate(rows):
        assert bool(valid[i]) == wire.envelope_valid(bytes(r))
        assert tuple(fields[i]) == wire.unpacker(wire.ENVELOPE, ENVELOPE_FIELDS)(bytes(r))
        assert tuple(fields[i]) == tuple(wire.unpack_fast(wire.ENVELOPE, bytes(r))[k] for k in ENVELOPE_FIELDS)
    assert valid[:len(good)].all() and 0 < valid[len(good):].sum() < 40  # a random payload passes 1 time in 256


def test_row_struct_packs_as_pack_fast():
    st, fields = wire.row_struct(wire.estimate_name(0))
    rng = np.random.default_rng(2)
    for _ in range(500):
        raw = {"EstCounter": int(rng.integers(0, 1 << 16)), "EstStatus": int(rng.integers(0, 256)), "EstFaults": int(rng.integers(0, 256))}
        raw.update({k: int(rng.integers(-(1 << 31), 1 << 31)) for k in ("EstPosition0", "EstVelocity0", "EstPosition1", "EstVelocity1",
                                                                         "EstAcceleration0", "EstAcceleration1")})
        assert st.pack(*[raw[f] for f in fields]) == wire.pack_fast(wire.estimate_name(0), raw)
    with pytest.raises(ValueError):
        wire.row_struct(wire.ENVELOPE)  # 12-bit signals: not whole bytes


# --- the sequence check: a tick's frames in order at once, or one by one -----------------------

def _stream(rng, n):
    """(t_ns, counter, valid) of a stream with loss, duplicates, swaps, late and corrupt frames."""
    out, j = [], 0
    while len(out) < n:
        r = rng.random()
        if r < 0.05:
            j += int(rng.integers(1, 4))  # lost
        elif r < 0.08 and j > 2:
            out.append((j - 2, True))  # late or duplicate
        elif r < 0.11:
            out.append((int(rng.integers(0, 256)), False))  # corrupt
        elif r < 0.13:
            out.append((j + 1, True))
            out.append((j, True))  # a swap
            j += 2
            continue
        out.append((j, True))
        j += 1
    return [(T0 + f * PERIOD_NS, f & 0xFF, ok) for f, ok in out]


@pytest.mark.parametrize("seed", range(4))
def test_offer_in_order_then_offer_equals_offer_frame_by_frame(seed):
    rng = np.random.default_rng(seed)
    frames = _stream(rng, 3000)
    one = sequence.Sequence(PERIOD_NS, 8, 0)
    many = sequence.Sequence(PERIOD_NS, 8, 0)
    released_one, released_many = [], []
    for i, (t, c, ok) in enumerate(frames):
        released_one += [(r.frame, r.missing) for r in one.offer(t, c, ok, i)]
    i = 0
    while i < len(frames):
        chunk = frames[i:i + int(rng.integers(1, 12))]
        e = many.expected
        taken = many.offer_in_order(*zip(*chunk))
        intact = sum(1 for _, _, ok in chunk[:taken] if ok)
        released_many += [(e + k, 0) for k in range(intact)]
        for k, (t, c, ok) in enumerate(chunk[taken:]):
            released_many += [(r.frame, r.missing) for r in many.offer(t, c, ok, i + taken + k)]
        i += len(chunk)
    assert released_many == released_one
    assert many.summary() == one.summary() and many.expected == one.expected and many.ref == one.ref
    assert np.array_equal(many._mark_frame, one._mark_frame) and np.array_equal(many._mark, one._mark)


# --- the demodulator node: ticks, one frame at a time, the general path -----------------------

def _frames(scn, indices, t=None):
    n = max(indices) + 2
    s = offline.simulate(scn, 0, 2 * n)
    return [Frame(ENV, wire.envelope_payload(2 * j, s.code_s[2 * j:2 * j + 2], s.code_c[2 * j:2 * j + 2]), False,
                  T0 + j * PERIOD_NS if t is None else t) for j in indices]


def _estimates_by_slot(out_lists):
    est = {wire.frame_id(wire.estimate_name(k)) for k in range(8)}
    by = {}
    for out in out_lists:
        for fid, data, fd in out:
            if fid in est:
                by.setdefault(fid, []).append((data, fd))
    return by


def test_demodulator_ticks_equal_one_frame_at_a_time_and_the_general_path():
    """One stream (loss, duplicates, a swap, corrupt and short frames, a CONTROL in the middle,
    clipped codes from a 1.3x envelope) fed in ticks of 1..25 frames (the fast path), one frame
    per update, and in ticks through the general path (``batched=False``): the same ESTIMATE
    payloads per slot in the same order, the same stored samples and estimates, the same counts."""
    scn = _scn(duration_s=0.8, extra=["resolver.amplitude_v=3.9"])
    rng = np.random.default_rng(21)
    idx = [j for j in range(3000) if rng.random() > 0.03]
    idx[100:102] = idx[101], idx[100]
    frames = _frames(scn, idx)
    frames.insert(300, frames[299])  # a duplicate
    frames.insert(500, Frame(ENV, b"\x00" * 8, False, frames[499].t_ns))  # corrupt (CRC)
    frames.insert(700, Frame(ENV, b"\x01\x02\x03", False, frames[699].t_ns))  # short
    frames.insert(900, Frame(wire.frame_id(wire.CONTROL), wire.control_payload("NOP"), False, frames[899].t_ns))
    start = Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, 0)
    nodes = {"ticks": DemodulatorNode(scn, warm_up=False), "one": DemodulatorNode(scn, warm_up=False),
             "general": DemodulatorNode(scn, warm_up=False, batched=False)}
    outs = {k: [] for k in nodes}
    for k, node in nodes.items():
        node.update(T0, [start])
        i = 0
        while i < len(frames):
            step = 1 if k == "one" else int(rng.integers(1, 26))
            outs[k].append(node.update(T0 + i * PERIOD_NS, frames[i:i + step]))
            node.after_send(0, T0 + i * PERIOD_NS + 1000)
            i += step
    ref = _estimates_by_slot(outs["one"])
    assert len(ref) == 3 and all(len(v) > 2500 for v in ref.values())
    a_ref = nodes["one"].store.arrays()
    for k in ("ticks", "general"):
        assert _estimates_by_slot(outs[k]) == ref, k
        a = nodes[k].store.arrays()
        assert a.keys() == a_ref.keys() and all(np.array_equal(a[x], a_ref[x]) for x in a), k
        assert nodes[k].counts() == nodes["one"].counts() and nodes[k].processed == nodes["one"].processed, k
        assert nodes[k].fault_samples == nodes["one"].fault_samples and nodes[k].fault_onsets == nodes["one"].fault_onsets
    c = nodes["one"].counts()
    assert c["lost"] > 50 and c["duplicated"] == 1 and c["corrupt"] == 2 and c["reordered"] == 1
    assert sum(nodes["one"].fault_samples["type2"].values()) > 0  # the clipped envelope set detector flags


def test_demodulator_estimate_payloads_equal_estimate_payload():
    """Every ESTIMATE payload the node sends, against wire.estimate_payload of what it stored
    (its counter, the status it sent, the two samples' estimates, the EstFaults of their flags)."""
    scn = _scn(duration_s=0.6, extra=["resolver.amplitude_v=3.9"])  # clipped: EstFaults and ADC_CLIP set
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, [Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, 0)])
    frames = _frames(scn, list(range(scn.n_samples // 2)))
    out = []
    for i in range(0, len(frames), 3):
        out += dem.update(T0 + i * PERIOD_NS, frames[i:i + 3])
    a = dem.store.arrays()
    pos = {int(k): n for n, k in enumerate(a["sample_index"])}
    seen_faults = seen_clip = 0
    for k, name in enumerate(dem.slots):
        fid = wire.frame_id(wire.estimate_name(k))
        mine = [d for i, d, _ in out if i == fid]
        assert len(mine) == len(frames)
        for j, data in enumerate(mine):
            v = wire.unpack_fast(wire.estimate_name(0), data)
            n = pos[2 * j]
            fl = a[f"flags.{name}"][n:n + 2]
            ref = wire.estimate_payload(2 * j, v["EstStatus"], a[f"theta_rad.{name}"][n:n + 2], a[f"omega_rad_s.{name}"][n:n + 2],
                                        wire.est_faults(fl), a[f"alpha_rad_s2.{name}"][n:n + 2])
            assert data == ref, (name, j)
            seen_faults += v["EstFaults"] != 0
            seen_clip += bool(v["EstStatus"] & wire.EST_FLAGS["ADC_CLIP"])
    assert seen_faults > 0 and seen_clip > 0


def test_demodulator_without_a_store_sends_the_same_estimates():
    scn = _scn(duration_s=0.6)
    frames = _frames(scn, list(range(scn.n_samples // 2)))
    start = Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, 0)
    outs = []
    for keep in (True, False):
        dem = DemodulatorNode(scn, warm_up=False, keep=keep)
        dem.update(T0, [start])
        outs.append(_estimates_by_slot([dem.update(T0 + i * PERIOD_NS, frames[i:i + 4]) for i in range(0, len(frames), 4)]))
    assert outs[0] == outs[1]


def test_latency_is_taken_per_frame_and_kept_whole():
    scn = _scn(duration_s=0.6)
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, [Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, 0)])
    frames = _frames(scn, list(range(600)))
    for i in range(0, 600, 3):
        dem.update(T0, frames[i:i + 3])
        dem.after_send(0, frames[i + 2].t_ns + 50_000)
    lat = dem.latency.values
    assert lat.size == 600 and lat.tolist()[:6] == [450_000, 250_000, 50_000] * 2  # frames i, i+1, i+2: 2, 1, 0 periods before


# --- the simulator ------------------------------------------------------------------------------

def test_simulator_payloads_equal_envelope_payload_across_prefetched_blocks():
    """Five blocks of frames, the next block made ahead in after_send: every ENVELOPE payload is
    wire.envelope_payload of the offline samples, and the next block was ready when it was needed."""
    scn = _scn(duration_s=5 * BLOCK_SAMPLES / 10_000)
    sim = SimulatorNode(scn, truth_every=0)
    sent, t = [], T0
    made = []
    real = sim._make_block
    sim._make_block = lambda first: (made.append((first, sim.next_frame)), real(first))[1]
    while not sim.finished:
        sent += [d for i, d, _ in sim.update(t, []) if i == ENV]
        sim.after_send(t, 0)
        t += 1 * MS
    ref = offline.simulate(scn, 0, scn.n_samples)
    assert sent == [wire.envelope_payload(2 * j, ref.code_s[2 * j:2 * j + 2], ref.code_c[2 * j:2 * j + 2]) for j in range(len(sent))]
    assert len(sent) == scn.n_samples // 2
    # after the first, every block was made before its first frame was due
    assert [first for first, _ in made] == [k * BLOCK_SAMPLES for k in range(5)]
    assert all(2 * frame < first for first, frame in made[1:])


def test_simulator_blocks_are_whole_noise_chunks_from_a_multiple_of_one():
    # making a block costs ~0.5 ms whatever its size and makes the frames after it late, and the
    # noise is drawn a chunk at a time: so a block is one chunk, aligned to it, even for a frame
    # in the middle of one (the scenario has noise, so the chunking shows in the samples)
    from hil.core.resolver import NOISE_CHUNK

    scn = _scn(duration_s=1.0)
    assert scn.resolver.noise_std_v > 0
    sim = SimulatorNode(scn, truth_every=0)
    sim._start(T0)
    j = 3000  # samples 6000 and 6001: the second chunk
    b, i, rows = sim._samples(j)
    assert BLOCK_SAMPLES == NOISE_CHUNK
    assert b.sample_index[0] == NOISE_CHUNK and b.sample_index.size == NOISE_CHUNK and i == 2 * j - NOISE_CHUNK
    ref = offline.simulate(scn, 2 * j, 2)
    assert rows[4 * i:4 * i + 8] == wire.envelope_payload(2 * j, ref.code_s, ref.code_c)


def test_simulator_spins_only_when_asked_and_at_most_a_quarter_period():
    assert SimulatorNode(_scn(), truth_every=0).spin_ns == 0
    assert SimulatorNode(_scn(), truth_every=0, spin_us=20).spin_ns == 20_000
    fast = SimulatorNode(_scn(extra=["scenario.sample_rate_hz=40000"]), truth_every=0, spin_us=200)
    assert fast.spin_ns == 12_500  # a quarter of 50 us
    with pytest.raises(UsageError, match="spin_us"):
        SimulatorNode(_scn(), spin_us=float("nan"))


def test_simulator_status_pacing_figures_are_of_the_last_1024_frames():
    # the STATUS pages' pacing percentiles and maximum cover STATUS_RECENT_FRAMES frames (cheaper
    # to take in the time of the frame due next than the 8192 they covered): a stall before them
    # is out of the figures
    from hil.live.simulator import STATUS_RECENT_FRAMES

    sim = SimulatorNode(_scn(), truth_every=0)
    sim.pacing.add_many([10_000_000] * 1000 + [3_000] * STATUS_RECENT_FRAMES)
    v = sim.status_values()
    assert STATUS_RECENT_FRAMES == 1024
    assert v["StPacingErrMax"] == pytest.approx(3e-6) and v["StPacingErrP99"] == pytest.approx(3e-6)
    assert sim.report()["pacing_error"]["max_s"] == pytest.approx(0.01)  # the exit report: every frame


def test_simulator_counts_overruns():
    sim = SimulatorNode(_scn(), truth_every=0)
    sim.update(T0, [])
    sim.update(T0 + 1 * MS, [])  # frames due at 0.1 .. 0.9 ms, sent at 1 ms: late by 900 .. 100 us
    sim.after_send(T0 + 1 * MS, 0)
    assert sim.overruns == 4 and sim.faults & wire.FAULTS["PACING_OVERRUN"]  # more than a period (200 us) late: 900, 700, 500, 300
    assert sim.report()["pacing_error"]["overruns"] == 4


# --- the runner and the statistics --------------------------------------------------------------

def test_wait_until_sleeps_to_the_margin_then_spins_to_the_deadline():
    now = [1_000_000]
    slept = []

    def clock():
        now[0] += 1_000  # each look at the clock takes 1 us
        return now[0]

    def sleep(s):
        slept.append(s)
        now[0] += int(s * 1e9) + 30_000  # the sleep wakes 30 us late

    runner.wait_until(1_500_000, 100_000, clock, sleep)
    assert slept == [pytest.approx(399e-6)] and now[0] >= 1_500_000
    slept.clear()
    runner.wait_until(now[0] + 50_000, 100_000, clock, sleep)  # within the margin: spin only
    assert slept == []
    runner.wait_until(0, 100_000, clock, sleep)  # past: at once


def test_timer_slack_is_set_where_linux_allows():
    assert runner.timer_slack(50_000) in (True, False)
    if sys.platform.startswith("linux"):
        assert runner.timer_slack() is True


def test_durations_add_many_equals_add_one_by_one():
    a, b = Durations(capacity=4), Durations(capacity=4)
    values = np.random.default_rng(0).integers(0, 10**7, 1000)
    for v in values:
        a.add(int(v))
    for k in range(0, 1000, 37):
        b.add_many(values[k:k + 37])
    assert np.array_equal(a.values, b.values) and a.summary() == b.summary()


def test_the_status_percentiles_are_numpys_to_the_bit():
    # the nodes' STATUS pages take percentiles of their recent durations from one np.partition
    # (hil.live.stats.percentiles): the very floats np.percentile gives, at every size and rank
    from hil.live.stats import percentiles

    rng = np.random.default_rng(3)
    qs = (0, 0.1, 50, 99, 99.9, 100)
    for n in list(range(1, 12)) + [int(x) for x in rng.integers(12, 9000, 300)]:
        v = rng.integers(0, 10**7, n)
        assert percentiles(v, qs) == [float(x) for x in np.percentile(v, qs)], n
    v = np.array([5, 5, 5, 7], np.int64)  # ties
    assert percentiles(v, qs) == [float(x) for x in np.percentile(v, qs)]


def test_the_kernels_named_in_the_bank_layout_fit():
    assert kernels.BANK_FS + 9 == kernels.BANK_FLOATS


# --- a tick's frames sent in one call -------------------------------------------------------------

def _tick_frames(n):
    return [(0x100 + k % 3, bytes([k]) * (12 if k % 4 == 0 else 8), k % 4 == 0) for k in range(n)]


def test_send_many_sends_what_send_sends_one_by_one_and_counts_each_refusal(monkeypatch):
    """On one virtual channel: the frames of one send_many call arrive as the same frames sent one
    by one do, in order; a frame the backend refuses is counted and the frames after it still go."""
    import can

    from hil.bus import pair

    channel = f"hil-send-many-{os.getpid()}"
    with pair.open_bus(BusConfig("virtual", channel, fd=True)) as tx, pair.open_bus(BusConfig("virtual", channel, fd=True)) as rx:
        frames = _tick_frames(9)
        for f in frames:
            assert tx.send(*f)
        one_by_one = rx.drain(0.5, 100)
        assert tx.send_many(frames) == 9
        together = rx.drain(0.5, 100)
        assert [(f.frame_id, f.data, f.fd) for f in together] == [(f.frame_id, f.data, f.fd) for f in one_by_one] == frames
        real = tx._bus.send

        def refuse_0x101(msg, timeout=None):
            if msg.arbitration_id == 0x101:
                raise can.CanError("refused")
            return real(msg, timeout)

        monkeypatch.setattr(tx._bus, "send", refuse_0x101)
        assert tx.send_many(frames) == 6 and tx.send_errors == 3
        assert [(f.frame_id, f.data, f.fd) for f in rx.drain(0.5, 100)] == [f for f in frames if f[0] != 0x101]


def test_send_many_on_a_pair_puts_each_frame_on_its_channel_in_order():
    from hil.bus import pair

    main_ch, internal_ch = f"hil-many-main-{os.getpid()}", f"hil-many-int-{os.getpid()}"
    cfg = BusConfig("virtual", main_ch, fd=True, internal_channel=internal_ch)
    frames = _tick_frames(8)
    with pair.open_bus(cfg, internal_ids=[0x101]) as tx, pair.open_bus(BusConfig("virtual", main_ch, fd=True)) as main, \
            pair.open_bus(BusConfig("virtual", internal_ch, fd=True)) as internal:
        assert tx.send_many(frames) == 8
        assert [(f.frame_id, f.data, f.fd) for f in main.drain(0.5, 100)] == [f for f in frames if f[0] != 0x101]
        assert [(f.frame_id, f.data, f.fd) for f in internal.drain(0.5, 100)] == [f for f in frames if f[0] == 0x101]
        main_only = [f for f in frames if f[0] != 0x101]
        assert tx.send_many(main_only) == len(main_only)  # the common tick: all on the main channel, in one call
        assert [(f.frame_id, f.data, f.fd) for f in main.drain(0.5, 100)] == main_only
        assert internal.drain(0.05, 100) == []
        internal_only = [f for f in frames if f[0] == 0x101]
        assert tx.send_many(internal_only) == len(internal_only)  # a PC node's tick: its ESTIMATE frames
        assert [(f.frame_id, f.data, f.fd) for f in internal.drain(0.5, 100)] == internal_only
        assert main.drain(0.05, 100) == []
