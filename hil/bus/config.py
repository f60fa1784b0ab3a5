"""Which bus: a :class:`~hil.bus.interface.BusConfig`, resolved the way python-can's own tools
resolve it.

In this order: what the caller gives (the command line's ``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``), then the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` environment
variables, then python-can's config file (``~/can.conf`` and friends), then the default, SocketCAN
``vcan0``. The command-line flags themselves are :func:`hil.cli.common.add_bus_arguments`.
"""

from __future__ import annotations

from hil.bus import pycan
from hil.bus.interface import BusConfig
from hil.errors import UsageError

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNELS = {"socketcan": "vcan0", "virtual": "hil", "udp_multicast": "239.74.163.2"}


def resolve(interface: str | None = None, channel: str | None = None, bitrate: int | None = None, fd: bool = False,
            data_bitrate: int | None = None, internal_channel: str | None = None, reconnect: bool = False) -> BusConfig:
    """The bus from what the caller gives, the environment, python-can's config file, the default.
    Raises :class:`UsageError` naming ``interface`` when python-can has no such interface."""
    given = {k: v for k, v in (("interface", interface), ("channel", channel)) if v}
    source = "arguments" if "interface" in given else "default"
    layered = pycan.layered_config()
    if "interface" not in given:
        if layered.get("interface") or layered.get("bustype"):
            given["interface"] = layered.get("interface") or layered.get("bustype")
            source = "environment/config file"
        else:
            given["interface"] = DEFAULT_INTERFACE
    if "channel" not in given and layered.get("channel"):  # python-can: each key from the first source that has it
        given["channel"] = layered["channel"]
    name = str(given["interface"])
    if name not in pycan.VALID_INTERFACES:
        raise UsageError(f"interface: expected one of {', '.join(sorted(pycan.VALID_INTERFACES))}, but got {name!r}")
    chan = str(given.get("channel") or DEFAULT_CHANNELS.get(name, "0"))
    return BusConfig(name, chan, bitrate or _int_or_none(layered.get("bitrate")), bool(fd), data_bitrate, source,
                     internal_channel, bool(reconnect))


def _int_or_none(v):
    try:
        return int(v) if v is not None else None
    except (TypeError, ValueError):
        return None
