"""``hil bench [SCENARIO]``: logger, demodulator and simulator on one bus, one run, then a
Table-2-style comparison of the live run beside the offline result of the same samples.

Without SocketCAN the nodes run as processes on udp_multicast in a private network namespace the
bench makes (root, or an unprivileged user namespace), and only where none can be made in this
process on python-can's virtual bus (each said in one line). ``-i udp_multicast`` is allowed only
inside a private namespace; ``--netns`` makes one and runs the bench inside it; ``-i virtual``
asks for one process."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile

from hil.bus import config as bus_config
from hil.bus import netns, sockets
from hil.cli.common import ESTIMATE_EVERY, TABLE2_COLUMNS, TRUTH_EVERY, add_bus_arguments, add_scenario_argument, config_from_args, number, output_dir
from hil.cli.live_common import (
    DEFAULT_SCENARIO,
    add_view_arguments,
    check_poll_us,
    check_rt_priority,
    fmt_s,
    view_sink,
)
from hil.errors import UsageError
from hil.live import bench
from hil.live.runner import stop_on_signals
from hil.protocol import wire

#: udp_multicast group of the bench-internal streams when --internal-channel is not given
UDP_INTERNAL_GROUP = "239.74.163.3"


def add_subparser(sub) -> None:
    p = sub.add_parser("bench", help="live bench run (sim + demod + log) compared with the offline result")
    add_scenario_argument(p, DEFAULT_SCENARIO)
    add_bus_arguments(p, fd_default=True)
    p.add_argument("--netns", action="store_true", help="run inside a new private network namespace on udp_multicast (root)")
    p.add_argument("--truth-every", type=TRUTH_EVERY, default=10, help="TRUTH for every Nth envelope frame (default 10)")
    p.add_argument("--estimate-every", type=ESTIMATE_EVERY, default=1, help="ESTIMATE for every Nth envelope frame (default 1)")
    p.add_argument("--out-dir", default="recordings", help="where the recording goes (default recordings/)")
    p.add_argument("--no-verify-wire", dest="verify_wire", action="store_false", help="skip checking the recorded ESTIMATE frames")
    p.add_argument("--ready-timeout", type=number("a number of seconds > 0 and at most 3600", 0.0, 3600.0, lo_open=True),
                   default=bench.READY_TIMEOUT_S,
                   help=f"seconds to wait for the nodes' first HEARTBEATs (default {bench.READY_TIMEOUT_S:g})")
    p.add_argument("--nice", type=number("an integer from -20 to 19", -20, 19, integer=True), default=0,
                   help="niceness of the node processes, e.g. -10 to run ahead of other work (root)")
    p.add_argument("--pin", action="store_true", help="pin the demodulator to the last CPU and the other nodes to the rest")
    p.add_argument("--demod-poll-us", type=float, metavar="US",
                   help="the demodulator's tick (hil demod --poll-period-us; default its default; 0: wake on every frame)")
    p.add_argument("--demod-rt-priority", type=int, default=bench.DEMOD_RT_PRIORITY, metavar="N",
                   help=f"SCHED_FIFO priority of the demodulator's loop (hil demod --rt-priority; default {bench.DEMOD_RT_PRIORITY} "
                        "where allowed, else normal priority with a warning; 0: normal)")
    p.add_argument("--sim-rt-priority", type=int, default=bench.SIM_RT_PRIORITY, metavar="N",
                   help=f"SCHED_FIFO priority of the simulator's loop (hil sim --rt-priority; default {bench.SIM_RT_PRIORITY} "
                        "where allowed, else normal priority with a warning; 0: normal)")
    p.add_argument("--restart", action="store_true",
                   help="start the demodulator or logger again when it dies mid-run (at most 3 times each) and report it, "
                        "instead of failing the run")
    p.add_argument("--source", choices=("sim", "board"), default="sim",
                   help="sim: the bench starts its simulator (with TRUTH); board: a board already on the bus (real, or hil board) "
                        "is found by its heartbeat, configured and started by CONTROL; no truth, so the velocity estimates are "
                        "reported (the paper's Table 4)")
    p.add_argument("--commanded-speed", type=number("a speed in rad/s with |speed| <= 1e5", -1e5, 1e5), metavar="RAD_S",
                   help="--source board: the speed the motor was commanded to")
    add_view_arguments(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


_BUS_FLAGS = ("-i", "--interface", "-c", "--channel")


def _udp_argv(argv: list[str]) -> list[str]:
    """``argv`` without --netns and the bus it named, on udp_multicast with its default groups."""
    rest, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--netns":
            continue
        elif a in _BUS_FLAGS:
            skip = True
        elif not a.startswith(tuple(f + "=" for f in _BUS_FLAGS if f.startswith("--"))):
            rest.append(a)
    return rest + ["-i", "udp_multicast", "-c", bus_config.DEFAULT_CHANNELS["udp_multicast"]]


def _reexec_in_netns(argv: list[str]) -> int:
    """The bench again inside a new network namespace, on udp_multicast. A signal to this process
    goes on to the inner bench, which stops its nodes, lets the logger finish the recording and
    removes its temporary files; this one waits for it and exits with its code."""
    rest = [a for a in argv if a != "--netns"]
    if "-i" not in rest and "--interface" not in rest:
        rest += ["-i", "udp_multicast"]
    with stop_on_signals() as stop:
        p = subprocess.Popen(netns.netns_command([sys.executable, "-m", "hil", *rest]))
        forwarded = 0
        while True:
            try:
                return p.wait(0.2)
            except subprocess.TimeoutExpired:
                if stop.count > forwarded:  # unshare and sh exec into the inner bench: same pid
                    p.send_signal(signal.SIGTERM)
                    forwarded = stop.count


#: choose_bus's answer when the bench should run again in a private network namespace
IN_NETNS = "netns"


def choose_bus(args):
    """(bus config, None for the in-process virtual bus, or IN_NETNS; one-line note).

    Without SocketCAN the three nodes still run as separate processes where they can: on
    udp_multicast in a private network namespace (root, or an unprivileged user namespace), so
    the run has what a real bus has (processes that compete for the CPU, a kernel between them).
    Only where no namespace can be made do they share one process on the virtual bus."""
    cfg = config_from_args(args)
    if cfg.interface == "virtual":
        return None, ""
    if cfg.interface == "udp_multicast":
        netns.check_udp_multicast_allowed()
        if not cfg.internal_channel:  # TRUTH/ESTIMATE on a second group, like a second bus
            cfg = dataclasses.replace(cfg, internal_channel=UDP_INTERNAL_GROUP)
        return cfg, ""
    if cfg.interface == "socketcan":
        ok, why = sockets.socketcan_available(cfg.channel)
        if not ok:
            if args.source == "board":
                raise UsageError(f"--source board: expected the board's bus {cfg.describe()}, but {why}")
            ns_ok, ns_why = (False, "already in one") if netns.only_loopback() else netns.netns_available()
            if ns_ok:
                how = " ".join(["unshare", *netns.unshare_flags()])
                return IN_NETNS, (f"SocketCAN unavailable ({why}): running the three nodes as processes on udp_multicast in a "
                                  f"private network namespace ({how}; no traffic leaves it)")
            return None, (f"SocketCAN unavailable ({why}) and no private network namespace ({ns_why}): running the nodes in "
                          "one process on python-can's virtual bus")
    return cfg, ""


def _without_view_flags(argv: list[str]) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in ("--view-host", "--view-port"):
            skip = True
        elif a != "--view" and not a.startswith(("--view-host=", "--view-port=")):
            out.append(a)
    return out


def _reexec(argv: list[str], args) -> int:
    """The bench again in a private network namespace; with --view the view is served from here
    (outside, where a browser reaches it) and the logger inside sends it over a Unix socket."""
    if not args.view:
        return _reexec_in_netns(argv)
    from hil.live import view

    lv = view.LiveView(args.view_host, args.view_port)
    print(f"live view: {lv.url} (Foxglove: open connection, Foxglove WebSocket)", file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory(prefix="hil-view-") as d:
        os.chmod(d, 0o755)  # the logger in a user namespace connects as this same user
        relay = view.Relay(lv, d)
        try:
            return _reexec_in_netns(_without_view_flags(argv) + ["--view-relay", relay.path])
        finally:
            relay.close()
            lv.close()


def run(args) -> int:
    if args.view:
        from hil.live import view

        view.require()  # the extra is missing: say so before anything runs
    # the flags are checked here, before a namespace is entered: a bad one is refused with nothing
    # started (the bench in the namespace checks them again, as any bench does)
    check_rt_priority(args.demod_rt_priority, "--demod-rt-priority")
    check_rt_priority(args.sim_rt_priority, "--sim-rt-priority")
    if args.demod_poll_us is not None:
        check_poll_us(args.demod_poll_us, "--demod-poll-us")
    out_dir = output_dir("--out-dir", args.out_dir)  # before anything runs or is said
    scn, _, _ = bench.load_bench_scenario(args.scenario, args.overrides)  # a bad scenario is refused here, not in a namespace
    if args.netns:
        return _reexec(sys.argv[1:], args)
    cfg, note = choose_bus(args)
    if note:
        print(note, file=sys.stderr, flush=True)
    if cfg == IN_NETNS:
        return _reexec(_udp_argv(sys.argv[1:]), args)
    live_view, relay, relay_dir = None, None, None
    if args.view and cfg is None:  # one process: the logger feeds the view directly
        from hil.live import view

        live_view = view_sink(args, list(scn.demodulators))
    elif args.view:  # processes: the logger sends the view here, and this process serves it
        from hil.live import view

        lv = view.LiveView(args.view_host, args.view_port)
        print(f"live view: {lv.url} (Foxglove: open connection, Foxglove WebSocket)", file=sys.stderr, flush=True)
        relay_dir = tempfile.mkdtemp(prefix="hil-view-")
        relay = view.Relay(lv, relay_dir)
    try:
        return _run(args, cfg, note, out_dir, live_view, relay.path if relay else args.view_relay)
    finally:
        if live_view is not None:
            live_view.close()
        if relay is not None:
            relay.close()
            relay.view.close()
            shutil.rmtree(relay_dir, ignore_errors=True)


def _run(args, cfg, note, out_dir, live_view, view_relay) -> int:
    opts = bench.BenchOptions(scenario=args.scenario, overrides=args.overrides, bus=cfg, out_dir=out_dir,
                              truth_every=args.truth_every, estimate_every=args.estimate_every, verify_wire=args.verify_wire,
                              ready_timeout_s=args.ready_timeout, nice=args.nice, pin=args.pin,
                              demod_poll_us=args.demod_poll_us, demod_rt_priority=args.demod_rt_priority, sim_rt_priority=args.sim_rt_priority,
                              restart=args.restart, source=args.source, commanded_rad_s=args.commanded_speed,
                              view=live_view, view_relay=view_relay)
    out = bench.run(opts)
    out["bus_note"] = note
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        print(render(out))
    if out["failed_checks"]:  # the run happened and is recorded, but it is not what a bench run must show
        print(f"error: bench: {len(out['failed_checks'])} check(s) failed: " + "; ".join(out["failed_checks"]), file=sys.stderr)
        return 1
    return 0


def render(out: dict) -> str:
    f, c = out["frames"], out["comparison"]
    lines = [f"bench {out['scenario']}: {out['duration_s']:g} s at {out['sample_rate_hz']:g} Hz, {out['mode']} on "
             f"{out['bus']['interface']}:{out['bus']['channel']}"]
    if out["note"]:
        lines.append(f"note: {out['note']}")
    lines.append(f"frames: {f['sent']}/{f['expected']} ENVELOPE sent, {f['received']} received, {f['lost']} lost, "
                 f"{f['duplicated']} duplicated, {f['out_of_order']} out of order, {f['corrupt']} corrupt, {f['unconfirmed']} unconfirmed, "
                 f"{f['reordered']} reordered; {f['estimates_sent']} ESTIMATE sent; "
                 f"{f['recorded']} frames recorded")
    lat, pac = out["latency"], out["pacing_error"]
    lines.append(f"latency (ENVELOPE arrival -> ESTIMATE sent): p50 {fmt_s(lat['p50_s'])}, p99 {fmt_s(lat['p99_s'])}, "
                 f"p99.9 {fmt_s(lat['p999_s'])}, max {fmt_s(lat['max_s'])}")
    if pac is not None:
        lines.append(f"pacing error (sim): p50 {fmt_s(pac['p50_s'])}, p99 {fmt_s(pac['p99_s'])}, max {fmt_s(pac['max_s'])}")
    if pac is not None and pac["p99_s"] > wire.SAMPLES_PER_ENVELOPE / out["sample_rate_hz"]:
        period_s = wire.SAMPLES_PER_ENVELOPE / out["sample_rate_hz"]
        lines.append(f"note: the simulator did not keep real time: p99 pacing error {fmt_s(pac['p99_s'])}, "
                     f"{pac['p99_s'] / period_s:.1f} frame periods of {fmt_s(period_s)} (it should stay under one): frames left late "
                     f"({'one process runs every node' if out['mode'] == 'in-process' else 'the machine is short of CPU'}); "
                     "the comparison below is unaffected (sample time is counter x period)")
    lines.append("cpu: " + ", ".join(f"{k} {100 * v:.1f}%" for k, v in out["cpu_fraction"].items()) + f" of a core ({out['cpu_basis']})")
    if out.get("source") == "board":
        return "\n".join(lines + [""] + _render_external(out))
    rt = {n: r.get("rt_priority") for n, r in out["reports"].items() if r.get("rt_priority")}
    drops = {n: r["rx_dropped"] for n, r in out["reports"].items() if r.get("rx_dropped") is not None}
    if rt:
        lines.append("real-time: " + ", ".join(f"{n} SCHED_FIFO {p}" for n, p in rt.items()))
    if drops:
        lines.append("receive-buffer overflow (kernel drops): " + ", ".join(f"{n} {d}" for n, d in drops.items()))
    for e in out.get("events", []):
        detail = (f"exit code {e['exit_code']}, new pid {e['new_pid']}" if "exit_code" in e
                  else f"uptime {e['uptime_before_s']:.1f} s -> {e['uptime_after_s']:.1f} s")
        at = "before START" if e.get("at_s") is None else f"at {e['at_s']:.2f} s"
        lines.append(f"event: {e['node']} {e['event']} {at} ({detail})")
    lines.append("")
    head = f"{'demodulator':14}{'run':9}" + "".join(f"{label:>16}" for _, label in TABLE2_COLUMNS) + "  identical"
    lines.append(head)
    for name in out["slots"]:
        for src, key in (("live", "live_metrics"), ("offline", "offline_metrics")):
            m = c[key].get(name)
            ident = ("yes" if c["bit_identical"][name] else "NO") if src == "live" else ""
            cells = "".join(f"{m[k]:16.4g}" for k, _ in TABLE2_COLUMNS) if m is not None else f"  ({c.get('live_metrics_note', 'none')})"
            lines.append(f"{name:14}{src:9}" + cells + f"  {ident}")
    lines.append("")
    lines.append(f"live == offline: metrics {'equal' if c['metrics_equal'] else 'DIFFER'}; estimates bit-identical "
                 f"({c['bit_identical_basis']}): {'all' if all(c['bit_identical'].values()) else 'NOT all'}")
    return "\n".join(lines + _closing_lines(out))


def _render_external(out: dict) -> list[str]:
    """The comparison of a run with an external source: no truth, so Table 4 (live and offline)."""
    c = out["comparison"]
    cmd = c["commanded_rad_s"]
    lines = [f"truth: {c['truth']}; velocity estimates from the scenario's metric window after the first sample received "
             f"(sample {c['first_sample']})"]
    head = f"{'demodulator':14}{'run':9}{'vel AVG (rad/s)':>18}{'vel STD (rad/s)':>18}"
    lines.append(head + (f"{f'AVG - {cmd:g}':>18}" if cmd is not None else "") + "  identical")
    for name in out["slots"]:
        for src in ("live", "offline"):
            v = c["velocity"][name][src]
            ident = ("yes" if c["bit_identical"][name] else "NO") if src == "live" else ""
            lines.append(f"{name:14}{src:9}{v['vel_avg']:18.4g}{v['vel_std']:18.4g}"
                         + (f"{v['vel_avg_minus_commanded']:18.4g}" if cmd is not None else "") + f"  {ident}")
    lines.append("")
    lines.append(f"live == offline: estimates bit-identical ({c['bit_identical_basis']}): "
                 f"{'all' if all(c['bit_identical'].values()) else 'NOT all'}")
    return lines + _closing_lines(out)


def _closing_lines(out: dict) -> list[str]:
    """The recorded ESTIMATE frames against the offline path, and where the recording is."""
    lines = []
    if "wire" in out["comparison"]:
        w = out["comparison"]["wire"]
        lines.append(f"recorded ESTIMATE frames vs offline quantised by the DBC: {sum(w['frames'].values())} frames, "
                     f"{sum(w['mismatches'].values())} mismatches, {w['unmatched']} unmatched"
                     + (f", {w['before_first_sample']} from before the demodulator's first kept sample (restarted)"
                        if w.get("before_first_sample") else ""))
    recs = out.get("recordings") or [out["recording"]]
    lines.append(f"recording{'s' if len(recs) > 1 else ''}: {', '.join(recs)}  (summary {out['summary_file']})")
    return lines
