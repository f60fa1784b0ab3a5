"""``hil paper [--out DIR] [--json]``: reproduce the paper's analysis and simulation offline."""

from __future__ import annotations

import json
from pathlib import Path

from hil.analysis import paper
from hil.cli.progress import progress_bar


def add_subparser(sub) -> None:
    p = sub.add_parser("paper", help="reproduce Liu & Wu (2018): Table 1, bandwidth match, Table 2, Figures 5-7, 9, 10")
    p.add_argument("--out", type=Path, default=Path("out/paper"), help="directory for report.md and figures (default out/paper)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON instead of the summary")
    p.set_defaults(func=run)


def write(out: Path, r: dict) -> dict:
    from hil.analysis import figures

    runs = r["_runs"]
    type2 = runs["case1"].scenario.demodulators["type2"].tracking_loop()
    type3 = runs["case1"].scenario.demodulators["type3"].tracking_loop()
    figs = {
        "figure5": figures.figure5(out / "figure5.png")["path"],
        "figure6": figures.figure6(out / "figure6.png", type2, type3)["path"],
        "figure7": figures.figure7(out / "figure7.png", type2, type3)["path"],
        "figure9": figures.error_traces(out / "figure9.png", runs["case1"], title="Figure 9: estimation errors, case 1 (constant speed 2 pi rad/s)")["path"],
        "figure10": figures.error_traces(out / "figure10.png", runs["case2"], title="Figure 10: estimation errors, case 2 (omega = 10 pi t rad/s)")["path"],
    }
    rel = {k: v.name for k, v in figs.items()}
    (out / "report.md").write_text(paper.render_markdown(r, rel))
    return figs


def public(r: dict) -> dict:
    return {k: v for k, v in r.items() if not k.startswith("_")}


def run(args) -> int:
    with progress_bar("paper", args.json) as progress:
        total = paper.REPRODUCE_STEPS + 1  # and the figures
        r = paper.reproduce(None if progress is None else lambda d, _t: progress(d, total))
        args.out.mkdir(parents=True, exist_ok=True)
        figs = write(args.out, r)
        if progress is not None:
            progress(total, total)
    if args.json:
        print(json.dumps(public(r) | {"files": {k: str(v) for k, v in figs.items()} | {"report": str(args.out / "report.md")}}, indent=2, default=float))
        return 0
    t2 = r["table2"]
    print(f"Table 1: {len(r['table1'])} rows from scipy.signal.cheb1ap (see report)")
    print(f"omega0 matching the type II bandwidth: {r['omega0_rad_s']:.2f} rad/s (paper 378)")
    print(f"velocity bandwidth: type II {r['bandwidth_rad_s']['type2']:.2f}, type III {r['bandwidth_rad_s']['type3']:.2f} rad/s (paper 601)")
    print(f"inferred: A = {r['inference']['amplitude_v']:.4f} V, noise {r['inference']['noise_std_v']:.4g} V, fs = {r['inference']['sample_rate_hz']:g} Hz")
    print(f"{'case':6} {'loop':6} {'pos AVG':>11} {'pos STD':>11} {'vel AVG':>11} {'vel STD':>9}")
    for case in ("case1", "case2"):
        for name in ("type2", "type3"):
            m = t2[case][name]
            print(f"{case:6} {name:6} {m['pos_avg']:11.4g} {m['pos_std']:11.4g} {m['vel_avg']:11.4g} {m['vel_std']:9.4g}")
    red = r["vel_std_reduction"]
    print("velocity STD reduction type III vs II: "
          + ", ".join(f"{c} {100 * red['ours'][c]:.1f}% (paper {100 * red['paper'][c]:.1f}%)" for c in ("case1", "case2")))
    print(f"report: {args.out / 'report.md'}")
    return 0
