"""A demodulator process killed (SIGKILL: no goodbye) and started again mid-run, with real
processes on udp_multicast inside a private network namespace: the new process re-acquires from
atan2 on the first frame it hears and tracks within 1 mrad 50 ms later; it counts no loss for what
it never expected; the simulator and the run carry on."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.bus.netns import netns_available, netns_command

ROOT = Path(__file__).resolve().parent.parent

_SCRIPT = r"""
import json, signal, subprocess, sys, time
py, out = sys.executable, sys.argv[1]
bus = ["-i", "udp_multicast", "-c", "239.74.163.20", "--fd"]
scn = ["--set", "scenario.duration_s=5.0"]
procs = []
def first_frame(timeout_s):
    # Wait on the bus itself for the simulator's first frame: a fixed sleep after its start is
    # not enough on a loaded machine, where its imports alone can outlast the sleep.
    from hil.bus.config import resolve
    from hil.bus.pair import open_bus
    with open_bus(resolve("udp_multicast", "239.74.163.20", fd=True)) as b:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if b.recv(0.2) is not None:
                return True
    return False
def start(args):
    p = subprocess.Popen([py, "-m", "hil", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.append(p)
    return p
try:
    first = start(["demod", *bus, *scn, "--json"])
    time.sleep(3.0)  # imports and numba warm-up
    sim = start(["sim", *bus, *scn, "--truth-every", "0", "--json"])
    assert first_frame(60), "the simulator sent nothing in 60 s"
    time.sleep(0.3)
    first.send_signal(signal.SIGKILL)  # mid-run, no cleanup
    first.wait(10)
    second = start(["demod", *bus, *scn, "--json", "--dump", out + "/second.npz"])
    sim_out, sim_err = sim.communicate(timeout=60)
    time.sleep(0.5)
    second.send_signal(signal.SIGTERM)
    d_out, d_err = second.communicate(timeout=60)
    print(json.dumps({"sim_rc": sim.returncode, "sim": json.loads(sim_out), "first_rc": first.returncode,
                      "second_rc": second.returncode, "second": json.loads(d_out), "err": d_err[-2000:] + sim_err[-2000:]}))
finally:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(10)
"""


def _msgpack():
    try:
        import msgpack  # noqa: F401
        return True
    except ImportError:
        return False


@pytest.mark.netns
@pytest.mark.skipif(not _msgpack(), reason="python-can's udp_multicast needs msgpack (not installed)")
def test_a_killed_demodulator_restarted_mid_run_reacquires(tmp_path):
    ok, why = netns_available()
    if not ok:
        pytest.skip(why)
    import math

    import numpy as np

    from hil import offline, scenario

    done = subprocess.run(netns_command([sys.executable, "-c", _SCRIPT, str(tmp_path)]), capture_output=True, text=True,
                          timeout=240, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    r = json.loads(done.stdout.strip().splitlines()[-1])
    assert r["first_rc"] == -9 and r["sim_rc"] == 0 and r["second_rc"] == 0, r["err"]
    second = r["second"]
    assert second["frames_lost"] == 0 and second["first_sample_index"] > 0  # joined mid-run, nothing counted lost
    dump = np.load(tmp_path / "second.npz")
    idx = dump["sample_index"]
    scn = scenario.load("bench-default", ["scenario.duration_s=5.0"])
    truth = offline.simulate(scn, 0, int(idx.max()) + 1).theta_rad[idx]
    err = np.abs(math.pi - np.mod(math.pi - (truth - dump["theta_rad.type3"]), 2 * math.pi))
    assert err[0] < 0.01  # atan2 start (ADC quantisation and noise only)
    assert err[int(0.05 * scn.sample_rate_hz):].max() < 1e-3
