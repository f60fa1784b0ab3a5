"""Killing the bench mid-run, as a user does (kill -TERM, -INT, -HUP; Ctrl-C), in one process on the
virtual bus and as processes in a private network namespace: no process it started is left, the
recording is complete (the logger finished it, with its summary), no temporary file is left, and
the exit code says the run did not finish."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.recording import mcap_io

ROOT = Path(__file__).resolve().parent.parent


def _pids_mentioning(text: str) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if text in (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    out.append(int(p.name))
            except OSError:
                pass
    return out


@pytest.mark.parametrize("netns, sig", [
    (False, signal.SIGTERM), (False, signal.SIGINT), (False, signal.SIGHUP),
    pytest.param(True, signal.SIGTERM, marks=pytest.mark.netns), pytest.param(True, signal.SIGINT, marks=pytest.mark.netns),
    pytest.param(True, signal.SIGHUP, marks=pytest.mark.netns),
])
def test_a_signal_mid_run_stops_everything_and_keeps_the_recording(tmp_path, netns, sig):
    if netns and (os.geteuid() != 0 or not Path("/usr/bin/unshare").exists()):
        pytest.skip("needs root and unshare for a private network namespace")
    out, tmp = tmp_path / "rec", tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp))
    cmd = [sys.executable, "-m", "hil", "bench", "--set", "scenario.duration_s=30", "--out-dir", str(out)] + (["--netns"] if netns else ["-i", "virtual"])
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        end = time.monotonic() + 90
        rec = None
        while time.monotonic() < end and p.poll() is None:  # mid-run: the recording is being written
            found = list(out.glob("*.mcap")) if out.is_dir() else []
            if found and found[0].stat().st_size > 200_000:
                rec = found[0]
                break
            time.sleep(0.2)
        assert rec is not None, p.stderr.read() if p.poll() is not None else "no recording grew within 90 s"
        p.send_signal(sig)
        rc = p.wait(timeout=90)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    err = p.stderr.read().decode(errors="replace")
    assert rc != 0 and "Traceback" not in err, (rc, err[-2000:])
    assert _pids_mentioning(str(out)) == [], "a process the bench started is still running"
    f = mcap_io.read_recording(rec)
    assert f.complete and len(f.frames) > 5_000, f.warnings  # what was recorded before the signal: a 200 KB file holds ~10 000
    assert list(tmp.iterdir()) == []  # the bench's work directory is gone
