"""The live nodes driven with made-up time (no clock, no bus): pacing schedule, CONTROL,
sequence checks (loss, duplicates, reordering, unconfirmed jumps, the 8-bit counter unwrapped by
receive time), STATUS contents, and the demodulator's estimates equal to the offline path on the
same samples, bit for bit."""

import numpy as np
import pytest

from hil import offline, scenario
from hil.bus.interface import Frame
from hil.errors import UsageError
from hil.live.demodulator import DemodulatorNode
from hil.live.simulator import SimulatorNode
from hil.protocol import wire

MS = 1_000_000
T0 = 10 * 1_000_000_000  # an arbitrary monotonic start


def _scn(duration_s=0.6, extra=()):
    return scenario.load("bench-default", [f"scenario.duration_s={duration_s}", *extra])


def _env(out):
    return [(i, d) for i, d, _fd in out if i == wire.frame_id("ENVELOPE")]


def _control(command, **kw):
    return Frame(wire.frame_id("CONTROL"), wire.control_payload(command, **kw), False, 0)


def test_simulator_sends_each_frame_when_its_second_sample_is_taken():
    scn = _scn()
    sim = SimulatorNode(scn, truth_every=0)
    assert _env(sim.update(T0, [])) == []  # started at T0; frame 0 is due at T0 + 1 period (100 us)
    out = _env(sim.update(T0 + 1 * MS, []))  # frames due at 0.1, 0.3, 0.5, 0.7, 0.9 ms
    assert [wire.envelope_codes(d)[0] for _, d in out] == [0, 1, 2, 3, 4]  # EnvCounter: the frame index mod 256
    assert all(wire.envelope_valid(d) for _, d in out)
    ref = offline.simulate(scn, 0, 10)
    codes = [wire.envelope_codes(d) for _, d in out]
    assert [c for _, s, _ in codes for c in s] == ref.code_s.tolist()
    assert [c for _, _, cc in codes for c in cc] == ref.code_c.tolist()
    sim.after_send(T0 + 1 * MS, 0)
    # pacing error = send time - due time, exactly, from the times handed in
    assert sorted(sim.pacing.values.tolist()) == [100_000, 300_000, 500_000, 700_000, 900_000]


