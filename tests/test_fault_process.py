"""Process faults with the in-process nodes: a demodulator killed mid-run and started again
(a fresh node, as a restarted process is) re-acquires from atan2 on the first frame it hears,
says so (REINIT on its first estimate), and tracks again."""

import math

import numpy as np

from hil import offline, scenario
from hil.bus.interface import Frame
from hil.live.demodulator import DemodulatorNode
from hil.live.simulator import SimulatorNode
from hil.protocol import wire

MS = 1_000_000
T0 = 10 * 1_000_000_000


def test_a_restarted_demodulator_reacquires_mid_run():
    scn = scenario.load("bench-default", ["scenario.duration_s=0.6", "metrics.start_s=0.1"])
    sim = SimulatorNode(scn, truth_every=0)
    dem = DemodulatorNode(scn, warm_up=False)
    t, restarted, first_est = T0, None, None
    while not sim.finished:
        frames = [Frame(i, d, fd, t) for i, d, fd in sim.update(t, [])]
        if t == T0 + 300 * MS:  # killed at 0.3 s: the frames of the next 20 ms go unheard, then a new process
            restarted = DemodulatorNode(scn, warm_up=False)
        if restarted is not None and t >= T0 + 320 * MS:
            out = restarted.update(t, frames)
            est = [wire.decode(i, d)[1] for i, d, _ in out if i == wire.frame_id("ESTIMATE_1")]
            if est and first_est is None:
                first_est = est[0]
        elif restarted is None:
            dem.update(t, frames)
        t += MS
    assert int(first_est["EstStatus"]) & wire.EST_FLAGS["REINIT"]  # the restart shows on the wire
    got = restarted.store.arrays()
    idx = got["sample_index"]
    assert idx[0] > 0.3 * scn.sample_rate_hz and np.array_equal(np.diff(idx), np.ones(idx.size - 1))
    assert restarted.first_index == idx[0] and restarted.lost == 0  # no history: nothing counted lost
    truth = offline.simulate(scn).theta_rad[idx]
    err = np.abs(math.pi - np.mod(math.pi - (truth - got["theta_rad.type3"]), 2 * math.pi))
    # atan2 start: within one ADC-noise-sized error at once; the loop's own transient (the velocity
    # state starts at 0 while the rotor turns at 2 pi rad/s) is gone within 50 ms (< 1 mrad after)
    assert err[0] < 0.01
    assert err[int(0.05 * scn.sample_rate_hz):].max() < 1e-3
