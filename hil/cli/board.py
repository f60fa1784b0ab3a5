"""``hil board [SCENARIO] -i INTERFACE -c CHANNEL``: the stand-in board on a bus.

The board firmware (firmware_stub/, compiled for this machine) with a simulated resolver: it waits
READY, obeys CONTROL, sends its heartbeat and status, and streams ENVELOPE while running. With
``--demodulator NAME --estimate-slot K --fd`` it also runs that loop on board in float32 and
publishes ESTIMATE_K (on ``--internal-channel`` when given, so the board's classic bus carries no
CAN FD frame). ``--fault-*`` options make it a deliberately broken board (for the
conformance suite). Runs until Ctrl-C / SIGTERM or ``--duration``.

The board is a node run by :func:`hil.live.runner.run_node` against the monotonic clock: stepped
when a CONTROL frame arrives, and every 0.5 ms otherwise (hil.board.standin.WAKE_PERIOD_NS).
"""

from __future__ import annotations

import json

from hil import scenario
from hil.board.standin import BoardFaults, StandInBoard
from hil.bus import pair
from hil.cli.common import POSITIVE_SECONDS, add_bus_arguments, add_set_argument, config_from_args, flag_errors
from hil.errors import UsageError
from hil.live.runner import run_node, stop_on_signals
from hil.protocol import wire

#: StandInBoard's parameters -> the flags that set them, for error messages
BOARD_FLAGS = {"demodulator": "--demodulator", "estimate_slot": "--estimate-slot"}


def add_subparser(sub) -> None:
    p = sub.add_parser("board", help="stand-in board: the board firmware (C, host build) on a bus")
    p.add_argument("scenario", nargs="?", default="real-motor",
                   help=f"resolver and trajectory to sample (default real-motor, the paper's real-motor run; {', '.join(scenario.shipped())})")
    add_set_argument(p)
    add_bus_arguments(p)
    p.add_argument("--demodulator", metavar="NAME", help="run this type2/type3 loop of the scenario on board (float32)")
    p.add_argument("--estimate-slot", type=int, metavar="K", help="publish the on-board estimates as ESTIMATE_K (CAN FD: needs --fd)")
    p.add_argument("--autostart", action="store_true", help="start a run at once instead of waiting for START")
    p.add_argument("--duration", type=POSITIVE_SECONDS, metavar="S", help="exit after S seconds (default: run until Ctrl-C)")
    f = p.add_argument_group("deliberate faults (a broken board, for testing the conformance suite)")
    f.add_argument("--fault-rate-factor", type=float, default=1.0, metavar="F", help="sample timer at F x the configured rate")
    f.add_argument("--fault-skip-every", type=int, default=0, metavar="N", help="drop every Nth ENVELOPE frame (counter gaps)")
    f.add_argument("--fault-envelope-dlc", type=int, metavar="N", help="send ENVELOPE with DLC N instead of 8")
    f.add_argument("--fault-ignore-stop", action="store_true", help="ignore STOP")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    scn = scenario.load(args.scenario, args.overrides)
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: expected a time > 0 s, but got {args.duration!r}")
    if args.estimate_slot is not None and not args.fd:
        raise UsageError(f"--estimate-slot: expected --fd as well (ESTIMATE_{args.estimate_slot} is a CAN FD frame), but got a classic bus")
    if args.estimate_slot is not None and args.demodulator is None:
        raise UsageError(f"--estimate-slot: expected --demodulator as well, but got {args.estimate_slot!r}")
    faults = BoardFaults(args.fault_rate_factor, args.fault_skip_every, args.fault_envelope_dlc, args.fault_ignore_stop)
    config = config_from_args(args)
    with flag_errors(BOARD_FLAGS):
        board = StandInBoard(scn, args.demodulator, args.estimate_slot, faults)
    # like the eCAN's acceptance filter: only CONTROL reaches the board; the on-board estimates
    # (CAN FD, bench-internal) go to --internal-channel when one is given, as the simulator's TRUTH does
    # a signal from here until the summary is out stops the loop and nothing else: raised as an
    # exception, it could land inside a ctypes call into the firmware and lose the summary
    with stop_on_signals() as stop:
        with board, pair.open_bus(config, filters=[wire.frame_id(wire.CONTROL)], internal_ids=wire.bench_internal_ids()) as bus:
            if not args.json:
                print(f"board on {config.describe()}: scenario {scn.name}"
                      + (f", on-board {args.demodulator} -> ESTIMATE_{args.estimate_slot}" if args.demodulator else "")
                      + (f", FAULTS {faults}" if faults.any else "") + ("; autostart" if args.autostart else "; waiting for START"),
                      flush=True)
            if args.autostart:
                board.autostart()
            report = run_node(board, bus, stop_after_s=args.duration, stop=stop)
        # the board's figures as the runner filled them in (the bus's send_errors); not its cpu and wall times
        summary = {k: report[k] for k in board.summary()} | {"bus": config.as_dict()}
        if args.json:
            print(json.dumps(summary, indent=2), flush=True)
        else:
            print(f"board: {summary['envelopes_out']} ENVELOPE frames in {summary['runs']} runs, {summary['estimates_out']} estimates, "
                  f"{summary['frames_in']} frames received, {summary['send_errors']} send errors", flush=True)
    return 0
