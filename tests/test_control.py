"""Driving a node with CONTROL (hil.live.control): sequence numbers follow the node's own, each
command waits for its echo in the heartbeat, and a node that does not obey is named, with what it
said instead. On simulated time, against the real simulator node; the command line against the
stand-in board in another process (udp_multicast in a private network namespace)."""

import json
import sys
from pathlib import Path

import pytest
from conftest import run_in_netns

from hil import scenario
from hil.bus.interface import Frame
from hil.live.control import Controller, NoAcknowledgement
from hil.live.simulator import SimulatorNode
from hil.protocol import wire

ROOT = Path(__file__).resolve().parent.parent
CONTROL_ID = wire.frame_id(wire.CONTROL)


class Wire:
    """One bus and one clock: the controller's frames go to the node, the node's heartbeats come
    back; time moves only when the controller waits."""

    def __init__(self, node, drop_commands=()):
        self.node, self.now_ns, self.inbox = node, 10**12, []
        self.drop = set(drop_commands)

    # the bus side
    def send(self, frame_id, data, fd=False):
        if frame_id == CONTROL_ID and wire.decode(frame_id, data)[1]["CtlCommand"] in self.drop:
            return True  # lost on the way
        self.inbox.append(Frame(frame_id, data, fd, self.now_ns))
        return True

    # the clock side
    def monotonic_ns(self):
        return self.now_ns

    def wall_ns(self):
        return self.now_ns

    def sleep(self, seconds):
        self.now_ns += int(seconds * 1e9)

    def wait(self, bus, timeout_s):
        self.now_ns += int(max(timeout_s, 1e-3) * 1e9)
        frames, self.inbox = self.inbox, []
        out = self.node.update(self.now_ns, frames)
        hb = wire.frame_id(wire.heartbeat_name(self.node.node))
        return [Frame(fid, data, fd, self.now_ns) for fid, data, fd in out if fid == hb]


def _sim():
    scn = scenario.load("paper-case1", ["resolver.adc.enabled=true", "scenario.duration_s=1.0"])
    return SimulatorNode(scn, truth_every=0, autostart=False, fd=False, node="SIM", exit_when_done=False)


def test_commands_are_acknowledged_in_order_with_the_node_s_sequence():
    node = _sim()
    node.ctl_seq = 41  # what an earlier session left: the first command must not reuse it
    w = Wire(node)
    ctl = Controller(w, w, "SIM")
    assert ctl.find(1.0).ctl_seq == 41
    hb = ctl.command("CONFIGURE", sample_rate_hz=5000.0, duration_s=0.5)
    assert hb.ctl_seq == 42 and node.rate_hz == 5000.0
    hb = ctl.command("START")
    assert (hb.ctl_seq, hb.state) == (43, "RUNNING")
    hb = ctl.command("STOP")
    assert (hb.ctl_seq, hb.state) == (44, "STOPPED")


def test_a_node_that_never_sees_stop_is_named_with_what_it_said():
    w = Wire(_sim(), drop_commands={wire.COMMANDS["STOP"]})
    ctl = Controller(w, w, "SIM")
    ctl.find(1.0)
    ctl.command("START")
    with pytest.raises(NoAcknowledgement, match=r"SIM: expected HbCtlSeq 2 and state STOPPED within 0.5 s of STOP, "
                                                 r"but got HbCtlSeq 1, state RUNNING"):
        ctl.command("STOP", timeout_s=0.5)


def test_no_heartbeat_no_command():
    class Silent(Wire):
        def wait(self, bus, timeout_s):
            self.now_ns += int(timeout_s * 1e9)
            return []

    w = Silent(_sim())
    with pytest.raises(NoAcknowledgement, match="BOARD: expected its HEARTBEAT on the bus within 0.3 s, but heard no heartbeat"):
        Controller(w, w, "BOARD").find(0.3)


NETNS = """
{py} -m hil board -i udp_multicast -c 239.74.163.11 > {out}/board.txt 2>&1 &
B=$!
trap 'kill -TERM $B 2>/dev/null || true' EXIT
sleep 1.5
{py} -m hil control run --seconds 0.5 --sample-rate 5000 -i udp_multicast -c 239.74.163.11 --json > {out}/run.json
echo $? > {out}/run.rc
{py} -m hil control start --target SIM --find-timeout 0.3 -i udp_multicast -c 239.74.163.11 2> {out}/sim.err
echo $? > {out}/sim.rc
kill -TERM $B; wait $B
"""


@pytest.mark.netns
def test_hil_control_runs_the_stand_in_board_in_another_process(tmp_path):
    run_in_netns(NETNS.format(py=sys.executable, out=tmp_path), ROOT, 120)
    assert (tmp_path / "run.rc").read_text().strip() == "0"
    acks = json.loads((tmp_path / "run.json").read_text())["acknowledged"]
    assert [(a["command"], a["state"]) for a in acks] == [("CONFIGURE", "READY"), ("START", "RUNNING"), ("STOP", "STOPPED")]
    assert [a["seq"] for a in acks] == [1, 2, 3]
    assert (tmp_path / "sim.rc").read_text().strip() == "1"
    assert "SIM: expected its HEARTBEAT" in (tmp_path / "sim.err").read_text()
    # the board ran about half a second at 5 kHz: 2500 frames per second of run
    board = (tmp_path / "board.txt").read_text().strip().splitlines()[-1]
    n = int(board.split()[1])
    assert 0.3 * 2500 < n < 1.5 * 2500, board
