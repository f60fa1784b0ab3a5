"""MCAP recordings (the only module that imports mcap).

:class:`Recorder` writes one file: raw frames on ``/can/raw`` (schema ``hil.CanFrame``, documented
in protocols/README.md), decoded messages on ``/can/NAME`` with JSON schemas generated from the DBC
(so Foxglove can plot each signal), metadata (tool versions, scenario) and attachments (the DBC,
the scenario file), zstd-compressed chunks. It is a context manager: leaving the ``with`` block by
any exit, KeyboardInterrupt included, writes the summary, so the file is complete. While finishing,
SIGINT/SIGTERM are held off so a second Ctrl-C cannot truncate it.

All times are integer nanoseconds (wall clock, Unix epoch).
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from hil import wire

RAW_TOPIC = "/can/raw"
RAW_SCHEMA_NAME = "hil.CanFrames"
RAW_BATCH_MAX = 256  # frames per /can/raw message at most
FRAME_SCHEMA = {
    "type": "object",
    "description": "One CAN frame as received (see protocols/README.md)",
    "properties": {
        "t_ns": {"type": "integer", "description": "receive time, wall clock, ns since the Unix epoch"},
        "id": {"type": "integer", "description": "arbitration id"},
        "extended": {"type": "boolean", "description": "29-bit id"},
        "fd": {"type": "boolean", "description": "CAN FD frame"},
        "brs": {"type": "boolean", "description": "CAN FD bit-rate switch"},
        "dlc": {"type": "integer", "description": "payload length in bytes"},
        "data": {"type": "string", "description": "payload, lowercase hex"},
    },
    "required": ["t_ns", "id", "extended", "fd", "brs", "dlc", "data"],
}
RAW_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": RAW_SCHEMA_NAME,
    "description": "CAN frames received together, in receive order (see protocols/README.md)",
    "type": "object",
    "properties": {"frames": {"type": "array", "items": FRAME_SCHEMA}},
    "required": ["frames"],
}


def versions() -> dict:
    import mcap

    return {"mcap": getattr(mcap, "__version__", "unknown")}


class Recorder:
    """Write a bus recording. ``write(frame)`` takes a :class:`hil.can_bus.Frame`-like object
    (``frame_id``, ``data``, ``fd``, ``t_ns``, ``extended``, ``brs``)."""

    def __init__(self, path: str | Path, metadata: dict | None = None, attachments: dict | None = None,
                 chunk_size: int = 1 << 20):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.path, "wb")
        # CRCs off: computing them in Python costs ~3 us per message at 20k messages/s; the spec allows 0
        # ("not computed"). The price: a reader cannot detect a corrupted chunk.
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_crcs=False)
        self._writer.start(profile="", library="hil")
        sid = self._writer.register_schema(RAW_SCHEMA_NAME, "jsonschema", json.dumps(RAW_SCHEMA).encode())
        self._raw = self._writer.register_channel(RAW_TOPIC, "json", sid)
        self._channels: dict[str, int] = {}
        self._seq = 0
        self.frames = 0
        self.unknown = 0
        self._closed = False
        now = time.time_ns()
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
        for name, (media_type, data) in (attachments or {}).items():
            self._writer.add_attachment(now, now, name, media_type, data if isinstance(data, bytes) else data.encode())

    def _channel(self, name: str) -> int:
        ch = self._channels.get(name)
        if ch is None:
            sid = self._writer.register_schema(f"hil.dbc.{name}", "jsonschema", json.dumps(wire.json_schema(name)).encode())
            ch = self._channels[name] = self._writer.register_channel(f"/can/{name}", "json", sid)
        return ch

    def write(self, frame) -> None:
        """Record one frame (a raw batch of one)."""
        self.write_batch([frame])

    def write_batch(self, frames) -> None:
        """Record frames received together: one ``/can/raw`` message holding them all (log time =
        the first frame's receive time), then one decoded message per frame."""
        if not frames:
            return
        for i in range(0, len(frames), RAW_BATCH_MAX):
            self._write_raw(frames[i:i + RAW_BATCH_MAX])
        add = self._writer.add_message
        for frame in frames:
            self.frames += 1
            if frame.extended:
                self.unknown += 1
                continue
            try:
                decoded = wire.decode(frame.frame_id, frame.data)
            except Exception:  # a malformed payload is still recorded raw
                decoded = None
            if decoded is None:
                self.unknown += 1
                continue
            name, values = decoded
            self._seq += 1
            add(self._channel(name), frame.t_ns, json.dumps(values).encode(), frame.t_ns, self._seq)

    def _write_raw(self, frames) -> None:
        items = ",".join(
            f'{{"t_ns":{f.t_ns},"id":{f.frame_id},"extended":{"true" if f.extended else "false"},'
            f'"fd":{"true" if f.fd else "false"},"brs":{"true" if f.brs else "false"},'
            f'"dlc":{len(f.data)},"data":"{f.data.hex()}"}}' for f in frames)
        t = frames[0].t_ns
        self._seq += 1
        self._writer.add_message(self._raw, t, f'{{"frames":[{items}]}}'.encode(), t, self._seq)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        held = _hold_signals()
        try:
            self._writer.finish()
            self._stream.close()
        finally:
            _release_signals(held)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _hold_signals():
    if threading.current_thread() is not threading.main_thread():
        return None
    return {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}


def _release_signals(held) -> None:
    for s, h in (held or {}).items():
        signal.signal(s, h)


# --- reading (tests, bench comparison; replay tools build on this) -----------------------------

def read_summary(path: str | Path) -> dict:
    """Counts per topic, metadata and attachment names of a recording."""
    with open(path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        topics = {ch.topic: s.statistics.channel_message_counts.get(cid, 0) for cid, ch in s.channels.items()}
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        att = {a.name: a.data for a in r.iter_attachments()}
        comp = {c.compression for c in s.chunk_indexes}
    return {"topics": topics, "metadata": meta, "attachments": att, "compression": comp,
            "message_count": s.statistics.message_count}


def iter_raw_frames(path: str | Path):
    """(receive time ns, frame dict) of every raw frame, in recording order."""
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=[RAW_TOPIC], log_time_order=False):
            for fr in json.loads(message.data)["frames"]:
                yield fr["t_ns"], fr


def iter_decoded(path: str | Path, topic: str):
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=[topic], log_time_order=False):
            yield message.log_time, json.loads(message.data)
