"""The conformance suite against the stand-in board, and against deliberately broken boards.

The board and the suite run in one thread on made-up time (:class:`SimulatedBench`): whenever the
suite waits, the board node is stepped as the runner would step it, so every run is the same run,
whatever the machine's load. The suite talks to the board through its own bus connection, which it
closes and reopens for the recovery check. Each broken variant must fail exactly the check that its
fault breaks, with the reason naming that fault, while the checks it does not touch still pass.
On the machine's clock the suite runs against a silent python-can virtual bus here, against the
board over SocketCAN in the vcan VM, and against the board process in tests/test_firmware_cli.py.
"""

import itertools
import math
import threading

import numpy as np
import pytest

from hil import scenario
from hil.board import conformance
from hil.board.standin import BoardFaults, StandInBoard
from hil.bus import sockets
from hil.bus.config import BusConfig
from hil.bus.interface import Frame
from hil.bus.pycan import Bus
from hil.live.control import MAX_FRAMES_PER_WAIT, RealClock
from hil.live.runner import run_node
from hil.protocol import wire

#: short measurements keep the suite ~4 s of simulated time per run; rates are still fitted over
#: thousands of frames
OPTIONS = conformance.ConformanceOptions(measure_s=0.8, interruption_s=0.3)
_channels = itertools.count()


class SimulatedBench:
    """A node and the suite in one thread on made-up time: the suite's clock, and its buses.

    The node is stepped as :func:`hil.live.runner.run_node` steps it: at its ``next_wakeup_ns()``,
    and at once when a frame is queued for it, with the monotonic time. What it sends reaches every
    open suite bus stamped (``Frame.t_ns``) with the wall time it was sent; a closed bus hears
    nothing. Monotonic and wall time start far apart, so a suite mixing them up would fail."""

    MONOTONIC0_NS = 5_000_000_000
    WALL0_NS = 1_700_000_000_000_000_000

    def __init__(self, node=None):
        self.node = node
        self.t_ns = 0  # since the start
        self.to_node: list[Frame] = []
        self.buses: list[SimulatedBus] = []

    def open_bus(self):
        bus = SimulatedBus(self)
        self.buses.append(bus)
        return bus

    # --- the suite's Clock ------------------------------------------------------------------
    def monotonic_ns(self) -> int:
        return self.MONOTONIC0_NS + self.t_ns

    def wall_ns(self) -> int:
        return self.WALL0_NS + self.t_ns

    def wait(self, bus, timeout_s: float) -> list:
        if not bus.queue:
            self._run(self.t_ns + math.ceil(timeout_s * 1e9), until=lambda: bool(bus.queue))
        got = bus.queue[:MAX_FRAMES_PER_WAIT]
        del bus.queue[:len(got)]
        return got

    def sleep(self, seconds: float) -> None:
        self._run(self.t_ns + math.ceil(seconds * 1e9))

    # --- the node's side --------------------------------------------------------------------
    def _run(self, end_ns: int, until=lambda: False) -> None:
        """Step the node at its wake-ups up to ``end_ns``; return early once ``until()``."""
        while self.node is not None:
            wake = self.t_ns if self.to_node else max(self.t_ns, self.node.next_wakeup_ns() - self.MONOTONIC0_NS)
            if wake > end_ns:
                break
            self.t_ns = wake
            frames, self.to_node = self.to_node, []
            for fid, data, fd in self.node.update(self.monotonic_ns(), frames):
                for bus in self.buses:
                    bus.queue.append(Frame(fid, data, fd, t_ns=self.wall_ns()))
            self.node.after_send(self.monotonic_ns(), self.wall_ns())
            if until():
                return
        self.t_ns = end_ns


class SimulatedBus:
    """The suite's connection to a :class:`SimulatedBench` (what the suite uses of a bus)."""

    def __init__(self, bench: SimulatedBench):
        self.bench = bench
        self.queue: list[Frame] = []

    def send(self, frame_id: int, data: bytes, fd: bool = False) -> bool:
        self.bench.to_node.append(Frame(frame_id, bytes(data), fd, t_ns=self.bench.wall_ns()))
        return True

    def close(self) -> None:
        if self in self.bench.buses:
            self.bench.buses.remove(self)


