"""The MCAP recorder: raw + decoded channels with DBC-generated schemas, metadata, attachments,
zstd chunks, and a complete file whether the run ends normally, by KeyboardInterrupt, or by a
SIGTERM to the `hil log` process."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.bus.interface import Frame
from hil.protocol import wire
from hil.recording import mcap_io

ROOT = Path(__file__).resolve().parent.parent


def _frames():
    env = wire.envelope_payload(4, (2048, 100), (4095, 0))
    est = wire.estimate_payload(4, 1, np.array([0.5, -0.5]), np.array([6.28, 6.29]))
    return [Frame(0x100, env, False, 1_000), Frame(0x201, est, True, 2_000), Frame(0x7FF, b"\x01", False, 3_000)]


def test_recording_is_complete_after_keyboard_interrupt(tmp_path):
    path = tmp_path / "r.mcap"
    with pytest.raises(KeyboardInterrupt):
        with mcap_io.Recorder(path, {"hil": {"hil": "test"}}, {"hil.dbc": ("text/plain", wire.dbc_text())}) as rec:
            for f in _frames():
                rec.write(f)
            raise KeyboardInterrupt
    s = mcap_io.read_summary(path)  # reading the summary needs the footer: the file is complete
    # the three frames (3 us apart) are one /can/frames record, written on the way out
    assert s["topics"] == {"/can/frames": 1, "/can/ENVELOPE": 1, "/can/ESTIMATE_1": 1} and s["frames"] == 3 and s["complete"]
    assert s["metadata"]["hil"] == {"hil": "test"}
    assert s["attachments"]["hil.dbc"].decode() == wire.dbc_text()
    assert s["compression"] == {"zstd"}


def test_a_signal_while_the_summary_is_written_is_delivered_after_it(tmp_path, monkeypatch):
    # SIGTERM arriving inside close() neither cuts the file short nor is lost: it reaches the
    # process's own handler once the file is whole (ignoring it would leave a node running)
    path = tmp_path / "r.mcap"
    seen = []
    old = signal.signal(signal.SIGTERM, lambda sig, _f: seen.append((sig, mcap_io.read_summary(path)["complete"])))
    try:
        rec = mcap_io.Recorder(path, {"hil": {"hil": "test"}}, {})
        for f in _frames():
            rec.write(f)
        finish = rec._writer.finish

        def finish_under_a_signal():
            signal.raise_signal(signal.SIGTERM)
            assert seen == []  # held while the summary is written
            finish()
        monkeypatch.setattr(rec._writer, "finish", finish_under_a_signal)
        rec.close()
    finally:
        signal.signal(signal.SIGTERM, old)
    assert seen == [(signal.SIGTERM, True)]  # once, and the file it saw was complete


def test_frames_within_a_record_span_share_one_frames_message(tmp_path):
    path = tmp_path / "r.mcap"
    with mcap_io.Recorder(path, decoded="all") as rec:  # frames 1-3 us apart: one 50 ms record
        rec.write_batch(_frames())
        rec.write_batch(_frames()[:1])
    s = mcap_io.read_summary(path)
    assert s["topics"]["/can/frames"] == 1 and s["topics"]["/can/ENVELOPE"] == 2
    assert [f["t_ns"] for _, f in mcap_io.iter_raw_frames(path)] == [1_000, 2_000, 3_000, 1_000]


def test_decoded_high_rate_topics_are_decimated_but_every_frame_is_kept(tmp_path):
    from hil.bus.interface import Frame

    path = tmp_path / "r.mcap"
    env = _frames()[0]
    with mcap_io.Recorder(path, decoded_max_hz=100.0) as rec:  # at most one decoded ENVELOPE per 10 ms
        for k in range(1000):  # 1000 frames, 1 ms apart
            rec.write(Frame(env.frame_id, env.data, False, 1_000_000 * k))
    s = mcap_io.read_summary(path)
    assert s["frames"] == 1000 and s["topics"]["/can/ENVELOPE"] == 100


def test_raw_and_decoded_messages(tmp_path):
    path = tmp_path / "r.mcap"
    with mcap_io.Recorder(path) as rec:
        for f in _frames():
            rec.write(f)
    raw = [f for _, f in mcap_io.iter_raw_frames(path)]
    assert [(r["id"], r["fd"], r["dlc"], bytes.fromhex(r["data"])) for r in raw] == [(f.frame_id, f.fd, len(f.data), f.data) for f in _frames()]
    assert [r["t_ns"] for r in raw] == [1_000, 2_000, 3_000]
    (_, env), = mcap_io.iter_decoded(path, "/can/ENVELOPE")
    assert env["EnvCounter"] == 2 and env["Sin0"] == 0.0 and env["Cos1"] == -3.0  # frame counter: first sample 4 / 2
    (_, est), = mcap_io.iter_decoded(path, "/can/ESTIMATE_1")
    assert est["EstPosition0"] == pytest.approx(0.5, abs=wire.angle_lsb_rad())


def test_decoded_channel_schema_lists_the_dbc_signals(tmp_path):
    from mcap.reader import (
        make_reader,  # reading the schema records directly, as Foxglove does
    )

    path = tmp_path / "r.mcap"
    with mcap_io.Recorder(path) as rec:
        rec.write(_frames()[0])
    with open(path, "rb") as f:
        schemas = {s.name: json.loads(s.data) for s in make_reader(f).get_summary().schemas.values()}
    assert set(schemas["hil.dbc.ENVELOPE"]["properties"]) == {sig.name for sig in wire.message(wire.ENVELOPE).signals}
    assert {"EnvCounter", "Sin0", "Cos0", "Sin1", "Cos1"} <= set(schemas["hil.dbc.ENVELOPE"]["properties"])
    with open(path, "rb") as f:
        channels = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    assert channels["/can/frames"].message_encoding == "hil.frames.v1" and channels["/can/frames"].schema_id == 0


def test_hil_log_process_leaves_a_complete_file_on_sigterm(tmp_path):
    path = tmp_path / "log.mcap"
    p = subprocess.Popen([sys.executable, "-m", "hil", "log", "-i", "virtual", "-c", "test-log-sigterm", "-o", str(path),
                          "--report", str(tmp_path / "log.json")], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # ~10 of its own heartbeats
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err.decode()
    s = mcap_io.read_summary(path)
    assert s["topics"]["/can/HEARTBEAT_LOGGER"] >= 5  # its own heartbeats, 10 Hz
    report = json.loads((tmp_path / "log.json").read_text())
    assert report["interrupted"] and report["frames_recorded"] == len(list(mcap_io.iter_raw_frames(path)))


def test_a_restarted_logger_never_overwrites_an_earlier_recording(tmp_path):
    path = tmp_path / "run.mcap"
    with mcap_io.Recorder(path) as rec:
        rec.write_batch(_frames())
    before = path.read_bytes()
    with mcap_io.Recorder(path) as again, mcap_io.Recorder(path) as third:
        again.write_batch(_frames()[:1])
        third.write_batch(_frames()[:2])
    assert path.read_bytes() == before
    assert again.path.name == "run-1.mcap" and third.path.name == "run-2.mcap"
    assert mcap_io.read_summary(again.path)["frames"] == 1 and mcap_io.read_summary(third.path)["frames"] == 2
