"""The wire's speed range (hil-3, protocols/README.md, docs/resolver-model.md): every velocity
signal carries +-15 708 rad/s (2500 rev/s electrical) without saturating, within one LSB; the
estimates carry an acceleration; a recording of the hil-2 layout is refused in one line; and a
simulator run, on made-up time and on a virtual bus, carries 2500 rev/s in TRUTH."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil import scenario
from hil.bus import config, pair
from hil.bus.interface import Frame
from hil.live.runner import run_together
from hil.live.simulator import SimulatorNode
from hil.protocol import wire
from hil.recording import mcap_io
from hil.recording import reader as recording
from hil.recording.session import recorder_for

ROOT = Path(__file__).resolve().parents[1]
#: 2500 rev/s of the electrical angle (the AD2S1210's 10-bit tracking rate, issue 15)
TOP_RAD_S = 2 * math.pi * 2500.0
TRUTH = wire.frame_id(wire.TRUTH)
MS = 1_000_000


def _velocity_signals():
    """(message, signal) of every signal the DBC gives in rad/s."""
    return [(m.name, s.name) for m in wire.database().messages for s in m.signals if s.unit == "rad/s"]


def test_every_velocity_signal_spans_2500_rev_s():
    found = _velocity_signals()
    # TRUTH's two, ESTIMATE_0..7's two each, ESTIMATE_BOARD's one
    assert len(found) == 2 + 2 * wire.MAX_ESTIMATE_SLOTS + 1
    for name, sig in found:
        lo, hi = wire.velocity_range_rad_s(name, sig)
        assert lo < -TOP_RAD_S and hi > TOP_RAD_S, f"{name}.{sig}: {lo}..{hi} rad/s"
    assert wire.dbc_version() == "hil-3"


@pytest.mark.parametrize("omega", [TOP_RAD_S, -TOP_RAD_S])
def test_2500_rev_s_round_trips_through_truth_and_every_estimate_within_one_lsb(omega):
    lsb = wire.velocity_lsb_rad_s()
    w = np.array([omega, omega * 0.999])
    _, v = wire.decode(TRUTH, wire.truth_payload(7, np.array([0.1, 0.2]), w))
    assert abs(v["TruthOmega0"] - w[0]) <= lsb and abs(v["TruthOmega1"] - w[1]) <= lsb
    for k in range(wire.MAX_ESTIMATE_SLOTS):
        name, v = wire.decode(wire.frame_id(wire.estimate_name(k)), wire.estimate_payload(3, 1, np.array([0.1, 0.2]), w))
        assert name == wire.estimate_name(k)
        assert abs(v["EstVelocity0"] - w[0]) <= lsb and abs(v["EstVelocity1"] - w[1]) <= lsb
    # the vectorised quantisation the live demodulator and replay use: the same integers
    _, rate = wire.estimate_raw(np.zeros((1, 2)), w[None, :])
    assert rate[0].tolist() == wire.velocity_raw(w).tolist() == [round(x / lsb) for x in w]


@pytest.mark.parametrize("omega", [TOP_RAD_S, -TOP_RAD_S])
def test_2500_rev_s_round_trips_through_the_board_estimate_within_one_lsb(omega):
    """ESTIMATE_BOARD (classic CAN, 20 bits) as the board's C packs it: round(omega * 32), the
    generated packer; decoded by cantools."""
    eb = wire.message("ESTIMATE_BOARD")
    lsb = eb.get_signal_by_name("EbVelocity").scale
    assert lsb == 1 / 32
    data = wire.encode("ESTIMATE_BOARD", {"EbCounter": 1, "EbPosition": 0, "EbVelocity": round(omega / lsb), "EbFlags": 1}, scaling=False)
    v = eb.decode(data)
    assert abs(v["EbVelocity"] - omega) <= lsb  # the board's own packing: test_the_board_carries_2500_rev_s_in_its_estimate


def test_the_board_carries_2500_rev_s_in_its_estimate():
    """The stand-in board's float32 loop fed a 2500 rev/s resolver: its ESTIMATE_BOARD velocity
    is the speed, not the old field's +-524 rad/s rail (both firmware builds share board.c)."""
    from hil.board.standin import StandInBoard

    scn = scenario.load("bench-default", ["scenario.duration_s=0.3", "metrics.start_s=0.1", "resolver.noise_std_v=0.0",
                                          f"trajectory.omega_rad_s={TOP_RAD_S}"])
    # the type III loop's bandwidth (601 rad/s) holds 15 708 rad/s at 10 kHz: 0.26 turns a sample, under half a turn
    frames = []
    with StandInBoard(scn, demodulator="type3") as board:
        board.autostart()
        for k in range(1, 301):  # 1 ms steps over the 0.3 s run
            frames += board.update(k * MS, [])
    eb_id = wire.frame_id("ESTIMATE_BOARD")
    vel = [wire.decode(eb_id, d)[1]["EbVelocity"] for fid, d, _fd in frames if fid == eb_id]
    assert len(vel) > 10
    lsb = wire.message("ESTIMATE_BOARD").get_signal_by_name("EbVelocity").scale
    assert abs(vel[-1] - TOP_RAD_S) < 0.01 * TOP_RAD_S and max(abs(v) for v in vel) < 16384 - lsb


