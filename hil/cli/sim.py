"""``hil sim [SCENARIO]``: play a scenario's envelope samples as ENVELOPE frames at its sample
rate (the resolver simulator and ADC of the paper's Fig. 8); TRUTH with --fd; obeys CONTROL."""

from __future__ import annotations

from hil import scenario
from hil.bus import pair
from hil.cli.common import TRUTH_EVERY, add_bus_arguments, add_scenario_argument, config_from_args, number
from hil.cli.live_common import (
    DEFAULT_SCENARIO,
    add_report_arguments,
    add_rt_argument,
    emit_report,
    fmt_s,
    rt_priority,
)
from hil.live.runner import MAX_SPIN_NS, run_node, stop_on_signals
from hil.live.simulator import SimulatorNode
from hil.protocol import wire


def add_subparser(sub) -> None:
    p = sub.add_parser("sim", help="resolver + ADC simulator: ENVELOPE frames paced at the scenario's sample rate")
    add_scenario_argument(p, DEFAULT_SCENARIO)
    add_bus_arguments(p)
    p.add_argument("--wait-start", action="store_true", help="stay READY until a CONTROL START (default: start at once)")
    p.add_argument("--truth-every", type=TRUTH_EVERY, default=10, help="TRUTH for every Nth envelope frame, 0 = none (needs --fd; default 10)")
    p.add_argument("--keep-running", action="store_true", help="after the run, stay on the bus (READY for another START) until Ctrl-C")
    p.add_argument("--spin-us", type=number(f"0 (sleep to each frame) to {MAX_SPIN_NS / 1e3:g} us", 0.0, MAX_SPIN_NS / 1e3),
                   default=0.0, metavar="US",
                   help="spin the last US microseconds before each frame is due instead of sleeping them (at most a "
                        "quarter of a frame period; for a machine whose sleeps wake late). Default 0: sleep to each frame")
    add_rt_argument(p)
    add_report_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    prio = rt_priority(args)
    scn = scenario.load(args.scenario, args.overrides)
    cfg = config_from_args(args)
    node = SimulatorNode(scn, truth_every=args.truth_every, autostart=not args.wait_start, fd=cfg.fd,
                         exit_when_done=not args.keep_running, spin_us=args.spin_us)
    with stop_on_signals() as stop:  # a signal until the report is out stops the loop, nothing else
        with pair.open_bus(cfg, filters=[wire.frame_id(wire.CONTROL)], internal_ids=wire.bench_internal_ids()) as bus:
            report = run_node(node, bus, rt_priority=prio, stop=stop)
        report.update({"scenario": scn.name, "bus": cfg.as_dict(), "rcvbuf_bytes": bus.rcvbuf_bytes})
        p = report["pacing_error"]
        human = (f"sim {scn.name} on {cfg.describe()}: {report['frames_sent']}/{report['frames_expected']} ENVELOPE frames "
                 f"at {report['sample_rate_hz']:g} Hz, {report['truth_sent']} TRUTH; pacing error p50 {fmt_s(p['p50_s'])}, "
                 f"p99 {fmt_s(p['p99_s'])}, max {fmt_s(p['max_s'])}; cpu {100 * report['cpu_fraction']:.1f}% of a core")
        emit_report(args, report, human)
    return 0
