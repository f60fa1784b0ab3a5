"""``hil regress [--update] [--json]``: replay the reference recordings and compare the outputs with
the stored references under named tolerances; ``--update`` rewrites them when a change is intended.
``--record`` makes a new reference recording (a short in-process bench run)."""

from __future__ import annotations

import json
import time
from pathlib import Path

from hil.analysis import regress
from hil.cli import junit
from hil.cli.progress import progress_bar
from hil.errors import HilError


def add_subparser(sub) -> None:
    p = sub.add_parser("regress", help="replay reference recordings and compare with stored outputs (process replay)")
    p.add_argument("--update", action="store_true", help="rewrite the stored reference outputs (an intended change)")
    p.add_argument("--record", metavar="SCENARIO", help="record a new reference recording of SCENARIO (2 s, in-process bench)")
    p.add_argument("--junit", metavar="FILE.xml", help="also write JUnit XML: one test case per reference recording")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _record(name: str) -> Path:
    from hil.live import bench

    out = bench.run(bench.BenchOptions(scenario=name, overrides=["scenario.duration_s=2.0", "resolver.adc.enabled=true"], bus=None,
                                       out_dir=regress.REFERENCE_DIR))
    src = Path(out["recording"])
    dst = regress.REFERENCE_DIR / f"{name}.mcap"
    src.replace(dst)
    src.with_suffix(".json").unlink(missing_ok=True)
    return dst


def run(args) -> int:
    if args.record:
        path = _record(args.record)
        print(f"recorded {path} ({path.stat().st_size} bytes)")
        regress.update(path)
    if args.junit:
        junit.check_output(args.junit)
    results, seconds = {}, {}
    paths = regress.references()
    with progress_bar("regress", args.json, unit="recording") as progress:
        for k, path in enumerate(paths, 1):
            t0 = time.monotonic()
            if args.update:
                regress.update(path)
            results[path.name] = regress.check(path)
            seconds[path.name] = time.monotonic() - t0
            if progress is not None:
                progress(k, len(paths))
    if not results:
        raise HilError(f"regress: expected reference recordings in {regress.REFERENCE_DIR}, but found none")
    if args.junit:
        junit.write(args.junit, "hil regress", [junit.Case("hil.regress", name, failure="; ".join(problems) or None, time_s=seconds[name])
                                               for name, problems in results.items()], sum(seconds.values()))
    if args.json:
        print(json.dumps({"tolerances": regress.TOLERANCES, "results": results}, indent=2))
    else:
        for name, problems in results.items():
            print(f"{name}: {'ok' if not problems else 'DIFFERS'}")
            for p in problems:
                print(f"  {p}")
    return 0 if all(not p for p in results.values()) else 1
