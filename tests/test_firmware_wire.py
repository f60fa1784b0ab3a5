"""The board's generated pack/unpack C against the DBC and against cantools (through hil.protocol.wire)."""

import numpy as np
import pytest

from hil.board import firmware
from hil.board.ffi import BoardFirmware
from hil.protocol import wire

BOARD = wire.NODE_IDS["BOARD"]


def test_checked_in_generated_code_is_up_to_date_with_the_dbc():
    stale = firmware.stale_files()
    assert stale == [], f"firmware_stub/generated is stale against protocols/hil.dbc: {stale}; run `hil firmware generate`"


def test_staleness_check_notices_a_changed_dbc(tmp_path):
    text = wire.DBC_PATH.read_text()
    changed = text.replace("SG_ Cos1 : 52|12@1+", "SG_ Cos1 : 52|11@1+", 1)
    assert changed != text
    (tmp_path / "hil.dbc").write_text(changed)
    assert "hil.c" in firmware.stale_files(tmp_path / "hil.dbc")


def test_generated_code_covers_exactly_the_board_facing_messages():
    header = (firmware.GENERATED_DIR / "hil.h").read_text()
    for name in ("CONTROL", "ENVELOPE", "HEARTBEAT_BOARD", "STATUS_BOARD"):
        assert f"#define HIL_{name}_FRAME_ID (0x{wire.frame_id(name):x}u)" in header
    for name in ("TRUTH", "ESTIMATE_0", "HEARTBEAT_SIM"):
        assert f"HIL_{name}_FRAME_ID" not in header  # not the board's: never compiled into it
    for name in ("ENVELOPE", "HEARTBEAT_BOARD", "STATUS_BOARD"):
        assert f"int hil_{name.lower()}_pack(" in header
    assert "int hil_control_unpack(" in header


@pytest.fixture
def board():
    with BoardFirmware() as b:
        b.set_time_us(0)
        yield b


def _start(b, seq=1, rate_hz=10000, duration_s=0.0):
    b.receive(wire.frame_id("CONTROL"), wire.control_payload("CONFIGURE", "BOARD", seq=seq, sample_rate_hz=rate_hz, duration_s=duration_s))
    b.receive(wire.frame_id("CONTROL"), wire.control_payload("START", "BOARD", seq=seq + 1))
    b.poll()
    b.sent()


def test_envelope_frames_from_the_c_packer_are_byte_identical_to_cantools(board):
    rng = np.random.default_rng(5)
    n = 2 * 33000 + 2000  # past the 16-bit counter wrap
    s = rng.integers(0, 4096, n)
    c = rng.integers(0, 4096, n)
    s[:4], c[:4] = [0, 4095, 4095, 0], [4095, 0, 2048, 2047]  # the rails and mid-scale
    _start(board)
    frames = []
    for i in range(0, n, 4000):  # drain between blocks, as the stand-in does (the TX queue holds 8192)
        taken, _, _ = board.run_samples(s[i:i + 4000], c[i:i + 4000])
        assert taken == min(4000, n - i)
        frames += board.sent()
    assert len(frames) == n // 2
    for j, (fid, data) in enumerate(frames):
        k = 2 * j
        assert fid == wire.frame_id("ENVELOPE")
        assert data == wire.envelope_payload(k, s[k:k + 2], c[k:k + 2]), f"frame {j}"


def test_heartbeat_and_status_frames_are_byte_identical_to_cantools(board):
    _start(board, seq=40, rate_hz=8000)  # polls once at t = 0: heartbeat 0
    board.run_samples(np.full(600, 3000), np.full(600, 1000))
    board.receive(0x123, b"\x01\x02")  # not in the DBC: counted as unknown
    t1_us = 4_000_000_123
    t2_us = t1_us + 300_000_000  # past the 2^32 us wrap of hal_time_us: uptime keeps counting
    for t in (t1_us, t2_us):
        board.set_time_us(t)
        board.poll()
    frames = [f for f in board.sent() if f[0] != wire.frame_id("ENVELOPE")]
    hbs = [d for i, d in frames if i == wire.frame_id("HEARTBEAT_BOARD")]
    sts = [d for i, d in frames if i == wire.frame_id("STATUS_BOARD")]
    assert len(hbs) == 2 and len(sts) == 10
    # heartbeat 2, RUNNING, no faults, last CtlSeq applied 41, uptime 4 300 000 ms
    assert hbs[-1] == wire.heartbeat_payload("BOARD", "RUNNING", 0, 41, 2, 4300.0)
    values = {"StFramesSent": 300, "StSampleRateHz": 8000, "StFramesReceived": 2, "StUnknownFrames": 1}
    assert sts[-5:] == wire.status_payloads("BOARD", values)


def test_checked_in_loop_coefficients_match_the_paper_scenario():
    """generated/loop_coeffs.h (the paper's loops at 10 kHz, for a board build) is what
    `hil firmware coefficients paper-case1` writes now."""
    from hil import scenario
    from hil.board.float32 import coefficients_header

    scn = scenario.load("paper-case1")
    loops = {n: c for n, c in scn.demodulators.items() if c.kind in ("type2", "type3")}
    fresh = coefficients_header(loops, scn.sample_rate_hz, scn.name)
    assert (firmware.GENERATED_DIR / "loop_coeffs.h").read_text() == fresh, \
        "stale: run `hil firmware coefficients paper-case1 -o firmware_stub/generated/loop_coeffs.h`"


def test_control_frames_encoded_by_cantools_are_unpacked_by_the_c_as_sent(board):
    """CONFIGURE values the board can only know by unpacking (rate, duration, seq) come back out
    of it exactly: the rate in STATUS_BOARD, the duration as the samples taken, the seq in the heartbeat."""
    rng = np.random.default_rng(11)
    t_us = 0
    for _ in range(12):
        rate = int(rng.integers(1, 20_001))
        duration_raw = int(rng.integers(1, 21))  # 0.1 s LSB
        seq = int(rng.integers(0, 256))
        board.receive(wire.frame_id("CONTROL"), wire.control_payload("RESET", "BOARD", seq=(seq + 1) % 256))
        board.receive(wire.frame_id("CONTROL"), wire.control_payload("CONFIGURE", "BOARD", seq=seq, sample_rate_hz=rate,
                                                                     duration_s=duration_raw / 10))
        t_us += 100_000
        board.set_time_us(t_us)
        board.poll()
        frames = board.sent()
        hb = wire.decode(wire.frame_id("HEARTBEAT_BOARD"), [d for i, d in frames if i == wire.frame_id("HEARTBEAT_BOARD")][-1])[1]
        tx = [wire.decode(i, d)[1] for i, d in frames if i == wire.frame_id("STATUS_BOARD") and d[0] == 0][-1]
        assert hb["HbCtlSeq"] == seq and tx["StSampleRateHz"] == rate
        board.receive(wire.frame_id("CONTROL"), wire.control_payload("START", "BOARD", seq=seq))
        board.poll()
        want = duration_raw * rate // 10
        taken, _, _ = board.run_samples(np.full(want + 10, 2048), np.full(want + 10, 2048))
        assert taken == want and not board.sampling
        board.sent()


def test_the_board_s_e2e_data_id_is_the_dbc_s():
    """cantools generates no attributes: board.h carries ENVELOPE's Data ID, held here to the DBC's."""
    import re

    board_h = (firmware.FIRMWARE_DIR / "include" / "board.h").read_text()
    assert int(re.search(r"#define HIL_ENVELOPE_E2E_DATA_ID (\d+)u", board_h).group(1)) == wire.envelope_data_id()
