"""Issue 12's reproductions of bad input: each gives one line naming the value and what was
expected, exit code 2, no traceback, and writes nothing (a hostile-but-fair user's inputs, run as
that user runs them, through the command line)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
REF = str(ROOT / "recordings" / "reference" / "paper-case2.mcap")


def hil(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize("args, needle", [
    # stream decimations and niceness: named by their flag, bounded
    (["bench", "--truth-every", "-1"], "--truth-every: expected an integer from 0 (no TRUTH) to 1000000"),
    (["bench", "--estimate-every", "99999999999"], "--estimate-every: expected an integer from 1 to 1000000"),
    (["demod", "--estimate-every", "0"], "--estimate-every: expected an integer from 1 to 1000000"),
    (["bench", "--nice", "100"], "--nice: expected an integer from -20 to 19"),
    (["conformance", "--measure-s=--"], "--measure-s: expected a value, but got '--'"),
    (["conformance", "--sample-rate-hz", "inf"], "--sample-rate-hz: expected a rate > 0 Hz"),
    # scenario values that used to allocate without a bound or raise inside numpy/scipy
    (["offline", "paper-case1", "--set", "scenario.duration_s=1e6"], "scenario.duration_s: expected at most"),
    (["offline", "paper-case1", "--set", "scenario.duration_s=1e308"], "scenario.duration_s: expected at most"),
    (["offline", "paper-case1", "--set", "scenario.sample_rate_hz=1e-300"], "scenario.sample_rate_hz: expected a rate from 1"),
    (["offline", "paper-case1", "--set", "scenario=1"], "scenario: expected a table"),
    (["offline", "paper-case1", "--set", "resolver=[1,2]"], "resolver: expected a table"),
    (["offline", "paper-case1", "--set", "demodulators.type3.ripple_db=1e308"], "ripple_db: expected a pass-band ripple in (0, 20] dB"),
    (["offline", "paper-case1", "--set", 'trajectory.kind="table"', "--set", 'trajectory.file="/dev/zero"'],
     "trajectory.file: expected a regular CSV file"),
    (["offline", "paper-case1", "--set", 'faults.events=[{kind=["drop"], start_s=0, duration_s=1}]'], "faults.events[0].kind: expected one of"),
    (["offline", "paper-case1", "--set", 'scenario.name="x/../../victim"'], "scenario.name: expected 1-64 letters"),
    # options: NaN, infinities, negative durations, unbounded counts
    (["export", REF, "--start", "nan", "-o", "x.log"], "--start: expected a number of seconds"),
    (["export", REF, "--duration", "-1", "-o", "x.log"], "--duration: expected a number of seconds > 0"),
    (["bench", "--demod-poll-us", "inf"], "--demod-poll-us: expected 0 or a number of microseconds up to 1e6"),
    (["bench", "--ready-timeout", "nan"], "--ready-timeout: expected a number of seconds > 0"),
    (["bench", "--netns", "--demod-poll-us", "nan"], "--demod-poll-us: expected 0 or a number of microseconds up to 1e6"),  # fuzz regression-16
    (["demod", "--duration", "-1"], "--duration: expected a number of seconds > 0"),
    (["log", "--duration", "-1"], "--duration: expected a number of seconds > 0"),
    (["info", REF, "--gap-ms", "nan"], "--gap-ms: expected a time in ms > 0"),
    (["report", REF, "--start-s", "inf"], "--start-s: expected a number of seconds"),
    (["replay", REF, "--rate", "nan", "-i", "virtual"], "--rate: expected a speed factor from 0 to 1000"),
    (["protocol", "--sample-rate", "inf"], "--sample-rate: expected a rate > 0"),
    (["tune", "paper-case1", "--grid", "ripple_db=1,2", "--top", "-1"], "--top: expected a count from 1"),
    (["tune", "paper-case1", "--grid", "ripple_db=1:2:100000000"], "--grid ripple_db: expected a count from 1 to 10000"),
    (["tune", "paper-case1", "--grid", "ripple_db=1,nan"], "--grid ripple_db: expected 1 to 10000 finite values"),
    (["tune", "paper-case1", "--demod", "type2", "--grid", "ka_per_s2=4e4,5e4", "--set", "demodulators.type2.resolution_bits=12"],
     "--demod: expected a loop the grid can change, but 'type2' is the AD2S1210's 12-bit preset"),
    # outputs checked before the work starts
    (["report", REF, "--out", "FILE"], "--out: expected a directory to write into, but"),
    (["report", "", "--truth", "scenario"], "recording: expected an MCAP recording, but '' is empty"),  # fuzz regression-15
    (["report", "dir"], "recording: expected an MCAP recording, but 'dir' is a directory"),
    (["bench", "--out-dir", "FILE"], "--out-dir: expected a directory to write into, but"),
    (["log", "-o", "/proc/version", "-i", "virtual", "--duration", "0.1"], "recording: expected a new file to write"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, needle):
    (tmp_path / "FILE").write_text("not a directory")
    (tmp_path / "dir").mkdir()
    r = hil(*args, cwd=tmp_path)
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("WARNING")]
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE", "dir"]  # nothing written


def test_a_non_utf8_scenario_is_named(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes('[scenario]\nname = "caf\xe9"\n'.encode("latin-1"))
    r = hil("offline", str(p))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    # the first non-UTF-8 byte is the e acute of "caf\xe9", after the 22 bytes of [scenario]\nname = "caf
    assert r.stderr.strip() == f"error: {p}: expected a UTF-8 TOML file, but byte 22 is not UTF-8"


def test_a_scenario_name_never_writes_outside_the_output_directory(tmp_path):
    out = tmp_path / "a" / "b" / "out"
    victim = tmp_path / "a" / "victim.json"
    victim.parent.mkdir(parents=True)
    victim.write_text("precious")
    r = hil("bench", "--set", 'scenario.name="x/../../victim"', "--set", "scenario.duration_s=0.6", "--out-dir", str(out))
    assert r.returncode == 2 and "scenario.name" in r.stderr
    assert victim.read_text() == "precious" and not out.exists() and sorted(p.name for p in victim.parent.iterdir()) == ["victim.json"]
