"""The wire contract: the DBC loads, its fixed board-facing part is as specified (ENVELOPE's E2E
layout included), payloads round-trip, counters unwrap, the quantisation is what the DBC says, and
the default bus load fits its budget."""

import argparse
import math
import subprocess
import sys

import numpy as np
import pytest

from hil.cli import protocol
from hil.core.resolver import Adc
from hil.errors import UsageError
from hil.protocol import busload, counters, e2e, wire


def test_envelope_is_the_fixed_board_contract():
    m = wire.message("ENVELOPE")
    assert (m.frame_id, m.length, m.is_fd, m.is_extended_frame) == (0x100, 8, False, False)
    layout = {s.name: (s.start, s.length, s.is_signed, s.byte_order, s.scale, s.offset) for s in m.signals}
    # AUTOSAR E2E profile 2's layout: the CRC in byte 0, the counter (here 8 bits) in byte 1
    assert layout["EnvCrc"][:4] == (0, 8, False, "little_endian")
    assert layout["EnvCounter"][:4] == (8, 8, False, "little_endian")
    assert wire.envelope_data_id() == 107 and wire.envelope_counter_bits() == 8
    for name, start in (("Sin0", 16), ("Cos0", 28), ("Sin1", 40), ("Cos1", 52)):
        assert layout[name] == (start, 12, False, "little_endian", 0.00146484375, -3.0)
    assert set(m.senders) == {"SIM", "BOARD"}


def test_board_facing_messages_are_classic():
    for name in ("CONTROL", "ENVELOPE", "HEARTBEAT_BOARD", "STATUS_BOARD"):
        m = wire.message(name)
        assert not m.is_fd and m.length <= 8 and m.frame_id < 0x800, name


def test_envelope_codes_round_trip_and_match_the_adc_model():
    codes_s, codes_c = (0, 4095), (2048, 1234)
    data = wire.envelope_payload(70000, codes_s, codes_c)  # frame 35000: the counter wraps mod 256
    counter, s, c = wire.envelope_codes(data)
    assert (counter, s, c) == (35000 % 256, codes_s, codes_c)
    assert wire.envelope_valid(data) and data[0] == wire.envelope_crc(data)
    # cantools packs the same bytes from the same values (the CRC a plain signal of the DBC)
    _, raw = wire.decode(wire.frame_id("ENVELOPE"), data, scaling=False)
    assert wire.encode("ENVELOPE", raw, scaling=False) == data
    with pytest.raises(UsageError, match="first_sample: expected an even sample index"):
        wire.envelope_payload(3, codes_s, codes_c)
    scale, offset = wire.envelope_lsb_v()
    adc = Adc(bits=12, full_scale_v=3.0, enabled=True)
    codes = np.arange(4096)
    # the DBC's physical value and the core ADC model give the same volts, bit for bit
    assert np.array_equal(codes * scale + offset, adc.to_volts(codes))


def test_an_envelope_is_valid_only_whole_classic_and_with_its_crc():
    good = wire.envelope_payload(10, (1, 2), (3, 4))
    assert wire.envelope_valid(good)
    assert not wire.envelope_valid(good[:7]) and not wire.envelope_valid(good + b"\0")
    assert not wire.envelope_valid(bytes([good[0] ^ 1]) + good[1:])
    rows = np.frombuffer(good * 4, np.uint8).reshape(4, 8)
    assert e2e.valid_rows(rows, np.array([8, 7, 8, 0]), wire.envelope_data_id()).tolist() == [True, False, True, False]
    assert e2e.valid_rows(np.zeros((3, 5), np.uint8), np.full(3, 5), 0).tolist() == [False] * 3  # no frame of 8 bytes at all


def test_the_old_envelope_layout_is_told_apart():
    text = wire.dbc_text()
    assert wire.envelope_layout_matches(text)
    old = text.replace(' SG_ EnvCrc : 0|8@1+ (1,0) [0|255] "" DEMOD,LOGGER\n SG_ EnvCounter : 8|8@1+ (1,0) [0|255] "" DEMOD,LOGGER\n',
                       ' SG_ EnvCounter : 0|16@1+ (1,0) [0|65535] "" DEMOD,LOGGER\n')
    assert old != text and not wire.envelope_layout_matches(old)
    assert not wire.envelope_layout_matches(text.replace('BO_ 256 107;', 'BO_ 256 7;'))  # another Data ID
    assert not wire.envelope_layout_matches("not a DBC")


