"""Benchmark: offline replay and report on a long recording (prints figures; not a test).

    .venv/bin/python benchmarks/bench_recordings.py [--hours 1] [--keep PATH] [--json]

Synthesises a recording of paper case 1 at 10 kHz with the 12-bit ADC (ENVELOPE, three ESTIMATE
streams and TRUTH every 10th frame, as the live bench writes them: /can/frames records of 50 ms)
directly through hil.recording.mcap_io.Recorder.write_record (writing it the live way would take the hour),
then times each step a user runs: read + decode (hil info / report), offline replay with the
recorded configuration (the batch path), and the report with its figures.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from hil import offline, scenario
from hil.analysis import replay, report
from hil.bus.config import BusConfig
from hil.core.demodulators import build_demodulator
from hil.protocol import columns, wire
from hil.recording import framebatch
from hil.recording import reader as recording
from hil.recording.session import recorder_for

CHUNK_S = 10.0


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
    with recorder_for(path, BusConfig("virtual", "bench"), scn, decoded="none") as rec:
        for start in range(0, n_total, per):
            n = min(per, n_total - start)
            s = offline.simulate(scn, start, n)
            est = [d.process(s.y_s, s.y_c) for d in demods]
            k0 = s.sample_index[0::2]
            m = k0.size
            t_env = t0 + (k0 // 2) * period_ns
            parts = [(t_env, np.full(m, wire.frame_id("ENVELOPE")), 0, _payloads("ENVELOPE", {
                "EnvCounter": k0 & 0xFFFF, "Sin0": s.code_s[0::2], "Cos0": s.code_c[0::2], "Sin1": s.code_s[1::2], "Cos1": s.code_c[1::2]}))]
            for k, e in enumerate(est):
                parts.append((t_env + 300_000 + 10_000 * k, np.full(m, wire.frame_id(wire.estimate_name(k))), framebatch.FLAG_FD,
                              _payloads(wire.estimate_name(k), {"EstCounter": k0 & 0xFFFF, "EstStatus": np.ones(m, np.int64),
                                                                "EstPosition0": wire.angle_raw(e.theta_rad[0::2]),
                                                                "EstVelocity0": wire.velocity_raw(e.omega_rad_s[0::2]),
                                                                "EstPosition1": wire.angle_raw(e.theta_rad[1::2]),
                                                                "EstVelocity1": wire.velocity_raw(e.omega_rad_s[1::2])})))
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
    return {"samples": n_total, "frames": frames, "bytes": path.stat().st_size}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--keep", type=Path, help="write the recording here (default: a temporary file)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    path = args.keep or Path(tmp.name) / "long.mcap"
    out = {"hours": args.hours}
    t = time.perf_counter()
    out.update(synthesise(path, args.hours))
    out["synthesise_s"] = time.perf_counter() - t
    t = time.perf_counter()
    rec, run = recording.load(path)
    out["read_decode_s"] = time.perf_counter() - t
    t = time.perf_counter()
    res = replay.offline(rec, run)
    out["replay_offline_s"] = time.perf_counter() - t
    out["replay_identical"] = res.identical
    out["replay_path"] = res.path
    t = time.perf_counter()
    s = report.write(run, Path(tmp.name) / "report", rec.scenario().window)
    out["report_s"] = time.perf_counter() - t
    out["report_and_read_s"] = out["read_decode_s"] + out["report_s"]
    out["metrics_type3_vel_std"] = s["metrics"]["type3"]["vel_std"]
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"{args.hours:g} h recording: {out['samples']} samples, {out['frames']} frames, {out['bytes'] / 1e6:.0f} MB "
          f"(synthesised in {out['synthesise_s']:.0f} s)")
    print(f"  read + decode      {out['read_decode_s']:7.1f} s  ({out['frames'] / out['read_decode_s'] / 1e6:.1f} M frames/s)")
    print(f"  offline replay     {out['replay_offline_s']:7.1f} s  ({res.path} path; identical to recorded: {all(res.identical.values())})")
    print(f"  report + figures   {out['report_s']:7.1f} s")
    print(f"  hil report total   {out['report_and_read_s']:7.1f} s")


if __name__ == "__main__":
    main()
