"""``hil tune SOURCE [SOURCE ...] [--demod type3] --grid ripple_db=0.5,1,2 --grid
omega0_rad_s=200:600:41 [--by vel_std] [--subject-to pos_peak<=1e-3] [--workers N | --scheduler
tcp://host:8786]``: sweep a loop's parameters over recordings (.mcap) and scenarios (simulated
offline) in vectorised passes; print the best settings (the worst case over the sources when
there are several) and plot the trade-off. ``--workers``/``--scheduler`` run the passes on Dask
(the ``hil[dask]`` extra): the same numbers, on more cores or machines."""

from __future__ import annotations

import json
from pathlib import Path

from hil import offline, scenario
from hil.analysis import tune
from hil.cli.common import add_set_argument, number, parse_axis
from hil.cli.progress import progress_bar
from hil.core.demodulators import Type2Config
from hil.errors import UsageError
from hil.recording import model as run_mod
from hil.recording import reader as recording


def add_subparser(sub) -> None:
    p = sub.add_parser("tune", help="sweep loop parameters over a recording or scenario; best settings and trade-off plot")
    p.add_argument("source", nargs="+", help="recordings (.mcap) or scenarios (TOML file or shipped name); the first one's "
                   "loop settings are the grid's base")
    p.add_argument("--demod", default="type3", help="which configured loop to vary (default type3)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES", help="parameter axis: v1,v2,... or start:stop:count (repeatable)")
    p.add_argument("--by", default="vel_std", choices=tune.METRICS, help="minimise |this metric| (default vel_std)")
    p.add_argument("--subject-to", action="append", default=[], metavar="METRIC<=VALUE", help="bound on |metric| (repeatable)")
    p.add_argument("--top", type=number("a count from 1 to 100000", 1, 100_000, integer=True), default=10, help="rows to print")
    p.add_argument("--out", type=Path, help="write tradeoff.png (and tune.json) here")
    add_set_argument(p)
    p.add_argument("--truth", choices=("frames", "scenario"), default="frames",
                   help="a recording's truth: its TRUTH frames (default), or the attached scenario's trajectory")
    c = p.add_argument_group("cluster (optional extra: pip install 'hil[dask]')")
    c.add_argument("--workers", type=number("a count from 1 to 256", 1, 256, integer=True), metavar="N",
                   help="run the sweep on a local Dask cluster of N worker processes")
    c.add_argument("--scheduler", metavar="ADDRESS", help="run the sweep on the Dask scheduler at ADDRESS (tcp://host:8786)")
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
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers/--scheduler: expected one of them, but got both")
    if args.workers is not None or args.scheduler is not None:
        from hil.analysis import cluster

        cluster.require()  # the extra is missing: say so before loading anything
    loaded = [source_run(src, args.overrides, args.truth) for src in args.source]
    scn = loaded[0][0]
    if args.demod not in scn.demodulators:
        raise UsageError(f"--demod: expected one of {', '.join(scn.demodulators)}, but got {args.demod!r}")
    base = scn.demodulators[args.demod]
    if isinstance(base, Type2Config) and base.resolution_bits:
        raise UsageError(f"--demod: expected a loop the grid can change, but {args.demod!r} is the AD2S1210's "
                         f"{base.resolution_bits}-bit preset (the chip fixes its loop): set its resolution_bits=0 to tune")
    axes = dict(parse_axis(g) for g in args.grid)
    if not axes:
        raise UsageError("--grid: expected at least one axis, e.g. --grid omega0_rad_s=200:600:41, but got none")
    constraints = [tune.parse_constraint(c) for c in args.subject_to]
    sources = [tune.source_of(name, r, s.window, s.detection, s.correction) for name, (s, r) in zip(args.source, loaded)]
    with progress_bar("tune", args.json, unit="config") as progress:
        if args.workers is None and args.scheduler is None:
            res = tune.tune_many(sources, base, axes, args.by, constraints, progress=progress)
        else:
            from hil.analysis import cluster

            with cluster.DaskRunner(args.scheduler, args.workers) as runner:
                res = tune.tune_many(sources, base, axes, args.by, constraints, runner=runner, progress=progress)
                res["cluster"] = {"scheduler": args.scheduler, "workers": runner.workers_count()}
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        res["plot"] = str(tune.plot_tradeoff(res, args.out / "tradeoff.png"))
        (args.out / "tune.json").write_text(json.dumps({k: v for k, v in res.items() if k != "rows"} | {"rows": res["rows"]}, indent=2, default=float))
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "ranked"}, indent=2, default=float))
        return 0
    where = args.source[0] if len(args.source) == 1 else f"{len(args.source)} sources (worst case over them)"
    print(f"{where}: {res['configurations']} {args.demod} configurations x {res['samples']} samples, "
          f"{res['feasible']} within {', '.join(res['constraints']) or 'no bounds'}; ranked by |{args.by}|"
          + (f"; on Dask, {res['cluster']['workers']} workers" if "cluster" in res else ""))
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
