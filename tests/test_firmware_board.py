"""The board firmware's behaviour (board.c on the host HAL) with a simulated clock: control
semantics from protocols/README.md, heartbeat timing, duration, TX overflow, the on-board loop,
and the stand-in board (a node: ``update(now_ns, frames)``) with its pacing and faults."""

import dataclasses

import numpy as np
import pytest

from hil import scenario
from hil.board.ffi import BoardFirmware
from hil.board.float32 import Float32Loop, coefficients
from hil.board.standin import WAKE_PERIOD_NS, BoardFaults, StandInBoard
from hil.bus.interface import Frame
from hil.core.resolver import sample
from hil.errors import HilError, UsageError
from hil.protocol import wire

CTL = wire.frame_id("CONTROL")
ENV = wire.frame_id("ENVELOPE")
HB = wire.frame_id("HEARTBEAT_BOARD")
ST = wire.frame_id("STATUS_BOARD")


@pytest.fixture
def fw():
    with BoardFirmware() as b:
        b.set_time_us(0)
        b.poll()
        b.sent()
        yield b


def control(fw, command, seq, target="BOARD", **kw):
    fw.receive(CTL, wire.control_payload(command, target, seq=seq, **kw))
    fw.poll()


def heartbeats(frames):
    return [wire.decode(i, d)[1] for i, d in frames if i == HB]


def last_heartbeat(fw, t_us):
    fw.set_time_us(t_us)
    fw.poll()
    hbs = heartbeats(fw.sent())
    assert hbs, "no heartbeat due"
    return hbs[-1]


def test_one_firmware_per_process(fw):
    with pytest.raises(HilError, match="one board per process"):
        BoardFirmware()


def test_heartbeat_every_100_ms_of_board_time(fw):
    got = []
    for t_ms in range(1, 1001):
        fw.set_time_us(t_ms * 1000)
        fw.poll()
        got += [(t_ms, hb) for hb in heartbeats(fw.sent())]
    assert [t for t, _ in got] == list(range(100, 1001, 100))
    assert [hb["HbCounter"] for _, hb in got] == list(range(1, 11))
    assert all(hb["HbState"] == wire.STATES["READY"] for _, hb in got)


def test_start_stop_configure_reset_semantics(fw):
    control(fw, "CONFIGURE", 10, sample_rate_hz=8000)
    assert not fw.sampling
    control(fw, "START", 11)
    assert fw.sampling and fw.sample_rate_hz == 8000
    control(fw, "START", 12)  # a START while RUNNING is ignored: its seq is not echoed
    control(fw, "CONFIGURE", 13, sample_rate_hz=2000)  # CONFIGURE while RUNNING: CONFIG_ERROR
    hb = last_heartbeat(fw, 100_000)
    assert hb["HbState"] == wire.STATES["RUNNING"] and hb["HbCtlSeq"] == 11
    assert hb["HbFaults"] == wire.FAULTS["CONFIG_ERROR"]
    control(fw, "STOP", 14, target="SIM")  # for another node: ignored
    assert fw.sampling
    control(fw, "STOP", 15, target="ALL")
    assert not fw.sampling
    hb = last_heartbeat(fw, 200_000)
    assert hb["HbState"] == wire.STATES["STOPPED"] and hb["HbCtlSeq"] == 15
    control(fw, "RESET", 16)
    hb = last_heartbeat(fw, 300_000)
    assert hb["HbState"] == wire.STATES["READY"] and hb["HbFaults"] == 0 and hb["HbCtlSeq"] == 16
    control(fw, "START", 17)  # the configuration survives RESET; a new run starts at sample 0
    assert fw.sample_rate_hz == 8000
    fw.run_samples([2048] * 4, [2048] * 4)
    counters = [wire.envelope_codes(d)[0] for i, d in fw.sent() if i == ENV]
    assert counters == [0, 1]  # EnvCounter: frame index mod 256


def test_duration_stops_the_run_after_exactly_that_many_samples(fw):
    control(fw, "CONFIGURE", 1, sample_rate_hz=10000, duration_s=0.1)
    control(fw, "START", 2)
    taken, _, _ = fw.run_samples(np.full(1500, 2048), np.full(1500, 2048))
    assert taken == 1000 and not fw.sampling
    assert sum(1 for i, _ in fw.sent() if i == ENV) == 500
    assert last_heartbeat(fw, 100_000)["HbState"] == wire.STATES["STOPPED"]


