"""``hil faults matrix [--case NAME ...] [--out docs/fault-matrix.md] [--json]``: inject each fault
kind in a short in-process run and report what was detected, when, what the estimates did, and
whether anything was lost (:mod:`hil.analysis.faultmatrix`)."""

from __future__ import annotations

import json
from pathlib import Path

from hil.analysis import faultmatrix
from hil.errors import UsageError


def add_subparser(sub) -> None:
    p = sub.add_parser("faults", help="fault injection: the fault matrix (detection, latency, recovery, data lost)")
    s = p.add_subparsers(dest="faults_command", metavar="ACTION")
    s.required = True
    m = s.add_parser("matrix", help="inject every fault kind in a short in-process run; one row per fault")
    m.add_argument("--case", action="append", metavar="NAME", help=f"only this case (repeatable): {', '.join(faultmatrix.CASE_NAMES)}")
    m.add_argument("--out", metavar="PATH.md", help="also write the Markdown table here (e.g. docs/fault-matrix.md)")
    m.add_argument("--json", action="store_true", help="print JSON")
    m.set_defaults(func=run_matrix)


def run_matrix(args) -> int:
    for c in args.case or []:
        if c not in faultmatrix.CASE_NAMES:
            raise UsageError(f"--case: expected one of {', '.join(faultmatrix.CASE_NAMES)}, but got {c!r}")
    rows = faultmatrix.matrix(args.case)
    md = faultmatrix.markdown(rows)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(md)
    if args.json:
        print(json.dumps(faultmatrix.as_json(rows), indent=2))
    else:
        print(md, end="")
    return 0
