"""``hil study [--json] [--out DIR] [--no-figures] [--no-max-speed]``: the resolver-error study beside
Table 2: each error source swept, the position and velocity error with and without its correction
for the three demodulators, the issue's three cases, and the highest constant speed each loop
holds (docs/resolver-errors.md)."""

from __future__ import annotations

import json
from pathlib import Path

from hil.analysis import errors_study
from hil.cli.common import output_dir
from hil.cli.progress import progress_bar


def add_subparser(sub) -> None:
    p = sub.add_parser("study", help="resolver errors swept: position and velocity error with and without correction, three demodulators")
    p.add_argument("--out", type=Path, help="directory for study.md, study.json and figures (default: print only)")
    p.add_argument("--no-figures", action="store_true", help="numbers only")
    p.add_argument("--no-max-speed", action="store_true", help="leave out the highest-speed search (about half the run)")
    p.add_argument("--sources", metavar="NAME,...", help="sweep only these sources (default all: "
                   + ",".join(s.name for s in errors_study.SOURCES) + ")")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    out = output_dir("--out", args.out) if args.out is not None else None
    sources = errors_study.select_sources(args.sources) if args.sources is not None else errors_study.SOURCES
    with progress_bar("study", args.json, unit="case") as p:
        s = errors_study.study(with_max_speed=not args.no_max_speed, progress=p, sources=sources)
    md = errors_study.markdown(s)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if not args.no_figures:
            s["files"] = errors_study.figures(s, out)
            md += "\n" + "".join(f"![{k}]({Path(v).name})\n\n" for k, v in s["files"].items())
        (out / "study.md").write_text(md)
        (out / "study.json").write_text(json.dumps(s, indent=2, default=float) + "\n")
    if args.json:
        print(json.dumps(s, indent=2, default=float))
    else:
        print(md)
        if out is not None:
            print(f"study: {out / 'study.md'}")
    return 0