def test_unknown_and_malformed_frames_are_counted_not_obeyed(fw):
    fw.receive(CTL, wire.control_payload("START", "BOARD", seq=3)[:6])  # CONTROL with DLC 6
    fw.receive(0x555, b"\x00")
    fw.poll()
    assert not fw.sampling
    fw.set_time_us(100_000)
    fw.poll()
    pages = [wire.decode(i, d)[1] for i, d in fw.sent() if i == ST]
    rx = next(p for p in pages if p["StPage"] == wire.STATUS_PAGES["RX"])
    assert rx["StUnknownFrames"] == 2 and rx["StFramesReceived"] == 0


def test_tx_overflow_counts_lost_frames_and_sets_the_fault(fw):
    control(fw, "START", 1)
    fw.set_connected(False)  # nobody acknowledges: every send fails
    fw.run_samples(np.full(20, 2048), np.full(20, 2048))
    fw.set_connected(True)
    fw.set_time_us(100_000)
    fw.poll()
    frames = fw.sent()
    hb = heartbeats(frames)[-1]
    assert hb["HbFaults"] & wire.FAULTS["TX_OVERFLOW"]
    loss = next(wire.decode(i, d)[1] for i, d in frames if i == ST and d[0] == wire.STATUS_PAGES["LOSS"])
    assert loss["StFramesLost"] == 10
    fw.run_samples(np.full(2, 2048), np.full(2, 2048))  # the bus is back: the stream goes on
    assert [wire.envelope_codes(d)[0] for i, d in fw.sent() if i == ENV] == [10]  # frame 10: samples 20, 21


def test_the_sample_interrupt_only_queues_and_the_main_loop_sends(fw):
    """hal.h: only the main loop calls hal_can_send. With the main loop starved, the interrupt's
    frames wait in the ring (HIL_BOARD_RING_FRAMES = 64); the ones it has no room for are lost,
    counted and flagged by the main loop; the counter keeps counting samples through the gap."""
    ring = 64
    control(fw, "START", 1)
    taken, _, _ = fw.run_samples(np.full(2 * (ring + 10), 2048), np.full(2 * (ring + 10), 2048), main_loop=False)
    assert taken == 2 * (ring + 10)
    assert fw.sent() == []  # nothing went out from the interrupt
    fw.set_time_us(100_000)
    fw.poll()
    frames = fw.sent()
    assert [wire.envelope_codes(d)[0] for i, d in frames if i == ENV] == list(range(ring))
    assert frames[0][0] == ENV  # queued before the poll, so sent before its heartbeat
    assert heartbeats(frames)[-1]["HbFaults"] == wire.FAULTS["TX_OVERFLOW"]
    loss = next(wire.decode(i, d)[1] for i, d in frames if i == ST and d[0] == wire.STATUS_PAGES["LOSS"])
    tx = next(wire.decode(i, d)[1] for i, d in frames if i == ST and d[0] == wire.STATUS_PAGES["TX"])
    assert loss["StFramesLost"] == 10 and tx["StFramesSent"] == ring
    fw.run_samples(np.full(2, 2048), np.full(2, 2048))  # the main loop is back: the stream goes on
    assert [wire.envelope_codes(d)[0] for i, d in fw.sent() if i == ENV] == [ring + 10]
    control(fw, "RESET", 2)  # RESET forgets the drops with the other counters
    fw.set_time_us(200_000)
    fw.poll()
    frames = fw.sent()
    assert heartbeats(frames)[-1]["HbFaults"] == 0
    assert next(wire.decode(i, d)[1] for i, d in frames if i == ST and d[0] == wire.STATUS_PAGES["LOSS"])["StFramesLost"] == 0


def test_a_timed_run_is_ended_by_the_main_loop(fw):
    """The interrupt marks the run's last sample and ignores the ones after it; the main loop
    stops the timer and reports STOPPED (hal_sample_timer_stop is a main-loop call)."""
    control(fw, "CONFIGURE", 1, sample_rate_hz=1000, duration_s=0.1)  # 100 samples
    control(fw, "START", 2)
    taken, _, _ = fw.run_samples(np.full(150, 2048), np.full(150, 2048), main_loop=False)
    assert taken == 150 and fw.sampling  # the trigger still runs: nobody has stopped it yet
    fw.set_time_us(100_000)
    fw.poll()
    frames = fw.sent()
    assert not fw.sampling and heartbeats(frames)[-1]["HbState"] == wire.STATES["STOPPED"]
    assert [wire.envelope_codes(d)[0] for i, d in frames if i == ENV] == list(range(50))  # the run's 100 samples only


