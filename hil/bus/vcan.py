"""Create and remove SocketCAN vcan interfaces with iproute2 (needs root and the vcan kernel module)."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess

from hil.errors import HilError

log = logging.getLogger(__name__)
CANFD_MTU = 72  # CAN FD frames need mtu 72 (classic CAN: 16)


class VcanError(HilError):
    exit_code = 1


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True)


def _need_ip() -> str:
    ip = shutil.which("ip")
    if ip is None:
        raise VcanError("ip: expected iproute2's `ip` on PATH, but got none (apt-get install iproute2)")
    return ip


def module_available() -> tuple[bool, str]:
    """(True, "") when the vcan module is loaded or loadable, else (False, why)."""
    if os.path.isdir("/sys/module/vcan"):
        return True, ""
    modprobe = shutil.which("modprobe")
    if modprobe is None:
        return False, "no modprobe to load the vcan module"
    r = _run([modprobe, "vcan"])
    if r.returncode == 0:
        return True, ""
    return False, (r.stderr.strip().splitlines() or ["modprobe vcan failed"])[-1]


def up(name: str = "vcan0", mtu: int = CANFD_MTU) -> str:
    """Create (if missing) and bring up vcan interface ``name`` with ``mtu``; returns what was done."""
    ip = _need_ip()
    if os.geteuid() != 0:
        raise VcanError(f"vcan up {name}: expected to run as root, but got uid {os.geteuid()} (try sudo)")
    existed = os.path.isdir(f"/sys/class/net/{name}")
    if not existed:
        ok, why = module_available()
        if not ok:
            raise VcanError(f"vcan up {name}: this kernel has no vcan module ({why}); SocketCAN is unavailable here: "
                            "use -i virtual, -i udp_multicast inside a network namespace, or ../shared/vm/vcan-vm.sh")
        r = _run([ip, "link", "add", "dev", name, "type", "vcan"])
        if r.returncode != 0:
            raise VcanError(f"vcan up {name}: `ip link add` failed: {r.stderr.strip()}")
    for cmd in ([ip, "link", "set", name, "mtu", str(mtu)], [ip, "link", "set", "up", name]):
        r = _run(cmd)
        if r.returncode != 0:
            raise VcanError(f"vcan up {name}: `{' '.join(cmd[1:])}` failed: {r.stderr.strip()}")
    return f"{name} {'was already there, ' if existed else 'created, '}up, mtu {mtu}"


def down(name: str = "vcan0") -> str:
    ip = _need_ip()
    if not os.path.isdir(f"/sys/class/net/{name}"):
        return f"{name} does not exist; nothing to do"
    if os.geteuid() != 0:
        raise VcanError(f"vcan down {name}: expected to run as root, but got uid {os.geteuid()} (try sudo)")
    r = _run([ip, "link", "delete", name])
    if r.returncode != 0:
        raise VcanError(f"vcan down {name}: `ip link delete` failed: {r.stderr.strip()}")
    return f"{name} removed"
