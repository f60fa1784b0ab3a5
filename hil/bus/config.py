"""Which bus: :class:`BusConfig`, resolved the way python-can's own tools resolve it.

In this order: what the caller gives (the command line's ``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``), then the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` environment
variables, then python-can's config file (``~/can.conf`` and friends), then the default, SocketCAN
``vcan0``. The command-line flags themselves are :func:`hil.cli.common.add_bus_arguments`.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.bus import pycan
from hil.errors import UsageError

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNELS = {"socketcan": "vcan0", "virtual": "hil", "udp_multicast": "239.74.163.2"}


@dataclass(frozen=True)
class BusConfig:
    interface: str
    channel: str
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    source: str = "default"  # where the interface came from: arguments, environment/config file, default
    internal_channel: str | None = None  # bus for the bench-internal CAN FD streams; None: this bus
    reconnect: bool = False  # survive the interface going down: reopen with backoff (ReconnectingBus)

    def internal(self) -> BusConfig | None:
        """The config of the bench-internal bus (same interface, other channel), or None."""
        if not self.internal_channel or self.internal_channel == self.channel:
            return None
        return BusConfig(self.interface, self.internal_channel, self.bitrate, self.fd, self.data_bitrate, self.source)

    def describe(self) -> str:
        s = f"{self.interface}:{self.channel}" + (f"+{self.internal_channel}" if self.internal() else "")
        if self.bitrate:
            s += f" @ {self.bitrate / 1e6:g} Mbit/s"
        return s + (" (CAN FD)" if self.fd else "")

    def as_dict(self) -> dict:
        d = {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate, "fd": self.fd,
             "data_bitrate": self.data_bitrate, "source": self.source, "internal_channel": self.internal_channel}
        if self.reconnect:
            d["reconnect"] = True
        return d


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
