"""``hil log [-o FILE.mcap]``: record everything on the bus to MCAP until Ctrl-C / SIGTERM (or
--duration): raw frames, decoded messages per DBC message, metadata, the DBC (and scenario) attached."""

from __future__ import annotations

from pathlib import Path

from hil import scenario
from hil.bus import pair
from hil.cli.common import POSITIVE_SECONDS, add_bus_arguments, config_from_args
from hil.cli.live_common import (
    add_poll_argument,
    add_report_arguments,
    add_rt_argument,
    add_view_arguments,
    emit_report,
    poll_period_ns,
    rt_priority,
    view_sink,
)
from hil.live.logger import LoggerNode
from hil.live.runner import run_node, stop_on_signals
from hil.protocol import wire
from hil.recording import mcap_io
from hil.recording.session import recorder_for, recording_name

RECORDINGS = Path("recordings")
#: the logger's tick: nothing waits on it, and frames carry their receive time, so it takes ~200
#: frames a wake-up at 10 kHz (the receive buffers hold seconds)
POLL_PERIOD_US = 10_000.0


def add_subparser(sub) -> None:
    p = sub.add_parser("log", help="record everything on the bus to MCAP (Foxglove-ready)")
    p.add_argument("-o", "--output", help="MCAP file (default recordings/UTC-TIME_SCENARIO.mcap)")
    p.add_argument("--scenario", help="scenario this recording belongs to (metadata + attachment)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="scenario overrides (as for --scenario)")
    add_bus_arguments(p)
    p.add_argument("--duration", type=POSITIVE_SECONDS, help="stop after this many seconds (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--decoded", choices=mcap_io.DECODED_MODES, default="decimated",
                   help="decoded JSON channels for Foxglove: high-rate topics at <= 200 Hz (default), all frames, or none")
    add_poll_argument(p, POLL_PERIOD_US, "always")
    add_rt_argument(p)
    add_report_arguments(p)
    add_view_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    prio = rt_priority(args)
    cfg = config_from_args(args)
    poll_ns = poll_period_ns(args)
    scn = scenario.load(args.scenario, args.overrides) if args.scenario else None
    path = Path(args.output) if args.output else RECORDINGS / recording_name(scn.name if scn else "bus")
    sink = view_sink(args, list(scn.demodulators) if scn else [])
    try:
        return _record(args, cfg, scn, path, prio, poll_ns, sink)
    finally:
        if sink is not None:
            sink.close()


def _record(args, cfg, scn, path, prio, poll_ns, sink) -> int:
    with stop_on_signals() as stop:  # a signal until the report is out stops the loop, nothing else
        with pair.open_bus(cfg, internal_ids=wire.bench_internal_ids(), receive_internal=True) as bus:
            with recorder_for(path, cfg, scn, overrides=args.overrides, decoded=args.decoded) as rec:
                # udp_multicast echoes a node's own frames: the logger records them as heard
                node = LoggerNode(rec, records_own=cfg.interface != "udp_multicast", fd=cfg.fd, poll_period_ns=poll_ns, view=sink)
                report = run_node(node, bus, stop_after_s=args.duration, rt_priority=prio, stop=stop)
        report.update({"bus": cfg.as_dict(), "rcvbuf_bytes": bus.rcvbuf_bytes})
        human = (f"log on {cfg.describe()}: {report['frames_recorded']} frames to {report['path']} "
                 f"({report['unknown_frames']} not in the DBC); cpu {100 * report['cpu_fraction']:.1f}% of a core")
        emit_report(args, report, human)
    return 0
