"""hal_time_us wraps at 2^32 us (71.6 min): the board's uptime and heartbeat must not notice.

board.c reads the clock only as unsigned differences of two hal_time_us values, so the wrap from
0xFFFFFFFF to 0 is one microsecond like any other. These tests drive the host HAL's clock
(host_set_time_us) across that wrap and read what the board says about time on the wire: HbUptime
(1 ms LSB) and when HEARTBEAT_BOARD frames come out. Both are exact integers of board time, so
the assertions are exact: no tolerance is needed, and a wrap mishandled anywhere shows up as an
uptime jump of ~71 minutes or a beat out of its 100 ms slot.
"""

import pytest

from hil.board.ffi import BoardFirmware
from hil.protocol import wire

HB = wire.frame_id("HEARTBEAT_BOARD")
CTL = wire.frame_id("CONTROL")
WRAP_US = 1 << 32


def _beats(fw, times_us):
    """Poll at each (unwrapped) time; the heartbeats as (poll time, decoded HEARTBEAT_BOARD)."""
    out = []
    for t in times_us:
        fw.set_time_us(t)  # the HAL's counter: t mod 2^32
        fw.poll()
        out += [(t, wire.decode(i, d)[1]) for i, d in fw.sent() if i == HB]
    return out


def _assert_steady(beats, period_us=100_000):
    """Beats exactly one period apart on the board's clock, uptime advancing with it, counter +1."""
    t = [b[0] for b in beats]
    up_ms = [round(b[1]["HbUptime"] * 1000) for b in beats]
    assert [b - a for a, b in zip(t, t[1:])] == [period_us] * (len(t) - 1)
    assert [b - a for a, b in zip(up_ms, up_ms[1:])] == [period_us // 1000] * (len(t) - 1)
    assert [(b[1]["HbCounter"] - a[1]["HbCounter"]) % 256 for a, b in zip(beats, beats[1:])] == [1] * (len(t) - 1)


def test_uptime_and_heartbeat_across_the_wrap_from_just_below_it():
    """The clock starts 0.35 s below 2^32 us and runs 1 ms a poll to 0.35 s past it."""
    start = WRAP_US - 350_000
    with BoardFirmware() as fw:
        fw.set_time_us(start)  # the board boots here: uptime 0 at `start`
        fw.poll()
        fw.sent()
        fw.receive(CTL, wire.control_payload("START", "BOARD", seq=7))  # running across the wrap
        beats = _beats(fw, range(start + 1000, start + 700_001, 1000))
    # power-on sets last_us from the clock at init (0 here), so uptime at `start` is start / 1000 ms
    base_ms = start // 1000
    assert any(t < WRAP_US for t, _ in beats) and any(t > WRAP_US for t, _ in beats)  # it did cross
    _assert_steady(beats)
    for t, hb in beats:
        assert round(hb["HbUptime"] * 1000) == base_ms + (t - start) // 1000
    assert beats[-1][1]["HbState"] == wire.STATES["RUNNING"] and beats[-1][1]["HbCtlSeq"] == 7


def test_uptime_counts_from_boot_through_the_wrap():
    """A board up for 71.6 minutes and more, polled every 10 ms (the slowest board.c allows):
    HbUptime is the time since boot all the way through, heartbeats every 100 ms."""
    end_us = WRAP_US + 2_000_000
    with BoardFirmware() as fw:
        fw.set_time_us(0)
        fw.poll()
        first = [wire.decode(i, d)[1] for i, d in fw.sent() if i == HB]
        beats = []
        for t in range(10_000, end_us + 1, 10_000):
            fw.set_time_us(t)
            fw.poll()
            if t % 100_000 == 0 or t > WRAP_US - 1_000_000:  # drain often enough (the TX queue holds 8192)
                beats += [(t, wire.decode(i, d)[1]) for i, d in fw.sent() if i == HB]
        beats += [(end_us, wire.decode(i, d)[1]) for i, d in fw.sent() if i == HB]
    assert first and first[0]["HbUptime"] == 0
    near = [(t, hb) for t, hb in beats if t > WRAP_US - 1_000_000]
    assert len(near) == 30 and near[0][0] < WRAP_US < near[-1][0]
    _assert_steady(near)
    for t, hb in near:  # beats fall on whole 100 ms of uptime, and uptime is time since boot
        assert round(hb["HbUptime"] * 1000) == t // 1000 and t % 100_000 == 0
    assert near[-1][0] == end_us - end_us % 100_000  # the last beat due, at 4296.9 s: no 71-minute jump


def test_a_counter_that_wraps_early_is_what_the_contract_forbids():
    """Why the recipe matters: `~TIM / 150` on an unprescaled timer wraps at 2^32 / 150 us. Fed
    that counter, the board reads the wrap as 2^32 - 28.6e6 us elapsed: uptime leaps 71.1 minutes.
    (The board cannot tell; hal.h makes the full 32-bit wrap the HAL's duty.)"""
    early_wrap = WRAP_US // 150  # 28 633 115 us
    with BoardFirmware() as fw:
        fw.set_time_us(early_wrap - 1000)
        fw.poll()
        fw.set_time_us(early_wrap - 1)
        fw.poll()
        fw.sent()
        fw.set_time_us(100_000 - 1)  # the bad counter 0.1 s later: it wrapped to 0 and counted on
        fw.poll()
        (hb,) = [wire.decode(i, d)[1] for i, d in fw.sent() if i == HB]
    leap_s = hb["HbUptime"] - (early_wrap - 1) / 1e6
    assert leap_s == pytest.approx((WRAP_US - early_wrap) / 1e6, abs=0.2)  # ~4266 s, i.e. 71.1 min
