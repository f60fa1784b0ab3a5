"""``hil bench --restart``: the demodulator process is killed (SIGKILL) mid-run by someone else;
the bench starts it again, says so (an event from the bench, and one seen on the bus: the node's
heartbeat uptime fell), and the run completes: the new instance re-acquires on the first frame it
hears and its estimates equal the offline demodulators on the samples it received, bit for bit,
on the wire too. Real processes on udp_multicast in a private network namespace."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil.bus.netns import netns_available

ROOT = Path(__file__).resolve().parent.parent
#: the run's length: a restarted process needs its start-up (python, imports, the bus; up to ~6 s on
#: this 2-core machine when it is busy) to hear the rest of the run
RUN_S = 10


@pytest.mark.netns
def test_bench_restarts_a_killed_demodulator_and_reports_it(tmp_path):
    ok, why = netns_available()
    if not ok:
        pytest.skip(why)
    cmd = [sys.executable, "-m", "hil", "-v", "bench", "--netns", "--restart", "--json", "--out-dir", str(tmp_path), "--ready-timeout", "180",
           "--set", f"scenario.duration_s={RUN_S}"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err_lines, pids, started = [], {}, threading.Event()

    def read_err():
        for line in p.stderr:
            err_lines.append(line)
            m = re.search(r"started (\w+) pid (\d+)", line)
            if m:
                pids.setdefault(m.group(1), int(m.group(2)))
            if "START sent" in line:
                started.set()

    t = threading.Thread(target=read_err, daemon=True)
    t.start()
    # stdout in a thread of its own: communicate() would read stderr too, beside read_err
    outs: list[str] = []
    t_out = threading.Thread(target=lambda: outs.append(p.stdout.read()), daemon=True)
    t_out.start()
    try:
        assert started.wait(120), "".join(err_lines[-20:])
        time.sleep(2.0)  # mid-run: 2 s into it
        os.kill(pids["demod"], signal.SIGKILL)  # the first demodulator this bench started
        p.wait(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    t.join(10)
    t_out.join(10)
    out = outs[0] if outs else ""
    # the run is reported in full, and the bench says what it did not do: exit 1 naming the restart
    # and the frames the killed instance never demodulated (read from the JSON)
    assert p.returncode == 1, "".join(err_lines[-30:])
    assert out.strip(), "".join(err_lines[-30:])  # the report, not only a one-line error
    r = json.loads(out)
    assert any("never demodulated" in f for f in r["failed_checks"]), r["failed_checks"]
    assert any(f.startswith("demod: restarted mid-run") for f in r["failed_checks"]), r["failed_checks"]
    by_bench = [e for e in r["events"] if e["event"] == "restarted by the bench"]
    assert [(e["node"], e["exit_code"]) for e in by_bench] == [("demod", -signal.SIGKILL)]
    assert 1.5 < by_bench[0]["at_s"] < 4.0
    assert any(e["node"] == "DEMOD" and e["event"].startswith("restart seen on the bus") for e in r["events"])
    f = r["frames"]
    assert 0 < f["received"] < f["sent"] == f["expected"]  # the new instance heard the rest of the run
    assert f["lost"] == 0  # it counts no loss for what it never expected
    c = r["comparison"]
    assert all(c["bit_identical"].values())  # live == offline on the samples the new instance received
    w = c["wire"]
    assert sum(w["mismatches"].values()) == 0 and w["unmatched"] == 0 and w["before_first_sample"] > 0


@pytest.mark.netns
def test_bench_restarts_a_killed_logger_and_reports_both_files_and_the_gap(tmp_path):
    """The logger is SIGKILLed 2 s into the run: the bench starts a new one on a file of its own, names
    both files in the summary, counts the frames in both, reports the time between them as not
    recorded, and exits 1 saying so."""
    ok, why = netns_available()
    if not ok:
        pytest.skip(why)
    cmd = [sys.executable, "-m", "hil", "-v", "bench", "--netns", "--restart", "--json", "--out-dir", str(tmp_path), "--ready-timeout", "180",
           "--set", f"scenario.duration_s={RUN_S}"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err_lines, pids, started = [], {}, threading.Event()

    def read_err():
        for line in p.stderr:
            err_lines.append(line)
            m = re.search(r"started (\w+) pid (\d+)", line)
            if m:
                pids.setdefault(m.group(1), int(m.group(2)))
            if "START sent" in line:
                started.set()

    t = threading.Thread(target=read_err, daemon=True)
    t.start()
    # stdout in a thread of its own: communicate() would read stderr too, beside read_err
    outs: list[str] = []
    t_out = threading.Thread(target=lambda: outs.append(p.stdout.read()), daemon=True)
    t_out.start()
    try:
        assert started.wait(120), "".join(err_lines[-20:])
        time.sleep(2.0)
        os.kill(pids["log"], signal.SIGKILL)
        p.wait(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    t.join(10)
    t_out.join(10)
    out = outs[0] if outs else ""
    assert p.returncode == 1, "".join(err_lines[-30:])
    assert out.strip(), "".join(err_lines[-30:])  # the report, not only a one-line error
    r = json.loads(out)
    files = r["reports"]["log"]["files"]
    assert len(files) == 2 and [Path(f["path"]).name for f in files] == [Path(r["recording"]).name,
                                                                         Path(r["recording"]).stem + "-1.mcap"]
    assert r["recordings"] == [f["path"] for f in files]
    assert all(Path(f["path"]).is_file() and f["frames"] > 0 for f in files)
    # the new logger needs at least a process start (python, imports, the bus) before it records:
    # the gap is real and positive, and shorter than the run
    assert 0.0 < files[1]["gap_before_s"] < RUN_S
    assert r["frames"]["recorded"] == files[0]["frames"] + files[1]["frames"]
    assert any(f.startswith("recording: expected one file covering the run, but the logger restarted: 2 files")
               for f in r["failed_checks"]), r["failed_checks"]
    assert any(f.startswith("log: restarted mid-run") for f in r["failed_checks"]), r["failed_checks"]
