"""Benchmark: one tuning sweep in this process, and on a local Dask cluster of 1 and 2 workers.

    .venv/bin/python benchmarks/bench_tune.py [--configs 96] [--duration-s 2] [--json]

Sources: paper cases 1 and 2 simulated offline (``--duration-s`` each, 10 kHz); a type III grid
of ``--configs`` configurations (omega0 x ripple). Times the sweep only (sources built first;
the cluster started and its workers warmed by one small sweep before timing), checks the three
give the same rows, and prints seconds and the speed-up of 2 workers over 1. Compare the ratio,
not absolute times from different runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from hil import offline, scenario  # noqa: E402
from hil.analysis import cluster, tune  # noqa: E402
from hil.recording import model as run_mod  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=96)
    ap.add_argument("--duration-s", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    sources, base = [], None
    for name in ("paper-case1", "paper-case2"):
        scn = scenario.load(name, [f"scenario.duration_s={a.duration_s}", "metrics.start_s=0.1"])
        base = base or scn.demodulators["type3"]
        sources.append(tune.source_of(name, run_mod.from_offline(offline.run(scn)), scn.window, scn.detection))
    n_ripple = 3
    axes = {"ripple_db": [0.5, 1.0, 2.0], "omega0_rad_s": np.linspace(200, 600, max(1, a.configs // n_ripple)).tolist()}
    warm = {"ripple_db": [1.0], "omega0_rad_s": [300.0, 400.0]}
    out = {"configs": len(axes["omega0_rad_s"]) * n_ripple, "sources": len(sources), "samples_per_source": int(sources[0].arrays[0].size)}
    tune.tune_many(sources, base, warm)
    t = time.perf_counter()
    local = tune.tune_many(sources, base, axes)
    out["local_s"] = time.perf_counter() - t
    for n in (1, 2):
        with cluster.DaskRunner(workers=n) as r:
            tune.tune_many(sources, base, warm, runner=r)  # workers import and compile (or load their cache)
            t = time.perf_counter()
            res = tune.tune_many(sources, base, axes, runner=r)
            out[f"workers_{n}_s"] = time.perf_counter() - t
        out[f"workers_{n}_equal"] = res["rows"] == local["rows"]
    out["speedup_2_over_1"] = out["workers_1_s"] / out["workers_2_s"]
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{out['configs']} configurations x {out['sources']} sources x {out['samples_per_source']} samples")
        print(f"local (numba threads): {out['local_s']:.2f} s")
        for n in (1, 2):
            print(f"dask, {n} worker{'s' if n > 1 else ''}: {out[f'workers_{n}_s']:.2f} s, rows equal to local: {out[f'workers_{n}_equal']}")
        print(f"2 workers over 1: {out['speedup_2_over_1']:.2f}x")
    return 0 if all(out[f"workers_{n}_equal"] for n in (1, 2)) else 1


if __name__ == "__main__":
    sys.exit(main())