def test_simulator_runs_the_scenario_to_its_end_then_stops():
    scn = _scn()
    sim = SimulatorNode(scn, truth_every=10)
    sent, truth = 0, 0
    t = T0
    while not sim.finished:
        out = sim.update(t, [])
        sent += len(_env(out))
        truth += sum(1 for i, _, fd in out if i == wire.frame_id("TRUTH") and fd)
        sim.after_send(t, 0)
        t += 5 * MS
    assert sent == scn.n_samples // 2 == sim.frames_sent
    assert truth == (scn.n_samples // 2 + 9) // 10
    assert sim.state == "STOPPED"


def test_simulator_waits_for_start_and_obeys_stop():
    sim = SimulatorNode(_scn(), autostart=False, truth_every=0)
    assert _env(sim.update(T0 + 5 * MS, [])) == [] and sim.state == "READY"
    sim.update(T0 + 6 * MS, [_control("START", seq=7)])
    assert sim.state == "RUNNING" and sim.ctl_seq == 7
    assert len(_env(sim.update(T0 + 7 * MS, []))) == 5  # 1 ms after START
    sim.update(T0 + 8 * MS, [_control("STOP", seq=8)])
    assert sim.state == "STOPPED"
    assert _env(sim.update(T0 + 20 * MS, [])) == []


def test_simulator_ignores_control_for_another_node():
    sim = SimulatorNode(_scn(), autostart=False)
    sim.update(T0, [_control("START", target="DEMOD")])
    assert sim.state == "READY"


def test_simulator_refuses_a_scenario_without_the_adc():
    with pytest.raises(UsageError, match="resolver.adc.enabled"):
        SimulatorNode(_scn(extra=["resolver.adc.enabled=false"]))


PERIOD_NS = 200_000  # a frame period at bench-default's 10 kHz (2 samples)


def _frames_for(scn, counters, t_ns=None):
    """ENVELOPE frames for the given first-sample indices, received on the sender's schedule
    (frame j at T0 + j periods) or all at ``t_ns``."""
    n = max(counters) + 2
    s = offline.simulate(scn, 0, n)
    return [Frame(wire.frame_id("ENVELOPE"), wire.envelope_payload(k, s.code_s[k:k + 2], s.code_c[k:k + 2]), False,
                  T0 + k // 2 * PERIOD_NS if t_ns is None else t_ns) for k in counters]


def _counts(dem):
    c = dem.counts()
    return {k: v for k, v in c.items() if v}


def test_demodulator_counts_loss_duplicates_and_late_frames():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, [_control("START")])
    # frames 0, 1 in order; 3 is a jump ahead, held until 4 confirms it (frame 2 lost); 3 again
    # (duplicate); 2 late (it had been counted lost: now out of order, and lost no more)
    dem.update(T0, _frames_for(scn, [0, 2, 6, 8, 6, 4]))
    assert _counts(dem) == {"received": 6, "processed": 4, "duplicated": 1, "out_of_order": 1}
    dem.update(T0 + MS, _frames_for(scn, [18, 20]))  # frames 5..8 lost
    assert dem.lost == 4 and dem.faults & wire.FAULTS["RX_LOSS"]
    assert dem.store.index[:dem.store.n].tolist() == [0, 1, 2, 3, 6, 7, 8, 9, 18, 19, 20, 21]


def test_two_swapped_frames_are_put_back_in_order():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, [_control("START")] + _frames_for(scn, [0, 4, 2, 6]))
    assert _counts(dem) == {"received": 4, "processed": 4, "reordered": 1}
    assert dem.store.index[:dem.store.n].tolist() == list(range(8))


def test_an_intact_frame_that_jumps_ahead_alone_is_not_believed():
    """A frame with a good CRC and a counter 40 frames ahead, between two genuine ones: held, the
    next frame is the expected one, so it is discarded as unconfirmed; nothing is lost."""
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    f = _frames_for(scn, [0, 2, 80, 4, 6])
    f[2] = Frame(f[2].frame_id, f[2].data, False, f[1].t_ns)  # arrives right after frame 1
    dem.update(T0, [_control("START")] + f)
    assert _counts(dem) == {"received": 5, "processed": 4, "unconfirmed": 1}
    assert dem.store.index[:dem.store.n].tolist() == list(range(8))


def test_demodulator_flags_the_gap_in_its_estimate():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    out = dem.update(T0, [_control("START")] + _frames_for(scn, [0, 2, 8, 10]))
    est = [wire.decode(i, d)[1] for i, d, _ in out if i == wire.frame_id("ESTIMATE_0")]
    assert [e["EstCounter"] for e in est] == [0, 2, 8, 10]
    assert [int(e["EstStatus"]) & wire.EST_FLAGS["GAP"] for e in est] == [0, 0, wire.EST_FLAGS["GAP"], 0]
    assert all(int(e["EstStatus"]) & wire.EST_FLAGS["VALID"] for e in est)
    assert int(est[0]["EstStatus"]) & wire.EST_FLAGS["REINIT"] and not int(est[1]["EstStatus"]) & wire.EST_FLAGS["REINIT"]


def test_demodulator_unwraps_the_8_bit_counter_by_receive_time():
    """EnvCounter wraps every 256 frames: across a wrap the counter alone says where a frame is;
    across a gap of 300 frames (longer than the counter's range) the receive time does."""
    scn = _scn(duration_s=1.0)
    dem = DemodulatorNode(scn, warm_up=False)
    wrap = [2 * j for j in range(250, 262)]  # frames 250..261: the counter goes 250 .. 255, 0 .. 5
    gap = [2 * j for j in range(562, 566)]  # then frames 262..561 lost: 300 frames, 60 ms
    dem.update(T0, [_control("START")] + _frames_for(scn, list(range(0, 500, 2)) + wrap + gap))
    assert _counts(dem) == {"received": 266, "processed": 266, "lost": 300}
    assert dem.store.index[:dem.store.n].tolist() == list(range(524)) + list(range(1124, 1132))
    # the same gap with no time to go by (every frame received at once) is 300 - 256 = 44 frames
    blind = DemodulatorNode(scn, warm_up=False)
    blind.update(T0, [_control("START")] + _frames_for(scn, list(range(0, 524, 2)) + gap, t_ns=T0))
    assert blind.lost == 44


def test_start_resets_the_demodulator():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, _frames_for(scn, [0, 2, 4]))
    dem.update(T0 + MS, [_control("START")])
    assert dem.processed == 0 and dem.expected == 0 and dem.state == "RUNNING"
    dem.update(T0 + 2 * MS, _frames_for(scn, [2, 4]))  # first frame of the new run missing
    assert dem.lost == 1


