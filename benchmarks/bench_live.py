"""Live bench benchmark: issue 13's figures of the multi-process bench, each against its target.

    flock /work/cpu.lock .venv/bin/python benchmarks/bench_live.py     # 60 s at 10 kHz, then the rate search
    .venv/bin/python benchmarks/bench_live.py --long-s 0               # rate search only
    .venv/bin/python benchmarks/bench_live.py --json
    .venv/bin/python benchmarks/bench_live.py --nodes             # the nodes alone on made-up time (no root)

The 60 s run at 10 kHz is judged against issue 13's targets, each printed with pass or fail:
demodulator CPU under 30 % of a core, latency p99 under 1 ms and p99.9 under 2 ms, simulator pacing
p99 under one frame period (2 samples: 200 us at 10 kHz); the rate search against its own: the
highest rate sustained with latency p99 under 2 ms at least 40 kHz. The machine's load average
(``/proc/loadavg``) is printed before and after each run: the figures depend on what else runs.

Each run is ``hil bench --netns`` (root): logger, demodulator and simulator as separate processes on
python-can's udp_multicast inside a private network namespace, the closest this machine has to a
real multi-process bus. A rate is *sustained* when every ENVELOPE frame is received (zero lost,
duplicated, reordered), the simulator kept real time (it never fell behind its schedule by more
than 5% of the run) and the demodulator kept up (latency p99 below ``--max-p99-ms``, 2 ms by
default: with 64 MiB socket buffers nothing is ever dropped in a short run, a node that cannot keep
up just falls further behind, so zero loss alone would say little). The search doubles the rate until a run
fails (or halves it until one passes), then bisects. Printed per run: CPU per process (utime+stime from /proc
over the run), latency p50/p99/p99.9, pacing error, frames.

This is a benchmark, not a test: the figures depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


#: issue 13's targets for the 60 s run at 10 kHz and for the rate search
MAX_DEMOD_CPU = 0.30
MAX_P99_S = 1e-3
MAX_P999_S = 2e-3
MIN_SUSTAINED_HZ = 40e3
SEARCH_P99_MS = 2.0


def load_average() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def run_bench(rate_hz: float, duration_s: float, out_dir: str, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "hil", "bench", "--netns", "--json", "--no-verify-wire", "--out-dir", out_dir,
           "--set", f"scenario.sample_rate_hz={float(rate_hz)}", "--set", f"scenario.duration_s={float(duration_s)}", *extra]
    load_before = load_average()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=duration_s * 10 + 300)
    load = {"load_before": load_before, "load_after": load_average()}
    try:  # a run whose checks failed (exit 1) still prints its whole report
        out = json.loads(r.stdout)
    except ValueError:
        return {"rate_hz": rate_hz, "error": (r.stderr.strip().splitlines() or ["?"])[-1], **load}
    f = out["frames"]
    return {"rate_hz": rate_hz, "duration_s": duration_s, "sent": f["sent"], "expected": f["expected"], "received": f["received"],
            "lost": f["lost"], "duplicated": f["duplicated"], "out_of_order": f["out_of_order"],
            "run_s": out["timing"]["run_s"], "cpu": out["cpu_fraction"], "latency": out["latency"],
            "pacing": out["pacing_error"], "bit_identical": all(out["comparison"]["bit_identical"].values()),
            "metrics_equal": out["comparison"]["metrics_equal"], "recording": out["recording"],
            "failed_checks": out.get("failed_checks", []), "command": " ".join(cmd[1:]), **load}


def targets(r: dict) -> list[tuple[str, str, bool]]:
    """(figure, target, met) of a 10 kHz run: issue 13's targets."""
    if "error" in r:
        return [("run", "completes", False)]
    period_s = 2 / r["rate_hz"]
    lat, pac = r["latency"], r["pacing"]
    return [(f"demodulator cpu {100 * r['cpu']['demod']:.1f} % of a core", f"< {100 * MAX_DEMOD_CPU:.0f} %", r["cpu"]["demod"] < MAX_DEMOD_CPU),
            (f"latency p99 {lat['p99_s'] * 1e3:.3f} ms", f"< {MAX_P99_S * 1e3:g} ms", lat["p99_s"] < MAX_P99_S),
            (f"latency p99.9 {lat['p999_s'] * 1e3:.3f} ms", f"< {MAX_P999_S * 1e3:g} ms", lat["p999_s"] < MAX_P999_S),
            (f"simulator pacing p99 {pac['p99_s'] * 1e6:.0f} us", f"< one frame period ({period_s * 1e6:.0f} us)", pac["p99_s"] < period_s),
            (f"every frame received, none lost, bit-identical: {r['received']}/{r['sent']}, {r['lost']} lost, {r['bit_identical']}",
             "all, 0, True", r["received"] == r["sent"] == r["expected"] and r["lost"] == 0 and r["bit_identical"])]


