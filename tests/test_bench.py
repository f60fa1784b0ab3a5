"""The whole bench: in one process on python-can's virtual bus; across real OS processes on
udp_multicast inside a private network namespace (netns); on SocketCAN vcan0 (vcan).

Each asserts the frame counts (every ENVELOPE frame sent and received, none lost, duplicated or
reordered, one ESTIMATE per demodulator per frame), the live estimates equal to the offline path on
the same samples bit for bit (the demodulator's in-process float64 values), the recorded ESTIMATE
frames equal to those estimates quantised by the DBC (raw integers), and the Table 2 metrics equal.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.live import bench
from hil.protocol import wire
from hil.recording import mcap_io

ROOT = Path(__file__).resolve().parent.parent


def _check(out: dict, n_demods: int = 3) -> None:
    f = out["frames"]
    assert f["sent"] == f["expected"] == f["received"] == out["comparison"]["samples_scenario"] // 2
    assert (f["lost"], f["duplicated"], f["out_of_order"]) == (0, 0, 0)
    assert f["estimates_sent"] == n_demods * f["sent"]
    c = out["comparison"]
    assert c["samples_received"] == c["samples_scenario"] and c["codes_match_scenario"]
    assert all(c["bit_identical"].values()) and len(c["bit_identical"]) == n_demods
    assert c["metrics_equal"] and c["live_metrics"] == c["offline_metrics"]
    w = c["wire"]
    assert w["identical"] and sum(w["frames"].values()) == f["estimates_sent"] and w["unmatched"] == 0
    s = mcap_io.read_summary(out["recording"])
    frames = mcap_io.read_recording(out["recording"]).frames
    by_id = {int(i): int(n) for i, n in zip(*np.unique(frames.id, return_counts=True))}
    assert by_id[wire.frame_id("ENVELOPE")] == f["sent"]  # every frame is in /can/frames
    assert all(by_id[wire.frame_id(f"ESTIMATE_{k}")] == f["sent"] for k in range(n_demods))
    assert 0 < s["topics"]["/can/ENVELOPE"] <= f["sent"]  # decoded for Foxglove, decimated
    assert "hil.dbc" in s["attachments"] and any(a.endswith(".toml") for a in s["attachments"])
    assert s["metadata"]["scenario"]["demodulator_slots"] == "0=type2,1=type3,2=atan"


def test_bench_in_one_process_on_the_virtual_bus(tmp_path):
    out = bench.run(bench.BenchOptions(overrides=["scenario.duration_s=0.8"], bus=None, out_dir=tmp_path))
    assert out["mode"] == "in-process"
    _check(out)
    assert Path(out["recording"]).name.endswith("_bench-default.mcap")


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_bench_process(cmd, timeout_s, sigint_ignored=False):
    """Run the bench in its own process group; on timeout, SIGTERM then SIGKILL the whole group.
    ``sigint_ignored``: start it as a shell's background job would be (SIGINT ignored, inherited
    by its children), which the bench must survive: it stops its nodes with SIGTERM."""
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=_ignore_sigint if sigint_ignored else None)
    try:
        out, err = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            out, err = p.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            out, err = p.communicate()
        pytest.fail(f"bench did not finish in {timeout_s} s: {err[-2000:]}")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert _no_children_left(p.pid), "a bench process is still running"
    return p.returncode, out, err


def _no_children_left(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return False
    except ProcessLookupError:
        return True


def _has_msgpack() -> bool:
    try:
        import msgpack  # noqa: F401  python-can's udp_multicast needs it
    except ImportError:
        return False
    return True


@pytest.mark.netns
@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("unshare"), reason="needs root and unshare for a private network namespace")
@pytest.mark.skipif(not _has_msgpack(), reason="python-can's udp_multicast needs msgpack (not installed)")
def test_bench_across_processes_on_udp_multicast_in_a_private_namespace(tmp_path):
    cmd = [sys.executable, "-m", "hil", "bench", "--netns", "--set", "scenario.duration_s=2", "--out-dir", str(tmp_path), "--json"]
    rc, out, err = _run_bench_process(cmd, 300, sigint_ignored=True)
    assert rc == 0, err[-3000:]
    res = json.loads(out)
    assert res["mode"] == "processes" and res["bus"]["interface"] == "udp_multicast"
    _check(res)
    rep = res["reports"]  # the simulator ends with the scenario; demod and log are stopped by SIGTERM
    assert not rep["sim"]["interrupted"] and rep["demod"]["interrupted"] and rep["log"]["interrupted"]
    assert set(res["cpu_fraction"]) == {"sim", "demod", "log"}


@pytest.mark.vcan
def test_bench_across_processes_on_vcan0(tmp_path):
    # the VM is emulated (15-20x slower): a short run at 1 kHz
    cmd = [sys.executable, "-m", "hil", "bench", "-i", "socketcan", "-c", "vcan0", "--set", "scenario.duration_s=0.6",
           "--set", "scenario.sample_rate_hz=1000.0", "--internal-channel", "vcan1", "--ready-timeout", "900",
           "--out-dir", str(tmp_path), "--json"]
    rc, out, err = _run_bench_process(cmd, 1500)
    assert rc == 0, err[-3000:]
    res = json.loads(out)
    assert res["mode"] == "processes" and res["bus"]["interface"] == "socketcan"
    _check(res)