def test_demodulator_estimates_equal_offline_bit_for_bit_whatever_the_arrival_pattern():
    scn = _scn()
    n_frames = scn.n_samples // 2
    frames = _frames_for(scn, list(range(0, scn.n_samples, 2)))
    rng = np.random.default_rng(3)
    dem = DemodulatorNode(scn, warm_up=False)
    i, t = 0, T0
    while i < n_frames:  # frames arrive one at a time or in bursts of up to 40
        k = int(rng.integers(1, 41))
        dem.update(t, frames[i:i + k])
        i += k
        t += MS
    ref = offline.run(scn)
    got = dem.store.arrays()
    assert np.array_equal(got["sample_index"], ref.samples.sample_index)
    for name in scn.demodulators:
        assert np.array_equal(got[f"theta_rad.{name}"], ref.estimates[name].theta_rad), name
        assert np.array_equal(got[f"omega_rad_s.{name}"], ref.estimates[name].omega_rad_s), name


def test_demodulator_status_frames_carry_counts_and_latency():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    bad = Frame(wire.frame_id("ENVELOPE"), bytes(8), False, 1_000_000_000)  # CRC wrong
    dem.update(T0, _frames_for(scn, [0, 2, 6, 8], t_ns=1_000_000_000) + [bad])
    dem.after_send(T0, 1_000_000_000 + 250_000)  # 250 us after arrival
    out = dem.final_status(T0 + MS)
    v = {}
    for i, d, _ in out:
        if i == wire.frame_id("STATUS_DEMOD"):
            v.update(wire.decode(i, d)[1])
    assert v["StFramesReceived"] == 5 and v["StFramesLost"] == 1 and v["StFramesCorrupt"] == 1
    assert v["StLatencyP50"] == pytest.approx(250e-6, abs=1e-6)
    hb = next(wire.decode(i, d)[1] for i, d, _ in out if i == wire.frame_id("HEARTBEAT_DEMOD"))
    assert wire.STATE_NAMES[int(hb["HbState"])] == "RUNNING"


def test_configure_changes_the_sample_rate_of_simulator_and_demodulator():
    scn = _scn()
    sim = SimulatorNode(scn, autostart=False, truth_every=0)
    dem = DemodulatorNode(scn, warm_up=False)
    cfg = _control("CONFIGURE", sample_rate_hz=20000.0, duration_s=0.7)
    sim.update(T0, [cfg])
    dem.update(T0, [cfg])
    assert sim.rate_hz == 20000.0 and sim.n_frames == 7000
    assert dem.scn.sample_rate_hz == 20000.0 and dem.demods[0].sample_rate_hz == 20000.0
    sim.update(T0, [_control("START")])
    assert len(_env(sim.update(T0 + MS, []))) == 10  # 20 kHz: a frame every 100 us
    sim.update(T0 + 2 * MS, [cfg])  # not while running
    assert sim.faults & wire.FAULTS["CONFIG_ERROR"]


def test_a_short_envelope_frame_is_counted_not_fatal():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    good = _frames_for(scn, [0, 2])
    dem.update(T0, [good[0], Frame(wire.frame_id("ENVELOPE"), b"\x02\x00\x01", False, 0), good[1]])
    # a short ENVELOPE is corrupt (a known id with the wrong DLC), not unknown; it moves nothing
    assert (dem.received, dem.processed, dem.corrupt, dem.unknown_frames, dem.lost) == (3, 2, 1, 0, 0)


US = 1_000


