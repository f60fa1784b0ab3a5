"""ENVELOPE's end-to-end protection (docs/wire-integrity.md): the CRC is the same wherever it is
computed, and stray payloads on the ENVELOPE id never reach a loop.

Issue 12: 100 random payloads on 0x100 made the demodulator count 556 943 frames lost, drop 644
genuine ones as out of order and pull type III 3.1 rad off. Here random payloads (random bytes,
random DLC 0..8, fixed seeds) are injected among a genuine stream, with made-up time (exact) and
on a live in-process virtual bus (the machine's clock): the demodulator demodulates exactly the
genuine samples, all of them, and its estimates are the offline run's, bit for bit.

What could still get through, and why the seeds are not picked: a random 8-byte payload passes
the CRC-8 with probability 1/256 (a random DLC is 8 one time in 9); one that passes is demodulated
only when its counter is the one the stream expects, or the successor of the frame after it (a
swap), 1/256 each (hil.protocol.sequence): 2/65536 per random 8-byte frame, 2/(9 x 65536) per
frame of random DLC. For the 2000 frames of the made-up-time test that is 3.4 % that any one is
demodulated, for the 1000 of the live test 0.3 %. The tests count the frames that passed the CRC
and assert that count (it is what the seed gives: near the expected 4.3 and 0.43, the CRC-passing
frames really were there and were held and discarded, not luckily absent)."""

import numpy as np
import pytest

from hil import offline, scenario
from hil.board.ffi import BoardFirmware
from hil.bus import pair
from hil.bus.interface import Frame
from hil.live.demodulator import DemodulatorNode
from hil.live.node import Out
from hil.live.runner import run_together
from hil.live.simulator import SimulatorNode
from hil.protocol import e2e, wire

ENV = wire.frame_id(wire.ENVELOPE)
MS = 1_000_000
T0 = 10 * 1_000_000_000


def test_the_crc_is_the_same_in_numpy_cantools_and_the_board_s_c():
    rng = np.random.default_rng(12)
    p = rng.integers(0, 256, (10_000, 8), dtype=np.uint8)
    p[:256, 1:] = 0
    p[:256, 7] = np.arange(256)  # every value of the last byte, the others zero
    p[256:512] = 0xFF
    numpy_crc = e2e.crc_rows(p, wire.envelope_data_id())
    cantools_crc = np.array([wire.envelope_crc(bytes(r)) for r in p])
    assert np.array_equal(numpy_crc, cantools_crc)
    for c28x in (False, True):  # the normal build and the C28x data model (bytes in 16-bit words)
        with BoardFirmware(c28x_model=c28x) as fw:
            c_crc = np.array([fw.envelope_crc(bytes(r)) for r in p])
        assert np.array_equal(c_crc, cantools_crc), f"c28x_model={c28x}"
    # the table is CRC-8/AUTOSAR (CRC-8H2F): its standard check value over "123456789" is 0xDF
    crc = e2e.INIT
    for b in b"123456789":
        crc = int(e2e.table()[crc ^ b])
    assert crc ^ e2e.XOR_OUT == 0xDF


def test_the_crc_catches_every_single_and_double_bit_error():
    """CRC-8H2F has Hamming distance 4 at 8-byte payloads: every 1-, 2- and 3-bit error is caught;
    here every 1- and 2-bit flip of bytes 0..7 of a few frames."""
    base = [wire.envelope_payload(2 * j, (j % 4096, 4095 - j % 4096), (2048, 17 * j % 4096)) for j in (0, 1, 300)]
    for d in base:
        assert wire.envelope_valid(d)
        v = int.from_bytes(d, "little")
        for i in range(64):
            for k in range(i, 64):
                bad = (v ^ (1 << i) ^ (1 << k if k != i else 0)).to_bytes(8, "little")
                assert not wire.envelope_valid(bad), (d.hex(), i, k)


def _garbage(seed: int, n: int, dlc=None) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k = int(rng.integers(0, 9)) if dlc is None else dlc
        out.append(rng.integers(0, 256, k, dtype=np.uint8).tobytes())
    return out


def _passing(payloads) -> int:
    return sum(1 for d in payloads if wire.envelope_valid(d))


def _assert_only_genuine(scn, dem, n_garbage: int, n_pass: int):
    ref = offline.run(scn)
    got = dem.store.arrays()
    # the demodulated samples are exactly the genuine ones, every one of them, in order
    assert np.array_equal(got["sample_index"], ref.samples.sample_index)
    assert np.array_equal(got["code_s"], ref.samples.code_s) and np.array_equal(got["code_c"], ref.samples.code_c)
    for name in scn.demodulators:  # so the loops are the offline loops, bit for bit
        assert np.array_equal(got[f"theta_rad.{name}"], ref.estimates[name].theta_rad), name
        assert np.array_equal(got[f"omega_rad_s.{name}"], ref.estimates[name].omega_rad_s), name
    c = dem.counts()
    n_frames = scn.n_samples // 2
    assert c["processed"] == n_frames and c["lost"] == 0 and c["reordered"] == 0
    assert c["received"] == n_frames + n_garbage
    assert c["corrupt"] == n_garbage - n_pass  # every frame failing the DLC or the CRC, and only those
    # each CRC-passing stray ended as unconfirmed (a jump ahead nothing confirmed) or as a frame behind
    assert c["unconfirmed"] + c["duplicated"] + c["out_of_order"] == n_pass


