"""Private network namespaces for udp_multicast: multicast must never leave on a real interface.

``only_loopback()`` tells whether this process sees no network interface but ``lo`` (it is inside
``unshare -n``); ``netns_command(cmd)`` wraps a command so it runs in a fresh namespace with ``lo``
up, multicast on and 224.0.0.0/4 routed to it. As root that is ``unshare -n``; an unprivileged
user gets the same from a user namespace too (``unshare -rn``: this uid mapped to root inside,
which may configure the namespace's own ``lo`` and nothing else), where the kernel allows one.
"""

from __future__ import annotations

import functools
import os
import shlex
import shutil
import socket
import subprocess

from hil.errors import UsageError

PROBE_TIMEOUT_S = 10.0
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


@functools.lru_cache(maxsize=1)
def netns_available() -> tuple[bool, str]:
    """(True, "") when this process may make a private network namespace, else (False, why)."""
    missing = [t for t in ("unshare", "ip") if shutil.which(t) is None]
    if missing:
        return False, f"needs unshare (util-linux) and ip (iproute2), but {' and '.join(missing)} not found"
    if os.geteuid() == 0:
        return True, ""
    # an unprivileged user namespace: only trying tells (a sysctl, a seccomp filter, a container
    # runtime or an AppArmor rule may each refuse it)
    try:
        r = subprocess.run(["unshare", "-rn", "sh", "-c", SETUP], capture_output=True, text=True, timeout=PROBE_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as e:
        return False, f"unprivileged user namespaces: expected `unshare -rn` to work, but got {e}"
    if r.returncode != 0:
        why = (r.stderr.strip().splitlines() or [f"exit code {r.returncode}"])[-1]
        return False, f"unprivileged user namespaces refused ({why})"
    return True, ""


def unshare_flags() -> list[str]:
    """The unshare flags for a private network namespace: a user namespace too unless root."""
    return ["-n"] if os.geteuid() == 0 else ["-r", "-n"]


def netns_command(cmd: list[str]) -> list[str]:
    """``cmd`` run inside a new network namespace whose lo carries multicast."""
    ok, why = netns_available()
    if not ok:
        raise UsageError(f"netns: expected to make a private network namespace (root, or unprivileged user namespaces), but {why}")
    return ["unshare", *unshare_flags(), "sh", "-c", f"{SETUP} && exec {shlex.join(cmd)}"]