def test_acceleration_rides_in_every_estimate_and_defaults_to_zero():
    lsb = wire.acceleration_lsb_rad_s2()
    for alpha in (np.array([1e7, -1e7]), np.array([31.4159, -0.003])):
        _, v = wire.decode(wire.frame_id(wire.estimate_name(5)), wire.estimate_payload(3, 1, np.zeros(2), np.zeros(2), alpha_rad_s2=alpha))
        assert abs(v["EstAcceleration0"] - alpha[0]) <= lsb / 2 + 1e-6 and abs(v["EstAcceleration1"] - alpha[1]) <= lsb / 2 + 1e-6
    _, v = wire.decode(wire.frame_id(wire.estimate_name(0)), wire.estimate_payload(3, 1, np.zeros(2), np.zeros(2)))
    assert v["EstAcceleration0"] == 0 and v["EstAcceleration1"] == 0
    lo, hi = (wire.message(wire.estimate_name(0)).get_signal_by_name("EstAcceleration0").minimum,
              wire.message(wire.estimate_name(0)).get_signal_by_name("EstAcceleration0").maximum)
    assert lo <= -1e7 and hi >= 1e7
    assert wire.acceleration_raw(np.array([1e12, -1e12])).tolist() == [2**31 - 1, -(2**31)]  # saturated, not wrapped
    st, fields = wire.row_struct(wire.estimate_name(0))
    assert fields == wire.ESTIMATE_FIELDS and st.size == wire.message(wire.estimate_name(0)).length  # the reserved bytes packed as 0


def _sim_frames(scn, truth_every=1):
    """Every frame a simulator sends for ``scn``, stepped on made-up time (no clock, no bus)."""
    sim = SimulatorNode(scn, truth_every=truth_every)
    out, t = [], 10**10
    while not sim.finished:
        out += [(t, *o) for o in sim.update(t, [])]
        sim.after_send(t, 0)
        t += 2 * MS
    return out


def test_a_recording_of_2500_rev_s_with_pole_pairs_decodes_the_electrical_truth(tmp_path):
    """4 pole pairs at 625 rev/s mechanical: TRUTH carries 15 708 rad/s (electrical) unsaturated;
    the reader's truth agrees with the recorded scenario's trajectory times its pole pairs (so it
    takes the trajectory for every sample); the mechanical truth is that over resolver.pole_pairs."""
    scn = scenario.load("bench-default", ["scenario.duration_s=0.05", "metrics.start_s=0.0", "resolver.pole_pairs=4",
                                          f"trajectory.omega_rad_s={TOP_RAD_S / 4}"])
    path = tmp_path / "fast.mcap"
    with recorder_for(path, config.BusConfig("virtual", "x", fd=True), scn) as rec:
        for t, fid, data, fd in _sim_frames(scn):
            rec.write(Frame(fid, data, fd, t))
    rec, run = recording.load(path)
    assert run.truth is not None and "TRUTH frames" in run.truth_source and "every sample" in run.truth_source
    omega = np.asarray(run.truth.omega_rad_s[:])
    assert np.allclose(omega, TOP_RAD_S, rtol=0, atol=1e-9)
    tf = [wire.decode(fid, d)[1] for _t, fid, d, _fd in _sim_frames(scn) if fid == TRUTH]
    assert all(abs(v["TruthOmega0"] - TOP_RAD_S) <= wire.velocity_lsb_rad_s() for v in tf)
    rs = rec.scenario()
    assert rs.resolver.pole_pairs == 4
    assert np.allclose(omega / rs.resolver.pole_pairs, 2 * math.pi * 625.0, rtol=0, atol=1e-9)


