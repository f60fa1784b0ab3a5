"""Helpers shared by the live-bench commands (sim, demod, log, bench)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.cli.common import number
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


VIEW_EXTRA = "pip install 'hil[view]'"


# --- the live view (hil log --view, hil bench --view) ------------------------------------------

def add_view_arguments(p, relay: bool = True) -> None:
    g = p.add_argument_group(f"live view in Foxglove (optional extra: {VIEW_EXTRA})")
    g.add_argument("--view", action="store_true", help="serve the run live to Foxglove (WebSocket, foxglove-sdk); off by default")
    g.add_argument("--view-host", default="127.0.0.1", help="address the view binds (default 127.0.0.1: this machine only)")
    g.add_argument("--view-port", type=number("a port from 0 (any free one) to 65535", 0, 65535, integer=True), default=8765,
                   help="its port (default 8765, Foxglove's; 0: any free port)")
    if relay:  # set by hil bench for the logger it starts: the view is served by the bench
        g.add_argument("--view-relay", metavar="SOCKET", help=argparse.SUPPRESS)


def view_sink(args, slots: list[str]):
    """The logger's view sink for these flags, or None; says where the view is, on stderr."""
    from hil.live import view

    relay = getattr(args, "view_relay", None)
    if relay:
        return view.ViewSink(view.ViewMessages(slots), view.RelayClient(relay))
    if not args.view:
        return None
    lv = view.LiveView(args.view_host, args.view_port)
    print(f"live view: {lv.url} (Foxglove: open connection, Foxglove WebSocket)", file=sys.stderr, flush=True)
    return view.ViewSink(view.ViewMessages(slots), lv)