def test_demodulator_ticks_only_while_running_and_fed():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False, poll_period_ns=500 * US)
    dem.update(T0, [])
    assert not dem.paced  # READY, nothing heard: the runner wakes it on the next frame
    dem.update(T0 + 1 * US, [_control("START")])
    assert dem.state == "RUNNING" and not dem.paced  # no ENVELOPE yet: START and the first frame are taken at once
    dem.update(T0 + 2 * US, _frames_for(scn, [0]))
    assert dem.paced and dem.next_wakeup_ns() == T0 + 500 * US  # the grid started at the first update
    # the grid is fixed: a late wake-up does not shift the next tick
    dem.update(T0 + 700 * US, _frames_for(scn, [2, 4]))
    assert dem.next_wakeup_ns() == T0 + 1000 * US
    # more than a period behind: the grid starts again from now (no burst of wake-ups)
    dem.update(T0 + 5 * MS, _frames_for(scn, [6]))
    assert dem.next_wakeup_ns() == T0 + 5 * MS + 500 * US
    # no ENVELOPE for IDLE_NS: back to waking on each frame
    t = T0 + 5 * MS
    while dem.paced:
        t += 500 * US
        dem.update(t, [])
    assert t - (T0 + 5 * MS) == pytest.approx(100 * MS, abs=1 * MS)
    dem.update(t + 1, _frames_for(scn, [8]))
    assert dem.paced
    dem.update(t + 2, [_control("STOP")])
    assert not dem.paced


def test_demodulator_without_a_poll_period_wakes_on_every_frame():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, [_control("START")] + _frames_for(scn, [0, 2]))
    assert not dem.paced and dem.next_wakeup_ns() == dem.next_status_ns


def test_a_negative_poll_period_is_refused():
    with pytest.raises(UsageError, match="poll period"):
        DemodulatorNode(_scn(), warm_up=False, poll_period_ns=-1)


def test_logger_ticks_on_its_grid_and_records_every_frame():
    from hil.live.logger import LoggerNode

    class Rec:
        frames, unknown, path = 0, 0, "-"

        def write_batch(self, fs):
            self.frames += len(fs)

    log = LoggerNode(Rec(), records_own=False, poll_period_ns=10 * MS)
    assert not log.paced  # no tick before its first update
    log.update(T0, _frames_for(_scn(), [0, 2, 4]))
    assert log.paced and log.next_wakeup_ns() == min(T0 + 10 * MS, log.next_status_ns)
    log.update(T0 + 10 * MS, _frames_for(_scn(), [6]))
    assert log.recorder.frames == 4 and log._next_poll_ns == T0 + 20 * MS


def test_a_demodulator_joining_mid_run_is_placed_by_the_sender_s_count():
    """Started after the stream (no START): the 8-bit counter places a frame only modulo 256
    frames; the simulator's STATUS page 0 (StFramesSent) places the stream, and what was stored
    moves with it."""
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    first = 1000  # frame 1000 (samples 2000, 2001) is the first heard
    frames = _frames_for(scn, [2 * j for j in range(first, first + 10)])
    dem.update(frames[-1].t_ns, frames)
    assert dem.store.index[0] == 2 * (first % 256)  # not yet placed: the counter alone
    st = wire.status_payloads("SIM", {"StFramesSent": first + 10})[0]  # sent right after frame 1009
    dem.update(frames[-1].t_ns, [Frame(wire.frame_id("STATUS_SIM"), st, False, frames[-1].t_ns)])
    assert dem.store.index[:dem.store.n].tolist() == list(range(2 * first, 2 * first + 20)) and dem.first_index == 2 * first
    dem.update(frames[-1].t_ns + PERIOD_NS, _frames_for(scn, [2 * (first + 10)]))
    assert dem.store.index[dem.store.n - 2] == 2 * (first + 10) and dem.lost == 0


@pytest.mark.parametrize("length", [0, 1, 7])
def test_a_control_frame_shorter_than_8_bytes_is_ignored(length):
    """A CONTROL frame with DLC below 8 (the recording reader ignores it too) changes nothing and
    raises nothing, in the simulator and the demodulator: a START cut short is no START."""
    start = wire.control_payload("START")
    short = Frame(wire.frame_id("CONTROL"), start[:length], False, 0)
    sim = SimulatorNode(_scn(), autostart=False, truth_every=0)
    dem = DemodulatorNode(_scn(), warm_up=False)
    assert sim.handle_control(short, T0) and dem.handle_control(short, T0)  # a CONTROL frame, not an unknown one
    sim.update(T0, [short])
    dem.update(T0, [short])
    assert (sim.state, sim.control_frames, sim.unknown_frames) == ("READY", 0, 0)
    assert (dem.state, dem.control_frames, dem.unknown_frames, dem.expected) == ("READY", 0, 0, None)
    sim.update(T0, [Frame(wire.frame_id("CONTROL"), start, False, 0)])  # the whole frame still works
    assert sim.state == "RUNNING" and sim.control_frames == 1
