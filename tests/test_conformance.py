"""The conformance suite against the stand-in board, and against deliberately broken boards.

The board runs in a thread on a python-can virtual bus (one process); the suite talks to it through
its own bus connection, which it closes and reopens for the recovery check. Each broken variant must
fail exactly the check that its fault breaks, with the reason naming that fault, while the checks
it does not touch still pass.
"""

import itertools
import threading

import numpy as np
import pytest

from hil import scenario
from hil.board import conformance
from hil.board.standin import BoardFaults, StandInBoard
from hil.bus import sockets
from hil.bus.config import BusConfig
from hil.bus.pycan import Bus

#: short measurements keep the suite ~4 s per run; rates are still fitted over thousands of frames
OPTIONS = conformance.ConformanceOptions(measure_s=0.8, interruption_s=0.3)
_channels = itertools.count()


def run_suite(faults=BoardFaults(), options=OPTIONS):
    config = BusConfig("virtual", f"conformance-{next(_channels)}", fd=True, source="test")
    stop = threading.Event()
    with StandInBoard(scenario.load("paper-case1"), faults=faults) as board, Bus(config) as board_bus:
        t = threading.Thread(target=board.run, args=(board_bus, stop), daemon=True)
        t.start()
        try:
            return conformance.run(lambda: Bus(config), options)
        finally:
            stop.set()
            t.join(timeout=10)
            assert not t.is_alive()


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
    (BoardFaults(skip_every=40), "counter", ["EnvCounter jumped by 4", "2 samples missing"],
     {"heartbeat", "dbc_decode", "sample_rate", "control_start", "control_stop", "control_configure"}),
    (BoardFaults(envelope_dlc=6), "dbc_decode", ["ENVELOPE frames with DLC 6, expected 8"],
     {"heartbeat", "counter", "sample_rate", "control_start", "control_stop", "control_configure", "recovery"}),
    (BoardFaults(ignore_stop=True), "control_stop", ["ENVELOPE frames arrived more than 0.1 s after STOP"],
     {"heartbeat", "dbc_decode", "counter", "sample_rate", "control_start"}),
], ids=["wrong-rate", "skipped-counters", "bad-dlc", "ignores-stop"])
def test_broken_board_fails_the_right_check_for_the_right_reason(faults, check, needles, untouched):
    report = run_suite(faults)
    c = report.checks[check]
    assert c.passed is False, f"{check} should fail for {faults}, but: {c.reason}"
    for needle in needles:
        assert needle in c.reason, c.reason
    assert untouched <= _passed(report), {n: report.checks[n].reason for n in untouched - _passed(report)}
    assert report.passed is False


def test_silent_bus_fails_with_reasons_and_does_not_hang():
    """No board at all: every check fails (nothing is assumed), each saying what it missed."""
    config = BusConfig("virtual", f"conformance-{next(_channels)}", fd=True, source="test")
    report = conformance.run(lambda: Bus(config), conformance.ConformanceOptions(measure_s=0.3, interruption_s=0.0, response_s=0.2))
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
    stop = threading.Event()
    with StandInBoard(scenario.load("paper-case1")) as board, Bus(config, filters=[0x010]) as board_bus:
        t = threading.Thread(target=board.run, args=(board_bus, stop), kwargs={"poll_s": 0.002}, daemon=True)
        t.start()
        try:
            report = conformance.run(lambda: Bus(config), options)
        finally:
            stop.set()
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
