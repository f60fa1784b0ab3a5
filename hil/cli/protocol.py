"""``hil protocol [--bitrate B] [--data-bitrate B] [--json]``: the messages of protocols/hil.dbc,
their rates in a bench run, worst-case bits with stuffing, and the bus load."""

from __future__ import annotations

import json

from hil.cli.common import ESTIMATE_EVERY, TRUTH_EVERY, number
from hil.errors import UsageError
from hil.protocol import busload, wire

BOARD_BUDGET = 0.70  # the board-facing stream may use at most 70% of the board's bus


def add_subparser(sub) -> None:
    p = sub.add_parser("protocol", help="bus-load table of the wire contract (protocols/hil.dbc)")
    p.add_argument("--bitrate", type=number("a bit rate > 0 and at most 1e9 bit/s", 0.0, 1e9, lo_open=True), default=1e6,
                   help="nominal (arbitration) bit rate, bit/s (default 1e6: the F28335 eCAN maximum)")
    p.add_argument("--data-bitrate", type=number("a bit rate > 0 and at most 1e9 bit/s", 0.0, 1e9, lo_open=True), default=2e6,
                   help="CAN FD data-phase bit rate for the bench-internal streams (default 2e6)")
    p.add_argument("--sample-rate", type=number("a rate > 0 and at most 1e6 Hz", 0.0, 1e6, lo_open=True), default=10e3,
                   help="envelope sample rate, Hz (default 10000)")
    p.add_argument("--demodulators", type=int, default=3, help="number of ESTIMATE streams (default 3)")
    p.add_argument("--truth-every", type=TRUTH_EVERY, default=10, help="TRUTH sent for every Nth envelope frame (default 10)")
    p.add_argument("--estimate-every", type=ESTIMATE_EVERY, default=1, help="ESTIMATE sent for every Nth envelope frame (default 1)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def table(args) -> dict:
    for key in ("bitrate", "data_bitrate", "sample_rate"):
        v = getattr(args, key)
        if not v > 0:
            raise UsageError(f"--{key.replace('_', '-')}: expected a rate > 0, but got {v!r}")
    if not 0 <= args.demodulators <= wire.MAX_ESTIMATE_SLOTS:
        raise UsageError(f"--demodulators: expected 0..{wire.MAX_ESTIMATE_SLOTS}, but got {args.demodulators!r}")
    for key in ("truth_every", "estimate_every"):
        if getattr(args, key) < 1:
            raise UsageError(f"--{key.replace('_', '-')}: expected an integer >= 1, but got {getattr(args, key)!r}")
    rows = busload.stream_loads(args.sample_rate, args.demodulators, args.truth_every, args.estimate_every)
    out = []
    for r in rows:
        out.append({"message": r.name, "id": r.frame_id, "fd": r.fd, "board_facing": r.board_facing,
                    "frames_per_s": r.frames_per_s, "bits_nominal": r.bits_nominal, "bits_data": r.bits_data,
                    "load": r.load(args.bitrate, args.data_bitrate), "why": r.why})
    board = sum(r["load"] for r in out if r["board_facing"])
    internal = sum(r["load"] for r in out if not r["board_facing"])
    # without a second channel the PC nodes' classic frames share the board's bus too
    one_bus = board + sum(r["load"] for r in out if not r["board_facing"] and not r["fd"])
    return {"bitrate": args.bitrate, "data_bitrate": args.data_bitrate, "sample_rate_hz": args.sample_rate,
            "messages": out, "board_facing_load": board, "board_budget": BOARD_BUDGET,
            "board_within_budget": board <= BOARD_BUDGET, "bench_internal_load_on_physical_fd_bus": internal,
            "channels": {"board": {"load": board, "budget": BOARD_BUDGET, "within_budget": board <= BOARD_BUDGET,
                                   "messages": [r["message"] for r in out if r["board_facing"]]},
                         "internal": {"load": internal, "messages": [r["message"] for r in out if not r["board_facing"]]}},
            "board_bus_without_internal_channel": {"load": one_bus, "within_budget": one_bus <= BOARD_BUDGET}}


def run(args) -> int:
    t = table(args)
    if args.json:
        print(json.dumps(t, indent=2))
        return 0
    print(f"bus load at {t['sample_rate_hz']:g} Hz sampling, {t['bitrate'] / 1e6:g} Mbit/s nominal, "
          f"{t['data_bitrate'] / 1e6:g} Mbit/s FD data phase (worst-case bit stuffing)")
    print(f"{'message':<18}{'id':>7}  {'kind':<8}{'stream':<9}{'frames/s':>10}{'bits':>10}{'load':>9}  why")
    for r in t["messages"]:
        bits = f"{r['bits_nominal']}+{r['bits_data']}" if r["fd"] else str(r["bits_nominal"])
        print(f"{r['message']:<18}{r['id']:>#7x}  {'CAN FD' if r['fd'] else 'classic':<8}{'board' if r['board_facing'] else 'bench':<9}"
              f"{r['frames_per_s']:>10.1f}{bits:>10}{100 * r['load']:>8.2f}%  {r['why']}")
    ok = "within" if t["board_within_budget"] else "OVER"
    print(f"board-facing total: {100 * t['board_facing_load']:.2f}% of {t['bitrate'] / 1e6:g} Mbit/s ({ok} the {100 * BOARD_BUDGET:.0f}% budget)")
    one = t["board_bus_without_internal_channel"]
    print(f"board's bus without an internal channel (the PC nodes' HEARTBEAT/STATUS on it too): {100 * one['load']:.2f}% "
          f"({'within' if one['within_budget'] else 'OVER'} the budget: give the nodes --internal-channel)")
    print(f"bench-internal total: {100 * t['bench_internal_load_on_physical_fd_bus']:.2f}% if carried on a physical CAN FD bus at these rates; "
          "the bench runs them on vcan/virtual/udp_multicast (no bit-rate limit); on a physical bus decimate with --estimate-every/--truth-every")
    return 0
