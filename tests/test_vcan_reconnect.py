"""SocketCAN: vcan0 taken down and brought up again under a node's feet. Without --reconnect a
receive on a downed interface raises; with it (ReconnectingBus) the receive returns nothing, the
bus is reopened with backoff, and frames flow again once the link is up. Runs inside the VM
(``/work/shared/vm/vcan-vm.sh -- .venv/bin/python -m pytest -m vcan tests/test_vcan_reconnect.py``)."""

import subprocess
import time

import pytest

from hil.bus import config, pair, sockets

pytestmark = pytest.mark.vcan


def _link(state):
    subprocess.run(["ip", "link", "set", "vcan0", state], check=True)


def test_the_bus_survives_vcan0_going_down_and_up():
    ok, why = sockets.socketcan_available("vcan0")
    if not ok:
        pytest.skip(why)
    cfg = config.BusConfig("socketcan", "vcan0", reconnect=True)
    with pair.open_bus(cfg) as rx, pair.open_bus(config.BusConfig("socketcan", "vcan0")) as tx:
        assert tx.send(0x100, bytes(8)) and rx.drain(2.0, 4)
        try:
            _link("down")
            t0 = time.monotonic()
            calls = 0
            while rx.outages == 0 and time.monotonic() - t0 < 5.0:
                rx.drain(0.05, 4)
                calls += 1
            print("down:", rx.status(), "after", calls, "calls in", round(time.monotonic() - t0, 3), "s")
            assert rx.outages == 1  # the failed receive was noticed (ENETDOWN), not raised, not ignored
        finally:
            _link("up")
        t1 = time.monotonic()
        got = []
        while not got and time.monotonic() - t1 < 20.0:
            tx.send(0x100, bytes(8))
            got = rx.drain(0.1, 4)
        print("up:", rx.status())
        assert got and rx.up and rx.reconnects >= 1, rx.status()