def test_counters_unwrap_by_receive_time_as_the_scalar_recursion_does():
    rng = np.random.default_rng(8)
    for _ in range(50):
        idx = 1000 + np.cumsum(rng.integers(-3, 300, 64))
        t = np.cumsum(rng.integers(0, 30_000_000, 64))  # up to 150 frame periods between two frames
        period = 200_000.0
        got = counters.unwrap_by_time(idx % 256, t, period, 8, 1000, 0)
        ref, ref_t, want = 1000, 0, []
        for c, tt in zip(idx % 256, t):
            ref = counters.nearest_by_time(int(c), ref, ref_t, int(tt), period, 8)
            ref_t = int(tt)
            want.append(ref)
        assert got.tolist() == want
    # exact while the arrival is within 128 frame periods of the prediction: a 300-frame gap by time
    assert counters.nearest_by_time(300 % 256, 0, 0, 300 * 200_000 + 90_000, 200_000.0, 8) == 300


def test_unknown_means_not_a_dbc_message():
    assert wire.unknown_id(0x555) and not wire.unknown_id(wire.frame_id("HEARTBEAT_SIM"))
    assert wire.unknown_id(wire.frame_id("ENVELOPE"), extended=True)  # every DBC id is 11-bit


def test_angle_quantisation_resolves_1e_7_rad_and_wraps():
    lsb = wire.angle_lsb_rad()
    assert lsb == 2 * math.pi / 2**32 and lsb < 1e-8
    raw = wire.angle_raw([math.pi, -math.pi, 0.0, 1e-7])
    assert raw[0] == raw[1] == -(2**31)
    assert raw[2] == 0 and raw[3] == round(1e-7 / lsb)


def test_estimate_payload_round_trips_through_the_dbc():
    theta, omega = np.array([1.2345678, -3.0]), np.array([6.283185, -12.5])
    data = wire.estimate_payload(65537, 1, theta, omega)
    assert len(data) == 32
    name, v = wire.decode(0x203, data)
    assert name == "ESTIMATE_3" and v["EstCounter"] == 1 and v["EstStatus"] == 1
    assert abs(v["EstPosition0"] - theta[0]) <= wire.angle_lsb_rad() / 2 + 1e-15
    assert abs(v["EstVelocity1"] - omega[1]) <= wire.velocity_lsb_rad_s() / 2 + 1e-12
    _, raw = wire.decode(0x200, data, scaling=False)
    assert raw["EstPosition0"] == wire.angle_raw(theta)[0]


def test_status_pages_carry_their_counters():
    pages = wire.status_payloads("DEMOD", {"StFramesReceived": 12345, "StFramesLost": 7, "StLatencyP99": 0.00123,
                                           "StLatencyP999": 1.0, "StFramesCorrupt": 5, "StFramesUnconfirmed": 2,
                                           "StFramesReordered": 3})  # latency saturates at 65.535 ms
    assert wire.status_pages("DEMOD") == [0, 1, 2, 3, 4, 5, 6, wire.STATUS_PAGE_INTEGRITY]
    seen = {}
    for data in pages:
        _, v = wire.decode(wire.frame_id("STATUS_DEMOD"), data)
        seen.update(v)
    assert seen["StFramesReceived"] == 12345 and seen["StFramesLost"] == 7
    assert (seen["StFramesCorrupt"], seen["StFramesUnconfirmed"], seen["StFramesReordered"]) == (5, 2, 3)
    assert seen["StLatencyP99"] == pytest.approx(0.00123, abs=1e-6)
    assert seen["StLatencyP999"] == pytest.approx(0.065535)


def test_unknown_id_decodes_to_none():
    assert wire.decode(0x7FF, b"\0" * 8) is None


