"""``hil tune SOURCE [--demod type3] --grid ripple_db=0.5,1,2 --grid omega0_rad_s=200:600:41
[--by vel_std] [--subject-to pos_peak<=1e-3]``: sweep a loop's parameters over a recording
(SOURCE.mcap) or a scenario (simulated offline) in one vectorised pass; print the best settings
and plot the trade-off."""

from __future__ import annotations

import json
from pathlib import Path

from hil import offline, scenario
from hil.analysis import tune
from hil.cli.common import add_set_argument, number, parse_axis
from hil.cli.progress import progress_bar
from hil.errors import UsageError
from hil.recording import model as run_mod
from hil.recording import reader as recording


def add_subparser(sub) -> None:
    p = sub.add_parser("tune", help="sweep loop parameters over a recording or scenario; best settings and trade-off plot")
    p.add_argument("source", help="recording (.mcap) or scenario (TOML file or shipped name)")
    p.add_argument("--demod", default="type3", help="which configured loop to vary (default type3)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES", help="parameter axis: v1,v2,... or start:stop:count (repeatable)")
    p.add_argument("--by", default="vel_std", choices=tune.METRICS, help="minimise |this metric| (default vel_std)")
    p.add_argument("--subject-to", action="append", default=[], metavar="METRIC<=VALUE", help="bound on |metric| (repeatable)")
    p.add_argument("--top", type=number("a count from 1 to 100000", 1, 100_000, integer=True), default=10, help="rows to print")
    p.add_argument("--out", type=Path, help="write tradeoff.png (and tune.json) here")
    add_set_argument(p)
    p.add_argument("--truth", choices=("frames", "scenario"), default="frames",
                   help="a recording's truth: its TRUTH frames (default), or the attached scenario's trajectory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def source_run(source: str, overrides: list[str], truth: str = "frames"):
    """(scenario, Run) of a recording or of a scenario simulated offline."""
    if source.endswith(".mcap"):
        rec, r = recording.load(source, overrides, truth)
        scn = rec.scenario(overrides)
        if scn is None:
            raise UsageError(f"{source}: expected a scenario in the recording (truth and loop settings), but it has none")
        return scn, r
    scn = scenario.load(source, overrides)
    return scn, run_mod.from_offline(offline.run(scn))


def run(args) -> int:
    scn, r = source_run(args.source, args.overrides, args.truth)
    if args.demod not in scn.demodulators:
        raise UsageError(f"--demod: expected one of {', '.join(scn.demodulators)}, but got {args.demod!r}")
    base = scn.demodulators[args.demod]
    axes = dict(parse_axis(g) for g in args.grid)
    if not axes:
        raise UsageError("--grid: expected at least one axis, e.g. --grid omega0_rad_s=200:600:41, but got none")
    constraints = [tune.parse_constraint(c) for c in args.subject_to]
    with progress_bar("tune", args.json, unit="config") as progress:
        res = tune.tune(r, base, axes, scn.window, args.by, constraints, scn.detection, progress)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        res["plot"] = str(tune.plot_tradeoff(res, args.out / "tradeoff.png"))
        (args.out / "tune.json").write_text(json.dumps({k: v for k, v in res.items() if k != "rows"} | {"rows": res["rows"]}, indent=2, default=float))
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "ranked"}, indent=2, default=float))
        return 0
    print(f"{args.source}: {res['configurations']} {args.demod} configurations x {res['samples']} samples, "
          f"{res['feasible']} within {', '.join(res['constraints']) or 'no bounds'}; ranked by |{args.by}|")
    names = res["axes"]
    metrics = tune.METRICS
    print("".join(f"{n:>16}" for n in names) + "".join(f"{m:>12}" for m in metrics))
    for row in res["ranked"][: args.top]:
        print("".join(f"{row[n]:16.6g}" for n in names) + "".join(f"{row[m]:12.4g}" for m in metrics))
    if res["best"] is None:
        print("no configuration satisfies the bounds")
    if "plot" in res:
        print(f"trade-off plot: {res['plot']}")
    return 0
