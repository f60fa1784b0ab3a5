"""The board's own loop on classic CAN: ESTIMATE_BOARD, packed by the generated code in board.c,
decoded by cantools, equal to the float32 loop's output for the sample it names, one per
BOARD_ESTIMATE_EVERY ENVELOPE frames; the firmware's constant is the one the bus-load table uses;
the conformance suite passes a board that sends it."""

import re
from pathlib import Path

import numpy as np
import pytest

from hil import scenario
from hil.board.standin import StandInBoard
from hil.core.resolver import sample
from hil.protocol import wire

ROOT = Path(__file__).resolve().parent.parent
MS = 1_000_000
EB = wire.frame_id("ESTIMATE_BOARD")


def test_the_firmware_decimates_as_the_load_table_says():
    board_h = (ROOT / "firmware_stub" / "include" / "board.h").read_text()
    assert int(re.search(r"#define HIL_BOARD_ESTIMATE_EVERY (\d+)u", board_h).group(1)) == wire.BOARD_ESTIMATE_EVERY


@pytest.fixture(scope="module")
def run():
    """0.5 s of the stand-in board at 10 kHz with its type III loop on, on made-up time."""
    scn = scenario.load("real-motor")
    frames = []
    with StandInBoard(scn, demodulator="type3") as board:
        board.autostart()
        for k in range(1, 501):
            frames += board.update(k * MS, [])
        resolver = board.resolver
    return scn, resolver, frames


def test_board_estimates_are_classic_decodable_and_equal_the_float32_loop(run):
    scn, resolver, frames = run
    env = [d for fid, d, fd in frames if fid == wire.frame_id(wire.ENVELOPE)]
    est = [(d, fd) for fid, d, fd in frames if fid == EB]
    assert len(env) >= 2000 and not any(fd for _d, fd in est)
    assert len(est) == -(-len(env) // wire.BOARD_ESTIMATE_EVERY)  # frames 0, 50, 100, ... each carry one
    decoded = [wire.decode(EB, d)[1] for d, _fd in est]  # cantools
    counters = np.array([int(v["EbCounter"]) for v in decoded])
    assert np.array_equal(counters, 1 + 2 * wire.BOARD_ESTIMATE_EVERY * np.arange(len(est)))
    # the same samples through the same float32 C loop, with the board's own coefficients
    from hil.board.float32 import Float32Loop

    n = 2 * len(env)
    s = sample(resolver, scn.trajectory, 0, n, scn.sample_rate_hz)
    ref = Float32Loop(scn.demodulators["type3"], scn.sample_rate_hz).process(s.y_s, s.y_c)
    theta = np.array([v["EbPosition"] for v in decoded])
    omega = np.array([v["EbVelocity"] for v in decoded])
    # quantisation by the DBC (LSB 2 pi / 2^24 and 1/32 rad/s), rounded in float32 on the board:
    # the product theta * 2^24 / (2 pi) reaches 2^23, where a float32 step is 1, so one LSB in all
    eb = wire.message("ESTIMATE_BOARD")
    lsb_pos, lsb_vel = eb.get_signal_by_name("EbPosition").scale, eb.get_signal_by_name("EbVelocity").scale
    d_pos = np.abs(np.angle(np.exp(1j * (theta - ref.theta_rad[counters]))))
    assert d_pos.max() <= 1.0 * lsb_pos + 1e-12
    assert np.abs(omega - ref.omega_rad_s[counters]).max() <= 1.0 * lsb_vel + 1e-9
    assert all(int(v["EbFlags"]) & 1 for v in decoded)  # VALID: the loop has seen the run's first sample


def test_the_board_s_supervisor_flags_a_signal_loss_in_its_estimates():
    # the stand-in's resolver loses its signal for 50 ms from 0.2 s (the scenario's [faults]): the
    # board's own supervisor (float32 C, the scenario's [detection]) raises LOS, and ESTIMATE_BOARD
    # carries it (EbFlags bit1, ORed since the previous estimate, so none of the 50 ms is missed)
    base = scenario.load("real-motor")
    data = {**base.data, "faults": {"events": [{"kind": "signal_loss", "start_s": 0.2, "duration_s": 0.05, "level": 0.0}]}}
    scn = scenario.from_dict(data, None, "")
    frames = []
    with StandInBoard(scn, demodulator="type3") as board:
        board.autostart()
        for k in range(1, 401):
            frames += board.update(k * MS, [])
    est = [wire.decode(EB, d)[1] for fid, d, _fd in frames if fid == EB]
    los = [int(v["EbCounter"]) for v in est if int(v["EbFlags"]) & 0x2]
    # estimates every 100 samples: the ones following samples 2000..2499 (and the next, whose span
    # holds the last of the loss) say LOS; none before the loss does
    assert los and min(los) == 2001 and 2401 <= max(los) <= 2601, los
    assert not any(int(v["EbFlags"]) & 0x2 for v in est if int(v["EbCounter"]) < 2000)