def test_classic_frame_bits_worst_case():
    # 8-byte standard frame: 34 + 64 = 98 stuffable bits, +24 stuff bits, +13 fixed = 135
    assert busload.classic_frame_bits(8) == 135
    assert busload.classic_frame_bits(0) == 34 + 8 + 13


def _args(**kw):
    d = dict(bitrate=1e6, data_bitrate=2e6, sample_rate=10e3, demodulators=3, truth_every=10, estimate_every=1)
    d.update(kw)
    return argparse.Namespace(**d)


def test_default_board_facing_stream_within_70_percent_of_1_mbit():
    t = protocol.table(_args())
    board = [r for r in t["messages"] if r["board_facing"]]
    assert {r["message"] for r in board} == {"CONTROL", "ENVELOPE", "HEARTBEAT_BOARD", "STATUS_BOARD", "ESTIMATE_BOARD"}
    assert t["board_facing_load"] == pytest.approx(sum(r["load"] for r in board))
    # ENVELOPE alone: 5000 frames/s x 135 bits = 67.5% of 1 Mbit/s
    env = next(r for r in board if r["message"] == "ENVELOPE")
    assert env["load"] == pytest.approx(0.675)
    assert t["board_facing_load"] <= 0.70 and t["board_within_budget"]


def test_each_channel_s_load_and_what_one_bus_would_carry():
    t = protocol.table(_args())
    ch = t["channels"]
    assert ch["board"]["load"] == pytest.approx(t["board_facing_load"]) and ch["board"]["within_budget"]
    # the board's loop estimates at 100 Hz: 100 frames x 135 bits of 1 Mbit/s
    est = next(r for r in t["messages"] if r["message"] == "ESTIMATE_BOARD")
    assert not est["fd"] and est["frames_per_s"] == pytest.approx(100.0) and est["load"] == pytest.approx(0.0135)
    # the PC nodes' heartbeats and status are what a single bus cannot take: over budget there
    pc = [r for r in t["messages"] if r["message"].endswith(("_DEMOD", "_LOGGER"))]
    assert pc and all(r["message"] in ch["internal"]["messages"] for r in pc)
    one = t["board_bus_without_internal_channel"]
    assert one["load"] == pytest.approx(ch["board"]["load"] + sum(r["load"] for r in pc)) and not one["within_budget"]
    ids = wire.bench_internal_ids()
    assert {wire.frame_id(r["message"]) for r in pc} <= ids and wire.frame_id("HEARTBEAT_BOARD") not in ids


def test_budget_is_exceeded_at_half_the_bitrate():
    assert not protocol.table(_args(bitrate=500e3))["board_within_budget"]


def test_dbc_generates_c_source(tmp_path):
    cantools = [sys.executable, "-m", "cantools", "generate_c_source", "-o", str(tmp_path), str(wire.DBC_PATH)]
    subprocess.run(cantools, check=True, capture_output=True)
    assert (tmp_path / "hil.h").read_text().count("HIL_ENVELOPE_FRAME_ID") >= 1


def test_json_schema_has_every_signal():
    s = wire.json_schema("STATUS_SIM")
    assert set(s["properties"]) == {sig.name for sig in wire.message("STATUS_SIM").signals}


def test_hil_protocol_json_cli():
    r = subprocess.run([sys.executable, "-m", "hil", "protocol", "--json"], capture_output=True, text=True, timeout=60,
                       cwd=str(wire.DBC_PATH.parent.parent))
    assert r.returncode == 0, r.stderr
    import json

    t = json.loads(r.stdout)
    assert t["board_within_budget"] and t["bitrate"] == 1e6
    names = [m["message"] for m in t["messages"]]
    assert names[:4] == ["CONTROL", "ENVELOPE", "HEARTBEAT_BOARD", "STATUS_BOARD"]
    assert all(m["fd"] for m in t["messages"] if m["message"].startswith(("ESTIMATE_", "TRUTH")) and m["message"] != "ESTIMATE_BOARD")
    assert not next(m for m in t["messages"] if m["message"] == "ESTIMATE_BOARD")["fd"]  # the board's eCAN is classic only