def test_on_board_loop_equals_the_standalone_float32_loop(fw):
    """The board runs the same C loop on its ADC codes: estimates identical to Float32Loop on the
    same volts (code - 2048) x 6/4096 V, which is exact in float32."""
    scn = scenario.load("paper-case2", ["resolver.adc.enabled=true"])
    cfg = scn.demodulators["type3"]
    fw.set_loop(coefficients(cfg, scn.sample_rate_hz))
    control(fw, "START", 1)
    s = sample(scn.resolver, scn.trajectory, 0, 4000, scn.sample_rate_hz)
    taken, th, om = fw.run_samples(s.code_s, s.code_c)
    ref = Float32Loop(cfg, scn.sample_rate_hz).process(s.y_s, s.y_c)
    assert taken == 4000
    assert np.array_equal(th.astype(float), ref.theta_rad) and np.array_equal(om.astype(float), ref.omega_rad_s)


# --- the stand-in board, with a simulated clock -------------------------------------------------

def _run_stand_in(board, seconds, step_ms=1, rate_hz=10000):
    out = board.update(0, [Frame(CTL, wire.control_payload("CONFIGURE", "BOARD", seq=1, sample_rate_hz=rate_hz)),
                           Frame(CTL, wire.control_payload("START", "BOARD", seq=2))])
    for k in range(1, int(seconds * 1000 / step_ms) + 1):
        out += board.update(k * step_ms * 1_000_000, [])
    return out


def test_stand_in_node_sends_the_firmwares_heartbeat_and_status_only():
    """HEARTBEAT_BOARD and STATUS_BOARD are board.c's, on the board's clock: the node adds none of
    its own (not at start, not at exit), and it wakes a period after each update."""
    t0 = 7_000_000_000  # the monotonic clock does not start at 0: the board's clock does
    with StandInBoard(scenario.load("paper-case1")) as board:
        assert board.next_wakeup_ns() == 0  # at once
        out = []
        for k in range(1001):
            out += board.update(t0 + k * 1_000_000, [])
        assert board.next_wakeup_ns() == t0 + 1_000_000_000 + WAKE_PERIOD_NS
        assert board.final_status(t0 + 1_000_000_000) == []
        report = board.report()
    assert {i for i, _, _ in out} == {HB, ST} and not any(fd for _, _, fd in out)
    hbs = heartbeats([(i, d) for i, d, _ in out])  # board.c beats at boot, then every 100 ms
    assert [hb["HbCounter"] for hb in hbs] == list(range(11))
    assert [hb["HbUptime"] for hb in hbs] == pytest.approx([0.1 * k for k in range(11)])
    assert report["runs"] == 0 and report["frames_out"] == len(out)


def test_stand_in_receives_only_what_reaches_an_ecan():
    """CAN FD, remote, error and extended-id frames never reach the classic eCAN."""
    start = wire.control_payload("START", "BOARD", seq=2)
    with StandInBoard(scenario.load("paper-case1")) as board:
        board.update(0, [Frame(CTL, start, fd=True), Frame(CTL, start, remote=True), Frame(CTL, start, error=True),
                         Frame(CTL, start, extended=True)])
        board.update(1_000_000, [])
        assert not board.fw.sampling and board.counters.frames_in == 0
        board.update(2_000_000, [Frame(CTL, start)])
        assert board.fw.sampling and board.counters.frames_in == 1


@pytest.mark.parametrize("kw, needle", [
    ({"demodulator": "nope"}, "demodulator: expected one of"),
    ({"demodulator": "atan"}, "demodulator atan: expected a type2 or order-3 type3 loop"),
    ({"demodulator": "type3", "estimate_slot": 99}, "estimate_slot: expected a slot 0.."),
    ({"estimate_slot": 1}, "estimate_slot: expected a demodulator as well"),
    ({"wake_period_ns": 0}, "wake_period_ns: expected a period > 0 ns"),
])
def test_stand_in_errors_name_its_parameters(kw, needle):
    with pytest.raises(UsageError, match=needle):
        StandInBoard(scenario.load("paper-case1"), **kw)


