"""MCAP recordings (the only module that imports mcap).

:class:`Recorder` writes one file:

- ``/can/frames``: every frame, as received, in compact binary batches (message encoding
  ``hil.frames.v1``, :mod:`hil.recording.framebatch`, documented in protocols/README.md). This is the
  recording; replay, report, export and tune read it.
- ``/can/NAME`` for each DBC message NAME: the decoded physical values as JSON, with a JSON schema
  generated from the DBC, so Foxglove plots each signal. High-rate streams (ENVELOPE, TRUTH,
  ESTIMATE_k) are decimated to at most ``decoded_max_hz`` messages per second per topic by
  default (``decoded="all"`` keeps every frame, ``"none"`` writes none): decoding and JSON-encoding
  every frame would cost the logger more CPU than the whole demodulator.
- metadata (tool versions, scenario, overrides) and attachments (the DBC, the scenario file),
  written first so a truncated file still explains itself; zstd-compressed chunks, flushed at
  least every ``flush_interval_s`` so a logger killed with SIGKILL loses at most that much.

It is a context manager: leaving the ``with`` block by any exit, KeyboardInterrupt included,
writes the summary, so the file is complete. While finishing, SIGINT/SIGTERM are held off so a
second Ctrl-C cannot truncate it. Reading (:func:`read_recording`) accepts truncated files: it
returns what was complete with a warning, never a traceback.

All times are integer nanoseconds (wall clock, Unix epoch).
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from hil.errors import UsageError
from hil.protocol import wire
from hil.recording import framebatch

log = logging.getLogger(__name__)

FRAMES_TOPIC = "/can/frames"
FRAMES_ENCODING = "hil.frames.v1"
HIGH_RATE = ("ENVELOPE", "TRUTH") + tuple(wire.estimate_name(k) for k in range(wire.MAX_ESTIMATE_SLOTS))
DECODED_MODES = ("decimated", "all", "none")
RECORD_MAX_FRAMES = 8192


def versions() -> dict:
    import mcap

    return {"mcap": getattr(mcap, "__version__", "unknown")}


def free_path(path: Path) -> Path:
    """``path``, or ``NAME-1.mcap``, ``NAME-2.mcap``, ... when it exists: a logger restarted with
    the same output name starts a new file beside the old one instead of truncating it."""
    if not path.exists():
        return path
    k = 1
    while (candidate := path.with_name(f"{path.stem}-{k}{path.suffix}")).exists():
        k += 1
    return candidate


class Recorder:
    """Write a bus recording. ``write(frame)``/``write_batch(frames)`` take
    :class:`hil.interface.Frame`-like objects (``frame_id``, ``data``, ``fd``, ``t_ns``, ``extended``, ``brs``)."""

    def __init__(self, path: str | Path, metadata: dict | None = None, attachments: dict | None = None,
                 chunk_size: int = 1 << 20, decoded: str = "decimated", decoded_max_hz: float = 200.0,
                 flush_interval_s: float = 0.5, record_span_s: float = 0.05):
        if decoded not in DECODED_MODES:
            raise UsageError(f"decoded: expected one of {', '.join(DECODED_MODES)}, but got {decoded!r}")
        self.path = free_path(Path(path))
        if self.path != Path(path):
            log.warning("%s exists (an earlier run's recording is never overwritten): writing %s", path, self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = open(self.path, "xb")
        except OSError as e:  # a parent that is a file, a read-only or special directory (/proc)
            raise UsageError(f"recording: expected a new file to write, but could not create {str(self.path)!r} ({e.strerror})") from None
        # CRCs on: zstd chunks carry no checksum of their own, so without them a damaged file would
        # decode into wrong frames silently. With frames batched per receive, they cost little.
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_crcs=True)
        self._writer.start(profile="", library="hil")
        self._frames_ch = self._writer.register_channel(FRAMES_TOPIC, FRAMES_ENCODING, 0, {"doc": "protocols/README.md"})
        self._channels: dict[str, int] = {}
        self._decoded = decoded
        self._period_ns = int(1e9 / decoded_max_hz) if decoded_max_hz > 0 else 0
        self._last_decoded: dict[str, int] = {}
        self._flush_ns = int(flush_interval_s * 1e9)
        self._span_ns = int(record_span_s * 1e9)
        self._pend_t: list = []
        self._pend_id: list = []
        self._pend_fl: list = []
        self._pend_pl: list = []
        self._last_flush = time.monotonic_ns()
        self._seq = 0
        self.frames = 0
        self.unknown = 0
        self._closed = False
        now = time.time_ns()
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
        for name, (media_type, data) in (attachments or {}).items():
            self._writer.add_attachment(now, now, name, media_type, data if isinstance(data, bytes) else data.encode())
        self._writer.flush()  # metadata and attachments are on disk before the first frame

    def _channel(self, name: str) -> int:
        ch = self._channels.get(name)
        if ch is None:
            sid = self._writer.register_schema(f"hil.dbc.{name}", "jsonschema", json.dumps(wire.json_schema(name)).encode())
            ch = self._channels[name] = self._writer.register_channel(f"/can/{name}", "json", sid)
        return ch

    def write(self, frame) -> None:
        """Record one frame (a batch of one)."""
        self.write_batch([frame])

    def write_batch(self, frames) -> None:
        """Record frames received together (an empty list just lets the flush timer run).

        Frames are gathered into one ``/can/frames`` record per ``record_span_s`` of receive time
        (or ``RECORD_MAX_FRAMES`` frames), log time = its first frame's: an hour then reads back
        as tens of thousands of records, not millions. The decoded Foxglove messages go out at once.
        """
        if frames:
            self._pend_t.extend(f.t_ns for f in frames)
            self._pend_id.extend(f.frame_id for f in frames)
            self._pend_fl.extend((framebatch.FLAG_EXTENDED if f.extended else 0) | (framebatch.FLAG_FD if f.fd else 0)
                                 | (framebatch.FLAG_BRS if getattr(f, "brs", False) else 0) for f in frames)
            self._pend_pl.extend(bytes(f.data) for f in frames)
            self.frames += len(frames)
            if self._pend_t[-1] - self._pend_t[0] >= self._span_ns or len(self._pend_t) >= RECORD_MAX_FRAMES:
                self._emit()
            self._decode(frames)
        now = time.monotonic_ns()
        if now - self._last_flush >= self._flush_ns:
            self._emit()
            self._writer.flush()  # bounds what a SIGKILL can lose
            self._last_flush = now

    def write_record(self, record: bytes, t_first_ns: int, n_frames: int) -> None:
        """Add an already packed :mod:`hil.recording.framebatch` record (importers and benchmarks)."""
        self._emit()
        self._seq += 1
        self._writer.add_message(self._frames_ch, t_first_ns, record, t_first_ns, self._seq)
        self.frames += n_frames

    def _emit(self) -> None:
        if not self._pend_t:
            return
        t0 = self._pend_t[0]
        self._seq += 1
        self._writer.add_message(self._frames_ch, t0, framebatch.pack(self._pend_t, self._pend_id, self._pend_fl, self._pend_pl), t0, self._seq)
        self._pend_t, self._pend_id, self._pend_fl, self._pend_pl = [], [], [], []

    def _decode(self, frames) -> None:
        add = self._writer.add_message
        for frame in frames:
            if frame.extended:
                self.unknown += 1
                continue
            m = wire.lookup(frame.frame_id)
            if m is None:
                self.unknown += 1
                continue
            if self._decoded == "none":
                continue
            name = m.name
            if self._decoded == "decimated" and name in HIGH_RATE:
                last = self._last_decoded.get(name)
                if last is not None and frame.t_ns - last < self._period_ns:
                    continue
                self._last_decoded[name] = frame.t_ns
            decoded = wire.decode(frame.frame_id, frame.data)
            if decoded is None:  # does not decode (bad length): it is in /can/frames all the same
                continue
            self._seq += 1
            add(self._channel(name), frame.t_ns, json.dumps(decoded[1]).encode(), frame.t_ns, self._seq)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        held = _hold_signals()
        try:
            self._emit()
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


# --- reading ---------------------------------------------------------------------------------

@dataclass
class RecordingFile:
    """What :func:`read_recording` found in a file."""

    path: str
    frames: framebatch.Frames
    metadata: dict = field(default_factory=dict)
    attachments: dict = field(default_factory=dict)  # name -> bytes
    topics: dict = field(default_factory=dict)  # topic -> message count
    warnings: list = field(default_factory=list)
    complete: bool = False  # a footer was read: the logger finished the file


def read_recording(path: str | Path, topics_only: bool = False) -> RecordingFile:
    """Every frame of a recording, its metadata and attachments, reading records in order.

    A truncated or partly corrupt file is read up to the last complete record; what follows is
    reported in ``warnings``. A file that is not MCAP at all is a :class:`UsageError`.
    """
    p = Path(path)
    try:
        f = open(p, "rb")
    except OSError as e:
        raise UsageError(f"recording: expected a readable MCAP file, but got {str(p)!r} ({e.strerror})") from None
    out = RecordingFile(str(p), framebatch.Frames.concat([]))
    parts = []
    channels: dict[int, Channel] = {}
    with f:
        head = f.read(8)
        f.seek(0)
        if head != b"\x89MCAP0\r\n":
            raise UsageError(f"recording: expected an MCAP file, but got {str(p)!r} (no MCAP magic)")
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    topic = ch.topic if ch else f"channel {rec.channel_id}"
                    out.topics[topic] = out.topics.get(topic, 0) + 1
                    if topics_only or ch is None:
                        continue
                    if ch.message_encoding == FRAMES_ENCODING:
                        try:
                            parts.append(framebatch.unpack_columns(rec.data))
                        except framebatch.BatchError as e:
                            out.warnings.append(f"{topic} message at {rec.log_time} ns skipped: {e}")
                elif isinstance(rec, Metadata):
                    out.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    out.attachments[rec.name] = bytes(rec.data)
                elif isinstance(rec, Footer):
                    out.complete = True
        except Exception as e:  # noqa: BLE001 - any damage (truncation, bad record, bad chunk) ends the read
            out.warnings.append(f"{p.name}: read stopped at damaged or truncated data ({type(e).__name__}: {e}); what came before is kept")
    out.frames = framebatch.from_columns(parts)
    if not out.complete:
        out.warnings.append(f"{p.name}: no summary (the logger did not finish the file): read as a truncated recording")
    return out


def read_summary(path: str | Path) -> dict:
    """Counts per topic, metadata and attachments of a recording (complete or truncated)."""
    r = read_recording(path, topics_only=True)
    with open(path, "rb") as f:
        comp = set()
        if r.complete:
            try:
                comp = {c.compression for c in make_reader(f).get_summary().chunk_indexes}
            except Exception:  # noqa: BLE001 - a summary we cannot read just leaves this empty
                comp = set()
    frames = read_recording(path).frames
    return {"topics": r.topics, "metadata": r.metadata, "attachments": r.attachments, "compression": comp,
            "message_count": sum(r.topics.values()), "frames": len(frames), "complete": r.complete, "warnings": r.warnings}


def iter_raw_frames(path: str | Path):
    """(receive time ns, frame dict) of every frame, in recording order (for small files and tests)."""
    fr = read_recording(path).frames
    for k in range(len(fr)):
        f = fr.frame(k)
        yield f.t_ns, {"t_ns": f.t_ns, "id": f.frame_id, "extended": f.extended, "fd": f.fd, "brs": f.brs, "dlc": len(f.data),
                       "data": f.data.hex()}


def iter_decoded(path: str | Path, topic: str):
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=[topic], log_time_order=False):
            yield message.log_time, json.loads(message.data)
