"""Benchmark: reading, decoding, replaying and reporting a long recording (prints figures; not a test).

    .venv/bin/python benchmarks/bench_recordings.py [--hours 1] [--keep PATH] [--no-cli] [--streamed] [--json]

Synthesises a recording of paper case 1 at 10 kHz with the 12-bit ADC (ENVELOPE with its E2E CRC
and 8-bit counter, three ESTIMATE streams with their accelerations, TRUTH every 10th frame, the simulator's STATUS pages and
three nodes' heartbeats at 10 Hz, as the live bench writes them: /can/frames records of 50 ms) directly through hil.recording.mcap_io.Recorder.write_record
(writing it the live way would take the hour). ``--keep PATH`` writes it there, or reuses the file
when it is already there with the same duration (the 1-hour file takes minutes to make).

Then, in a fresh child process (so its peak RSS is the steps' own, not the synthesis'), times each
step a user runs: read + decode (what hil report and hil replay read), offline replay with the
recorded configuration (the batch path), the report with its figures, and their sum (end to end);
the peak RSS after each step. And, unless ``--no-cli``, the two commands a user types, each its
own process: ``hil report REC`` and ``hil replay REC --offline``, wall time and peak RSS, and
``hil report`` of the 2 s reference recording (the wait a user has most often). With
``--streamed``, the replay and the report those commands fall back to for a recording too large
to hold, each in a process of its own (they read the file twice, the second time only for the
estimates).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil import offline, scenario
from hil.bus.config import BusConfig
from hil.core.demodulators import build_demodulator
from hil.protocol import columns, e2e, wire
from hil.recording import framebatch
from hil.recording.session import recorder_for

CHUNK_S = 10.0
TICK_NS = 100_000_000  # heartbeats and STATUS pages: 10 Hz


def _rows(payloads: list[bytes]) -> np.ndarray:
    return np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), -1) if payloads else np.zeros((0, 8), np.uint8)
ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "recordings" / "reference" / "paper-case2.mcap"


def _payloads(name: str, values: dict) -> np.ndarray:
    msg = wire.message(name)
    raw = {s.name: values.get(s.name, np.zeros(len(next(iter(values.values()))), np.int64)) for s in msg.signals}
    return columns.pack_raw(name, raw)


def synthesise(path: Path, hours: float) -> dict:
    scn = scenario.load("paper-case1", [f"scenario.duration_s={hours * 3600}", "resolver.adc.enabled=true"])
    fs = scn.sample_rate_hz
    demods = [build_demodulator(c, fs, n, scn.detection) for n, c in scn.demodulators.items()]
    t0 = time.time_ns()
    period_ns = int(2e9 / fs)  # one ENVELOPE frame per two samples
    n_total = scn.n_samples
    per = int(CHUNK_S * fs)
    frames = 0
    counter_mask = (1 << wire.envelope_counter_bits()) - 1
    with recorder_for(path, BusConfig("virtual", "bench"), scn, decoded="none") as rec:
        for start in range(0, n_total, per):
            n = min(per, n_total - start)
            s = offline.simulate(scn, start, n)
            est = [d.process(s.y_s, s.y_c) for d in demods]
            k0 = s.sample_index[0::2]
            m = k0.size
            t_env = t0 + (k0 // 2) * period_ns
            env = _payloads("ENVELOPE", {"EnvCounter": (k0 // 2) & counter_mask, "Sin0": s.code_s[0::2], "Cos0": s.code_c[0::2],
                                         "Sin1": s.code_s[1::2], "Cos1": s.code_c[1::2]})
            env[:, 0] = e2e.crc_rows(env, wire.envelope_data_id())
            parts = [(t_env, np.full(m, wire.frame_id("ENVELOPE")), 0, env)]
            for k, e in enumerate(est):
                parts.append((t_env + 300_000 + 10_000 * k, np.full(m, wire.frame_id(wire.estimate_name(k))), framebatch.FLAG_FD,
                              _payloads(wire.estimate_name(k), {"EstCounter": k0 & 0xFFFF, "EstStatus": np.ones(m, np.int64),
                                                                "EstPosition0": wire.angle_raw(e.theta_rad[0::2]),
                                                                "EstVelocity0": wire.velocity_raw(e.omega_rad_s[0::2]),
                                                                "EstPosition1": wire.angle_raw(e.theta_rad[1::2]),
                                                                "EstVelocity1": wire.velocity_raw(e.omega_rad_s[1::2]),
                                                                "EstAcceleration0": wire.acceleration_raw(e.alpha_rad_s2[0::2]),
                                                                "EstAcceleration1": wire.acceleration_raw(e.alpha_rad_s2[1::2])})))
            # the nodes' 10 Hz traffic: the simulator's STATUS pages (its frames-sent count, which the
            # reader's sequence check takes in) and the heartbeats of the simulator, demodulator and logger
            ticks = np.arange(-(-(int(t_env[0]) - t0) // TICK_NS), (int(t_env[-1]) - t0) // TICK_NS + 1) * TICK_NS + t0
            for node, offset_ns in (("SIM", 2_000), ("DEMOD", 4_000), ("LOGGER", 6_000)):
                hb = [wire.heartbeat_payload(node, "RUNNING", 0, 1, int(i), (int(t) - t0) / 1e9) for i, t in enumerate(ticks)]
                parts.append((ticks + offset_ns, np.full(ticks.size, wire.frame_id(wire.heartbeat_name(node))), 0, _rows(hb)))
            st = [wire.status_payloads("SIM", {"StFramesSent": (int(t) - t0) // period_ns + 1, "StSampleRateHz": fs}) for t in ticks]
            for page in range(len(st[0]) if st else 0):
                parts.append((ticks + 8_000 + 100 * page, np.full(ticks.size, wire.frame_id(wire.status_name("SIM"))), 0,
                              _rows([x[page] for x in st])))
            tr = slice(0, None, 10)
            parts.append((t_env[tr] + 1_000, np.full(k0[tr].size, wire.frame_id("TRUTH")), framebatch.FLAG_FD,
                          _payloads("TRUTH", {"TruthCounter": k0[tr], "TruthTheta0": wire.angle_raw(s.theta_rad[0::2][tr]),
                                              "TruthOmega0": wire.velocity_raw(s.omega_rad_s[0::2][tr]),
                                              "TruthTheta1": wire.angle_raw(s.theta_rad[1::2][tr]),
                                              "TruthOmega1": wire.velocity_raw(s.omega_rad_s[1::2][tr])})))
            t = np.concatenate([p[0] for p in parts])
            ids = np.concatenate([p[1] for p in parts])
            fl = np.concatenate([np.full(p[1].size, p[2], np.uint8) for p in parts])
            width = max(p[3].shape[1] for p in parts)
            data = np.concatenate([np.pad(p[3], ((0, 0), (0, width - p[3].shape[1]))) for p in parts])
            length = np.concatenate([np.full(p[1].size, p[3].shape[1], np.uint8) for p in parts])
            order = np.argsort(t, kind="stable")
            t, ids, fl, data, length = t[order], ids[order], fl[order], data[order], length[order]
            edges = np.searchsorted(t, np.arange(t[0], t[-1] + 1, 50_000_000))[1:]
            for sl in np.split(np.arange(t.size), edges):
                if sl.size:
                    rec.write_record(framebatch.pack_arrays(t[sl], ids[sl], fl[sl], length[sl], data[sl]), int(t[sl[0]]), sl.size)
            frames += t.size
    return {"samples": n_total, "frames": frames}


def _duration_s(path: Path) -> float | None:
    """The duration the recording's metadata states (None when it states none)."""
    from hil.recording import mcap_io

    r, batches = mcap_io.stream_recording(path)
    for _ in batches:  # metadata comes first: stop at the first batch
        break
    batches.close()
    text = r.metadata.get("scenario", {}).get("duration_s")
    return float(text) if text else None


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # ru_maxrss is in KiB on Linux


