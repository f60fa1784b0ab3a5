"""Private network namespaces for udp_multicast: multicast must never leave on a real interface.

``only_loopback()`` tells whether this process sees no network interface but ``lo`` (it is inside
``unshare -n``); ``netns_command(cmd)`` wraps a command so it runs in a fresh namespace with ``lo``
up, multicast on and 224.0.0.0/4 routed to it. Needs root (``unshare -n``).
"""

from __future__ import annotations

import os
import shlex
import shutil
import socket

from hil.errors import UsageError

SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"


def interfaces() -> list[str]:
    """Network interfaces of this process's namespace (not /sys, which shows the mounter's)."""
    try:
        return sorted(name for _, name in socket.if_nameindex())
    except OSError:
        return []


def only_loopback() -> bool:
    return interfaces() == ["lo"]


def check_udp_multicast_allowed() -> None:
    """Refuse udp_multicast outside a private namespace (it would multicast on real interfaces)."""
    if not only_loopback():
        raise UsageError(f"udp_multicast: expected a private network namespace with only lo (run inside `unshare -n` or use --netns), "
                         f"but got interfaces {', '.join(interfaces())}")


def netns_available() -> tuple[bool, str]:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False, "needs unshare (util-linux) and ip (iproute2)"
    if os.geteuid() != 0:
        return False, f"needs root, but uid is {os.geteuid()}"
    return True, ""


def netns_command(cmd: list[str]) -> list[str]:
    """``cmd`` run inside a new network namespace whose lo carries multicast."""
    ok, why = netns_available()
    if not ok:
        raise UsageError(f"netns: expected root with unshare and ip, but got: {why}")
    return ["unshare", "-n", "sh", "-c", f"{SETUP} && exec {shlex.join(cmd)}"]
