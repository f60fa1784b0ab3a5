"""What ``hil bench`` prints about its frames is what ``hil report`` computes from the recording
the bench made: one run with bus faults injected (drops, duplicates, reordering, corrupt payloads,
wrong DLCs), in one process on the virtual bus, where the demodulator and the logger hear the very
same frames. Exact equality: both run one sequence check (hil.protocol.sequence)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "hil" / "scenario" / "shipped" / "bench-default.toml"

FAULTS = """
[faults]
seed = 11

[[faults.events]]
kind = "drop"
start_s = 0.6
duration_s = 0.1
probability = 0.2

[[faults.events]]
kind = "duplicate"
start_s = 0.75
duration_s = 0.1
probability = 0.2

[[faults.events]]
kind = "reorder"
start_s = 0.9
duration_s = 0.1
probability = 0.2

[[faults.events]]
kind = "corrupt"
start_s = 1.05
duration_s = 0.1
probability = 0.3

[[faults.events]]
kind = "wrong_dlc"
start_s = 1.2
duration_s = 0.02
dlc = 6
"""

KEYS = ("received", "lost", "duplicated", "out_of_order", "corrupt", "unconfirmed", "reordered")


def _hil(*args):
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_the_bench_s_counts_are_the_report_s(tmp_path):
    scn = tmp_path / "faulty.toml"
    scn.write_text(SHIPPED.read_text().replace('name = "bench-default"', 'name = "faulty"') + FAULTS)
    b = _hil("bench", str(scn), "-i", "virtual", "--set", "scenario.duration_s=1.5", "--out-dir", str(tmp_path / "rec"), "--json")
    # the faults are the point of this run: its own checks do not count their loss as a failure
    assert b.returncode in (0, 1), b.stderr[-2000:]
    bench = json.loads(b.stdout)
    f = bench["frames"]
    assert f["lost"] > 0 and f["duplicated"] > 0 and f["corrupt"] > 0, f  # each fault left its mark
    r = _hil("report", bench["recording"], "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    fs = json.loads(r.stdout)["frame_stats"]
    assert {k: f[k] for k in KEYS} == {k: fs[k] for k in KEYS}
    assert f["recorded"] == fs["frames_total"]