def test_a_simulator_on_a_virtual_bus_carries_2500_rev_s_in_truth():
    class _Collector:
        node = "LOGGER"
        paced = False
        drain_on_stop = True
        quiet = True
        next_status_ns = None
        rx_dropped = None
        finished = False

        def __init__(self):
            self.truth = []

        def update(self, now_ns, frames):
            self.truth += [f.data for f in frames if f.frame_id == TRUTH]
            return []

        def after_send(self, now_ns, wall_ns):
            pass

        def next_wakeup_ns(self):
            return now_plus(1 * MS)

        def final_status(self, now_ns):
            return []

        def report(self):
            return {"truth": len(self.truth)}

    import time

    def now_plus(ns):
        return time.monotonic_ns() + ns

    scn = scenario.load("bench-default", ["scenario.duration_s=0.2", "metrics.start_s=0.1", f"trajectory.omega_rad_s={TOP_RAD_S}"])
    factory = pair.VirtualBusFactory(f"hil-speed-{os.getpid()}", fd=True)
    sim, col = SimulatorNode(scn, truth_every=10), _Collector()
    try:
        run_together([(sim, factory()), (col, factory())], stop_after_s=5.0)
    finally:
        factory.close_all()
    assert len(col.truth) >= 0.9 * scn.n_samples // 2 // 10
    lsb = wire.velocity_lsb_rad_s()
    for d in col.truth:
        v = wire.decode(TRUTH, d)[1]
        assert abs(v["TruthOmega0"] - TOP_RAD_S) <= lsb and abs(v["TruthOmega1"] - TOP_RAD_S) <= lsb


def test_a_recording_of_the_hil_2_layout_is_refused_in_one_line(tmp_path):
    """hil-2 carried velocities at 1e-6 rad/s: read by hil-3's 1e-5 they would be ten times too
    large. Its attached hil.dbc says so; every command that decodes the recording refuses it."""
    old = wire.dbc_text().replace('VERSION "hil-3"', 'VERSION "hil-2"').replace(
        '(1e-05,0) [-21474.83648|21474.83647] "rad/s"', '(1e-06,0) [-2147.483648|2147.483647] "rad/s"')
    assert old != wire.dbc_text()
    assert wire.other_layout(old).startswith("hil-2: TRUTH.TruthOmega0 scale 1e-06")
    assert wire.other_layout(wire.dbc_text()) is None
    path = tmp_path / "hil2.mcap"
    with mcap_io.Recorder(path, attachments={"hil.dbc": ("text/plain", old)}) as rec:
        for j in range(100):
            rec.write(Frame(wire.frame_id(wire.ENVELOPE), wire.envelope_payload(2 * j, (2048, 2048), (3000, 3000)), False,
                            10**9 + j * 200_000))
    r = subprocess.run([sys.executable, "-m", "hil", "report", str(path), "--no-figures", "--out", str(tmp_path / "r")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(path) in lines[0] and "old wire layout (hil-2" in lines[0] and "hil-3" in lines[0]


def test_a_demodulator_node_sends_2500_rev_s_in_its_estimates():
    """The simulator's frames at 15 708 rad/s into the live demodulator node (made-up time): the
    arctangent method's velocity in ESTIMATE_0 is the speed (1.57 rad a sample, under pi, so
    the angle's difference unwraps), where hil-2's field railed at 2147 rad/s. The loops (type II,
    III) need a ramp to acquire this speed: the study's highest-speed search (hil study) does that."""
    from hil.live.demodulator import DemodulatorNode

    base = scenario.load("bench-default")
    data = {**base.data, "scenario": {**base.data["scenario"], "duration_s": 0.1},
            "trajectory": {**base.data["trajectory"], "omega_rad_s": TOP_RAD_S},
            "demodulators": {"atan": base.data["demodulators"]["atan"]}, "metrics": {**base.data.get("metrics", {}), "start_s": 0.05}}
    scn = scenario.from_dict(data, None, "")
    dem = DemodulatorNode(scn, warm_up=False)
    out = []
    for t, fid, payload, fd in _sim_frames(scn, truth_every=0):
        out += dem.update(t, [Frame(fid, payload, fd, t)])
    est_id = wire.frame_id(wire.estimate_name(0))
    vel = np.array([wire.decode(est_id, d)[1]["EstVelocity1"] for fid, d, _fd in out if fid == est_id])
    assert len(vel) == scn.n_samples // 2
    # after the atan low-pass (95.65 Hz, 2nd order) settles, 50 ms: the noise (9.4e-4 V of 2.5 V)
    # differenced and low-passed is ~0.05 rad/s; 1 rad/s bounds it with room
    assert np.max(np.abs(vel[len(vel) // 2:] - TOP_RAD_S)) < 1.0
