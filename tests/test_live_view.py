"""The live view: a real WebSocket client (the ``websockets`` package, Foxglove's WebSocket
protocol) subscribes to what ``hil log --view`` / ``hil bench --view`` serve and
receives the run's own values: each ``/can/NAME`` message is the DBC decode of a frame the run put
on the bus at that time, each ``/hil/error/<demodulator>`` the estimate minus the TRUTH of the
same sample. Also through the Unix-socket relay a bench in a network namespace uses."""

import json
import math
import struct
import threading
import time

import pytest
from websockets.sync.client import connect

from hil import scenario
from hil.bus.interface import Frame
from hil.live import view
from hil.live.demodulator import DemodulatorNode
from hil.live.simulator import SimulatorNode
from hil.protocol import counters, wire

MS = 1_000_000
#: the WebSocket subprotocol of Foxglove's live connection as foxglove-sdk speaks it (the protocol
#: formerly named foxglove.websocket.v1: serverInfo, advertise, subscribe, binary message data)
SUBPROTOCOL = "foxglove.sdk.v1"
T0 = 10 * 1_000_000_000


def _frames_of_a_run(duration_s=0.6):
    """Simulator and demodulator on made-up time: every frame on the bus, in order, with its time."""
    scn = scenario.load("bench-default", [f"scenario.duration_s={duration_s}"])
    sim = SimulatorNode(scn, truth_every=10)
    dem = DemodulatorNode(scn, warm_up=False)
    t, steps = T0, []
    while not sim.finished:
        bus = [Frame(i, d, fd, t) for i, d, fd in sim.update(t, [])]
        sim.after_send(t, t)
        out = dem.update(t, bus)
        dem.after_send(t, t)
        steps.append(bus + [Frame(i, d, fd, t) for i, d, fd in out])
        t += MS
    return scn, steps


def _collect(url, feed, seconds=20.0):
    """Connect, subscribe to every channel advertised, run ``feed`` (in a thread) and gather
    (topic, log_time_ns, message) until it is done and the socket is quiet."""
    got, channels, subs = [], {}, {}
    with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        t = threading.Thread(target=feed, daemon=True)
        started = False
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if not started:
                t.start()
                started = True
            try:
                msg = ws.recv(timeout=0.5)
            except TimeoutError:
                if not t.is_alive():
                    break
                continue
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    new = []
                    for ch in m["channels"]:
                        channels[ch["id"]] = ch
                        sid = len(subs) + 1
                        subs[sid] = ch["id"]
                        new.append({"id": sid, "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif msg[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sid, log_time = struct.unpack_from("<IQ", msg, 1)
                got.append((channels[subs[sid]]["topic"], log_time, json.loads(msg[13:])))
        t.join(5)
    return got, channels


def _check_against_the_run(scn, steps, got, channels):
    by_time = {}
    truth = {}
    for batch in steps:
        for f in batch:
            d = wire.decode(f.frame_id, f.data)
            if d is None:
                continue
            by_time.setdefault((d[0], f.t_ns), []).append(d[1])
            if d[0] == wire.TRUTH:
                k = int(d[1]["TruthCounter"])
                truth[k] = (d[1]["TruthTheta0"], d[1]["TruthOmega0"])
                truth[k + 1] = (d[1]["TruthTheta1"], d[1]["TruthOmega1"])
    topics = {c["topic"] for c in channels.values()}
    assert {"/can/ENVELOPE", "/can/TRUTH", "/can/ESTIMATE_0", "/can/ESTIMATE_1", "/can/ESTIMATE_2"} <= topics
    assert {f"/hil/error/{n}" for n in scn.demodulators} <= topics
    schema = next(c for c in channels.values() if c["topic"] == "/can/ESTIMATE_1")
    assert schema["encoding"] == "json" and json.loads(schema["schema"]) == wire.json_schema("ESTIMATE_1")
    n_can = n_err = 0
    for topic, t_ns, msg in got:
        if topic.startswith("/can/"):
            assert msg in by_time[(topic[5:], t_ns)]  # a frame the run sent at that time, decoded as the DBC says
            n_can += 1
        elif topic.startswith("/hil/error/"):
            slot = list(scn.demodulators).index(topic.rsplit("/", 1)[1])
            est = [e for e in by_time[(wire.estimate_name(slot), t_ns)]
                   if counters.nearest(int(e["EstCounter"]), msg["sample_index"], 16) == msg["sample_index"]]
            assert est, (topic, t_ns)
            th, om = truth[msg["sample_index"]]
            assert msg["position_err_rad"] == pytest.approx(math.remainder(est[0]["EstPosition0"] - th, 2 * math.pi), abs=1e-12)
            assert msg["velocity_err_rad_s"] == pytest.approx(est[0]["EstVelocity0"] - om, abs=1e-12)
            n_err += 1
    # 0.6 s of made-up time at <= 50 messages a second a topic: each topic gets about 30
    assert n_can > 100 and n_err > 20, (n_can, n_err)


def test_a_websocket_client_receives_the_run_s_values():
    scn, steps = _frames_of_a_run()
    lv = view.LiveView("127.0.0.1", 0)
    sink = view.ViewSink(view.ViewMessages(list(scn.demodulators)), lv)

    def feed():
        time.sleep(0.3)  # the client is connected and waiting for channels
        for batch in steps:
            sink.publish(batch)
            time.sleep(0.002)  # channels advertised early are subscribed before most of the run

    try:
        got, channels = _collect(lv.url, feed)
    finally:
        lv.close()
    _check_against_the_run(scn, steps, got, channels)


def test_the_relay_carries_the_view_from_a_namespace(tmp_path):
    """The logger side writes view messages to a Unix socket; the serving side publishes them."""
    scn, steps = _frames_of_a_run()
    lv = view.LiveView("127.0.0.1", 0)
    relay = view.Relay(lv, str(tmp_path))

    def feed():
        time.sleep(0.3)
        sink = view.ViewSink(view.ViewMessages(list(scn.demodulators)), view.RelayClient(relay.path))
        for batch in steps:
            sink.publish(batch)
            time.sleep(0.002)
        sink.close()
        time.sleep(0.5)

    try:
        got, channels = _collect(lv.url, feed)
    finally:
        relay.close()
        lv.close()
    _check_against_the_run(scn, steps, got, channels)


def test_no_truth_no_error_topics():
    scn, steps = _frames_of_a_run()
    vm = view.ViewMessages(list(scn.demodulators))
    topics = {m[0] for batch in steps for m in vm.take([f for f in batch if f.frame_id != wire.frame_id(wire.TRUTH)])}
    assert topics and not any(t.startswith("/hil/error/") for t in topics)


def test_without_the_extra_it_says_which(monkeypatch, capsys):
    import sys

    from hil.cli.main import main

    monkeypatch.setitem(sys.modules, "foxglove", None)
    assert main(["log", "--view", "-i", "virtual"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'hil[view]'" in err