def test_random_payloads_on_the_envelope_id_never_reach_a_loop():
    scn = scenario.load("bench-default", ["scenario.duration_s=0.6"])
    garbage = _garbage(1, 1000) + _garbage(2, 1000, dlc=8)
    n_pass = _passing(garbage)
    # what these seeds give: 7 of the 1000 + 1000 (expected 1000/9/256 + 1000/256 = 4.3, sd 2.1)
    assert n_pass == 7
    rng = np.random.default_rng(3)
    steps = scn.n_samples // 2 // 5  # 1 ms steps, 5 frames each
    at_step = rng.integers(20, steps, len(garbage))  # after the stream has begun
    sim = SimulatorNode(scn, truth_every=0)
    dem = DemodulatorNode(scn, warm_up=False)
    t, step = T0, 0
    while not sim.finished:
        bus = [Frame(i, d, fd, t) for i, d, fd in sim.update(t, [])]
        sim.after_send(t, t)
        for g in np.flatnonzero(at_step == step):  # a stray frame at a random place among the genuine ones
            bus.insert(int(rng.integers(0, len(bus) + 1)), Frame(ENV, garbage[g], False, t))
        dem.update(t, bus)
        t += MS
        step += 1
    _assert_only_genuine(scn, dem, len(garbage), n_pass)


class _Stray:
    """A node that puts the given payloads on the ENVELOPE id, one every ``period_ns``, from ``start_ns`` on."""

    node = "BENCH"
    paced = True
    drain_on_stop = False
    quiet = False
    next_status_ns = None
    rx_dropped = None

    def __init__(self, payloads, start_ns, period_ns):
        self.payloads = list(payloads)
        self.next_ns = start_ns
        self.period_ns = period_ns
        self.finished = False
        self.sent = 0

    def update(self, now_ns, frames):
        out = []
        while self.payloads and now_ns >= self.next_ns:
            out.append(Out(ENV, self.payloads.pop(0), False))
            self.next_ns += self.period_ns
        self.sent += len(out)
        return out

    def after_send(self, now_ns, wall_ns):
        pass

    def next_wakeup_ns(self):
        return self.next_ns if self.payloads else 1 << 62

    def final_status(self, now_ns):
        return []

    def report(self):
        return {"sent": self.sent}


def test_random_payloads_in_a_live_run_on_a_virtual_bus_never_reach_a_loop():
    """The same on the machine's clock: simulator, demodulator and a node sending the strays, round
    robin in this process on a python-can virtual bus, as `hil bench` runs in-process."""
    import os
    import time

    scn = scenario.load("bench-default", ["scenario.duration_s=1.0"])
    garbage = _garbage(4, 1000)
    n_pass = _passing(garbage)
    assert n_pass == 1  # what this seed gives (expected 1000/9/256 = 0.43)
    factory = pair.VirtualBusFactory(f"hil-integrity-{os.getpid()}", fd=True)
    sim = SimulatorNode(scn, truth_every=10)
    dem = DemodulatorNode(scn)
    # the strays start 50 ms in and end by 0.8 s: 1000 over 750 ms, one every 0.75 ms
    stray = _Stray(garbage, time.monotonic_ns() + 50 * MS, 750_000)
    try:
        run_together([(sim, factory()), (dem, factory()), (stray, factory())])
    finally:
        factory.close_all()
    if stray.sent != len(garbage):
        pytest.fail(f"the stray node sent {stray.sent} of {len(garbage)} frames before the run ended (machine too slow?)")
    _assert_only_genuine(scn, dem, len(garbage), n_pass)


def test_a_forged_next_frame_with_a_bad_crc_does_not_win_over_the_genuine_one():
    """Before every 10th genuine frame, a forgery carrying the very counter the demodulator expects
    (other ADC codes, the CRC not matching): it is corrupt, the genuine frame after it is taken."""
    scn = scenario.load("bench-default", ["scenario.duration_s=0.3", "metrics.start_s=0.1"])
    s = offline.simulate(scn)
    dem = DemodulatorNode(scn, warm_up=False)
    frames, forged = [], 0
    for j in range(scn.n_samples // 2):
        t = T0 + j * 200_000
        genuine = wire.envelope_payload(2 * j, s.code_s[2 * j:2 * j + 2], s.code_c[2 * j:2 * j + 2])
        if j % 10 == 5:
            fake = bytearray(wire.envelope_payload(2 * j, (0, 4095), (4095, 0)))  # the counter right, the codes railed
            fake[0] ^= 0x5A  # a CRC that does not match (a forger without the Data ID, or a damaged frame)
            frames.append(Frame(ENV, bytes(fake), False, t))
            forged += 1
        frames.append(Frame(ENV, genuine, False, t))
    for k in range(0, len(frames), 7):
        dem.update(frames[k].t_ns, frames[k:k + 7])
    _assert_only_genuine(scn, dem, forged, 0)
    assert dem.corrupt == forged == 150
