"""Benchmark: the highest constant speed each demodulator holds at 10 and 20 kHz.

    .venv/bin/python benchmarks/max_speed.py [--rates 10000,20000] [--no-presets] [--json]

Each demodulator of ``errors-base`` (the paper's type II loop, the Chebyshev type III PLL, the
arctangent method) and each AD2S1210 resolution preset (where this hil has them) is run offline
on a ramp from standstill at 20 000 rad/s^2 followed by a constant speed; "holds" is every
|position error| under 0.05 rad and the mean velocity error within 0.2 % (plus the output's LSB)
over 0.5 s after 0.3 s of settling (:func:`hil.analysis.errors_study.holds`). A coarse geometric
scan up to 4 pi f_s, then ten bisections. Prints a table of the speeds held beside the
datasheet's tracking rates, and the CPU seconds each search took.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.analysis import errors_study  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="10000,20000", help="sample rates in Hz, comma-separated")
    ap.add_argument("--no-presets", action="store_true", help="the scenario's three demodulators only")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rates = tuple(float(x) for x in a.rates.split(","))
    t0, c0 = time.perf_counter(), time.process_time()
    rows = errors_study.max_speeds(rates, with_presets=not a.no_presets)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if a.json:
        print(json.dumps({"rows": rows, "wall_s": wall, "cpu_s": cpu}, indent=2))
        return 0
    print(f"{'demodulator':16}{'rate Hz':>9}{'held rad/s':>12}{'held rev/s':>12}{'fails rad/s':>13}{'datasheet rev/s':>17}  note")
    for r in rows:
        held = r["max_rad_s"]
        ds = r.get("datasheet_rad_s")
        print(f"{r['label']:16}{r['sample_rate_hz']:>9.0f}{held if held else float('nan'):>12.6g}"
              f"{held / (2 * math.pi) if held else float('nan'):>12.6g}{r['below_rad_s'] or float('nan'):>13.6g}"
              f"{ds / (2 * math.pi) if ds else float('nan'):>17.6g}  {r.get('note', '')}")
    print(f"{wall:.1f} s wall, {cpu:.1f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