def test_stand_in_paces_samples_by_its_clock_and_streams_the_scenario():
    scn = scenario.load("paper-case1")
    with StandInBoard(scn) as board:
        frames = _run_stand_in(board, 0.5)
    env = [wire.envelope_codes(d) for i, d, fd in frames if i == ENV]
    # at t = 0.5 s samples 0 .. 5000 are due (sample 0 at t = 0); whole frames only: 0 .. 4999
    assert [c for c, _, _ in env] == [j % 256 for j in range(2500)]
    assert all(wire.envelope_valid(d) for i, d, fd in frames if i == ENV)
    adc = dataclasses.replace(scn.resolver, adc=dataclasses.replace(scn.resolver.adc, enabled=True))
    truth = sample(adc, scn.trajectory, 0, 5000, scn.sample_rate_hz)
    assert [s for _, s, _ in env] == [tuple(truth.code_s[k:k + 2]) for k in range(0, 5000, 2)]
    assert [c for _, _, c in env] == [tuple(truth.code_c[k:k + 2]) for k in range(0, 5000, 2)]


def test_stand_in_faults_act_on_the_stream():
    scn = scenario.load("paper-case1")
    with StandInBoard(scn, faults=BoardFaults(rate_factor=0.5, skip_every=10, envelope_dlc=5)) as board:
        frames = _run_stand_in(board, 0.2)
    env = [d for i, d, fd in frames if i == ENV]
    assert all(len(d) == 5 for d in env)
    counters = [d[1] for d in env]  # EnvCounter, byte 1: still there in the first 5 bytes
    # the timer at 5 kHz instead of 10: 1000 samples by t = 0.2 s, 500 frames, every 10th dropped
    assert counters == [j % 256 for j in range(500) if (j + 1) % 10 != 0]
    assert not any(wire.envelope_valid(d) for d in env)  # a 5-byte ENVELOPE is never intact


def test_stand_in_publishes_on_board_estimates():
    scn = scenario.load("paper-case1")
    with StandInBoard(scn, demodulator="type3", estimate_slot=3) as board:
        frames = _run_stand_in(board, 0.3)
    est = [wire.decode(i, d)[1] for i, d, fd in frames if i == wire.frame_id("ESTIMATE_3") and fd]
    env = [i for i, d, fd in frames if i == ENV]
    assert len(est) == len(env) > 1000
    assert est[0]["EstStatus"] == wire.EST_FLAGS["VALID"] | wire.EST_FLAGS["REINIT"]
    assert est[-1]["EstStatus"] == wire.EST_FLAGS["VALID"]
    # in lock at 2 pi rad/s after 0.3 s (the loop settles within 0.1 s)
    assert est[-1]["EstVelocity1"] == pytest.approx(2 * np.pi, abs=0.2)


def test_stand_in_sends_estimates_only_on_the_internal_bus():
    """The board node on the runner, on the machine's clock, as `hil board` runs it."""
    from hil.bus import config, pair, pycan
    from hil.live.runner import run_node

    cfg = config.BusConfig("virtual", "board-main", fd=True, internal_channel="board-internal", source="test")
    with StandInBoard(scenario.load("paper-case1"), demodulator="type2", estimate_slot=0) as board, \
            pair.open_bus(cfg, filters=[CTL], internal_ids=wire.bench_internal_ids()) as bus, \
            pycan.Bus(config.BusConfig("virtual", "board-main", fd=True)) as main, \
            pycan.Bus(config.BusConfig("virtual", "board-internal", fd=True)) as internal:
        board.autostart()
        report = run_node(board, bus, stop_after_s=0.3)
        on_main = main.drain(0.2, max_frames=100_000)
        on_internal = internal.drain(0.2, max_frames=100_000)
    est = wire.frame_id("ESTIMATE_0")
    assert any(f.frame_id == ENV for f in on_main) and not any(f.fd or f.frame_id == est for f in on_main)
    assert on_internal and all(f.frame_id == est and f.fd for f in on_internal)
    # the firmware's heartbeat alone (at 0, 0.1, 0.2 s, ... of board time), nothing at exit
    beats = [wire.decode(f.frame_id, f.data)[1]["HbCounter"] for f in on_main if f.frame_id == HB]
    assert 1 <= len(beats) <= 4 and beats == list(range(len(beats)))
    assert report["runs"] == 1 and report["send_errors"] == 0 and report["estimates_out"] == len(on_internal)
