"""``hil control start|stop|configure|reset|run``: drive a sample source on any bus (a real board,
the stand-in ``hil board``, or ``hil sim --wait-start``) with CONTROL frames, each acknowledged by
the node's HEARTBEAT (HbCtlSeq echoed, and the state the command leads to).

    hil control configure --sample-rate 10000 --duration 30 -c can0
    hil control start -c can0            # the board streams ENVELOPE
    hil control stop -c can0
    hil control run --seconds 30 -c can0 # CONFIGURE, START, 30 s, STOP (the paper's real-motor run)

Exit 0 when every command was acknowledged, 1 naming the one that was not.
"""

from __future__ import annotations

import json

from hil.bus import pair
from hil.cli.common import add_bus_arguments, config_from_args, number
from hil.errors import UsageError
from hil.live.control import Controller, RealClock
from hil.live.runner import stop_on_signals
from hil.protocol import wire

COMMANDS = ("start", "stop", "configure", "reset", "run")


def add_subparser(sub) -> None:
    p = sub.add_parser("control", help="drive a board (or any sample source) with acknowledged CONTROL frames")
    p.add_argument("command", choices=COMMANDS, help="run: CONFIGURE, START, wait --seconds, STOP")
    p.add_argument("--target", default="BOARD", choices=["ALL", *wire.NODE_IDS], help="node the commands are for (default BOARD)")
    p.add_argument("--sample-rate", type=number("a number in [0, 1e+06]", 0.0, 1e6), default=0.0, metavar="HZ",
                   help="configure/run: envelope sample rate (0: keep)")
    p.add_argument("--duration", type=number("a number in [0, 6553.5]", 0.0, 6553.5), default=0.0, metavar="S",  # CtlDuration: 16 bits of 0.1 s
                   help="configure: run length the node stops after (0: until STOP)")
    p.add_argument("--seconds", type=number("a number in (0, 86400]", 0.0, 86400.0, lo_open=True), metavar="S",
                   help="run: how long to let it run before STOP")
    p.add_argument("--ack-timeout", type=number("a number in (0, 60]", 0.0, 60.0, lo_open=True), default=2.0, metavar="S",
                   help="how long a node may take to acknowledge (default 2 s)")
    p.add_argument("--find-timeout", type=number("a number in (0, 60]", 0.0, 60.0, lo_open=True), default=3.0, metavar="S",
                   help="how long to listen for the node's heartbeat first")
    add_bus_arguments(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.command == "run" and args.seconds is None:
        raise UsageError("--seconds: expected how long to run (run is CONFIGURE, START, --seconds, STOP), but got none")
    cfg = config_from_args(args)
    steps = {"run": ["CONFIGURE", "START", "STOP"]}.get(args.command, [args.command.upper()])
    done = []
    with stop_on_signals() as stop, pair.open_bus(cfg, filters=[wire.frame_id(wire.heartbeat_name(n)) for n in wire.NODE_IDS]) as bus:
        clock = RealClock()
        ctl = Controller(bus, clock, args.target)
        first = ctl.find(args.find_timeout)
        for step in steps:
            if step == "STOP" and args.command == "run":
                end = clock.monotonic_ns() + int(args.seconds * 1e9)
                while not stop.count and clock.monotonic_ns() < end:  # a signal ends the wait: STOP still goes out
                    ctl.listen(min(0.1, (end - clock.monotonic_ns()) / 1e9))
            fields = {"sample_rate_hz": args.sample_rate, "duration_s": args.duration} if step == "CONFIGURE" else {}
            hb = ctl.command(step, args.ack_timeout, **fields)
            done.append({"command": step, "seq": hb.ctl_seq, "state": hb.state, "faults": hb.faults, "node": hb.node})
    out = {"target": args.target, "bus": cfg.as_dict(), "found": first.node, "acknowledged": done}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for d in done:
            print(f"{d['node']}: {d['command']} acknowledged (seq {d['seq']}, state {d['state']}"
                  + (f", faults 0x{d['faults']:02x}" if d["faults"] else "") + ")")
    return 0
