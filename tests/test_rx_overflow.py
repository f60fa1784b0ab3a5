"""A sender faster than the receiver: the receive buffer overflows, and the count is kept, not
lost. The kernel's per-socket drop count (SO_MEMINFO) reaches the node's report, its STATUS page
RXQ and the RX_OVERFLOW bit of its HEARTBEAT, on udp_multicast (in a private namespace) and on
SocketCAN (vcan0, in the VM)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.bus.netns import netns_available, netns_command

ROOT = str(Path(__file__).resolve().parent.parent)

# The receiving node's socket gets the smallest buffer the kernel allows and nobody reads it while
# 3000 frames arrive; then the node runs briefly and reports. 3000 frames of 8 bytes are far more
# than a 4 KiB buffer holds (a frame costs several hundred bytes of buffer in the kernel), so some
# must be dropped; the loop then reads what was kept.
_SCRIPT = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from hil import scenario
from hil.bus import config, pair, pycan, sockets
from hil.protocol import wire
from hil.live.demodulator import DemodulatorNode
from hil.live.runner import run_node
interface, channel = sys.argv[2], sys.argv[3]
cfg = config.BusConfig(interface, channel)
with pair.open_bus(cfg) as rx, pycan.Bus(cfg, receive=False) as tx:
    sockets.enlarge_receive_buffer(pycan._raw_socket(rx._bus), 4096)
    before = rx.rx_dropped()
    sent = sum(tx.send(0x123, bytes(8)) for _ in range(3000))
    after_flood = rx.rx_dropped()
    node = DemodulatorNode(scenario.load("bench-default"), warm_up=False)
    report = run_node(node, rx, stop_after_s=0.3)
    pages = {}
    hb = None
    for fid, data, _fd in node.final_status(10**9):
        name, v = wire.decode(fid, data)
        if name.startswith("STATUS"):
            pages[int(v["StPage"])] = v
        else:
            hb = v
print(json.dumps({"before": before, "sent": sent, "after_flood": after_flood, "report": report["rx_dropped"],
                  "unknown": report["unknown_frames"], "rxq": pages[wire.STATUS_PAGE_RXQ]["StRxDropped"],
                  "hb_faults": int(hb["HbFaults"]), "closed": rx.rx_dropped()}))
"""


def _check(r: dict) -> None:
    from hil.protocol import wire
    assert r["before"] == 0
    assert r["after_flood"] > 0  # the overflow was counted...
    # ...and nothing is unaccounted for: every frame of the flood was either kept and read (a
    # foreign id: counted as unknown) or counted as dropped
    assert r["unknown"] + r["after_flood"] == r["sent"]
    # the count reached the node's last STATUS and its report and survives the close; the report
    # can be higher than the last STATUS: with udp_multicast the node hears its own last frames,
    # and so small a buffer can drop those too
    assert r["after_flood"] <= r["rxq"] <= r["report"] == r["closed"]
    assert r["hb_faults"] & wire.FAULTS["RX_OVERFLOW"]


@pytest.mark.netns
def test_udp_multicast_receive_overflow_reaches_report_status_and_heartbeat():
    ok, why = netns_available()
    if not ok:
        pytest.skip(why)
    done = subprocess.run(netns_command([sys.executable, "-c", _SCRIPT, ROOT, "udp_multicast", "239.74.163.11"]),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    _check(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.vcan
def test_socketcan_receive_overflow_reaches_report_status_and_heartbeat():
    from hil.bus import sockets
    ok, why = sockets.socketcan_available("vcan0")
    if not ok:
        pytest.skip(why)
    done = subprocess.run([sys.executable, "-c", _SCRIPT, ROOT, "socketcan", "vcan0"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    _check(json.loads(done.stdout.strip().splitlines()[-1]))
