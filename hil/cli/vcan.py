"""``hil vcan up|down [NAME ...] [--mtu 72] [--json]``: create or remove SocketCAN vcan interfaces (root)."""

from __future__ import annotations

import json

from hil.bus import vcan


def add_subparser(sub) -> None:
    p = sub.add_parser("vcan", help="create (up) or remove (down) SocketCAN vcan interfaces (root; mtu 72 for CAN FD)")
    p.add_argument("action", choices=["up", "down"])
    p.add_argument("names", nargs="*", default=["vcan0"], help="interface names (default vcan0)")
    p.add_argument("--mtu", type=int, default=vcan.CANFD_MTU, help="mtu for up (72: CAN FD, 16: classic only)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    done = [vcan.up(n, args.mtu) if args.action == "up" else vcan.down(n) for n in args.names]
    if args.json:
        print(json.dumps({"action": args.action, "interfaces": args.names, "result": done}))
    else:
        print("\n".join(done))
    return 0