def test_hil_protocol_rejects_a_bad_bitrate():
    r = subprocess.run([sys.executable, "-m", "hil", "protocol", "--bitrate", "0"], capture_output=True, text=True, timeout=60,
                       cwd=str(wire.DBC_PATH.parent.parent))
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error: --bitrate: expected")


def test_the_compiled_validity_is_the_crc_of_every_row():
    """e2e.valid_rows (compiled) against crc_rows (numpy) on random rows, a third with a right
    CRC, as (N, 8) rows and as the first 8 bytes of wider ones (a view that is not contiguous),
    with short DLCs: the same verdict for every row."""
    rng = np.random.default_rng(3)
    rows = rng.integers(0, 256, (5000, 12), dtype=np.uint8)
    did = wire.envelope_data_id()
    good = rng.random(5000) < 1 / 3
    rows[good, 0] = e2e.crc_rows(rows[good, :8], did)
    lengths = np.where(rng.random(5000) < 0.05, 7, 8)
    want = (lengths == 8) & (e2e.crc_rows(rows[:, :8], did) == rows[:, 0])
    assert want.sum() > 1000 and (~want).sum() > 1000
    assert np.array_equal(e2e.valid_rows(rows[:, :8], lengths, did), want)
    assert np.array_equal(e2e.valid_rows(np.ascontiguousarray(rows[:, :8]), lengths, did), want)


@pytest.mark.parametrize("x", [-1e12, -1.0, 0.0, 0.37, 999.999, 1e12, math.inf])
def test_status_pages_saturate_every_value_without_cantools_check(x):
    # status_payloads encodes without cantools' range check because every value is saturated to
    # its signal's range first: each value must come back as the saturated one (an overflowing raw
    # value would come back as something else), and the page encode again *with* the check
    for node in wire.NODE_IDS:
        m = wire.message(wire.status_name(node))
        for payload in wire.status_payloads(node, {s.name: x for s in m.signals}):
            _, values = wire.decode(m.frame_id, payload)
            for s in m.signals:
                if s.name in values and s.name != "StPage":
                    assert values[s.name] == pytest.approx(min(max(x, 0.0), s.maximum), abs=s.scale), (node, s.name)
            assert bytes(m.encode(values, strict=True)) == payload


def test_status_pages_are_cantools_encode_byte_for_byte():
    # status_payloads packs the pages by the DBC's layout: the bytes cantools' encoder makes of
    # the same values, for every node and page, over each signal's range
    rng = np.random.default_rng(5)
    for node in wire.NODE_IDS:
        m = wire.message(wire.status_name(node))
        for _ in range(50):
            values = {s.name: float(rng.uniform(0, 1.1 * s.maximum)) for s in m.signals}  # a tenth saturates
            for page, payload in zip(wire.status_pages(node), wire.status_payloads(node, values)):
                sigs = [s for s in m.signals if s.multiplexer_ids and page in s.multiplexer_ids]
                want = {"StPage": page}
                for s in sigs:
                    v = min(max(float(values[s.name]), 0.0), s.maximum)
                    want[s.name] = int(v) if s.scale == 1 else round(v / s.scale) * s.scale
                assert payload == bytes(m.encode(want, strict=True)), (node, page)


def test_heartbeats_are_cantools_encode_byte_for_byte():
    rng = np.random.default_rng(6)
    for node in wire.NODE_IDS:
        m = wire.message(wire.heartbeat_name(node))
        top = m.get_signal_by_name("HbUptime").maximum
        for state in wire.STATES:
            for uptime in [0.0, 0.0004, 0.0005, 12.3456, top, top + 5.0, -1.0, *rng.uniform(0, 1e5, 20)]:
                faults, seq, counter = (int(x) for x in rng.integers(0, 1000, 3))
                want = m.encode({"HbState": wire.STATES[state], "HbFaults": faults & 0xFF, "HbCtlSeq": seq & 0xFF,
                                 "HbCounter": counter & 0xFF, "HbUptime": round(min(max(uptime, 0.0), top), 3)}, strict=True)
                assert wire.heartbeat_payload(node, state, faults, seq, counter, uptime) == bytes(want), (node, state, uptime)
