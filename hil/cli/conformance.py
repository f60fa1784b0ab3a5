"""``hil conformance -i INTERFACE -c CHANNEL [--json]``: does the board on the bus honour the contract?

Drives the node with CONTROL (RESET, CONFIGURE, START, STOP), watches its frames and reports each
check (heartbeat, dbc_decode, control_start, counter, sample_rate, control_stop, control_configure,
recovery) as PASS or FAIL with a reason. Exit 0 when all pass, 1 otherwise. Takes about
2 x --measure-s + --interruption-s + 3 s of this machine's time (:class:`RealClock`).
"""

from __future__ import annotations

import json

from hil.board import conformance
from hil.bus import pair
from hil.cli import junit
from hil.cli.common import add_bus_arguments, config_from_args, flag_errors, number
from hil.live.control import RealClock
from hil.protocol import wire
from hil.scenario.loader import MAX_SAMPLE_RATE_HZ

RATE = number(f"a rate > 0 Hz and at most {MAX_SAMPLE_RATE_HZ:g}", 0.0, MAX_SAMPLE_RATE_HZ, lo_open=True)

#: ConformanceOptions' fields -> the flags that set them, for error messages
OPTION_FLAGS = {"node": "--node", "sample_rate_hz": "--sample-rate-hz", "rate_tolerance": "--rate-tolerance",
                "measure_s": "--measure-s", "interruption_s": "--interruption-s"}


def add_subparser(sub) -> None:
    p = sub.add_parser("conformance", help="check the board on the bus against the wire contract")
    add_bus_arguments(p)
    d = conformance.ConformanceOptions()
    p.add_argument("--node", default=d.node, choices=[n for n in wire.NODE_IDS if n in ("BOARD", "SIM")],
                   help="the node under test (default BOARD; SIM checks the simulator)")
    p.add_argument("--sample-rate-hz", type=RATE, default=d.sample_rate_hz, help=f"rate to configure and expect (default {d.sample_rate_hz:g})")
    p.add_argument("--changed-rate-hz", type=RATE, help="rate for the configuration-change check (default half the rate)")
    p.add_argument("--rate-tolerance", type=number("a fraction > 0 and < 1", 0.0, 0.999999, lo_open=True),
                   default=d.rate_tolerance, help=f"relative rate tolerance (default {d.rate_tolerance:g})")
    p.add_argument("--measure-s", type=number("a number of seconds from 0.3 (three heartbeats) to 3600", 0.3, 3600.0),
                   default=d.measure_s, help=f"measurement time per run, s (default {d.measure_s:g})")
    p.add_argument("--interruption-s", type=number("a number of seconds from 0 to 60", 0.0, 60.0),
                   default=d.interruption_s, help=f"time off the bus in the recovery check, s (default {d.interruption_s:g})")
    p.add_argument("--junit", metavar="FILE.xml", help="also write JUnit XML: one test case per check, its reason on failure")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    with flag_errors(OPTION_FLAGS):
        opts = conformance.ConformanceOptions(node=args.node, sample_rate_hz=args.sample_rate_hz, changed_rate_hz=args.changed_rate_hz,
                                              rate_tolerance=args.rate_tolerance, measure_s=args.measure_s,
                                              interruption_s=args.interruption_s)
    config = config_from_args(args)
    if args.junit:
        junit.check_output(args.junit)
    report = conformance.run(lambda: pair.open_bus(config), RealClock(), opts)
    if args.junit:
        junit.write(args.junit, f"hil conformance {opts.node}", junit_cases(report, opts.node))
    if args.json:
        print(json.dumps(report.as_dict() | {"bus": config.as_dict()}, indent=2))
    else:
        print(f"conformance of {opts.node} on {config.describe()}: {report.frames_seen} frames seen")
        for c in report.checks.values():
            mark = {True: "PASS", False: "FAIL", None: "----"}[c.passed]
            print(f"{mark}  {c.name:18} {c.reason}")
        print("all checks passed" if report.passed else f"{sum(1 for c in report.checks.values() if not c.passed)} checks failed")
    return 0 if report.passed else 1


def junit_cases(report, node: str) -> list:
    """One JUnit case per conformance check; a check the suite never reached is skipped."""
    return [junit.Case(f"hil.conformance.{node}", c.name,
                       failure=None if c.passed else c.reason,
                       skipped=c.reason if c.passed is None else None,
                       output=c.reason if c.passed else "")
            for c in report.checks.values()]
