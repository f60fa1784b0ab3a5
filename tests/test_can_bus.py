"""Bus selection (arguments > environment > python-can config file > socketcan vcan0) and the
frame wrapper on python-can's virtual bus."""

import argparse

import pytest

from hil.bus import config, pair, sockets
from hil.cli.common import add_bus_arguments, config_from_args
from hil.errors import UsageError


def _args(argv):
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return p.parse_args(argv)


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # python-can's ~/can.conf
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_default_is_socketcan_vcan0(clean_env):
    cfg = config_from_args(_args([]))
    assert (cfg.interface, cfg.channel, cfg.fd, cfg.source) == ("socketcan", "vcan0", False, "default")


def test_environment_then_arguments(clean_env, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    cfg = config_from_args(_args([]))
    assert (cfg.interface, cfg.channel, cfg.source) == ("virtual", "from-env", "environment/config file")
    cfg = config_from_args(_args(["-i", "udp_multicast", "-c", "239.1.2.3", "--fd"]))
    assert (cfg.interface, cfg.channel, cfg.fd, cfg.source) == ("udp_multicast", "239.1.2.3", True, "arguments")


def test_python_can_config_file(clean_env):
    (clean_env / "can.conf").write_text("[default]\ninterface = virtual\nchannel = from-file\nbitrate = 500000\n")
    cfg = config_from_args(_args([]))
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("virtual", "from-file", 500000)


def test_unknown_interface_is_a_usage_error(clean_env):
    with pytest.raises(UsageError, match="--interface: expected one of"):
        config_from_args(_args(["-i", "nonesuch"]))


def test_frames_round_trip_on_the_virtual_bus_and_filters_skip_other_ids():
    cfg = config.BusConfig("virtual", "test-can-bus", fd=True)
    with pair.open_bus(cfg) as tx, pair.open_bus(cfg, filters=[0x100]) as rx:
        assert tx.send(0x200, bytes(range(20)), fd=True)
        assert tx.send(0x100, b"\x01\x02", fd=False)
        assert tx.send(0x300, b"\x03", fd=False)
        assert tx.send(0x100, b"\x04", fd=False)
        got = rx.drain(1.0)
        assert [(f.frame_id, f.data) for f in got] == [(0x100, b"\x01\x02"), (0x100, b"\x04")]
        assert all(f.t_ns > 0 and not f.fd for f in got)
        assert rx.recv(0.0) is None


def test_socketcan_unavailable_is_explained():
    ok, why = sockets.socketcan_available("no-such-can-interface")
    assert not ok and why


def test_internal_channel_carries_the_bench_internal_streams():
    from hil.protocol import wire

    cfg = config.BusConfig("virtual", "test-board-bus", fd=True, internal_channel="test-internal-bus")
    est, env = wire.frame_id("ESTIMATE_0"), wire.frame_id("ENVELOPE")
    with pair.open_bus(cfg, internal_ids=wire.bench_internal_ids()) as node, \
            pair.open_bus(config.BusConfig("virtual", "test-board-bus", fd=True)) as board, \
            pair.open_bus(cfg, internal_ids=wire.bench_internal_ids(), receive_internal=True) as logger:
        node.send(est, bytes(20), fd=True)
        node.send(env, bytes(8))
        assert [f.frame_id for f in board.drain(0.5)] == [env]  # the board's bus never sees the FD stream
        got = logger.drain(0.5) + logger.drain(0.1)
        assert sorted(f.frame_id for f in got) == sorted([est, env])


def test_a_pair_reading_the_internal_channel_filters_it_as_the_main_one():
    # the bench's watch bus reads both channels for heartbeats and STATUS; the ESTIMATE stream on
    # the internal one must be dropped there too, not handed up (a fifth of a core at 10 kHz)
    from hil.protocol import wire

    cfg = config.BusConfig("virtual", "test-filter-board", fd=True, internal_channel="test-filter-internal")
    est, env = wire.frame_id("ESTIMATE_0"), wire.frame_id("ENVELOPE")
    hb_demod, hb_sim = wire.frame_id("HEARTBEAT_DEMOD"), wire.frame_id("HEARTBEAT_SIM")
    with pair.open_bus(cfg, internal_ids=wire.bench_internal_ids()) as node, \
            pair.open_bus(cfg, filters=[hb_demod, hb_sim], receive_internal=True) as watch:
        node.send(est, bytes(20), fd=True)
        node.send(hb_demod, bytes(8))  # a PC node's heartbeat: internal
        node.send(env, bytes(8))
        node.send(hb_sim, bytes(8))  # the simulator's: the board's bus
        got = watch.drain(0.5) + watch.drain(0.1)
        assert sorted(f.frame_id for f in got) == sorted([hb_demod, hb_sim])