def sustained(r: dict, max_p99_s: float) -> bool:
    return ("error" not in r and not r.get("failed_checks") and r["lost"] == 0 and r["duplicated"] == 0 and r["out_of_order"] == 0
            and r["received"] == r["expected"] == r["sent"] and r["pacing"]["max_s"] <= 0.05 * r["duration_s"]
            and (max_p99_s <= 0 or r["latency"]["p99_s"] <= max_p99_s))


def line(r: dict) -> str:
    if "error" in r:
        return f"{r['rate_hz']:>9.0f} Hz  error: {r['error']}"
    cpu = " ".join(f"{k} {100 * v:5.1f}%" for k, v in r["cpu"].items())
    lat = r["latency"]
    return (f"{r['rate_hz']:>9.0f} Hz  {r['received']:>7}/{r['expected']:<7} lost {r['lost']:<4} run {r['run_s']:6.2f} s  "
            f"cpu {cpu}  latency p50 {lat['p50_s'] * 1e3:6.3f} p99 {lat['p99_s'] * 1e3:7.3f} p99.9 {lat['p999_s'] * 1e3:7.3f} ms  "
            f"pacing p50 {r['pacing']['p50_s'] * 1e3:6.3f} p99 {r['pacing']['p99_s'] * 1e3:6.3f} ms  identical {r['bit_identical']}  "
            f"load {r['load_before']} -> {r['load_after']}")


