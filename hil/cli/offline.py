"""``hil offline SCENARIO [--set k=v] [--json]``: run a scenario without a bus, print the metrics."""

from __future__ import annotations

import json

from hil import offline, scenario
from hil.cli.common import add_scenario_argument, metrics_table


def add_subparser(sub) -> None:
    p = sub.add_parser("offline", help="run a scenario offline (no bus) and print Table 2 metrics per demodulator")
    add_scenario_argument(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    scn = scenario.load(args.scenario, args.overrides)
    result = offline.run(scn)
    if args.json:
        print(json.dumps({"scenario": scn.name, "samples": scn.n_samples, "sample_rate_hz": scn.sample_rate_hz,
                          "window": {"start_s": scn.window.start_s, "end_s": scn.window.end_s},
                          "metrics": result.metrics_dict()}, indent=2))
        return 0
    print(f"{scn.name}: {scn.n_samples} samples at {scn.sample_rate_hz:g} Hz, metrics from {scn.window.start_s:g} s")
    print(metrics_table(result.metrics_dict()))
    return 0