def run_suite(faults=BoardFaults(), options=OPTIONS, demodulator=None):
    with StandInBoard(scenario.load("paper-case1"), demodulator, faults=faults) as board:
        bench = SimulatedBench(board)
        return conformance.run(bench.open_bus, bench, options)


def test_a_board_running_its_own_loop_passes_with_its_classic_estimates_checked():
    report = run_suite(demodulator="type3")
    failed = {n: c.reason for n, c in report.checks.items() if not c.passed}
    assert failed == {}
    reason = report.checks["board_estimate"].reason
    assert "ESTIMATE_BOARD frames for" in reason and f"one per {wire.BOARD_ESTIMATE_EVERY}" in reason
    # without a loop the check has nothing to look at, and says so
    assert "no on-board loop" in run_suite().checks["board_estimate"].reason


def _passed(report):
    return {name for name, c in report.checks.items() if c.passed}


def test_stand_in_board_passes_every_check():
    report = run_suite()
    failed = {n: c.reason for n, c in report.checks.items() if not c.passed}
    assert failed == {}
    assert set(report.checks) == set(conformance.CHECKS)
    d = report.as_dict()
    assert d["passed"] is True and len(d["checks"]) == len(conformance.CHECKS)
    # the measured rates are what was configured (the suite's numbers, not just its verdict)
    sr = report.checks["sample_rate"].details["first_run_measured_hz"]
    cf = report.checks["control_configure"].details["second_run_measured_hz"]
    assert abs(sr / 10_000 - 1) < 0.02 and abs(cf / 5_000 - 1) < 0.02
    assert report.checks["control_configure"].details["reported_sample_rate_hz"] == 5000


@pytest.mark.parametrize("faults, check, needles, untouched", [
    (BoardFaults(rate_factor=0.9), "sample_rate", ["against a configured 10000 Hz", "-10."],
     {"heartbeat", "dbc_decode", "counter", "control_start", "control_stop", "recovery"}),
    (BoardFaults(skip_every=40), "counter", ["EnvCounter jumped by 2", "2 samples missing"],
     {"heartbeat", "dbc_decode", "sample_rate", "control_start", "control_stop", "control_configure"}),
    (BoardFaults(envelope_dlc=6), "dbc_decode", ["ENVELOPE frames with DLC 6, expected 8"],
     {"heartbeat", "counter", "sample_rate", "control_start", "control_stop", "control_configure", "recovery"}),
    (BoardFaults(ignore_stop=True), "control_stop", ["ENVELOPE frames arrived more than 0.1 s after STOP"],
     {"heartbeat", "dbc_decode", "counter", "sample_rate", "control_start"}),
    (BoardFaults(bad_crc=True), "dbc_decode", ["ENVELOPE frames with a wrong E2E CRC"],
     {"heartbeat", "counter", "sample_rate", "control_start", "control_stop", "control_configure", "recovery"}),
], ids=["wrong-rate", "skipped-counters", "bad-dlc", "ignores-stop", "bad-crc"])
def test_broken_board_fails_the_right_check_for_the_right_reason(faults, check, needles, untouched):
    report = run_suite(faults)
    c = report.checks[check]
    assert c.passed is False, f"{check} should fail for {faults}, but: {c.reason}"
    for needle in needles:
        assert needle in c.reason, c.reason
    assert untouched <= _passed(report), {n: report.checks[n].reason for n in untouched - _passed(report)}
    assert report.passed is False


def test_simulated_runs_are_the_same_run():
    """On made-up time the suite and the board meet the same way every time: the same report,
    figures and all."""
    assert run_suite().as_dict() == run_suite().as_dict()


def test_silent_bus_fails_with_reasons_and_does_not_hang():
    """No board at all, on a python-can virtual bus and the machine's clock: every check fails
    (nothing is assumed), each saying what it missed."""
    config = BusConfig("virtual", f"conformance-{next(_channels)}", fd=True, source="test")
    report = conformance.run(lambda: Bus(config), RealClock(),
                             conformance.ConformanceOptions(measure_s=0.3, interruption_s=0.0, response_s=0.2))
    assert not any(c.passed for c in report.checks.values())
    assert "HEARTBEAT_BOARD" in report.checks["heartbeat"].reason
    assert "READY after RESET" in report.checks["control_start"].reason
    assert "expected a stream of ENVELOPE frames, but got 0" in report.checks["counter"].reason
    assert "but got none" in report.checks["dbc_decode"].reason