def nodes_only(frames_per_tick=(1, 2, 3, 10), cold_sleep_s: float = 500e-6) -> dict:
    """CPU of the demodulator's and the simulator's ``update`` on made-up time, in this process (no
    bus): us a frame for ticks of 1..10 frames in a hot loop (best of 3), and us a 3-frame tick
    with a sleep before each (the caches and the CPU cold, as a live node finds them)."""
    import time

    from hil import offline, scenario
    from hil.bus.interface import Frame
    from hil.live.demodulator import DemodulatorNode
    from hil.live.simulator import SimulatorNode
    from hil.protocol import wire

    scn = scenario.load("bench-default", ["scenario.duration_s=2"])
    n = scn.n_samples // 2
    s = offline.simulate(scn, 0, scn.n_samples)
    t0, period = 10**10, 200_000
    frames = [Frame(wire.frame_id(wire.ENVELOPE), wire.envelope_payload(2 * j, s.code_s[2 * j:2 * j + 2], s.code_c[2 * j:2 * j + 2]),
                    False, t0 + j * period) for j in range(n)]
    start = Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, 0)

    def demod_run(per: int, sleep_s: float = 0.0, limit: int = n) -> float:
        dem = DemodulatorNode(scn, poll_period_ns=500_000)
        dem.update(t0, [start])
        cpu, i = 0.0, 0
        while i < limit:
            if sleep_s:
                time.sleep(sleep_s)
            c = time.process_time()
            dem.update(t0 + i * period, frames[i:i + per])
            dem.after_send(t0 + i * period, t0 + i * period)
            cpu += time.process_time() - c
            i += per
        return cpu

    out = {"demod_us_per_frame": {k: min(demod_run(k) for _ in range(3)) / n * 1e6 for k in frames_per_tick}}
    out["demod_cold_us_per_3_frame_tick"] = demod_run(3, cold_sleep_s, 6000) / 2000 * 1e6
    best = float("inf")
    for _ in range(3):
        sim = SimulatorNode(scn, truth_every=10)
        sim.update(t0, [])
        c, t = time.process_time(), t0
        while not sim.finished:
            t += period
            sim.update(t, [])
            sim.after_send(t, t)
        best = min(best, time.process_time() - c)
    out["sim_us_per_frame"] = best / n * 1e6
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--long-s", type=float, default=60.0, help="duration of the 10 kHz run (0: skip; default 60)")
    p.add_argument("--search-s", type=float, default=10.0, help="duration of each rate-search run (default 10)")
    p.add_argument("--start-hz", type=float, default=10e3, help="first rate of the search (default 10000)")
    p.add_argument("--max-hz", type=float, default=320e3, help="stop doubling here (default 320000)")
    p.add_argument("--max-p99-ms", type=float, default=SEARCH_P99_MS,
                   help=f"the demodulator kept up: latency p99 below this (default {SEARCH_P99_MS:g} ms, issue 13's; 0: zero loss only)")
    p.add_argument("--bisect", type=int, default=3, help="bisection steps after the first failure (default 3)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--nodes", action="store_true", help="only the nodes' update on made-up time, in this process (no bench, no root)")
    p.add_argument("extra", nargs="*", help="extra `hil bench` arguments after --, e.g. -- --estimate-every 2")
    a = p.parse_args()
    if a.nodes:
        r = nodes_only()
        if a.json:
            print(json.dumps(r, indent=2))
        else:
            print("demodulator update, us a frame, by frames a tick (hot loop): "
                  + ", ".join(f"{k}: {v:.1f}" for k, v in r["demod_us_per_frame"].items()))
            print(f"demodulator, a 3-frame tick after a 500 us sleep: {r['demod_cold_us_per_3_frame_tick']:.0f} us")
            print(f"simulator update, us a frame: {r['sim_us_per_frame']:.1f}")
        return 0
    if os.geteuid() != 0:
        print("error: needs root (hil bench --netns creates a private network namespace)", file=sys.stderr)
        return 2
    out_dir = tempfile.mkdtemp(prefix="bench-live-")
    res = {"long": None, "targets": None, "search": [], "highest_sustained_hz": None}
    if a.long_s > 0:
        r = run_bench(10e3, a.long_s, out_dir, a.extra)
        res["long"] = r
        res["targets"] = [{"figure": f, "target": t, "met": ok} for f, t, ok in targets(r)]
        if not a.json:
            print(f"{a.long_s:g} s at 10 kHz: {r.get('command', '')}")
            print(line(r), flush=True)
            for f, t, ok in targets(r):
                print(f"  {'pass' if ok else 'FAIL'}  {f}  (target {t})")
    good, bad, rate = None, None, a.start_hz
    if not a.json:
        print(f"rate search ({a.search_s:g} s runs):")

    def attempt(rate):
        r = run_bench(rate, a.search_s, out_dir, a.extra)
        r["sustained"] = sustained(r, a.max_p99_ms * 1e-3)
        res["search"].append(r)
        if not a.json:
            print(line(r) + ("" if r["sustained"] else "  <- not sustained"), flush=True)
        return r["sustained"]

    # double while it holds (or halve until it does), then bisect between the last good and first bad
    ok = attempt(rate)
    while True:
        if ok:
            good = rate
            if rate * 2 > a.max_hz or bad is not None:
                break
            rate *= 2
        else:
            bad = rate
            if good is not None or rate / 2 < 1000:  # the type III loop is unstable below ~600 Hz
                break
            rate /= 2
        ok = attempt(rate)
    for _ in range(a.bisect if bad and good else 0):
        rate = round((good + bad) / 2 / 100) * 100
        if rate in (good, bad):
            break
        if attempt(rate):
            good = rate
        else:
            bad = rate
    res["highest_sustained_hz"] = good
    res["search_target_met"] = bool(good and good >= MIN_SUSTAINED_HZ)
    if a.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        print(f"highest sustained sample rate: {good:g} Hz" if good else "no rate sustained")
        print(f"  {'pass' if res['search_target_met'] else 'FAIL'}  highest rate sustained with latency p99 under {a.max_p99_ms:g} ms: "
              f"{(good or 0) / 1e3:g} kHz  (target >= {MIN_SUSTAINED_HZ / 1e3:g} kHz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