def measure(path: Path, out_dir: Path) -> dict:
    """The steps in this process, as the commands run them, each timed, with the peak RSS after it:
    read + decode (what hil report and hil replay read), the report with its figures, the offline
    replay with its comparison table (which reads the report's scan of the recorded estimates)."""
    from hil.analysis import replay, report
    from hil.recording import reader as recording

    out: dict = {"rss_start_mb": _peak_rss_mb()}
    t = time.perf_counter()
    # as the commands read: without the status (neither shows it), with the accelerations (the
    # replay compares them) and the receive times (the report's latency)
    rec, run = recording.load(path, **({"status": False} if "status" in inspect.signature(recording.load).parameters else {}))
    out["read_decode_s"], out["read_decode_rss_mb"] = time.perf_counter() - t, _peak_rss_mb()
    window = rec.scenario().window
    t = time.perf_counter()
    s = report.write(run, out_dir / "report", window)
    out["report_s"], out["report_rss_mb"] = time.perf_counter() - t, _peak_rss_mb()
    t = time.perf_counter()
    if "keep" in inspect.signature(replay.offline).parameters:
        res = replay.offline(rec, run, keep=False, window=window)
    else:  # the code before issue 13 (PYTHONPATH=an older checkout), for the figures before
        res = replay.offline(rec, run)
    rows = replay.ab_table(run, res, window)
    out["replay_offline_s"], out["replay_rss_mb"] = time.perf_counter() - t, _peak_rss_mb()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    out["replay_children_rss_mb"] = children.ru_maxrss / 1024  # a forked replay process (its pages mostly the parent's, shared)
    me = resource.getrusage(resource.RUSAGE_SELF)
    out["cpu_s"] = me.ru_utime + me.ru_stime + children.ru_utime + children.ru_stime
    out["replay_identical"] = res.identical
    out["replay_path"] = res.path
    out["end_to_end_s"] = out["read_decode_s"] + out["replay_offline_s"] + out["report_s"]
    out["frames_read"] = int(run.frame_stats["frames_total"])
    out["metrics_type3_vel_std"] = s["metrics"]["type3"]["vel_std"]
    out["replayed_type3_vel_std"] = rows["type3"]["replayed"]["vel_std"]
    return out


