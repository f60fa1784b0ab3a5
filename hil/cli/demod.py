"""``hil demod [SCENARIO]``: run every demodulator of the scenario on each ENVELOPE frame as it
arrives; ESTIMATE_k frames (with --fd); frames received/lost/duplicated/out of order and latency
in STATUS frames and at exit (Ctrl-C / SIGTERM)."""

from __future__ import annotations

import logging

import numpy as np

from hil import scenario
from hil.bus import pair
from hil.cli.common import ESTIMATE_EVERY, POSITIVE_SECONDS, add_bus_arguments, add_scenario_argument, config_from_args
from hil.cli.live_common import (
    DEFAULT_SCENARIO,
    add_poll_argument,
    add_report_arguments,
    add_rt_argument,
    emit_report,
    fmt_s,
    poll_period_ns,
    rt_priority,
)
from hil.live.demodulator import DemodulatorNode
from hil.live.runner import run_node, stop_on_signals
from hil.protocol import wire

log = logging.getLogger(__name__)

#: the live demodulator's tick: each frame waits at most this long (a quarter of the 2 ms latency
#: budget) and a tick takes the 2-3 frames of it at 10 kHz for one wake-up
POLL_PERIOD_US = 500.0


def add_subparser(sub) -> None:
    p = sub.add_parser("demod", help="demodulators on the live ENVELOPE stream; ESTIMATE frames, loss and latency")
    add_scenario_argument(p, DEFAULT_SCENARIO)
    add_bus_arguments(p)
    p.add_argument("--estimate-every", type=ESTIMATE_EVERY, default=1, help="ESTIMATE for every Nth envelope frame (default 1: full rate)")
    add_poll_argument(p, POLL_PERIOD_US, "while streaming")
    p.add_argument("--duration", type=POSITIVE_SECONDS, help="stop after this many seconds (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--dump", metavar="PATH.npz", help="at exit, save received sample indices, ADC codes and the in-process estimates")
    add_rt_argument(p)
    add_report_arguments(p)
    p.set_defaults(func=run)


def save_dump(path: str, node: DemodulatorNode) -> None:
    arrays = node.store.arrays()
    np.savez(path, slots=np.array(node.slots), latency_ns=node.latency.values, **arrays)


def run(args) -> int:
    prio = rt_priority(args)
    scn = scenario.load(args.scenario, args.overrides)
    cfg = config_from_args(args)
    if not cfg.fd:
        log.warning("ESTIMATE frames need CAN FD (--fd): estimates are computed and counted but not sent")
    node = DemodulatorNode(scn, estimate_every=args.estimate_every, fd=cfg.fd, poll_period_ns=poll_period_ns(args))
    with stop_on_signals() as stop:  # a signal until the report is out stops the loop, nothing else
        # the sender's STATUS too: its frames-sent count places a demodulator that joins mid-run
        # in the stream (the 8-bit counter knows a frame only modulo 256) and shows a lost tail
        senders = [wire.frame_id(wire.status_name(n)) for n in ("SIM", "BOARD")]
        with pair.open_bus(cfg, filters=[wire.frame_id(wire.ENVELOPE), wire.frame_id(wire.CONTROL), *senders],
                           internal_ids=wire.bench_internal_ids()) as bus:
            report = run_node(node, bus, stop_after_s=args.duration, rt_priority=prio, stop=stop)
        if args.dump:
            save_dump(args.dump, node)
        report.update({"scenario": scn.name, "bus": cfg.as_dict(), "rcvbuf_bytes": bus.rcvbuf_bytes, "dump": args.dump})
        lat = report["latency"]
        human = (f"demod {scn.name} on {cfg.describe()}: {report['frames_received']} ENVELOPE frames received, "
                 f"{report['frames_lost']} lost, {report['frames_duplicated']} duplicated, {report['frames_out_of_order']} out of order, "
                 f"{report['frames_corrupt']} corrupt, {report['frames_unconfirmed']} unconfirmed, {report['frames_reordered']} reordered; "
                 f"{report['estimates_sent']} ESTIMATE frames; latency p50 {fmt_s(lat['p50_s'])}, p99 {fmt_s(lat['p99_s'])}, "
                 f"p99.9 {fmt_s(lat['p999_s'])}; cpu {100 * report['cpu_fraction']:.1f}% of a core")
        emit_report(args, report, human)
    return 0
