"""Kill ``hil bench`` mid-run the way users do, many times, and check what is left.

    python benchmarks/signal_run.py [--runs 10] [--signals TERM,INT,HUP] [--modes virtual,netns] [--json]

Each run starts ``hil bench`` (30 s scenario) in its own session with a private TMPDIR, waits
until its recording is being written, sends the signal to the bench alone (as ``kill -TERM PID``
does), and checks: the bench exits non-zero without a traceback, no process mentioning the run's
output directory is left, the recording reads back complete (the logger wrote its summary), and
the temporary directory is empty. Prints one row per (signal, mode) and exits 1 if any run failed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.recording import mcap_io  # noqa: E402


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


def one(sig: signal.Signals, mode: str) -> str | None:
    """None if the run left everything as it should, else what was wrong."""
    with tempfile.TemporaryDirectory(prefix="hil-signal-run-") as work:
        out, tmp = Path(work) / "rec", Path(work) / "tmp"
        tmp.mkdir()
        env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp))
        cmd = [sys.executable, "-m", "hil", "bench", "--set", "scenario.duration_s=30", "--out-dir", str(out)]
        cmd += ["--netns"] if mode == "netns" else ["-i", "virtual"]
        p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        rec = None
        try:
            end = time.monotonic() + 90
            while time.monotonic() < end and p.poll() is None:
                found = list(out.glob("*.mcap")) if out.is_dir() else []
                if found and found[0].stat().st_size > 200_000:
                    rec = found[0]
                    break
                time.sleep(0.2)
            if rec is None:
                return "no recording grew within 90 s"
            p.send_signal(sig)
            rc = p.wait(timeout=90)
        except subprocess.TimeoutExpired:
            return "the bench did not exit within 90 s of the signal"
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        err = p.stderr.read().decode(errors="replace")
        left = _pids_mentioning(str(out))
        if left:
            for pid in left:  # ours: they mention this run's private output directory
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            return f"processes left: {left}"
        if rc == 0 or "Traceback" in err:
            return f"exit code {rc}" + (" with a traceback" if "Traceback" in err else "")
        f = mcap_io.read_recording(rec)
        if not f.complete:
            return f"recording incomplete: {f.warnings}"
        if list(tmp.iterdir()):
            return f"temporary files left: {[x.name for x in tmp.iterdir()]}"
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--signals", default="TERM,INT,HUP")
    ap.add_argument("--modes", default="virtual,netns")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = []
    for mode in a.modes.split(","):
        for name in a.signals.split(","):
            sig = signal.Signals[f"SIG{name}"]
            t0 = time.monotonic()
            failures = [why for why in (one(sig, mode) for _ in range(a.runs)) if why]
            rows.append({"signal": name, "mode": mode, "runs": a.runs, "failed": len(failures), "why": failures,
                         "seconds": round(time.monotonic() - t0, 1)})
            if not a.json:
                print(f"SIG{name:4} {mode:8} {a.runs} runs, {len(failures)} failed ({rows[-1]['seconds']} s)"
                      + (f": {failures}" if failures else ""), flush=True)
    if a.json:
        print(json.dumps(rows, indent=2))
    return 1 if any(r["failed"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
