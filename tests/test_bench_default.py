"""``hil bench`` with no bus flags where there is no SocketCAN: the three nodes run as separate
processes on udp_multicast inside a private network namespace (``unshare -n`` as root, ``unshare
-rn`` for anyone else), said in one line; only where no namespace can be made do they share one
process on the virtual bus, saying why. ``-i virtual`` asks for one process."""

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hil.bus import sockets

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.skipif(sockets.socketcan_available("vcan0")[0], reason="vcan0 exists here: nothing to fall back from")

# as uid 65534: the interpreter may sit under a directory only root can enter (/root/.pyenv here),
# so a private mount namespace puts a world-readable tmpfs over /root with the interpreter bound
# back in; the machine's mounts are untouched (private propagation)
_AS_NOBODY = """set -e
py="$1"; real=$(readlink -f "$1"); shift
mkdir -p "$HOME/bind"
if [ "${real#/root/}" != "$real" ]; then
  top=/root/$(echo "${real#/root/}" | cut -d/ -f1)
  mount --bind "$top" "$HOME/bind"
  mount -t tmpfs -o mode=755 tmpfs /root
  mkdir -p "$top"
  mount --bind "$HOME/bind" "$top"
fi
cd "$HOME"
exec setpriv --reuid 65534 --regid 65534 --clear-groups env HOME="$HOME" PYTHONPATH="$PYTHONPATH" "$py" "$@"
"""


def _bench(tmp_path, *extra, env=None, timeout=300, prefix=()):
    out = tmp_path / "rec"
    cmd = [*prefix, sys.executable, "-m", "hil", "bench", "--set", "scenario.duration_s=1", "--out-dir", str(out), "--json", *extra]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


def _notes(r):
    return [line for line in r.stderr.splitlines() if "SocketCAN unavailable" in line]


@pytest.mark.netns
def test_no_flags_runs_three_processes_in_a_private_namespace(tmp_path):
    if os.geteuid() != 0 or not shutil.which("unshare"):
        pytest.skip("needs root and unshare")
    r = _bench(tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    notes = _notes(r)
    assert len(notes) == 1 and "as processes on udp_multicast in a private network namespace (unshare -n;" in notes[0]
    out = json.loads(r.stdout)
    f = out["frames"]
    assert out["mode"] == "processes" and out["bus"]["interface"] == "udp_multicast"
    assert f["received"] == f["sent"] == f["expected"] > 0 and f["lost"] == 0
    assert all(out["comparison"]["bit_identical"].values())


@pytest.mark.netns
def test_an_unprivileged_user_gets_three_processes_too(tmp_path, request):
    """uid 65534 (nobody), no capabilities: the bench makes a user + network namespace itself."""
    if os.geteuid() != 0 or not all(shutil.which(t) for t in ("unshare", "setpriv", "mount")):
        pytest.skip("needs root to become uid 65534 (setpriv) with the interpreter reachable (mount)")
    # pytest's tmp_path sits under a directory only root may enter: the user's home goes beside it
    home = Path(tempfile.mkdtemp(prefix="hil-nobody-"))
    request.addfinalizer(lambda: shutil.rmtree(home, ignore_errors=True))
    os.chmod(home, 0o755)
    os.chown(home, 65534, 65534)
    out = home / "rec"
    env = dict(os.environ, HOME=str(home), PYTHONPATH=str(ROOT))
    script = tmp_path / "as_nobody.sh"
    script.write_text(_AS_NOBODY)
    cmd = ["unshare", "-m", "--propagation", "private", "sh", str(script), sys.executable, "-m", "hil", "bench",
           "--set", "scenario.duration_s=1", "--out-dir", str(out), "--json"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    notes = _notes(r)
    assert len(notes) == 1 and "(unshare -r -n;" in notes[0], r.stderr[-1000:]
    o = json.loads(r.stdout)
    f = o["frames"]
    assert o["mode"] == "processes" and f["received"] == f["sent"] == f["expected"] > 0 and f["lost"] == 0
    assert all(o["comparison"]["bit_identical"].values())
    rec = Path(o["recording"])
    assert rec.is_file() and rec.stat().st_uid == 65534  # written by the user, not by a root inside


def test_where_no_namespace_can_be_made_it_says_why_and_runs_in_one_process(tmp_path):
    """unshare is not on PATH: the bench cannot make a namespace, so it runs in one process."""
    bare = tmp_path / "bin"
    bare.mkdir()
    env = dict(os.environ, PATH=str(bare), PYTHONPATH=str(ROOT))
    r = _bench(tmp_path, env=env)
    assert r.returncode in (0, 1), r.stderr[-2000:]  # 1: the one process may not keep real time on a busy machine
    notes = _notes(r)
    assert len(notes) == 1 and "no private network namespace (needs unshare" in notes[0] and "virtual bus" in notes[0]
    o = json.loads(r.stdout)
    assert o["mode"] == "in-process" and o["frames"]["lost"] == 0


def test_virtual_asks_for_one_process(tmp_path):
    r = _bench(tmp_path, "-i", "virtual")
    assert not _notes(r)
    o = json.loads(r.stdout)
    assert o["mode"] == "in-process" and o["frames"]["received"] == o["frames"]["expected"]


def test_the_logger_is_niced_only_where_its_receive_buffer_can_be_forced(monkeypatch):
    """Root forces the logger's buffer to hold seconds, so it may wait behind the other nodes (10
    nicer); uid 65534 gets net.core.rmem_max at most, so it runs as nice as they do."""
    from hil.bus import sockets as socks
    from hil.live import bench

    for forced, want in ((True, bench.LOGGER_NICE_STEP), (False, 0)):
        monkeypatch.setattr(socks, "receive_buffer_forced", lambda forced=forced: forced)
        c = bench._Children(nice=2)
        assert (c.nice_of("log"), c.nice_of("demod"), c.nice_of("sim")) == (2 + want, 2, 2)
    monkeypatch.undo()
    if os.geteuid() != 0 or not shutil.which("setpriv"):
        pytest.skip("needs root, and setpriv to be uid 65534")
    assert sockets.receive_buffer_forced()  # root here
    probe = "import sys; from hil.bus import sockets; print(sockets.receive_buffer_forced())"
    r = subprocess.run(["setpriv", "--reuid", "65534", "--regid", "65534", "--clear-groups", sys.executable, "-c", probe],
                       capture_output=True, text=True, timeout=120, cwd="/", env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0 and r.stdout.split() == ["False"], r.stderr[-500:]
