"""``hil sweep SCENARIO --demod NAME --grid ripple_db=0.5,1,2 --grid omega0_rad_s=200:600:41``:
run a parameter grid of one loop over the scenario's samples in one vectorised pass."""

from __future__ import annotations

import dataclasses
import json

from hil import offline, scenario
from hil.cli.common import add_set_argument, parse_axis
from hil.core.demodulators import AtanConfig
from hil.core.sweep import grid, sweep
from hil.errors import UsageError

METRICS = ("pos_avg", "pos_std", "vel_avg", "vel_std", "pos_peak", "vel_peak")


def add_subparser(sub) -> None:
    p = sub.add_parser("sweep", help="sweep loop parameters over a scenario in one vectorised pass")
    p.add_argument("scenario", help="scenario TOML file or shipped name")
    p.add_argument("--demod", default="type3", help="which configured loop to vary (default type3)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES", help="parameter axis: v1,v2,... or start:stop:count")
    p.add_argument("--by", default="vel_std", choices=METRICS, help="rank by this metric, smallest |value| first")
    p.add_argument("--top", type=int, default=10, help="rows to print")
    add_set_argument(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    scn = scenario.load(args.scenario, args.overrides)
    if args.demod not in scn.demodulators:
        raise UsageError(f"--demod: expected one of {', '.join(scn.demodulators)}, but got {args.demod!r}")
    base = scn.demodulators[args.demod]
    if isinstance(base, AtanConfig):
        raise UsageError(f"--demod: expected a tracking loop (type2 or type3), but got {args.demod!r} (atan)")
    axes = dict(parse_axis(g) for g in args.grid) or {"omega0_rad_s": [base.omega0_rad_s] if hasattr(base, "omega0_rad_s") else [base.ka_per_s2]}
    fields = {f.name for f in dataclasses.fields(base)} - {"kind", "loop"}
    for name in axes:
        if name not in fields:
            raise UsageError(f"--grid: expected a parameter of {args.demod} ({', '.join(sorted(fields))}), but got {name!r}")
    axes = {n: [int(v) for v in vals] if n == "order" else vals for n, vals in axes.items()}
    configs = grid(base, **axes)
    s = offline.simulate(scn)
    results = sweep(configs, s.y_s, s.y_c, s.theta_rad, s.omega_rad_s, scn.sample_rate_hz, scn.window)
    rows = [{**{n: getattr(c, n) for n in axes}, **r} for c, r in zip(configs, results)]
    rows.sort(key=lambda r: abs(r[args.by]))
    if args.json:
        print(json.dumps({"scenario": scn.name, "demodulator": args.demod, "by": args.by, "rows": rows}, indent=2))
        return 0
    print(f"{scn.name}: {len(configs)} {args.demod} configurations x {scn.n_samples} samples, ranked by |{args.by}|")
    names = list(axes)
    print("".join(f"{n:>16}" for n in names) + "".join(f"{m:>12}" for m in METRICS))
    for r in rows[: args.top]:
        print("".join(f"{r[n]:16.6g}" for n in names) + "".join(f"{r[m]:12.4g}" for m in METRICS))
    return 0
