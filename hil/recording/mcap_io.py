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
second Ctrl-C cannot truncate it. Reading (:func:`read_recording`, :func:`stream_recording`)
accepts truncated and damaged files: it returns what is intact with warnings, never a traceback,
and checks every size the file declares before allocating it (a compression bomb is skipped, a
recording too large for this machine's memory is a one-line error or is streamed).

All times are integer nanoseconds (wall clock, Unix epoch).
"""

from __future__ import annotations

import collections
import io
import json
import logging
import math
import mmap
import os
import re
import signal
import stat
import struct
import threading
import time
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Metadata
from mcap.writer import CompressionType, Writer

from hil.core import kernels
from hil.errors import TooLarge, UsageError
from hil.protocol import wire
from hil.recording import framebatch
from hil.resources import memory_budget_bytes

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
    """Defer SIGINT/SIGTERM while the summary is written: a signal then would leave a file with
    no summary. The signals that arrive are kept and raised again once the file is whole, so a
    stop is delayed, never lost."""
    if threading.current_thread() is not threading.main_thread():
        return None
    pending: list[int] = []
    held = {s: signal.signal(s, lambda sig, _frame: pending.append(sig)) for s in (signal.SIGINT, signal.SIGTERM)}
    return held, pending


def _release_signals(state) -> None:
    if state is None:
        return
    held, pending = state
    for s, h in held.items():
        signal.signal(s, h)
    for s in dict.fromkeys(pending):  # each signal once, in the order they came
        signal.raise_signal(s)


# --- reading ---------------------------------------------------------------------------------
#
# A recording is read in one pass over its records, one chunk at a time, and no size a file
# declares is allocated before it is checked: a record's length against the bytes left in the
# file, a chunk's uncompressed size against what its compression can produce and against the
# ratio real recordings reach, a batch's frame count against its bytes (framebatch), and what a
# whole read would hold against the machine's memory budget. A damaged record is skipped with a
# warning, so whatever is intact is still read.

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: how far each chunk compression can expand by its format: a zstd RLE block (a 3-byte header and
#: one byte) stands for at most 128 KiB, 32768 times its size; an LZ4 sequence at most about 255
#: times (each 0xFF length byte adds 255 bytes); an uncompressed chunk is its own size
FORMAT_MAX_RATIO = {"zstd": 32768, "lz4": 256, "": 1}
#: the most a chunk may expand (uncompressed / compressed bytes). Measured per chunk:
#: recordings/reference/paper-case2.mcap 3.5 at most, a real-motor bench recording 6.9, the
#: benchmark's synthetic 10 kHz recording 1.9, identical 8-byte frames exactly 100 us apart 7.9,
#: constant ENVELOPE frames each decoded to JSON 11.9. 100 is 8 times the most measured; a chunk
#: declaring more is damage or a compression bomb (a 43 KB file of zstd'd zeros declares 1.4 GB,
#: a ratio of 32700) and is skipped with a warning.
MAX_CHUNK_RATIO = 100
#: warnings kept per read; the rest are counted (a file damaged throughout would print thousands)
MAX_WARNINGS = 20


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
    compression: set = field(default_factory=set)  # of the chunks read ("" for uncompressed ones)
    frame_count: int = 0  # frames in the valid /can/frames batches read so far
    warnings_dropped: int = 0  # past MAX_WARNINGS
    channels: dict | None = field(default_factory=dict)  # read_channels: channel name -> framebatch.Frames
    counts: framebatch.Counts | None = None  # read_channels: every frame read, by id
    over_budget: int | None = None  # read_channels(over_budget="drop"): the bytes the channels would have needed

    def warn(self, text: str) -> None:
        if len(self.warnings) < MAX_WARNINGS:
            self.warnings.append(" ".join(text.split()))  # one line, whatever an error's text held
        else:
            self.warnings_dropped += 1


class ReadTally:
    """What reading frames whole holds at its peak, batch by batch: the batches as read (views of
    their bytes) and the :class:`framebatch.Frames` built from them. On the benchmark's 3.69 M-frame
    recording it counts 303 MB where read_recording's peak RSS grows by 296 MB."""

    def __init__(self):
        self.frames = self.payload_bytes = self.batch_bytes = self.width = 0

    def add(self, cols) -> None:
        n, payload = int(cols[0].size), int(cols[4].size)
        self.frames += n
        self.payload_bytes += payload
        self.batch_bytes += framebatch.HEADER + n * framebatch.FIXED_BYTES_PER_FRAME + payload
        if n:
            self.width = max(self.width, int(cols[3].max()))

    @property
    def bytes(self) -> int:
        return self.batch_bytes + framebatch.frames_nbytes(self.frames, self.width) + self.payload_bytes


def _open(path) -> tuple:
    p = Path(path)
    try:
        f = open(p, "rb")
    except OSError as e:
        raise UsageError(f"recording: expected a readable MCAP file, but got {str(p)!r} ({e.strerror})") from None
    try:
        head = f.read(8)
        size = os.fstat(f.fileno()).st_size
    except OSError as e:  # a directory, a FIFO that fails
        f.close()
        raise UsageError(f"recording: expected a readable MCAP file, but got {str(p)!r} ({e.strerror})") from None
    if head != MCAP_MAGIC:
        f.close()
        raise UsageError(f"recording: expected an MCAP file, but got {str(p)!r} (no MCAP magic)")
    return f, size, RecordingFile(str(p), framebatch.Frames.concat([]))


def _checked_metadata(name: str, values: dict, where: str, out: RecordingFile) -> dict:
    """The metadata record ``name`` with its JSON and number fields checked (the ones readers
    parse, protocols/README.md); a damaged one is dropped with a warning: the frames do not need it."""
    if name != "scenario":
        return values
    checks = {"data_json": lambda v: isinstance(json.loads(v), dict),
              "overrides": lambda v: isinstance(o := json.loads(v), list) and all(isinstance(x, str) for x in o),
              "demodulator_slots": lambda v: v == "" or re.fullmatch(r"\d+=[^,=]+(,\d+=[^,=]+)*", v) is not None,
              "sample_rate_hz": lambda v: math.isfinite(float(v)) and float(v) > 0}
    for key, ok in checks.items():
        if key not in values:
            continue
        try:
            good = ok(values[key])
        except (ValueError, RecursionError):  # JSONDecodeError is a ValueError
            good = False
        if not good:
            del values[key]
            out.warn(f"{where}: metadata scenario.{key} is damaged (not its documented form): ignored; the frames are read "
                     "all the same")
    return values


def _attachment(body, where: str, out: RecordingFile) -> None:
    s = _body_stream(body)
    att = Attachment.read(s)
    covered = s.count - 4  # the CRC covers every field before it
    (stored,) = struct.unpack_from("<I", body, covered)
    if stored and zlib.crc32(body[:covered]) != stored:
        out.warn(f"{where}: attachment {att.name!r} fails its CRC (damaged): dropped")
        return
    if att.name.endswith(".toml"):
        try:
            tomllib.loads(bytes(att.data).decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            out.warn(f"{where}: attachment {att.name!r} is not valid TOML ({e}): dropped")
            return
    out.attachments[att.name] = bytes(att.data)


def _decompress(compression: str, data, limit: int) -> bytes:
    """At most ``limit + 1`` bytes of a chunk's data: one more than declared shows the declaration
    false without decompressing the rest (zstandard's one-shot decompress allocates whatever the
    zstd frame header claims, whatever limit it is given)."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        parts, left = [], limit + 1
        with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as r:
            while left > 0 and (piece := r.read(left)):
                parts.append(piece)
                left -= len(piece)
        return parts[0] if len(parts) == 1 else b"".join(parts)
    try:
        import lz4.frame
    except ImportError:
        raise ValueError("lz4 chunks need the lz4 package") from None
    return lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=limit + 1)


def _chunk_header(body) -> tuple[str, int, int, memoryview]:
    """(compression, declared uncompressed size, uncompressed CRC, compressed data) of a chunk
    record's body, the data a view of it."""
    mv = memoryview(body)
    _start, _end, declared, crc, n = struct.unpack_from("<QQQII", mv, 0)
    comp = bytes(mv[32:32 + n]).decode("utf-8")
    (size,) = struct.unpack_from("<Q", mv, 32 + n)
    data = mv[40 + n:40 + n + size]
    if len(data) != size:
        raise ValueError(f"chunk declares {size} bytes of records, but {len(data)} are left")
    return comp, declared, crc, data


def _chunk_bound(comp: str, packed: int, declared: int, where: str, budget: int) -> str | None:
    """Why a chunk is not decompressed (a warning), or None; UsageError when it is over the budget."""
    if comp not in FORMAT_MAX_RATIO:
        return f"{where}: compression {comp!r} is not zstd, lz4 or none: skipped"
    if (declared != packed) if comp == "" else (declared > packed * FORMAT_MAX_RATIO[comp]):
        return (f"{where}: declares {declared} bytes uncompressed from {packed} {comp or 'uncompressed'} bytes, "
                f"which {comp or 'an uncompressed chunk'} cannot hold: damaged, skipped")
    if declared > packed * MAX_CHUNK_RATIO:
        return (f"{where}: declares {declared} bytes uncompressed from {packed} bytes, a ratio of {declared / packed:.0f} where "
                f"recordings reach about 12 (at most {MAX_CHUNK_RATIO} is read): skipped as damaged or a compression bomb")
    if declared > budget:
        raise UsageError(f"recording: expected chunks that fit the memory budget of {budget} bytes (half this machine's "
                         f"memory), but {where} declares {declared} bytes uncompressed")
    return None


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class _Source:
    """The file's bytes from the current position: a regular file is mapped (records are views
    of the page cache: no copy, no allocation per record), anything else read. The map is never
    closed here: views of it (an uncompressed chunk's batches) may outlive the read, and it goes
    when the last one does. A mapped file that another process truncates while it is read ends
    the process with SIGBUS; recordings are only ever appended to."""

    def __init__(self, f, size: int):
        self.f, self.pos, self.view, self.map = f, f.tell(), None, None
        try:
            if size > 0 and stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                self.map = mmap.mmap(f.fileno(), size, access=mmap.ACCESS_READ)
                self.view = memoryview(self.map)
        except (OSError, ValueError, io.UnsupportedOperation):  # a file that cannot be mapped is read
            self.view = self.map = None
        self.done_to = 0  # bytes before this are let go of (see release)

    def release(self, upto: int) -> None:
        """The bytes before ``upto`` are no longer needed: their pages leave this process (they
        stay in the page cache; a view still holding some reads them back in), so an hour's file
        does not count in its resident memory as it is read."""
        if self.map is None or not hasattr(self.map, "madvise"):
            return
        page = mmap.PAGESIZE
        end = (upto // page) * page
        if end > self.done_to:
            try:
                self.map.madvise(mmap.MADV_DONTNEED, self.done_to, end - self.done_to)
            except (OSError, ValueError):
                self.map = None  # a system without it: the pages stay
                return
            self.done_to = end

    def read(self, n: int):
        if self.view is None:
            return self.f.read(n)
        b = self.view[self.pos:self.pos + n]
        self.pos += len(b)
        return b

    def skip(self, n: int) -> None:
        if self.view is None:
            self.f.seek(n, io.SEEK_CUR)
        else:
            self.pos += n


class _Buffers:
    """Decompression buffers handed back once a chunk's frames are written out (its piece), so an
    hour's 2 000 chunks reuse a few buffers instead of faulting in 2 GB of fresh pages."""

    def __init__(self):
        self.free: list = []
        self.lock = threading.Lock()

    def get(self, n: int) -> bytearray:
        with self.lock:
            for i, b in enumerate(self.free):
                if len(b) >= n:
                    return self.free.pop(i)
        return bytearray(n)

    def put(self, b: bytearray) -> None:
        with self.lock:
            if len(self.free) < 2 * READ_WORKERS * READ_AHEAD:
                self.free.append(b)


def _decompress_into(data, declared: int, buffers: _Buffers) -> tuple[memoryview, bytearray]:
    """A zstd chunk's data decompressed into a buffer of ``buffers`` (at most declared + 1 bytes,
    as :func:`_decompress`): (the data, the buffer to hand back)."""
    import zstandard

    buf = buffers.get(declared + 1)
    mv = memoryview(buf)[:declared + 1]
    got = 0
    with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as r:
        while got < len(mv):
            k = r.readinto(mv[got:])
            if not k:
                break
            got += k
    return mv[:got], buf


#: what a message's data is (kernels.message_batches)
_SHORT, _NOT_BATCH, _BATCH, _BAD_BATCH = -1, 0, 1, 2
_MAGIC = np.frombuffer(framebatch.MAGIC, np.uint8)


@dataclass
class _Messages:
    """The message records of a chunk (or one outside chunks), taken apart in one compiled pass:
    per message its position among the records, channel id, log time, where its data starts in
    the chunk's bytes and how long it is, what it is (_NOT_BATCH, _BATCH, _BAD_BATCH) and its
    frames (a valid batch's)."""

    at: np.ndarray
    cid: np.ndarray
    log_time: np.ndarray
    data: np.ndarray
    size: np.ndarray
    kind: np.ndarray
    frames: np.ndarray

    def before(self, cut: int) -> _Messages:
        """The messages among the first ``cut`` records."""
        k = int(np.searchsorted(self.at, cut))
        return _Messages(*(getattr(self, f)[:k] for f in ("at", "cid", "log_time", "data", "size", "kind", "frames")))


def _messages(raw: np.ndarray, at: np.ndarray, start: np.ndarray, length: np.ndarray) -> tuple[_Messages, tuple | None]:
    """The message records whose bodies lie at ``start`` in ``raw`` (``at``: their positions
    among the records), up to the first too short for a message: then also (its position, why
    it is damaged), else None."""
    cid, log_time, data, kind, frames = kernels.message_batches(raw, start, length, _MAGIC, framebatch.VERSION, framebatch.HEADER,
                                                                framebatch.FIXED_BYTES_PER_FRAME, framebatch.MAX_PAYLOAD)
    m = _Messages(at, cid, log_time, data, length - _MESSAGE_HEAD.size, kind, frames)
    short = np.flatnonzero(kind == _SHORT)
    if not short.size:
        return m, None
    k = int(short[0])
    return m.before(int(at[k])), (int(at[k]), f"message record of {int(length[k])} bytes, shorter than its {_MESSAGE_HEAD.size}-byte header")


@dataclass
class _Opened:
    """A chunk decompressed and taken apart (by a worker thread): its bytes, its channel records
    (position among the records, Channel), its messages, and with a selection, the frames of its
    valid batches gathered by channel (``piece``, from the messages ``used``)."""

    warning: str | None = None  # the chunk was skipped, or broke off after some records (damage)
    compression: str | None = None
    raw: memoryview | None = None
    channels: list = field(default_factory=list)
    messages: _Messages | None = None
    piece: framebatch.Piece | None = None
    used: np.ndarray | None = None  # positions in ``messages`` of the batches in ``piece``
    buffer: bytearray | None = None  # to hand back to the _Buffers once the records are used
    owned: object = None  # what the caller's ``own`` made of ``piece`` in the worker thread


def _open_chunk(comp: str, data, declared: int, crc: int, where: str, sel, table, buffers: _Buffers | None = None,
                work=None, own=None) -> _Opened:
    """Decompress one chunk within its declared size, check its CRC, and take its records apart.
    Runs in a worker thread: zstandard, the CRC and the compiled record walks let go of the GIL;
    only the rare channel record is read in Python. ``own(piece)``: run on the gathered piece here
    too (``owned``), for a caller that takes the piece's frames into arrays of its own."""
    out = _Opened()
    try:
        if comp == "zstd" and buffers is not None:
            raw, out.buffer = _decompress_into(data, declared, buffers)
        else:
            raw = _decompress(comp, data, declared)
    except Exception as e:  # noqa: BLE001 - data a decompressor refuses is damage in that chunk
        out.warning = f"{where} is damaged ({type(e).__name__}: {e}): skipped"
        return out
    if len(raw) != declared:
        out.warning = (f"{where}: decompresses to {'more than ' if len(raw) > declared else ''}{len(raw)} bytes, not the "
                       f"{declared} it declares: damaged, skipped")
        return out
    if crc and _crc32(raw) != crc:
        out.warning = f"{where}: fails its CRC (damaged): skipped"
        return out
    out.compression = comp
    out.raw = raw if isinstance(raw, memoryview) else memoryview(raw)
    u8 = np.frombuffer(out.raw, np.uint8)
    op, start, length, stop, why = kernels.record_spans(u8)
    damage = None
    if why == 1:
        damage = f"{u8.size - stop} stray bytes at the end"
    elif why == 2:
        damage = (f"record at offset {stop} declares {int.from_bytes(out.raw[stop + 1:stop + 9], 'little')} bytes, but "
                  f"{u8.size - stop - 9} are left")
    is_msg = np.flatnonzero(op == Opcode.MESSAGE)
    msgs, short = _messages(u8, is_msg, start[is_msg], length[is_msg])
    cut = op.size
    if short is not None:
        cut, damage = short
    for k in np.flatnonzero(op[:cut] == Opcode.CHANNEL):
        try:
            out.channels.append((int(k), Channel.read(_body_stream(bytes(out.raw[start[k]:start[k] + length[k]])))))
        except Exception as e:  # noqa: BLE001 - any damage inside one record skips the rest of the chunk
            cut, damage = int(k), f"{type(e).__name__}: {e}"
            break
    else:
        damage = None if damage is None else f"ValueError: {damage}"
    out.messages = msgs.before(cut)
    if damage is not None:
        out.warning = f"{where} is damaged ({damage}): skipped"
    if sel is not None:
        m = out.messages
        out.used = np.flatnonzero(m.kind == _BATCH)
        if out.used.size:
            out.piece = framebatch.gather(u8, m.data[out.used], m.frames[out.used], sel, table, work)
            if own is not None:
                out.owned = own(out.piece)
    return out


def _open_placed(placing: framebatch.Placing, slot: int, *args) -> _Opened:
    """:func:`_open_chunk`, its piece's rows placed (and written) by ``placing`` in ``slot``,
    which is passed where the chunk has no piece."""
    try:
        return _open_chunk(*args, own=lambda piece: placing.place(slot, piece))
    finally:
        placing.skip(slot)  # nothing where the piece was placed


def _body_stream(body) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _kind(op: int) -> str:
    try:
        return Opcode(op).name.lower()
    except ValueError:
        return f"opcode 0x{op:02x}"


#: worker threads that decompress chunks (zstandard and zlib release the GIL while they run)
READ_WORKERS = max(1, min(4, os.cpu_count() or 1))
#: chunks decompressed ahead of the one being used, per worker
READ_AHEAD = 3


try:  # ISA-L's CRC-32 (the same polynomial and values as zlib's, ~6 times as fast) where installed
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal comes with the mdf extra; zlib is the fallback
    _crc32 = zlib.crc32


class _DataCrc:
    """The data section's CRC, for DataEnd, computed in a thread of its own in record order."""

    def __init__(self, pool):
        self.pool = pool
        self.crc: int | None = _crc32(MCAP_MAGIC)
        self.last = None

    def _update(self, head: bytes, body) -> None:
        if self.crc is not None:
            self.crc = _crc32(body, _crc32(head, self.crc))

    def add(self, head: bytes, body):
        self.last = self.pool.submit(self._update, head, body)
        return self.last

    def lost(self) -> None:
        """A record was passed over unread: the CRC can no longer be checked."""
        self.last = self.pool.submit(setattr, self, "crc", None)

    def value(self) -> int | None:
        if self.last is not None:
            self.last.result()
        return self.crc


def _pipeline(f, size: int, out: RecordingFile, budget: int, sel: framebatch.Selection | None = None, messages: bool = False,
              progress=None, with_batches: bool = False, work=None, own=None, placing: framebatch.Placing | None = None):
    """Read the file's records in order, chunks decompressed ahead by worker threads, filling
    ``out`` (topics, metadata, attachments, warnings, complete, compression, frame_count) as it
    goes, and yield, in file order:

    - without ``sel``: ``("batch", columns)`` for each valid ``/can/frames`` batch;
    - with ``sel``: ``("piece", framebatch.Piece, batches, fraction, owned)``, the selected frames
      of a chunk (or of a message outside chunks), with ``with_batches`` its batches' columns
      (else None), the share of the file read with it, and what ``own(piece)`` made of it in the
      worker thread that read it (None without ``own``, or where the piece was gathered again here);
      with ``placing`` (and no ``own``), where it placed the piece instead (a :class:`framebatch.Placed`),
      stopped where a piece is gathered again here;
    - with ``messages``: ``("message", topic, log_time, data)`` for every other message.

    No chunk over ``budget`` bytes is decompressed, and the chunks in flight together stay
    within a quarter of it."""
    from concurrent.futures import ThreadPoolExecutor

    name = Path(out.path).name
    channels: dict[int, Channel] = {}
    table = None if sel is None else sel.table
    pool = ThreadPoolExecutor(READ_WORKERS, thread_name_prefix="mcap-read")
    crc_pool = ThreadPoolExecutor(1, thread_name_prefix="mcap-crc")
    crc = _DataCrc(crc_pool)
    pending: collections.deque = collections.deque()  # (kind, ...) in file order
    inflight = [0, 0]  # items read ahead, and the bytes they hold (a chunk: compressed and declared)
    state = {"pos": len(MCAP_MAGIC), "in_data": True, "eof": False}
    src = _Source(f, size)
    crc_done: collections.deque = collections.deque()  # (data-section CRC task, file position it covers to)
    used_to = [len(MCAP_MAGIC)]  # the records before this position are used (and their chunks decompressed)

    def let_go() -> None:
        """Release the file's pages that the records used and the CRC thread are done with."""
        upto = None
        while crc_done and crc_done[0][1] <= used_to[0] and crc_done[0][0].done():
            upto = crc_done.popleft()[1]
        if not state["in_data"] and not crc_done:
            upto = used_to[0]
        if upto is not None:
            src.release(upto)
    buffers = _Buffers() if sel is not None else None  # batches of a stream may be kept by the caller: fresh buffers then

    def read_one() -> None:
        """Read the next top-level record into ``pending`` (a chunk goes to a worker)."""
        pos = state["pos"]
        head = src.read(9)
        if len(head) < 9:
            if head:
                out_warn(f"{name}: {len(head)} bytes of a record header at byte {pos}, then the file ends (truncated)")
            state["eof"] = True
            return
        op, length = struct.unpack("<BQ", head)
        left = size - pos - 9
        if length > left:
            out_warn(f"{name}: record at byte {pos} declares {length} bytes but {max(left, 0)} are left: read stopped there "
                     "(truncated or damaged); what came before is kept")
            state["eof"] = True
            return
        where = f"{name}: {_kind(op)} record at byte {pos}"
        if length > budget and op in (Opcode.CHUNK, Opcode.MESSAGE):
            raise UsageError(f"recording: expected records that fit the memory budget of {budget} bytes (half this machine's "
                             f"memory), but {where} has {length} bytes")
        state["pos"] = pos + 9 + length
        if length > budget:  # real bytes, but more than may be held (an attachment, say): passed over unread
            out_warn(f"{where}: {length} bytes, over the memory budget of {budget} bytes (half this machine's memory): skipped")
            src.skip(length)
            crc.lost()
            return
        body = src.read(length)
        if op == Opcode.DATA_END:
            state["in_data"] = False
        elif state["in_data"]:
            crc_done.append((crc.add(head, body), state["pos"]))
        if op == Opcode.CHUNK:
            try:
                comp, declared, ccrc, data = _chunk_header(body)
                skip = _chunk_bound(comp, len(data), declared, where, budget)
            except UsageError:
                raise
            except Exception as e:  # noqa: BLE001 - a damaged chunk header skips that chunk
                pending.append(("warn", f"{where} is damaged ({type(e).__name__}: {e}): skipped", state["pos"]))
                return
            if skip is not None:
                pending.append(("warn", skip, state["pos"]))
                return
            if placing is None:
                fut = pool.submit(_open_chunk, comp, data, declared, ccrc, where, sel, table, buffers, work, own)
            else:
                fut = pool.submit(_open_placed, placing, placing.slot(), comp, data, declared, ccrc, where, sel, table, buffers, work)
            pending.append(("chunk", fut, where, declared + length, state["pos"]))
        else:
            slot = placing.slot() if placing is not None and op == Opcode.MESSAGE and state["in_data"] else None
            pending.append(("record", op, body, where, slot, length, state["pos"]))
        inflight[0] += 1
        inflight[1] += pending[-1][-2]
        if op == Opcode.FOOTER:
            state["eof"] = True

    def out_warn(text: str) -> None:
        """Warnings found while reading ahead wait for the records before them."""
        pending.append(("warn", text, state["pos"]))

    def on_messages(raw: memoryview, chans: list, msgs: _Messages) -> tuple[list, np.ndarray]:
        """Count a chunk's messages by topic and take in its channel records, in record order;
        warn of each frames message that is no valid batch. Returns the ("message", topic, log
        time, data) of the other messages (with ``messages``) and the positions in ``msgs`` of
        the valid batches on frames channels. Per run of messages between channel records, not
        per message: an hour is 70 000 of them."""
        others, batches, lo = [], [], 0
        for at, ch in [*chans, (None, None)]:
            hi = msgs.at.size if at is None else int(np.searchsorted(msgs.at, at))
            if hi > lo:
                cids, first, which, n = np.unique(msgs.cid[lo:hi], return_index=True, return_inverse=True, return_counts=True)
                frames_of, other_of, topic_of = np.zeros(cids.size, bool), np.zeros(cids.size, bool), [""] * cids.size
                for j in np.argsort(first, kind="stable"):  # topics in the order they first appear
                    c = channels.get(int(cids[j]))
                    topic_of[j] = c.topic if c else f"channel {int(cids[j])}"
                    out.topics[topic_of[j]] = out.topics.get(topic_of[j], 0) + int(n[j])
                    frames_of[j] = c is not None and c.message_encoding == FRAMES_ENCODING
                    other_of[j] = c is not None and not frames_of[j]
                on_frames = frames_of[which]
                kind = msgs.kind[lo:hi]
                for i in np.flatnonzero(on_frames & (kind != _BATCH)):
                    d, size = int(msgs.data[lo + i]), int(msgs.size[lo + i])
                    try:
                        framebatch.unpack_columns(raw[d:d + size])
                        err = "not a hil.frames.v1 batch (bad magic)"
                    except framebatch.BatchError as e:
                        err = str(e)
                    out.warn(f"{topic_of[which[i]]} message at {int(msgs.log_time[lo + i])} ns skipped: {err}")
                ok = np.flatnonzero(on_frames & (kind == _BATCH)) + lo
                out.frame_count += int(msgs.frames[ok].sum())
                batches.append(ok)
                if messages:
                    for i in np.flatnonzero(other_of[which]):
                        d, size = int(msgs.data[lo + i]), int(msgs.size[lo + i])
                        others.append(("message", topic_of[which[i]], int(msgs.log_time[lo + i]), raw[d:d + size]))
            if ch is not None:
                channels[ch.id] = ch
            lo = hi
        return others, np.concatenate(batches) if batches else np.zeros(0, np.int64)

    def columns(raw: memoryview, msgs: _Messages, which: np.ndarray) -> list:
        """The :func:`framebatch.unpack_columns` of these valid batches."""
        return [framebatch.unpack_columns(raw[int(msgs.data[i]):int(msgs.data[i]) + int(msgs.size[i])]) for i in which]

    try:
        while True:
            while not state["eof"] and ((inflight[0] < READ_WORKERS * READ_AHEAD and inflight[1] <= budget // 4) or not pending):
                read_one()
            if not pending:
                break
            item = pending.popleft()
            kind, done_at = item[0], item[-1]
            if kind != "warn":
                inflight[0] -= 1
                inflight[1] -= item[-2]
            if kind == "warn":
                out.warn(item[1])
            elif kind == "chunk":
                opened = item[1].result()
                if opened.compression is not None:
                    out.compression.add(opened.compression)
                if opened.messages is not None:
                    others, ok = on_messages(opened.raw, opened.channels, opened.messages)
                    yield from others
                    same = sel is not None and opened.piece is not None and ok.size and np.array_equal(ok, opened.used)
                    if placing is not None and opened.owned is not None and not same:
                        placing.stop()  # rows placed for batches that are not frames: the rows after them are off
                    if sel is None:
                        for cols in columns(opened.raw, opened.messages, ok):
                            yield ("batch", cols)
                    elif ok.size:
                        cols = columns(opened.raw, opened.messages, ok) if with_batches else None
                        if same:
                            yield ("piece", opened.piece, cols, done_at / size, opened.owned)
                        else:  # a batch on a channel that is no frames channel: gathered again without it
                            m = opened.messages
                            yield ("piece", framebatch.gather(np.frombuffer(opened.raw, np.uint8), m.data[ok], m.frames[ok], sel, table, work),
                                   cols, done_at / size, None)
                if opened.warning:
                    out.warn(opened.warning)
                if opened.buffer is not None:
                    buffers.put(opened.buffer)
            else:
                _k, op, body, where, slot, _n, _at = item
                try:
                    if op in (Opcode.CHANNEL, Opcode.MESSAGE):
                        if op == Opcode.CHANNEL:
                            ch = Channel.read(_body_stream(body))
                            channels[ch.id] = ch
                        else:
                            raw = memoryview(body)
                            u8 = np.frombuffer(raw, np.uint8)
                            msgs, short = _messages(u8, np.zeros(1, np.int64), np.zeros(1, np.int64), np.array([len(raw)], np.int64))
                            if short is not None:
                                raise ValueError(short[1])
                            others, ok = on_messages(raw, [], msgs)
                            yield from others
                            if ok.size and sel is None:
                                yield ("batch", columns(raw, msgs, ok)[0])
                            elif ok.size:
                                piece = framebatch.gather(u8, msgs.data[ok], msgs.frames[ok], sel, table, work)
                                yield ("piece", piece, columns(raw, msgs, ok) if with_batches else None, done_at / size,
                                       None if slot is None else placing.place(slot, piece))
                    elif op == Opcode.DATA_END:
                        stored = struct.unpack_from("<I", body)[0] if len(body) >= 4 else 0
                        value = crc.value()
                        if stored and value is not None and stored != value:
                            out.warn(f"{name}: the data section fails its CRC: some record in it is damaged")
                    elif op == Opcode.METADATA:
                        md = Metadata.read(_body_stream(body))
                        out.metadata[md.name] = _checked_metadata(md.name, dict(md.metadata), where, out)
                    elif op == Opcode.ATTACHMENT:
                        _attachment(body, where, out)
                    elif op == Opcode.FOOTER:
                        out.complete = True
                except UsageError:
                    raise
                except Exception as e:  # noqa: BLE001 - any damage inside one record skips that record
                    out.warn(f"{where} is damaged ({type(e).__name__}: {e}): skipped")
                if slot is not None:
                    placing.skip(slot)  # nothing where its piece was placed
            used_to[0] = done_at
            let_go()
            if progress is not None:
                progress(done_at, size)
        if progress is not None:  # the file's closing magic, or what a truncated one left unread
            progress(size, size)
    finally:
        for item in pending:
            if item[0] == "chunk":
                item[1].cancel()
        if placing is not None:  # a chunk read ahead may wait for the turn of one that will not come
            placing.abort()
        pool.shutdown(wait=True, cancel_futures=True)
        crc_pool.shutdown(wait=True, cancel_futures=True)


def _finish(out: RecordingFile) -> None:
    if out.warnings_dropped:
        out.warnings.append(f"and {out.warnings_dropped} more warnings")
        out.warnings_dropped = 0
    if not out.complete:
        out.warnings.append(f"{Path(out.path).name}: no summary (the logger did not finish the file): read as a truncated recording")


def stream_recording(path: str | Path, progress=None):
    """``(file, batches)``: the recording's ``/can/frames`` batches as
    :func:`framebatch.unpack_columns` columns, one at a time, holding a few chunks at a time.
    ``file`` (a :class:`RecordingFile` without frames) fills in as ``batches`` is consumed:
    metadata, attachments, topics, warnings; ``complete`` once it is exhausted. A file that is not
    MCAP is a :class:`UsageError` here, before anything is read. ``progress(done, total)``: bytes
    of the file read, after each chunk."""
    f, size, out = _open(path)
    budget = memory_budget_bytes()

    def batches():
        with f:
            for item in _pipeline(f, size, out, budget, progress=progress):
                yield item[1]
        _finish(out)

    return out, batches()


def stream_channels(path: str | Path, sel: framebatch.Selection, progress=None, work=None):
    """``(file, pieces)``: the frames of the ids ``sel`` names chunk by chunk, in file order, each
    piece one :class:`framebatch.Frames` per channel it has frames of
    (:func:`framebatch.piece_channels`), a few chunks held at a time: what :func:`read_channels`
    reads, for a caller that takes each chunk's frames and lets them go. ``work(channels)``: run
    on each piece in the thread that read its chunk (where no channel is ``ordered``: their
    positions count on from the pieces before), what it gives yielded instead. ``file`` fills in
    as ``pieces`` is consumed (:func:`stream_recording`), ``counts`` (every frame by id) with it."""
    f, size, out = _open(path)
    budget = memory_budget_bytes()
    out.counts = framebatch.Counts()
    work = work or (lambda channels: channels)
    own = None if any(c.ordered for c in sel.channels) else (lambda piece: work(framebatch.piece_channels(piece)))

    def pieces():
        anchors = 0
        with f:
            for _kind, piece, _batches, _fraction, owned in _pipeline(f, size, out, budget, sel, progress=progress, own=own):
                got = owned if owned is not None else work(framebatch.piece_channels(piece, anchors))
                anchors += piece.anchors
                out.counts.add(piece.counts)
                yield got
        _finish(out)

    return out, pieces()


def read_recording(path: str | Path, topics_only: bool = False, progress=None) -> RecordingFile:
    """Every frame of a recording, its metadata and attachments, reading records in order.

    A truncated or partly corrupt file is read as far as it is intact; what was skipped is
    reported in ``warnings``. A file that is not MCAP at all, or whose frames would take more than
    :func:`memory_budget_bytes` to hold, is a :class:`UsageError` (:func:`stream_recording` reads
    any size, :func:`read_channels` only the ids a command needs).
    """
    out, batches = stream_recording(path, progress)
    budget = memory_budget_bytes()
    tally, parts = ReadTally(), []
    try:
        for cols in batches:
            if topics_only:
                continue
            tally.add(cols)
            need = tally.bytes + sum(len(v) for v in out.attachments.values())
            if need > budget:
                raise UsageError(f"recording: expected one that fits the memory budget of {budget / 1e6:.0f} MB (half this "
                                 f"machine's memory), but reading {str(path)!r} whole needs more than {need / 1e6:.0f} MB "
                                 f"({tally.frames} frames so far); hil info and hil export stream it")
            parts.append(cols)
    finally:
        batches.close()
    out.frames = framebatch.from_columns(parts)
    return out


#: a read that may foresee its end (``read_channels(foresee=True)``) stops once this share of the
#: file says the whole would hold more than FORESEE_MARGIN times the budget: the Collector's own
#: guess of a channel's length from the share read, with room for a file not read at an even rate
FORESEE_FROM = 0.05
FORESEE_MARGIN = 1.25


def read_channels(path: str | Path, sel: framebatch.Selection, progress=None, visit=None, over_budget: str = "raise",
                  work=None, take=None, foresee: bool = False) -> RecordingFile:
    """The frames of the ids ``sel`` names, one :class:`framebatch.Frames` per channel
    (``channels``), and the count of every frame by id (``counts``), in one pass: each chunk's
    frames are sorted into the channels as it is decompressed (by worker threads) and the rest
    only counted, so what is held is the selected frames' rows, not the recording. Metadata,
    attachments, warnings and the bounds as :func:`read_recording`; a selection that would hold
    more than :func:`memory_budget_bytes` is a :class:`UsageError`, or with ``over_budget="drop"``
    is let go and only counted on (``channels`` None, ``over_budget`` then holds the bytes it
    needed). ``visit(batches)``: called with each chunk's frames batches (the columns of
    :func:`framebatch.unpack_columns`), in file order, before they are let go.
    ``work(t_ns, id, flags, length)``: run on each chunk's frames in the thread that decompressed
    it (it must change nothing it shares), its results given to ``take`` in file order.
    ``foresee``: a :class:`TooLarge` as soon as the share of the file read says the whole would
    pass the budget by far (FORESEE_FROM, FORESEE_MARGIN), not only at the budget: for a caller
    with another way to read it."""
    f, size, out = _open(path)
    budget = memory_budget_bytes()
    col = framebatch.Collector(sel)
    placing = framebatch.Placing(col)  # each chunk's rows written by the thread that decompressed it
    counts = framebatch.Counts()
    dropped = None
    with f:
        for _item_kind, piece, batches, fraction, placed in _pipeline(f, size, out, budget, sel, progress=progress,
                                                                      with_batches=visit is not None, work=work, placing=placing):
            if visit is not None:
                visit(batches)
            if take is not None:
                take(piece.measured)
            if dropped is not None:
                counts.add(piece.counts)
                continue
            col.add(piece, fraction, placed)
            attached = sum(len(v) for v in out.attachments.values())
            need = col.nbytes + attached
            if need > budget:
                if over_budget != "drop":
                    raise TooLarge(f"recording: expected one that fits the memory budget of {budget / 1e6:.0f} MB (half this "
                                     f"machine's memory), but reading {str(path)!r} needs more than {need / 1e6:.0f} MB "
                                     f"({out.frame_count} frames so far); hil info and hil export stream it")
                dropped, counts = need, col.counts
                placing.stop()
                col = None
            elif foresee and fraction >= FORESEE_FROM and col.nbytes / fraction + attached > FORESEE_MARGIN * budget:
                raise TooLarge(f"recording: expected one that fits the memory budget of {budget / 1e6:.0f} MB (half this machine's "
                               f"memory), but reading {str(path)!r} would need about {(col.nbytes / fraction + attached) / 1e6:.0f} MB "
                               f"(foreseen from the first {100 * fraction:.0f} % of it)", foreseen=True)
    _finish(out)
    if dropped is None:
        out.channels, out.counts = col.result(), col.counts
    else:
        out.channels, out.counts, out.over_budget = None, counts, dropped
    return out


def read_summary(path: str | Path) -> dict:
    """Counts per topic, metadata and attachments of a recording (complete or truncated), in one
    streamed pass."""
    r, batches = stream_recording(path)
    for _ in batches:
        pass
    return {"topics": r.topics, "metadata": r.metadata, "attachments": r.attachments, "compression": r.compression,
            "message_count": sum(r.topics.values()), "frames": r.frame_count, "complete": r.complete, "warnings": r.warnings}


def iter_raw_frames(path: str | Path):
    """(receive time ns, frame dict) of every frame, in recording order, a batch at a time."""
    _, batches = stream_recording(path)
    for cols in batches:
        fr = framebatch.from_columns([cols])
        for k in range(len(fr)):
            f = fr.frame(k)
            yield f.t_ns, {"t_ns": f.t_ns, "id": f.frame_id, "extended": f.extended, "fd": f.fd, "brs": f.brs, "dlc": len(f.data),
                           "data": f.data.hex()}


def iter_decoded(path: str | Path, topic: str):
    """(log time ns, values) of the decoded JSON messages on ``topic``, in file order; a message
    that is not JSON is skipped with a logged warning."""
    f, size, out = _open(path)
    with f:
        for item in _pipeline(f, size, out, memory_budget_bytes(), messages=True):
            if item[0] != "message" or item[1] != topic:
                continue
            log_time, data = item[2], item[3]
            try:
                yield log_time, json.loads(bytes(data))
            except (ValueError, RecursionError) as e:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
                log.warning("%s: %s message at %d ns is not JSON (%s): skipped", out.path, topic, log_time, e)
    for w in out.warnings:
        log.warning("%s", w)
