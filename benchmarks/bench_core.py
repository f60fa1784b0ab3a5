"""Benchmark of the signal-processing core (prints figures; not a test).

    .venv/bin/python benchmarks/bench_core.py [--samples N] [--configs P] [--json]

Per demodulator: samples/s in batch mode (one thread; the loops are sequential by nature).
Sweep: configuration-samples/s for P type III configurations over N samples, with 1 thread and
with all cores (numba threads over the configuration axis).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numba
import numpy as np

from hil.core import trajectories as tr
from hil.core.demodulators import AtanConfig, Type2Config, Type3Config, demodulate
from hil.core.metrics import Window
from hil.core.resolver import Resolver, sample
from hil.core.sweep import grid, sweep


def best_of(fn, repeats=3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=2_000_000)
    ap.add_argument("--configs", type=int, default=100)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    fs = 10e3
    s = sample(Resolver(noise_std_v=1e-3, seed=1), tr.ConstantAcceleration(), 0, args.samples, fs)
    out = {"samples": args.samples, "cpu_count": os.cpu_count(), "demodulators_samples_per_s": {}, "sweep_config_samples_per_s": {}}
    numba.set_num_threads(1)
    for cfg in (Type2Config(), Type3Config(), AtanConfig()):
        demodulate(cfg, s.y_s[:100], s.y_c[:100], fs)  # compile / load cache
        dt = best_of(lambda cfg=cfg: demodulate(cfg, s.y_s, s.y_c, fs))
        out["demodulators_samples_per_s"][cfg.kind] = args.samples / dt
    side = int(round(np.sqrt(args.configs)))
    configs = grid(Type3Config(), ripple_db=np.linspace(0.1, 3.0, side), omega0_rad_s=np.linspace(200, 600, args.configs // side))
    w = Window(start_s=0.5)
    sweep(configs[:1], s.y_s[:10000], s.y_c[:10000], s.theta_rad[:10000], s.omega_rad_s[:10000], fs, w)
    for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
        numba.set_num_threads(threads)
        dt = best_of(lambda: sweep(configs, s.y_s, s.y_c, s.theta_rad, s.omega_rad_s, fs, w), repeats=2)
        out["sweep_config_samples_per_s"][f"{threads}_threads"] = len(configs) * args.samples / dt
    out["sweep_configs"] = len(configs)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"batch demodulation, {args.samples} samples, 1 thread:")
    for k, v in out["demodulators_samples_per_s"].items():
        print(f"  {k:6} {v / 1e6:8.1f} M samples/s")
    print(f"sweep, {len(configs)} type III configurations x {args.samples} samples:")
    for k, v in out["sweep_config_samples_per_s"].items():
        print(f"  {k:10} {v / 1e6:8.1f} M config-samples/s")


if __name__ == "__main__":
    main()
