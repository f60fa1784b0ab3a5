"""Real-time priority for a node's loop (``--rt-priority``): granted where the process may, refused
with a warning (and normal priority) where it may not. Each case runs in a child process: the test
runner itself must never run under SCHED_FIFO."""

import os
import subprocess
import sys

import pytest

_PROBE = r"""
import logging, os, sys
logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
from hil.live.runner import realtime  # imported first: as nobody, root's Python files may be unreadable
if sys.argv[1] == "drop":
    os.setgid(65534); os.setuid(65534)  # nobody: no CAP_SYS_NICE
granted = realtime(int(sys.argv[2]))
print(granted, os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority)
"""


def _probe(mode: str, priority: int):
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return subprocess.run([sys.executable, "-c", _PROBE, mode, str(priority)], capture_output=True, text=True, timeout=60, env=env)


@pytest.mark.skipif(os.geteuid() != 0, reason="granting SCHED_FIFO needs root")
def test_priority_is_granted_where_allowed():
    r = _probe("keep", 7)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["7", "True", "7"]


def test_zero_leaves_the_process_alone():
    r = _probe("keep", 0)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0", "False", "0"]


@pytest.mark.skipif(os.geteuid() != 0, reason="dropping to nobody needs root")
def test_refused_priority_warns_and_runs_at_normal_priority():
    r = _probe("drop", 7)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0", "False", "0"]
    assert "real-time priority 7 refused" in r.stderr and "Traceback" not in r.stderr
