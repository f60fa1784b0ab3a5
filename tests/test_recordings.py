"""Recordings as first-class data: replay offline (batch and process paths), bus replay into a live
demodulator, sequence statistics, truncated and corrupt files, export/import round trips, and a
logger killed with SIGKILL."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.analysis import replay, report
from hil.bus import config, pair
from hil.bus.interface import Frame
from hil.live import bench
from hil.live.demodulator import DemodulatorNode
from hil.protocol import wire
from hil.recording import mcap_io
from hil.recording import reader as recording
from hil.recording.session import recorder_for

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """A fresh in-process bench recording (1 s, three demodulators, one override)."""
    out = bench.run(bench.BenchOptions(overrides=["scenario.duration_s=1.0", "demodulators.type3.ripple_db=0.5"], bus=None,
                                       out_dir=tmp_path_factory.mktemp("bench")))
    return Path(out["recording"]), out


def _frames_of(fr):
    return [Frame(int(fr.id[k]), bytes(fr.data[k, :fr.length[k]]), bool(fr.flags[k] & 2), int(fr.t_ns[k]), bool(fr.flags[k] & 1),
                  bool(fr.flags[k] & 4)) for k in range(len(fr))]


def test_recording_decodes_to_what_the_bench_sent(fresh):
    path, out = fresh
    rec, run = recording.load(path)
    assert rec.complete and run.n_samples == out["comparison"]["samples_scenario"] and run.contiguous()
    assert (run.frame_stats["lost"], run.frame_stats["duplicated"], run.frame_stats["out_of_order"]) == (0, 0, 0)
    assert list(run.estimates) == ["type2", "type3", "atan"]
    assert rec.scenario().demodulators["type3"].ripple_db == 0.5  # the run's override is in the recording
    # metrics from the recorded (wire-quantised) estimates equal the live in-process metrics to the
    # quantisation: 1.5e-9 rad and 1e-6 rad/s LSBs move AVG/STD by far less than 1e-5 relative
    live = out["comparison"]["live_metrics"]
    got = report.compare(run, rec.scenario().window)
    for name in live:
        for k in ("pos_std", "vel_std"):
            assert got[name][k] == pytest.approx(live[name][k], rel=1e-5)


@pytest.mark.parametrize("force_process", [False, True], ids=["batch", "process"])
def test_offline_replay_equals_the_live_estimates_exactly(fresh, force_process):
    path, _ = fresh
    rec, run = recording.load(path)
    res = replay.offline(rec, run, force_process=force_process)
    assert res.path == ("process" if force_process else "batch")
    assert res.identical == {"type2": True, "type3": True, "atan": True}
    assert all(n == run.n_samples for n in res.compared_frames.values())


def test_overrides_change_only_what_they_name(fresh):
    path, _ = fresh
    rec, run = recording.load(path)
    res = replay.offline(rec, run, ["demodulators.type3.ripple_db=2.0", "demodulators.extra.kind=\"type3\""])
    assert res.identical == {"type2": True, "type3": False, "atan": True}
    rows = replay.ab_table(run, res, rec.scenario().window)
    assert rows["extra"]["recorded"] is None and rows["extra"]["replayed"] is not None
    assert rows["type3"]["replayed"]["vel_std"] < rows["type3"]["recorded"]["vel_std"]  # 2 dB ripple filters harder


def _anomalous_recording(src: Path, dst: Path):
    """The envelope frames of ``src`` with drops, a duplicate, two frames swapped, a late frame and
    a corrupt one, demodulated by a live DemodulatorNode as they arrive and recorded with its
    ESTIMATE frames."""
    rec, _ = recording.load(src)
    scn = rec.scenario()
    env = [f for f in _frames_of(rec.frames) if f.frame_id == wire.frame_id(wire.ENVELOPE)]
    order = list(range(len(env)))
    del order[100:103]  # three frames lost
    order.insert(200, order[199])  # one duplicate
    order[300], order[301] = order[301], order[300]  # one pair swapped: put back in order (reordered)
    order.insert(411, order.pop(400))  # one frame 10 frames late: out of order
    node = DemodulatorNode(scn, warm_up=False)
    with recorder_for(dst, config.BusConfig("virtual", "x"), scn) as out:
        for i, k in enumerate(order):
            f = env[k]
            if i == 500:  # one bit flipped: the CRC catches it
                f = Frame(f.frame_id, bytes([f.data[0]]) + bytes([f.data[1] ^ 0x10]) + f.data[2:], f.fd, f.t_ns)
            out.write(f)
            for fid, data, fd in node.update(f.t_ns, [f]):
                if fid >= 0x200 and fid < 0x208:
                    out.write(Frame(fid, data, fd, f.t_ns + 1000))
    return node


def test_process_replay_reproduces_a_run_with_loss_duplicates_and_reordering(fresh, tmp_path):
    path, _ = fresh
    node = _anomalous_recording(path, tmp_path / "bad.mcap")
    rec, run = recording.load(tmp_path / "bad.mcap")
    f = run.frame_stats
    assert {k: f[k] for k in node.counts()} == node.counts()  # the reader's counts are the node's
    c = node.counts()
    # 3 lost, plus the corrupt frame's (its gap): 4; the late frame was lost until it came
    assert (c["duplicated"], c["reordered"], c["out_of_order"], c["corrupt"], c["lost"]) == (1, 1, 1, 1, 4)
    res = replay.offline(rec, run)
    assert res.path == "process" and all(res.identical.values())


def test_bus_replay_into_a_live_demodulator_reproduces_the_recorded_estimates(fresh):
    path, _ = fresh
    rec, run = recording.load(path)
    sel = replay.select(rec.frames, ids={wire.frame_id(wire.ENVELOPE), wire.frame_id(wire.CONTROL)})
    factory = pair.VirtualBusFactory(f"replay-test-{os.getpid()}", fd=True)
    try:
        player, listener = factory(), factory()
        node = DemodulatorNode(rec.scenario(), warm_up=False)
        stats = replay.to_bus(player, sel, rate=0.0)  # as fast as possible: the virtual bus queues everything
        assert stats["sent"] == len(sel) and stats["send_errors"] == 0
        out = []
        while True:
            got = listener.drain(0.2, 4096)
            if not got:
                break
            out += node.update(got[-1].t_ns, got)
    finally:
        factory.close_all()
    est = {fid: [] for fid in (0x200, 0x201, 0x202)}
    for fid, data, _fd in out:
        if fid in est:
            est[fid].append(data)
    for k, name in enumerate(["type2", "type3", "atan"]):
        recorded = rec.frames.select(rec.frames.id == 0x200 + k)
        assert [bytes(recorded.data[i, :recorded.length[i]]) for i in range(len(recorded))] == est[0x200 + k], name


def test_bus_replay_keeps_the_recorded_timing():
    t = np.array([0, 1_000_000, 3_000_000], dtype=np.int64)  # 0, 1 and 3 ms
    from hil.recording import framebatch

    fr = framebatch.unpack(framebatch.pack(t, [1, 2, 3], [0, 0, 0], [b"a", b"b", b"c"]))
    clock = [0]
    sent = []

    class Bus:
        def send(self, fid, data, fd):
            sent.append((clock[0], fid))
            return True

    def sleep(s):
        clock[0] += int(s * 1e9)

    r = replay.to_bus(Bus(), fr, rate=2.0, loops=2, clock=lambda: clock[0], sleep=sleep)
    assert r["sent"] == 6
    # twice as fast: 0, 0.5, 1.5 ms; the second loop starts one period later, the period being the
    # span plus the median step (3 + 1.5 ms, halved: 2.25 ms)
    assert sent == [(0, 1), (500_000, 2), (1_500_000, 3), (2_250_000, 1), (2_750_000, 2), (3_750_000, 3)]


@pytest.mark.parametrize("suffix, abs_tol_ns", [(".log", 1_000), (".blf", 1_000), (".asc", None)])
def test_round_trip_through_python_can_log_formats(fresh, tmp_path, suffix, abs_tol_ns):
    # .log: microseconds; .blf: sub-microsecond; .asc: microseconds relative to a start time that
    # python-can's reader takes from the header's "date" line, which its writer fills with the time
    # the file was written, not the first frame's: ASC keeps spacings, not absolute times
    path, _ = fresh
    orig = mcap_io.read_recording(path).frames
    log = tmp_path / f"x{suffix}"
    back_mcap = tmp_path / "back.mcap"
    assert subprocess.run([sys.executable, "-m", "hil", "export", str(path), "-o", str(log)], capture_output=True).returncode == 0
    r = subprocess.run([sys.executable, "-m", "hil", "import", str(log), "-o", str(back_mcap)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    back = mcap_io.read_recording(back_mcap).frames
    assert len(back) == len(orig)
    assert np.array_equal(back.id, orig.id) and np.array_equal(back.length, orig.length)
    assert np.array_equal(back.flags & 3, orig.flags & 3)  # extended and FD bits
    assert all(bytes(back.data[k, :back.length[k]]) == bytes(orig.data[k, :orig.length[k]]) for k in range(len(orig)))
    if abs_tol_ns is not None:
        assert np.max(np.abs(back.t_ns - orig.t_ns)) <= abs_tol_ns
    # spacings: two roundings to the format's 1 us, plus float64 seconds' 0.24 us granularity today
    rel = (back.t_ns - back.t_ns[0]) - (orig.t_ns - orig.t_ns[0])
    assert np.max(np.abs(rel)) <= 2_000


def test_truncated_files_are_read_with_a_warning(fresh, tmp_path):
    path, _ = fresh
    data = path.read_bytes()
    full = len(mcap_io.read_recording(path).frames)
    seen = []
    for frac in (0.3, 0.6, 0.9, 0.999):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        f = mcap_io.read_recording(cut)
        assert not f.complete and any("truncated" in w for w in f.warnings)
        seen.append(len(f.frames))
        assert "hil.dbc" in f.attachments  # written first: a cut file still explains itself
        r = subprocess.run([sys.executable, "-m", "hil", "info", str(cut)], capture_output=True, text=True)
        assert r.returncode == 0 and "Traceback" not in r.stderr and "TRUNCATED" in r.stdout
    assert seen == sorted(seen) and seen[-1] <= full and seen[-1] > 0.5 * full


def test_corrupt_and_foreign_files_give_one_line_errors(fresh, tmp_path):
    path, _ = fresh
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    for cmd in (["info"], ["report", "--no-figures"], ["replay", "--offline"]):
        r = subprocess.run([sys.executable, "-m", "hil", cmd[0], str(junk), *cmd[1:]], capture_output=True, text=True)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "expected an MCAP file" in lines[0]
    data = bytearray(path.read_bytes())
    chunks = []  # (offset, length) of every Chunk record (opcode 0x06), walking the record headers
    off = 8
    while off + 9 <= len(data):
        op, n = data[off], int.from_bytes(data[off + 1:off + 9], "little")
        if op == 0x06:
            chunks.append((off, n))
        off += 9 + n
    c_off, c_len = chunks[len(chunks) // 2]
    mid = c_off + 9 + c_len // 2
    data[mid:mid + 64] = bytes(64)  # a zeroed stretch inside a chunk in the middle of the file
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    f = mcap_io.read_recording(bad)  # partial read with a warning, never an exception
    assert f.warnings and 0 < len(f.frames) < len(mcap_io.read_recording(path).frames)


@pytest.mark.netns
@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("unshare"), reason="needs root and unshare for a private network namespace")
def test_logger_killed_with_sigkill_loses_at_most_one_second(tmp_path):
    """Real processes (hil sim, hil log) on udp_multicast in a private namespace; the logger gets
    SIGKILL; everything it received up to one second before the kill is in the file."""
    out = tmp_path / "killed.mcap"
    script = f"""
{sys.executable} -m hil sim paper-case1 -i udp_multicast --set scenario.duration_s=20 --set resolver.adc.enabled=true >/dev/null 2>&1 &
SIM=$!
{sys.executable} -m hil log -i udp_multicast -o {out} >/dev/null 2>&1 &
LOG=$!
# wait (up to 60 s: start-up is slow on a loaded machine) until frames are reaching the file
i=0; while [ "$(stat -c %s {out} 2>/dev/null || echo 0)" -lt 300000 ] && [ $i -lt 300 ]; do sleep 0.2; i=$((i+1)); done
sleep 1.3
date +%s%N > {tmp_path}/kill_ns
kill -9 $LOG
kill -TERM $SIM; wait $SIM
"""
    from hil.bus.netns import netns_command

    r = subprocess.run(netns_command(["sh", "-c", script]), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    kill_ns = int((tmp_path / "kill_ns").read_text())
    f = mcap_io.read_recording(out)
    assert not f.complete and len(f.frames) > 1000
    env = f.frames.select(f.frames.id == wire.frame_id(wire.ENVELOPE))
    last = int(env.t_ns.max())
    assert kill_ns - last <= 1_000_000_000, f"lost {(kill_ns - last) / 1e9:.3f} s before the kill"
    rec = recording.Recording(f.path, f.frames, f.metadata, f.attachments, f.warnings, f.complete)
    run = recording.decode(rec)  # every command reads it
    assert run.n_samples > 0


def test_a_recording_of_the_old_envelope_layout_is_refused_in_one_line(tmp_path):
    """Recorded before the E2E protection: a 16-bit sample counter in bytes 0-1 and no CRC. Its
    attached hil.dbc says so; decoding it by today's layout would read counters as CRCs."""
    old_dbc = wire.dbc_text().replace(
        ' SG_ EnvCrc : 0|8@1+ (1,0) [0|255] "" DEMOD,LOGGER\n SG_ EnvCounter : 8|8@1+ (1,0) [0|255] "" DEMOD,LOGGER\n',
        ' SG_ EnvCounter : 0|16@1+ (1,0) [0|65535] "" DEMOD,LOGGER\n')
    assert old_dbc != wire.dbc_text()
    path = tmp_path / "old.mcap"
    with mcap_io.Recorder(path, attachments={"hil.dbc": ("text/plain", old_dbc)}) as rec:
        for j in range(100):  # what the old simulator sent: the sample index in bytes 0-1
            rec.write(Frame(wire.frame_id(wire.ENVELOPE), (2 * j).to_bytes(2, "little") + bytes(6), False, 10**9 + j * 200_000))
    for cmd in (["report", "--no-figures", "--out", str(tmp_path / "r")], ["replay", "--offline"]):
        r = subprocess.run([sys.executable, "-m", "hil", cmd[0], str(path), *cmd[1:]], capture_output=True, text=True, cwd=ROOT)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
        assert str(path) in lines[0] and "old ENVELOPE layout" in lines[0]


def test_damaged_times_and_rates_in_a_recording_are_one_line_errors_or_warnings():
    """Receive times from a damaged file (all equal, or 2^62 ns apart) and a metadata rate that is
    not a number: a one-line UsageError or a warning, never an overflow or an infinite rate."""
    from hil.errors import UsageError
    from hil.recording import framebatch

    def frames(t_ns):
        data = [wire.envelope_payload(2 * j, (j, j), (j, j)) for j in range(len(t_ns))]
        return framebatch.unpack(framebatch.pack(list(t_ns), [wire.frame_id(wire.ENVELOPE)] * len(t_ns), [0] * len(t_ns), data))

    same = recording.Recording("same.mcap", frames([10**9] * 5))
    with pytest.raises(UsageError, match="spread over time to estimate the sample rate"):
        recording.decode(same)
    far = recording.Recording("far.mcap", frames([0, 1 << 62, 1, (1 << 62) + 7, 3]), {"scenario": {"sample_rate_hz": "fast"}})
    run = recording.decode(far)  # the counter is all it can go by: no overflow
    assert run.n_samples > 0 and np.isfinite(run.sample_rate_hz) and run.sample_rate_hz > 0
    assert any("sample_rate_hz is not a rate" in w for w in run.warnings)
