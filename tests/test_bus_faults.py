"""Bus faults: the interface going down and up (ReconnectingBus: reconnect with exponential
backoff, never a busy loop, on made-up time), and receive-buffer overflow counted from the kernel's
per-socket drop counter (a real UDP socket flooded inside a private network namespace)."""

import subprocess
import sys

import pytest

from hil.bus.interface import Frame
from hil.bus.netns import netns_available, netns_command
from hil.bus.reconnect import ReconnectingBus


class Clock:
    def __init__(self):
        self.t = 0.0
        self.sleeps = []

    def __call__(self):
        return self.t

    def sleep(self, s):
        self.sleeps.append(s)
        self.t += s


class FakeBus:
    """Delivers one frame per recv while ``world.up``; raises OSError (ENETDOWN) when it is down."""

    def __init__(self, world):
        self.world = world
        self.send_errors = 0
        self.closed = False

    def recv(self, timeout_s):
        if not self.world["up"]:
            raise OSError(100, "Network is down")
        return Frame(0x100, bytes(8))

    def send(self, fid, data, fd=False):
        if not self.world["up"]:
            raise OSError(100, "Network is down")
        return True

    def rx_dropped(self):
        return None  # no socket: nothing to count (as python-can's virtual bus)

    def close(self):
        self.closed = True


def _opener(world):
    def open_():
        world["opens"] += 1
        if not world["up"]:
            raise OSError(19, "No such device")
        return FakeBus(world)
    return open_


def test_the_bus_comes_back_with_exponential_backoff_and_no_busy_loop():
    world = {"up": True, "opens": 0}
    clk = Clock()
    bus = ReconnectingBus(_opener(world), backoff_s=0.05, backoff_max_s=1.0, clock=clk, sleep=clk.sleep)
    assert bus.drain(0.1, 4)  # frames flow
    world["up"] = False
    assert bus.drain(0.1, 4) == [] and not bus.up and bus.outages == 1
    assert bus.send(0x100, bytes(8)) is False and bus.dropped_sends == 1
    assert bus.send_many([(0x100, bytes(8), False)] * 3) == 0 and bus.dropped_sends == 4  # a tick's frames, each counted
    calls = 0
    while clk.t < 10.0:  # a receive loop polling every 10 ms for 10 s of outage
        bus.drain(0.01, 4)
        calls += 1
    # every call slept (no busy loop): the loop advanced the clock only by sleeping
    assert len(clk.sleeps) == calls and all(s > 0 for s in clk.sleeps)
    # attempts at 0.05, +0.1, +0.2, +0.4, +0.8, then every 1 s: about 14 in 10 s, not 1000
    assert 10 <= world["opens"] - 1 <= 16 and bus.failed_attempts == world["opens"] - 1
    world["up"] = True
    t_up = clk.t
    frames = []
    while not frames:
        frames = bus.drain(0.01, 4)
    assert bus.up and bus.reconnects == 1 and clk.t - t_up <= 1.0 + 0.011  # back within one max backoff
    assert bus.status()["down_s"] == pytest.approx(clk.t)  # down at t = 0 (no sleep before), back now
    assert bus.send(0x100, bytes(8)) is True
    assert bus.send_many([(0x100, bytes(8), False)] * 3) == 3 and bus.dropped_sends == 4


def test_the_first_open_failing_is_an_error_not_a_retry_loop():
    world = {"up": False, "opens": 0}
    with pytest.raises(OSError):
        ReconnectingBus(_opener(world))
    assert world["opens"] == 1


_FLOOD = r"""
import socket, sys
sys.path.insert(0, sys.argv[1])
from hil.bus.sockets import socket_drops
rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a tiny buffer nobody reads
rx.bind(("127.0.0.1", 0))
tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
assert socket_drops(rx) == 0
for _ in range(2000):
    tx.sendto(bytes(72), rx.getsockname())
print(socket_drops(rx))
"""


@pytest.mark.netns
def test_receive_buffer_overflow_is_counted_not_silent():
    ok, why = netns_available()
    if not ok:
        pytest.skip(why)
    from pathlib import Path
    root = str(Path(__file__).resolve().parent.parent)
    done = subprocess.run(netns_command([sys.executable, "-c", _FLOOD, root]), capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    drops = int(done.stdout.strip())
    assert 0 < drops < 2000  # the kernel kept a few datagrams, dropped the rest, and we read the count


def test_an_interface_that_opens_but_fails_at_once_keeps_backing_off():
    world = {"up": True, "opens": 0}
    clk = Clock()
    bus = ReconnectingBus(_opener(world), backoff_s=0.05, backoff_max_s=1.0, clock=clk, sleep=clk.sleep)
    bus.drain(0.01, 1)
    world["up"] = False

    def opener_ok_but_dead():  # the link is down: open succeeds, every receive fails
        world["opens"] += 1
        return FakeBus(world)

    bus._opener = opener_ok_but_dead
    while clk.t < 10.0:
        bus.drain(0.01, 4)
    # delays 0.05, 0.1, 0.2, ... 1.0 s: ~14 reopen attempts in 10 s, not one every 50 ms (200)
    assert 8 <= world["opens"] <= 16 and bus.outages in (world["opens"], world["opens"] + 1)  # each reopen failed again


def test_reconnect_is_a_bus_option():
    import argparse

    from hil.bus import pair
    from hil.cli.common import add_bus_arguments, config_from_args
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    cfg = config_from_args(p.parse_args(["-i", "virtual", "-c", "hil-test-reconnect", "--reconnect"]))
    assert cfg.reconnect and cfg.as_dict()["reconnect"] is True
    with pair.open_bus(cfg) as bus:
        assert isinstance(bus, ReconnectingBus) and bus.up
        assert bus.send(0x100, bytes(8)) is True
    assert not config_from_args(p.parse_args(["-i", "virtual"])).reconnect


_NODE = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from hil import scenario
from hil.bus import config, pair
from hil.cli.common import add_bus_arguments, config_from_args
from hil.live.demodulator import DemodulatorNode
from hil.live.runner import run_node
cfg = config.BusConfig("udp_multicast", "239.74.163.9", reconnect=True)
scn = scenario.load("bench-default", ["scenario.duration_s=0.2", "metrics.start_s=0.1"])
with pair.open_bus(cfg) as bus:
    r = run_node(DemodulatorNode(scn, warm_up=False), bus, stop_after_s=0.2)
print(json.dumps({"rx_dropped": r.get("rx_dropped"), "bus_outages": r.get("bus_outages")}))
"""


@pytest.mark.netns
def test_a_node_report_carries_receive_drops_and_outages():
    ok, why = netns_available()
    if not ok:
        pytest.skip(why)
    import json
    from pathlib import Path
    root = str(Path(__file__).resolve().parent.parent)
    done = subprocess.run(netns_command([sys.executable, "-c", _NODE, root]), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    r = json.loads(done.stdout.strip().splitlines()[-1])
    assert r["rx_dropped"] == 0  # counted (a number, not None) and nothing overflowed in a quiet run
    assert r["bus_outages"]["up"] and r["bus_outages"]["outages"] == 0