def measure_streamed(path: Path) -> dict:
    """The replay ``hil replay --offline`` falls back to for a recording too large to hold, in a
    process of its own: the run read without its estimates, then replayed as they are read."""
    from hil.analysis import replay, report
    from hil.recording import reader as recording

    t = time.perf_counter()
    rec, run = recording.load(path, estimates="placing", latency=False)
    out = {"read_s": time.perf_counter() - t, "read_rss_mb": _peak_rss_mb()}
    scn = rec.scenario(held=False)
    t = time.perf_counter()
    got = replay.streamed(path, rec, run, scn, scn.window) if report.streamable(rec, run) else None
    out["replay_s"], out["rss_mb"] = time.perf_counter() - t, _peak_rss_mb()
    out["identical"] = None if got is None else got[0].identical
    me = resource.getrusage(resource.RUSAGE_SELF)
    out["cpu_s"] = me.ru_utime + me.ru_stime
    return out


def measure_streamed_report(path: Path, out_dir: Path) -> dict:
    """The report ``hil report`` falls back to for a recording too large to hold, in a process of
    its own: the run read without its estimates (the bus measured on the way, as the command
    reads), its scan made as they are read again, then the summary and the figures."""
    from hil.analysis import report
    from hil.recording import reader as recording

    t = time.perf_counter()
    rec, run = recording.load(path, estimates="placing", latency=False, bus_bitrates=(500_000.0, 2_000_000.0))
    out = {"read_s": time.perf_counter() - t, "read_rss_mb": _peak_rss_mb()}
    window = rec.scenario(held=False).window
    t = time.perf_counter()
    out["streamed"] = report.streamed(path, rec, run, window)
    out["scan_s"], out["scan_rss_mb"] = time.perf_counter() - t, _peak_rss_mb()
    t = time.perf_counter()
    s = report.write(run, out_dir / "streamed-report", window)
    out["write_s"], out["rss_mb"] = time.perf_counter() - t, _peak_rss_mb()
    out["metrics_type3_vel_std"] = s["metrics"]["type3"]["vel_std"]
    me = resource.getrusage(resource.RUSAGE_SELF)
    out["cpu_s"] = me.ru_utime + me.ru_stime
    return out


