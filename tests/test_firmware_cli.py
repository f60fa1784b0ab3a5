"""The firmware, board and conformance commands: usage errors, --json twins, and the stand-in board
and the suite as two processes on a udp_multicast bus inside a private network namespace."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def hil(*args, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


@pytest.mark.parametrize("args, needle", [
    (["board", "-i", "virtual", "--estimate-slot", "1", "--demodulator", "type3"], "--estimate-slot: expected --fd"),
    (["board", "-i", "virtual", "--fault-envelope-dlc", "9"], "envelope_dlc: expected a classic CAN DLC"),
    (["board", "-i", "virtual", "--demodulator", "atan"], "--demodulator atan"),
    (["board", "-i", "virtual", "--demodulator", "nope"], "--demodulator: expected one of"),
    (["board", "-i", "virtual", "--fd", "--demodulator", "type3", "--estimate-slot", "99"], "--estimate-slot: expected a slot 0.."),
    (["board", "-i", "virtual", "--fd", "--estimate-slot", "1"], "--estimate-slot: expected --demodulator as well"),
    (["board", "-i", "virtual", "--duration", "0"], "--duration"),
    (["conformance", "-i", "virtual", "--rate-tolerance", "2"], "--rate-tolerance: expected a fraction > 0 and < 1"),
    (["conformance", "-i", "virtual", "--measure-s", "0.1"], "--measure-s: expected a number of seconds from 0.3 (three heartbeats)"),
    (["firmware", "coefficients", "no-such-scenario"], "no-such-scenario"),
])
def test_usage_errors_are_one_line(args, needle):
    r = hil(*args)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("WARNING")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_generate_check_and_its_json_twin():
    human, machine = hil("firmware", "generate", "--check"), hil("firmware", "generate", "--check", "--json")
    assert human.returncode == 0 and machine.returncode == 0
    assert json.loads(machine.stdout) == {"stale": [], "up_to_date": True}
    assert "up to date" in human.stdout


def test_agreement_reports_the_same_figures_in_both_forms():
    human, machine = hil("firmware", "agreement", "paper-case1"), hil("firmware", "agreement", "paper-case1", "--json")
    assert human.returncode == 0 and machine.returncode == 0, human.stderr
    loops = json.loads(machine.stdout)["loops"]
    assert set(loops) == {"type2", "type3"} and all(r["within_bound"] for r in loops.values())
    for r in loops.values():
        assert f"{r['max_omega_dev_rad_s']:.3g}" in human.stdout


def test_board_runs_for_a_duration_and_reports():
    r = hil("board", "-i", "virtual", "-c", "cli-board", "--autostart", "--duration", "0.5", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    # nobody else on the channel: the board streams on its own after --autostart, at ~5000 frames/s
    assert s["runs"] == 1 and 1500 < s["envelopes_out"] <= 2600 and s["send_errors"] == 0
    assert list(s) == ["frames_out", "envelopes_out", "estimates_out", "board_estimates_out", "frames_in", "samples", "runs", "send_errors",
                       "dropped_by_fault", "faults", "demodulator", "estimate_slot", "scenario", "bus"]


NETNS_SCRIPT = """
set -e
ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo
{py} -m hil {node_cmd} -i udp_multicast -c 239.74.163.9 {board_args} --json > {out}/board.json 2> {out}/board.err &
BOARD=$!
trap 'kill -TERM $BOARD 2>/dev/null || true' EXIT
sleep 1.5
set +e
{py} -m hil conformance --node {node} -i udp_multicast -c 239.74.163.9 --measure-s 0.8 --interruption-s 0.3 --json > {out}/conformance.json
RC=$?
kill -TERM $BOARD; wait $BOARD; echo $? > {out}/board.rc
exit $RC
"""


def _in_netns(tmp_path, board_args="", node_cmd="board", node="BOARD"):
    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs root, unshare and ip to create a private network namespace")
    script = NETNS_SCRIPT.format(py=sys.executable, out=tmp_path, board_args=board_args, node_cmd=node_cmd, node=node)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(["unshare", "-n", "sh", "-c", script], cwd=ROOT, env=env, start_new_session=True)
    try:
        rc = p.wait(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)  # the namespace's shell and the board we started
        p.wait()
        raise
    return rc, json.loads((tmp_path / "conformance.json").read_text()), json.loads((tmp_path / "board.json").read_text())


@pytest.mark.netns
def test_conformance_passes_against_the_board_process_across_processes(tmp_path):
    rc, report, board = _in_netns(tmp_path)
    assert rc == 0 and report["passed"], [c for c in report["checks"] if not c["passed"]]
    assert (tmp_path / "board.rc").read_text().strip() == "0"  # SIGTERM: clean exit with a summary
    assert board["runs"] == 2 and board["envelopes_out"] > 3000


@pytest.mark.netns
def test_conformance_fails_against_a_skipping_board_process(tmp_path):
    rc, report, board = _in_netns(tmp_path, "--fault-skip-every 25")
    checks = {c["name"]: c for c in report["checks"]}
    assert rc == 1 and not report["passed"]
    assert checks["counter"]["passed"] is False and "EnvCounter jumped by 2" in checks["counter"]["reason"]
    assert checks["sample_rate"]["passed"] and checks["heartbeat"]["passed"]
    assert board["dropped_by_fault"] > 0


@pytest.mark.netns
def test_the_simulator_passes_the_same_suite(tmp_path):
    """`hil sim`, written independently against the same DBC, honours the same contract as the
    board (run as node SIM: waiting for START and staying on the bus between runs)."""
    args = "--wait-start --keep-running --truth-every 0 --set scenario.duration_s=600"
    rc, report, _ = _in_netns(tmp_path, args, node_cmd="sim", node="SIM")
    assert rc == 0 and report["passed"], [c for c in report["checks"] if not c["passed"]]


def test_board_publishes_on_board_estimates_on_the_internal_channel():
    """With --internal-channel the CAN FD estimates leave the board's bus for the bench-internal one."""
    r = hil("board", "-i", "virtual", "-c", "cli-board-est", "--internal-channel", "cli-board-est-internal", "--fd",
            "--demodulator", "type3", "--estimate-slot", "2", "--autostart", "--duration", "0.4", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["estimates_out"] == s["envelopes_out"] > 500 and s["send_errors"] == 0
    assert s["bus"]["internal_channel"] == "cli-board-est-internal"


def test_twenty_sigterms_mid_run_each_end_cleanly_with_the_summary():
    # A signal handler that raises lands wherever the interpreter is, ctypes argument conversion
    # included (ctypes.ArgumentError, exit 1, no summary); the runner takes signals as a request.
    # The delays spread the signal over the loop: between firmware calls, inside them, at exit.
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    delays = [0.02 * k for k in range(20)]  # 0 .. 0.38 s after the board says it runs
    for k, delay in enumerate(delays):
        p = subprocess.Popen([sys.executable, "-m", "hil", "board", "-i", "virtual", "-c", f"sigterm-{os.getpid()}-{k}", "--autostart"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
        try:
            first = p.stdout.readline()
            assert first.startswith("board on "), first + p.stderr.read()
            time.sleep(delay)
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        assert p.returncode == 0, (k, err)
        assert "Traceback" not in err and out.strip().splitlines()[-1].startswith("board: "), (k, out, err)
