"""Helpers shared by the live-bench commands (sim, demod, log, bench)."""

from __future__ import annotations

import json
from pathlib import Path

from hil.errors import UsageError

DEFAULT_SCENARIO = "bench-default"


def add_poll_argument(p, default_us: float, when: str) -> None:
    p.add_argument("--poll-period-us", type=float, default=default_us, metavar="US",
                   help=f"{when}, wake every US microseconds and take every frame queued, instead of waking on each frame "
                        f"(a wake-up costs about as much CPU as a frame); 0: wake on each frame (default {default_us:g})")


def add_rt_argument(p) -> None:
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the node's loop under SCHED_FIFO at priority N (1-99; needs root or CAP_SYS_NICE; "
                        "refused: a warning and normal priority). Default 0: normal priority")


def check_rt_priority(n: int, flag: str = "--rt-priority") -> int:
    if not 0 <= n <= 99:
        raise UsageError(f"{flag}: expected 0 (normal) or a SCHED_FIFO priority 1..99, but got {n!r}")
    return n


def check_poll_us(us: float, flag: str = "--poll-period-us") -> float:
    if not 0 <= us <= 1e6:  # also NaN and inf
        raise UsageError(f"{flag}: expected 0 or a number of microseconds up to 1e6, but got {us!r}")
    return us


def rt_priority(args) -> int:
    return check_rt_priority(args.rt_priority)


def poll_period_ns(args) -> int:
    return round(check_poll_us(args.poll_period_us) * 1e3)


def add_report_arguments(p) -> None:
    p.add_argument("--report", metavar="PATH", help="write the exit report as JSON to PATH")
    p.add_argument("--json", action="store_true", help="print the exit report as JSON")


def emit_report(args, report: dict, human: str) -> None:
    if getattr(args, "report", None):
        p = Path(args.report)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(p.suffix + ".part")
        tmp.write_text(json.dumps(report, indent=2, default=str))
        tmp.replace(p)
    if args.json:
        print(json.dumps(report, indent=2, default=str), flush=True)
    else:
        print(human, flush=True)


def fmt_s(x: float) -> str:
    return f"{x * 1e3:.3f} ms"