def _timed(cmd: list[str], code: Path | None = None) -> dict:
    """Wall time and peak RSS of one command (its own process), of the hil in ``code`` if given
    (``python -m`` puts its working directory first on the path)."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=code or ROOT)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    p.returncode = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}): {err.strip()}")
    return {"s": wall, "peak_rss_mb": usage.ru_maxrss / 1024}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--keep", type=Path, help="write the recording here, or reuse it when it is there with this duration")
    ap.add_argument("--no-cli", action="store_true", help="skip timing the hil report and hil replay commands")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--measure", type=Path, help=argparse.SUPPRESS)  # the child: the steps on this file, JSON out
    ap.add_argument("--measure-streamed", type=Path, help=argparse.SUPPRESS)  # the child: the streamed replay, JSON out
    ap.add_argument("--measure-streamed-report", type=Path, help=argparse.SUPPRESS)  # the child: the streamed report, JSON out
    ap.add_argument("--streamed", action="store_true", help="also time the streamed replay and report (what hil replay --offline and "
                                                              "hil report do with a recording too large to hold), each in a process of its own")
    ap.add_argument("--code", type=Path, help="measure the hil package in this checkout instead (an older commit, for the "
                                              "figures before): put first on the child's PYTHONPATH")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    if args.measure:
        print(json.dumps(measure(args.measure, Path(tmp.name))))
        return
    if args.measure_streamed:
        print(json.dumps(measure_streamed(args.measure_streamed)))
        return
    if args.measure_streamed_report:
        print(json.dumps(measure_streamed_report(args.measure_streamed_report, Path(tmp.name))))
        return
    path = args.keep or Path(tmp.name) / "long.mcap"
    out = {"hours": args.hours}
    if path.exists() and _duration_s(path) == args.hours * 3600:
        out["synthesised"] = False
    else:
        if path.exists():
            raise SystemExit(f"{path}: exists with another duration than {args.hours} h; remove it or name another file")
        t = time.perf_counter()
        out.update(synthesise(path, args.hours))
        out["synthesise_s"] = time.perf_counter() - t
        out["synthesised"] = True
    out["bytes"] = path.stat().st_size
    env = dict(os.environ, PYTHONPATH=str(args.code)) if args.code else None
    child = subprocess.run([sys.executable, __file__, "--measure", str(path)], capture_output=True, text=True, cwd=ROOT, env=env)
    if child.returncode != 0:
        raise SystemExit(f"measuring failed: {child.stderr.strip()}")
    out.update(json.loads(child.stdout.strip().splitlines()[-1]))
    if args.streamed:
        child = subprocess.run([sys.executable, __file__, "--measure-streamed", str(path)], capture_output=True, text=True, cwd=ROOT, env=env)
        if child.returncode != 0:
            raise SystemExit(f"measuring the streamed replay failed: {child.stderr.strip()}")
        out["streamed"] = json.loads(child.stdout.strip().splitlines()[-1])
        child = subprocess.run([sys.executable, __file__, "--measure-streamed-report", str(path)], capture_output=True, text=True, cwd=ROOT,
                               env=env)
        if child.returncode != 0:
            raise SystemExit(f"measuring the streamed report failed: {child.stderr.strip()}")
        out["streamed_report"] = json.loads(child.stdout.strip().splitlines()[-1])
    if not args.no_cli:
        hil = [sys.executable, "-m", "hil"]
        out["cli_report"] = _timed(hil + ["report", str(path.resolve()), "--out", str(Path(tmp.name) / "cli-report")], args.code)
        out["cli_replay"] = _timed(hil + ["replay", str(path.resolve()), "--offline"], args.code)
        # the everyday wait: a short bench recording's report, mostly the libraries' first use
        out["cli_report_reference"] = _timed(hil + ["report", str(REFERENCE), "--out", str(Path(tmp.name) / "reference-report")], args.code)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    made = f"synthesised in {out['synthesise_s']:.0f} s" if out["synthesised"] else "reused"
    print(f"{args.hours:g} h recording: {out['frames_read']} frames, {out['bytes'] / 1e6:.0f} MB ({made})")
    print(f"  read + decode      {out['read_decode_s']:7.2f} s  ({out['frames_read'] / out['read_decode_s'] / 1e6:.1f} M frames/s)"
          f"   peak RSS {out['read_decode_rss_mb']:6.0f} MB")
    print(f"  offline replay     {out['replay_offline_s']:7.2f} s  ({out['replay_path']} path; identical to recorded: "
          f"{all(out['replay_identical'].values())})   peak RSS {out['replay_rss_mb']:6.0f} MB")
    print(f"  report + figures   {out['report_s']:7.2f} s   peak RSS {out['report_rss_mb']:6.0f} MB")
    print(f"  end to end         {out['end_to_end_s']:7.2f} s   ({out['cpu_s']:.1f} CPU seconds in all)")
    if "streamed" in out:
        st = out["streamed"]
        print(f"  streamed replay    {st['read_s'] + st['replay_s']:7.2f} s   (read {st['read_s']:.2f} s, replay {st['replay_s']:.2f} s; "
              f"identical: {st['identical']}; {st['cpu_s']:.1f} CPU s)   peak RSS {st['rss_mb']:6.0f} MB (own process)")
    if "streamed_report" in out:
        st = out["streamed_report"]
        print(f"  streamed report    {st['read_s'] + st['scan_s'] + st['write_s']:7.2f} s   (read {st['read_s']:.2f} s, scan "
              f"{st['scan_s']:.2f} s, summary and figures {st['write_s']:.2f} s; {st['cpu_s']:.1f} CPU s)   peak RSS {st['rss_mb']:6.0f} MB "
              "(own process)")
    for name in ("cli_report", "cli_replay"):
        if name in out:
            print(f"  hil {name[4:]:14} {out[name]['s']:7.2f} s   peak RSS {out[name]['peak_rss_mb']:6.0f} MB (own process)")
    if "cli_report_reference" in out:
        print(f"  hil report of {REFERENCE.name} (2 s): {out['cli_report_reference']['s']:.2f} s   peak RSS "
              f"{out['cli_report_reference']['peak_rss_mb']:.0f} MB (own process)")


if __name__ == "__main__":
    main()
