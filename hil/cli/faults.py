"""``hil faults matrix [--case NAME ...] [--out docs/fault-matrix.md] [--json]``: inject each fault
kind in a short in-process run and report what was detected, when, what the estimates did, and
whether anything was lost (:mod:`hil.analysis.faultmatrix`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hil.analysis import faultmatrix
from hil.cli import junit
from hil.cli.progress import progress_bar
from hil.errors import UsageError


def add_subparser(sub) -> None:
    p = sub.add_parser("faults", help="fault injection: the fault matrix (detection, latency, recovery, data lost)")
    s = p.add_subparsers(dest="faults_command", metavar="ACTION")
    s.required = True
    m = s.add_parser("matrix", help="inject every fault kind in a short in-process run; one row per fault")
    m.add_argument("--case", action="append", metavar="NAME", help=f"only this case (repeatable): {', '.join(faultmatrix.CASE_NAMES)}")
    m.add_argument("--out", metavar="PATH.md", help="also write the Markdown table here (e.g. docs/fault-matrix.md)")
    m.add_argument("--json", action="store_true", help="print JSON")
    m.add_argument("--junit", metavar="FILE.xml", help="also write JUnit XML: one test case per (fault, check), its reason on failure")
    m.set_defaults(func=run_matrix)


def run_matrix(args) -> int:
    for c in args.case or []:
        if c not in faultmatrix.CASE_NAMES:
            raise UsageError(f"--case: expected one of {', '.join(faultmatrix.CASE_NAMES)}, but got {c!r}")
    if args.junit:
        junit.check_output(args.junit)
    with progress_bar("faults matrix", args.json, unit="fault") as progress:
        rows = faultmatrix.matrix(args.case, progress)
    failed = [(r["case"], name, why) for r in rows for name, why in faultmatrix.checks(r) if why is not None]
    if args.junit:
        junit.write(args.junit, "hil faults matrix", [junit.Case(f"hil.faults.{r['case']}", name, failure=why)
                                                     for r in rows for name, why in faultmatrix.checks(r)])
    md = faultmatrix.markdown(rows)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(md)
    if args.json:
        print(json.dumps(faultmatrix.as_json(rows) | {"failed_checks": [f"{c}: {n}: {w}" for c, n, w in failed]}, indent=2))
    else:
        print(md, end="")
    for case, name, why in failed:
        print(f"error: faults matrix: {case}: {name}: {why}", file=sys.stderr)
    return 1 if failed else 0