@pytest.mark.vcan
@pytest.mark.skipif(not sockets.socketcan_available("vcan0")[0], reason="no SocketCAN vcan0 here: tests/test_vcan_vm.py runs this inside the VM")
def test_stand_in_board_obeys_the_protocol_on_socketcan_vcan():
    """The same suite over SocketCAN (vcan0), run inside the emulated VM at 1 kHz (~500 frames/s).

    The VM runs Python 15-20x slower than this machine, and the board and the suite share one
    interpreter there, so real-time behaviour (heartbeat period, sample rate, sampling through the
    interruption) is not measurable in it: those checks are asserted on the host buses above. Here
    the protocol checks must pass: frames decode, the counter has no gaps, START, STOP and
    CONFIGURE are obeyed over a real SocketCAN socket."""
    config = BusConfig("socketcan", "vcan0", fd=False, source="test")
    options = conformance.ConformanceOptions(sample_rate_hz=1000.0, rate_tolerance=0.05, measure_s=1.0, interruption_s=0.3,
                                             response_s=1.0, stop_grace_s=0.3)
    # the board node on the runner in a thread, stepped every 2 ms (the VM's Python is slow)
    with StandInBoard(scenario.load("paper-case1"), wake_period_ns=2_000_000) as board, Bus(config, filters=[0x010]) as board_bus:
        t = threading.Thread(target=run_node, args=(board, board_bus), daemon=True)
        t.start()
        try:
            report = conformance.run(lambda: Bus(config), RealClock(), options)
        finally:
            board.finished = True  # the runner ends its loop at the next wake-up
            t.join(timeout=30)
    protocol = ("dbc_decode", "control_start", "counter", "control_stop")
    failed = {n: report.checks[n].reason for n in protocol if not report.checks[n].passed}
    assert failed == {}
    # CONFIGURE took effect: the board reports the new rate (its measured rate is the VM's business)
    assert report.checks["control_configure"].details["reported_sample_rate_hz"] == 500


def test_decode_check_names_an_undecodable_frame_and_other_checks_survive_it():
    """A STATUS page with a multiplexer value the DBC does not define does not decode: dbc_decode
    says so, and nothing else trips over it."""
    from hil.bus.interface import Frame

    good = Frame(0x702, bytes(8), t_ns=1)
    bad = Frame(0x722, bytes([7]) + bytes(7), t_ns=2)  # StPage 7: no such page
    check = conformance.Check("dbc_decode")
    conformance._check_decode(check, [good, bad])
    assert check.passed is False and "STATUS_BOARD frame does not decode" in check.reason
    assert conformance._decode(bad.frame_id, bad.data) is None


def test_rate_fit_follows_the_schedule_not_a_catch_up_burst():
    """A 10 kHz source (2 samples per frame, 1 s of window) that was stalled when the window opened
    (everything due in the first 100 ms leaves at once at 0.1 s) and stalls again for 50 ms near
    the end, plus up to 0.5 ms of random lateness: measured at the schedule's rate to 0.1 %, where
    a least-squares line through the same points is ~2 % off (which made the live test flaky on a
    loaded machine)."""
    rng = np.random.default_rng(3)
    k = np.arange(0, 10_000, 2)
    t_s = k / 10_000 + rng.uniform(0, 5e-4, k.size)
    t_s[t_s < 0.1] = 0.1
    t_s[(t_s >= 0.85) & (t_s < 0.9)] = 0.9
    t_ns = (t_s * 1e9).astype(np.int64)
    assert abs(conformance.fit_rate_hz(t_ns, k) / 10_000 - 1) < 1e-3
    lsq = float(np.polyfit((t_ns - t_ns[0]) / 1e9, k, 1)[0])
    assert abs(lsq / 10_000 - 1) > 0.01  # the plain fit is the one that would be fooled
    # a source at the wrong rate is measured at its rate
    assert abs(conformance.fit_rate_hz((k / 9_000 * 1e9).astype(np.int64), k) / 9_000 - 1) < 1e-6
