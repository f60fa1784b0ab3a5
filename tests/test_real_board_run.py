"""The paper's real-motor run (section 4.2, Table 4) with the stand-in board in its own process and
no simulator: hil bench --source board finds the board by its heartbeat, configures and starts it
with acknowledged CONTROL, and reports what needs no truth; hil report of the recording says there
is no truth and gives Table 4. udp_multicast inside a private network namespace (root)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_in_netns

from hil.protocol import wire

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = """
{py} -m hil board real-motor --demodulator type3 -i udp_multicast -c 239.74.163.2 > {out}/board.txt 2>&1 &
B=$!
trap 'kill -TERM $B 2>/dev/null || true' EXIT
{py} -m hil bench real-motor --source board -i udp_multicast --set scenario.duration_s=2 --commanded-speed 6.283185 \
    --out-dir {out}/rec --json > {out}/bench.json 2> {out}/bench.err
echo $? > {out}/bench.rc
kill -TERM $B; wait $B
"""


@pytest.mark.netns
def test_a_board_run_without_simulator_or_truth_gives_table_4(tmp_path):
    run_in_netns(SCRIPT.format(py=sys.executable, out=tmp_path), ROOT, 300)
    assert (tmp_path / "bench.rc").read_text().strip() == "0", (tmp_path / "bench.err").read_text()[-3000:]
    out = json.loads((tmp_path / "bench.json").read_text())
    assert out["source"] == "board" and "sim" not in out["reports"]
    f = out["frames"]
    assert f["expected"] == 10_000 and f["received"] == f["sent"] == 10_000 and f["lost"] == 0
    c = out["comparison"]
    assert c["truth"].startswith("none") and "live_metrics" not in c  # no error against a model nobody named
    assert all(c["bit_identical"].values()) and c["wire"]["identical"]
    for v in c["velocity"].values():
        # 2 pi rad/s commanded; the loops have no steady-state error at constant speed, and the
        # STD ~0.1 rad/s noise averages down over 15000 samples: 0.01 rad/s
        assert abs(v["live"]["vel_avg_minus_commanded"]) < 0.01 and v["live"] == v["offline"]
    assert c["velocity"]["type3"]["live"]["vel_std"] < c["velocity"]["type2"]["live"]["vel_std"]  # the paper's Table 4 order
    # the recording has no TRUTH frames: its report gives no errors, only Table 4
    rec = out["recording"]
    r = subprocess.run([sys.executable, "-m", "hil", "report", rec, "--no-figures", "--json"], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    s = json.loads(r.stdout)
    assert s["metrics"] == {} and s["truth"] == "none"
    vel = s["without_truth"]["velocity"]["type3"]
    assert math.isclose(vel["vel_avg"], c["velocity"]["type3"]["live"]["vel_avg"], abs_tol=2 * wire.velocity_lsb_rad_s())  # wire LSB
    # the board's own float32 type III loop (ESTIMATE_BOARD, classic CAN) against the PC's float64
    # one on the samples it names: the same loop on the same codes, so they differ by float32
    # rounding and the wire's quantisation (LSB 3.7e-7 rad, 1/32 rad/s), not by noise (0.05 rad/s)
    assert "board" in s["without_truth"]["velocity"]
    pair = s["without_truth"]["pairs"]["type3 - board"]
    # the board's velocity LSB (1/32 rad/s) rounds to a uniform error of LSB / sqrt(12) = 0.009 rad/s; 1.5 x it leaves the float32 difference room
    eb_lsb = wire.message("ESTIMATE_BOARD").get_signal_by_name("EbVelocity").scale
    assert pair["samples"] >= 150 and pair["pos_diff_std"] < 2e-6 and pair["vel_diff_std"] < 1.5 * eb_lsb / math.sqrt(12)
