"""Frame batches: many CAN frames in one compact little-endian record, for the recording's
``/can/frames`` channel (message encoding ``hil.frames.v1``, see protocols/README.md).

Layout of one batch (all little-endian):

    magic  b"HILF"   u8 version (1)   u8 reserved[3]   u32 n
    i64 t_ns[n]      receive time, ns since the Unix epoch
    u32 id[n]        arbitration id
    u8  flags[n]     bit0 extended id, bit1 CAN FD, bit2 bit-rate switch, bit3 error frame
    u8  length[n]    payload bytes (0..64)
    u8  data[sum(length)]   payloads, concatenated in frame order

A frame batch is what a logger buffers for ~100 ms; reading an hour back is a handful of numpy
views per batch instead of one message per frame.

A reader that needs only some ids names them in a :class:`Selection`: :func:`gather` finds each
frame's :class:`Channel` in a chunk's batches and counts them all, and :class:`Collector` writes
each channel's frames (fixed-width payload rows) straight from the chunk's bytes into one
:class:`Frames` per channel, chunk after chunk, so the frames of ids nobody asked for are counted
and never held.
"""

from __future__ import annotations

import functools
import mmap
import struct
import threading
from dataclasses import dataclass, field

import numpy as np

from hil.bus.interface import Frame
from hil.core import kernels
from hil.protocol import counters

MAGIC = b"HILF"
VERSION = 1
HEADER = 12
#: the bytes of one frame's columns (t_ns, id, flags, length), before its payload
FIXED_BYTES_PER_FRAME = 14
MAX_PAYLOAD = 64
FLAG_EXTENDED, FLAG_FD, FLAG_BRS, FLAG_ERROR = 1, 2, 4, 8


class BatchError(ValueError):
    """A batch that is not a valid hil.frames.v1 record."""


@dataclass
class Frames:
    """Columns of many frames; ``data`` is (n, max_len) zero-padded, ``length`` the real lengths."""

    t_ns: np.ndarray
    id: np.ndarray
    flags: np.ndarray
    length: np.ndarray
    data: np.ndarray
    #: for the frames of a :class:`Channel` read ``ordered``: how many frames of the selection's
    #: anchor channel came before each one in the recording (where it sits among them)
    before: np.ndarray | None = None
    #: for a :class:`Channel` with ``side``: those first payload bytes of each frame, held apart
    #: from ``data`` (which then starts at the channel's ``skip``); a :class:`Steps` where they
    #: are one counter that steps evenly through every frame
    side: np.ndarray | Steps | None = None

    def __len__(self) -> int:
        return int(self.id.size)

    def select(self, mask) -> Frames:
        return Frames(self.t_ns[mask], self.id[mask], self.flags[mask], self.length[mask], self.data[mask],
                      None if self.before is None else self.before[mask], None if self.side is None else self.side[mask])

    def frame(self, k: int) -> Frame:
        """Frame ``k`` as the bus gives it (flags decoded: extended id, CAN FD, bit-rate switch, error)."""
        n, fl = int(self.length[k]), int(self.flags[k])
        return Frame(int(self.id[k]), bytes(self.data[k, :n]), bool(fl & FLAG_FD), int(self.t_ns[k]), bool(fl & FLAG_EXTENDED),
                     bool(fl & FLAG_BRS), bool(fl & FLAG_ERROR))

    def payloads(self, mask, width: int) -> np.ndarray:
        """The first ``width`` payload bytes of the selected frames, (k, width) uint8."""
        return self.data[mask][:, :width]

    @staticmethod
    def concat(parts: list[Frames]) -> Frames:
        if not parts:
            return Frames(np.zeros(0, np.int64), np.zeros(0, np.uint32), np.zeros(0, np.uint8), np.zeros(0, np.uint8), np.zeros((0, 64), np.uint8))
        width = max(p.data.shape[1] for p in parts)
        data = np.concatenate([np.pad(p.data, ((0, 0), (0, width - p.data.shape[1]))) for p in parts])
        return Frames(np.concatenate([p.t_ns for p in parts]), np.concatenate([p.id for p in parts]),
                      np.concatenate([p.flags for p in parts]), np.concatenate([p.length for p in parts]), data)


#: the widths a side's bytes may be held as :class:`Steps` in, and the integers they are
_STEP_DTYPES = {1: np.dtype("u1"), 2: np.dtype("<u2"), 4: np.dtype("<u4")}


@dataclass(frozen=True)
class Steps:
    """The side bytes (:attr:`Frames.side`) of ``n`` frames where they are one little-endian
    integer of ``width`` bytes that goes from ``first`` by ``step`` each frame, modulo
    2^(8 width) (``step`` wrapped into (-2^(8 width - 1), 2^(8 width - 1)]): a counter that
    never skips, held as three numbers (an hour's three estimate counters are 108 MB as
    bytes). :meth:`rows` gives the bytes, :meth:`values` the integers."""

    first: int
    step: int
    n: int
    width: int

    def __len__(self) -> int:
        return self.n

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n, self.width)

    def values(self) -> np.ndarray:
        mask = (1 << (8 * self.width)) - 1
        v = (np.int64(self.first) + np.int64(self.step) * np.arange(self.n, dtype=np.int64)) & np.int64(mask)
        return v.astype(_STEP_DTYPES[self.width])

    def rows(self) -> np.ndarray:
        return self.values().view(np.uint8).reshape(self.n, self.width)

    def __getitem__(self, mask) -> np.ndarray:
        return self.rows()[mask]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return self.rows() if dtype is None else self.rows().astype(dtype)


class _Side:
    """A channel's side bytes, chunk after chunk: held as :class:`Steps` while every frame's is
    the one before plus the same step, as bytes from the first chunk where it is not (then the
    steps before are written out as bytes too)."""

    def __init__(self, width: int):
        self.width, self.dtype = width, _STEP_DTYPES.get(width)
        self.n, self.first, self.last, self.step = 0, 0, 0, None
        self.parts: list[np.ndarray] | None = None if self.dtype is not None else []

    def add(self, rows: np.ndarray) -> None:
        """The next frames' side bytes, (m, width) uint8 and C-contiguous (kept, not copied, once
        held as bytes)."""
        m = rows.shape[0]
        if m == 0:
            return
        if self.parts is not None:
            self.parts.append(rows)
            self.n += m
            return
        bits = 8 * self.width
        v = rows.view(self.dtype).reshape(m)
        step = self.step
        if step is None:
            step = counters.nearest(int(v[0]) - self.last, 0, bits) if self.n else (counters.nearest(int(v[1]) - int(v[0]), 0, bits) if m > 1 else None)
        even = (not self.n or counters.nearest(int(v[0]) - self.last, 0, bits) == step) and (m < 2 or kernels.counter_steps_all(v, step, bits))
        if not even:
            self.parts = [self._steps().rows()] if self.n else []
            self.parts.append(rows)
            self.n += m
            return
        if not self.n:
            self.first = int(v[0])
        self.last, self.step, self.n = int(v[-1]), step, self.n + m

    def _steps(self) -> Steps:
        return Steps(self.first, 0 if self.step is None else self.step, self.n, self.width)

    def result(self) -> np.ndarray | Steps:
        if self.parts is None:
            return self._steps()
        if not self.parts:
            return np.zeros((self.n, self.width), np.uint8)
        return self.parts[0] if len(self.parts) == 1 else np.concatenate(self.parts)


def pack(t_ns, ids, flags, payloads: list[bytes]) -> bytes:
    """One batch from per-frame columns and payloads."""
    n = len(payloads)
    lengths = np.fromiter((len(p) for p in payloads), dtype=np.uint8, count=n)
    head = MAGIC + bytes([VERSION, 0, 0, 0]) + np.uint32(n).tobytes()
    return b"".join([head, np.asarray(t_ns, dtype="<i8").tobytes(), np.asarray(ids, dtype="<u4").tobytes(),
                     np.asarray(flags, dtype=np.uint8).tobytes(), lengths.tobytes(), b"".join(payloads)])


_HEAD = struct.Struct("<4sB3xI")  # magic, version, reserved, n


def unpack_columns(buf: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, id, flags, length, concatenated payload bytes) of one batch, as views of ``buf``;
    raises :class:`BatchError` on anything malformed. (An hour is 70 000 batches: one struct
    unpack and one buffer view per batch, the columns sliced from it.)"""
    if len(buf) < HEADER:
        raise BatchError("not a hil.frames.v1 batch (bad magic)")
    magic, version, n = _HEAD.unpack_from(buf, 0)
    if magic != MAGIC:
        raise BatchError("not a hil.frames.v1 batch (bad magic)")
    if version != VERSION:
        raise BatchError(f"hil.frames version {version} is not supported (expected {VERSION})")
    # the count is checked against the bytes before anything is sized by it
    fixed = HEADER + n * FIXED_BYTES_PER_FRAME
    if len(buf) < fixed:
        raise BatchError(f"batch of {n} frames needs at least {fixed} bytes, but has {len(buf)} (truncated or damaged)")
    u8 = np.frombuffer(buf, np.uint8)
    o = HEADER
    t = u8[o:o + 8 * n].view("<i8")
    o += 8 * n
    ids = u8[o:o + 4 * n].view("<u4")
    o += 4 * n
    flags = u8[o:o + n]
    length = u8[o + n:fixed]
    total = int(np.add.reduce(length, dtype=np.int64))
    if len(buf) != fixed + total or (n and int(length.max()) > MAX_PAYLOAD):
        raise BatchError(f"batch of {n} frames: payload bytes {len(buf) - fixed} do not match the lengths ({total})")
    return t, ids, flags, length, u8[fixed:]


def frames_nbytes(n: int, width: int) -> int:
    """What :func:`from_columns` allocates for ``n`` frames whose longest payload is ``width``
    bytes: the four columns and the zero-padded (n, width) payload array."""
    return n * (FIXED_BYTES_PER_FRAME + max(width, 1))


def from_columns(parts: list) -> Frames:
    """One :class:`Frames` from many batches' columns (one masked assignment for all payloads)."""
    if not parts:
        return Frames.concat([])
    # the concatenation is the copy: no second one to convert the (already little-endian) dtypes
    t = np.concatenate([p[0] for p in parts]).astype(np.int64, copy=False)
    ids = np.concatenate([p[1] for p in parts]).astype(np.uint32, copy=False)
    flags = np.concatenate([p[2] for p in parts])
    length = np.concatenate([p[3] for p in parts])
    flat = np.concatenate([p[4] for p in parts])
    n = t.size
    width = int(length.max()) if n else 0
    data = np.zeros((n, max(width, 1)), dtype=np.uint8)
    if n:
        # row-major order of the used cells is the order of the concatenated payloads; in passes
        # of 64 k rows, so the mask stays in the CPU caches
        cols = np.arange(data.shape[1])[None, :]
        o = 0
        for i in range(0, n, 1 << 16):
            ln = length[i:i + (1 << 16)]
            m = int(ln.sum(dtype=np.int64))
            data[i:i + ln.size][cols < ln[:, None]] = flat[o:o + m]
            o += m
    return Frames(t, ids, flags, length, data)


def unpack(buf: bytes) -> Frames:
    """Columns of one batch; raises :class:`BatchError` on anything malformed."""
    return from_columns([unpack_columns(buf)])


def pack_arrays(t_ns: np.ndarray, ids: np.ndarray, flags: np.ndarray, length: np.ndarray, data: np.ndarray) -> bytes:
    """One batch from column arrays; ``data`` is (n, w) with each row's first ``length`` bytes used."""
    n = int(np.asarray(t_ns).size)
    length = np.asarray(length, dtype=np.uint8)
    used = np.arange(data.shape[1])[None, :] < length[:, None]
    head = MAGIC + bytes([VERSION, 0, 0, 0]) + np.uint32(n).tobytes()
    return b"".join([head, np.asarray(t_ns, dtype="<i8").tobytes(), np.asarray(ids, dtype="<u4").tobytes(),
                     np.asarray(flags, dtype=np.uint8).tobytes(), length.tobytes(), np.asarray(data, dtype=np.uint8)[used].tobytes()])


# --- reading only some ids ------------------------------------------------------------------------

@dataclass(frozen=True)
class Channel:
    """The frames of some standard (11-bit, not error) ids that a reader keeps, as one
    :class:`Frames` in recording order. ``width``: payload bytes kept per frame (rows are zero
    padded; a longer payload widens every row of the channel, so nothing is cut). ``times``,
    ``meta`` (flags and length): whether those columns are kept (``None`` when not). ``ordered``:
    keep, for each frame, how many frames of the selection's anchor came before it
    (:attr:`Frames.before`), to put rare frames (CONTROL, STATUS) back among the anchor's.
    ``keep``: rows of exactly this many bytes, every payload cut there or zero padded (the bytes
    a message's signals cover: an hour's ESTIMATE rows without their 4 bytes of FD padding are
    222 MB less); None: rows as wide as the longest payload. ``width`` stays the message's length
    (a frame of that length is whole). ``skip`` (with ``keep``): the rows start at that payload
    byte (what a command never reads is never held: an hour's ESTIMATE counters, status and
    faults are 216 MB); ``side``: the first ``side`` of those skipped bytes held apart
    (:attr:`Frames.side`), for what is read once and let go (the counters, at decoding)."""

    name: str
    ids: tuple
    width: int
    times: bool = True
    meta: bool = True
    ordered: bool = False
    keep: int | None = None
    skip: int = 0
    side: int = 0

    @property
    def row_bytes(self) -> int | None:
        """Bytes of each row held (None: as wide as the longest payload)."""
        return None if self.keep is None else self.keep - self.skip


@dataclass(frozen=True)
class Selection:
    """The channels a command reads; ``anchor`` names the channel ``ordered`` ones count."""

    channels: tuple
    anchor: str | None = None

    def __post_init__(self):
        seen: set = set()
        for c in self.channels:
            if seen & set(c.ids):
                raise ValueError(f"channel {c.name}: an id in two channels")
            if any(not 0 <= i < 2048 for i in c.ids):
                raise ValueError(f"channel {c.name}: expected 11-bit ids, but got {c.ids}")
            if not 0 <= c.side <= c.skip or (c.skip and (c.keep is None or c.skip >= c.keep)):
                raise ValueError(f"channel {c.name}: expected 0 <= side <= skip < keep, but got side {c.side}, skip {c.skip}, keep {c.keep}")
            seen |= set(c.ids)
        if self.anchor is not None and self.anchor not in {c.name for c in self.channels}:
            raise ValueError(f"anchor {self.anchor!r}: not a channel of the selection")

    @property
    def anchor_code(self) -> int:
        """Channel number of the anchor; NONE for none."""
        return NONE if self.anchor is None else [c.name for c in self.channels].index(self.anchor)

    @property
    def table(self) -> np.ndarray:
        """Channel number (position in ``channels``) of each 11-bit id; NONE where none."""
        t = np.full(2048, NONE, np.uint8)
        for k, c in enumerate(self.channels):
            t[list(c.ids)] = k
        return t


NONE = 255  # channel number of an id no channel keeps


@dataclass
class Counts:
    """Frames by id, of every frame read (kept or not): what ``frames_by_id`` reports."""

    total: int = 0
    standard: np.ndarray = field(default_factory=lambda: np.zeros(2048, np.int64))  # standard ids, not error frames
    wide: dict = field(default_factory=dict)  # "standard" ids above 0x7FF (a damaged or foreign log)
    extended: int = 0  # 29-bit frames, not error frames
    extended_any: int = 0  # 29-bit frames, error frames among them
    first_t_ns: int | None = None  # receive time of the first frame read, of any id
    every: np.ndarray = field(default_factory=lambda: np.zeros(2048, np.int64))  # every frame by id value, any flags (ids < 2048)
    every_wide: dict = field(default_factory=dict)  # every frame by id value, ids of 2048 and above
    #: channel name -> (position among all frames read, payload) of its first frame of exactly its width
    first_whole: dict = field(default_factory=dict)

    def add(self, other: Counts) -> None:
        if self.first_t_ns is None:
            self.first_t_ns = other.first_t_ns
        for name, (pos, row) in other.first_whole.items():
            self.first_whole.setdefault(name, (self.total + pos, row))
        self.total += other.total
        self.standard += other.standard
        self.extended += other.extended
        self.extended_any += other.extended_any
        for k, v in other.wide.items():
            self.wide[k] = self.wide.get(k, 0) + v
        self.every += other.every
        for k, v in other.every_wide.items():
            self.every_wide[k] = self.every_wide.get(k, 0) + v

    def by_id(self) -> dict:
        """Every frame read by its id value (extended and error frames too), ids ascending."""
        out = {int(i): int(self.every[i]) for i in np.flatnonzero(self.every)}
        out.update(sorted(self.every_wide.items()))
        return out


@dataclass
class Piece:
    """The frames a chunk gives each channel of a selection (:func:`gather`), still where they
    lie in the chunk's bytes: the valid batches whose data start at ``data`` in ``raw``, with
    ``frames`` each (``first``: each batch's first frame's number among the chunk's), and where
    each frame is (``order``: the frames' numbers by channel, in order within each, the channel
    k's from ``starts[k]``; ``batch_of``, ``payload_at``: each frame's batch and where its
    payload starts; all of kernels.batch_codes). :meth:`write` puts a channel's frames straight
    into the arrays a reader holds, so they are copied once, not into a piece first and then
    into the reader's arrays. Per channel its frames (``sizes``) and row width (``widths``); the
    anchor frames in it; the counts of every frame. A piece is valid only while ``raw`` is (a
    reader hands a chunk's buffer back once its piece is written)."""

    raw: np.ndarray
    data: np.ndarray
    frames: np.ndarray
    first: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    batch_of: np.ndarray
    payload_at: np.ndarray
    sel: Selection
    sizes: list
    widths: list
    anchors: int
    counts: Counts
    #: what a reader's per-chunk work made of the chunk's frames (mcap_io.read_channels' ``work``)
    measured: object = None

    def write(self, k: int, cols: dict, before0: int = 0) -> None:
        """Channel ``k``'s frames into ``cols`` (column name -> an array of its number of rows,
        or None: not kept; ``data`` may be wider than the channel's rows, then zero padded);
        ``before`` counts the anchor's frames from ``before0``."""
        a = self.sel.anchor_code
        anchor = _NO_T if a == NONE else self.order[self.starts[a]:self.starts[a + 1]]
        kernels.scatter_batches(self.raw, self.data, self.frames, HEADER, self.first, self.order[self.starts[k]:self.starts[k + 1]],
                                self.batch_of, self.payload_at, anchor, before0, _or_none(cols["t_ns"], _NO_T),
                                _or_none(cols["id"], _NO_ID), _or_none(cols["flags"], _NO_U8), _or_none(cols["length"], _NO_U8),
                                cols["data"], _or_none(cols["before"], _NO_T), self.sel.channels[k].skip,
                                _or_none(cols.get("side"), _NO_ROWS))


def _counts(ids: np.ndarray, flags: np.ndarray) -> Counts:
    """The counts of a chunk's frames by kind, where some are extended, error frames, or have a
    "standard" id above 0x7FF (the common case, every frame a plain standard one, is counted by
    :func:`hil.core.kernels.batch_codes` as it finds the channels)."""
    c = Counts(int(ids.size))
    small_all = ids < 2048
    c.every = np.bincount(ids[small_all], minlength=2048).astype(np.int64)
    if not small_all.all():
        w, n = np.unique(ids[~small_all], return_counts=True)
        c.every_wide = {int(i): int(k) for i, k in zip(w, n)}
    err = (flags & FLAG_ERROR) != 0
    ext = (flags & FLAG_EXTENDED) != 0
    c.extended = int(np.count_nonzero(ext & ~err))
    c.extended_any = int(np.count_nonzero(ext))
    s = ids[~(err | ext)]
    small = s < 2048
    c.standard = np.bincount(s[small], minlength=2048).astype(np.int64)
    if not small.all():
        w, n = np.unique(s[~small], return_counts=True)
        c.wide = {int(i): int(k) for i, k in zip(w, n)}
    return c


def payload_starts(length: np.ndarray) -> np.ndarray:
    """Where each frame's payload starts in a batch's concatenated payloads (int64 offsets)."""
    start = np.cumsum(length.astype(np.int64))  # (a cumsum that casts each uint8 as it goes is twice as slow)
    start -= length
    return start


_ODD = FLAG_EXTENDED | FLAG_ERROR  # frames no channel keeps, whatever their id


def gather(raw: np.ndarray, data: np.ndarray, frames: np.ndarray, sel: Selection, table: np.ndarray | None = None,
           work=None) -> Piece:
    """The frames that ``sel``'s channels keep of the valid batches lying in ``raw`` (a chunk's
    bytes, uint8), each's data starting at ``data`` and holding ``frames`` frames, and the counts
    of all of them; ``work(t_ns, id, flags, length)`` of all of them, if given, as the piece's
    ``measured``. Each frame's channel is found and the frames counted in one compiled pass that
    lets go of the GIL (a few dozen numpy calls per chunk did it before, which two reading
    threads could only take turns at); the frames stay where they are until :meth:`Piece.write`."""
    table = sel.table if table is None else table
    n = int(frames.sum())
    code, per, every = np.empty(n, np.uint8), np.zeros(NONE + 1, np.int64), np.zeros(2048, np.int64)
    longest, first_at, first_pos = np.zeros(NONE + 1, np.uint8), np.full(NONE + 1, -1, np.int64), np.zeros(NONE + 1, np.int64)
    whole = np.full(NONE + 1, -1, np.int64)
    whole[:len(sel.channels)] = [c.width for c in sel.channels]
    order, batch_of, payload_at = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
    odd = kernels.batch_codes(raw, data, frames, HEADER, table, NONE, _ODD, whole, code, per, every, longest, first_at, first_pos,
                              order, batch_of, payload_at)
    measured = None
    if odd or work is not None:  # the columns themselves: to count by kind, or for the reader's work
        t, ids = np.empty(n, "<i8"), np.empty(n, "<u4")
        flags, length = np.empty(n, np.uint8), np.empty(n, np.uint8)
        kernels.batch_columns(raw, data, frames, HEADER, t.view(np.uint8), ids.view(np.uint8), flags, length)
        t, ids = t.astype(np.int64, copy=False), ids.astype(np.uint32, copy=False)
        if work is not None:
            measured = work(t, ids, flags, length)
    counts = _counts(ids, flags) if odd else Counts(n, standard=every, every=every.copy())
    if n:
        d = int(data[int(np.flatnonzero(frames)[0])]) + HEADER
        counts.first_t_ns = int(raw[d:d + 8].view("<i8")[0])
    for k, c in enumerate(sel.channels):
        if first_at[k] >= 0:
            counts.first_whole[c.name] = (int(first_at[k]), bytes(raw[first_pos[k]:first_pos[k] + c.width]))
    anchor = sel.anchor_code
    widths = [max(c.width, int(longest[k])) if c.keep is None else c.row_bytes for k, c in enumerate(sel.channels)]
    starts = np.zeros(NONE + 2, np.int64)
    np.cumsum(per, out=starts[1:])
    first = np.cumsum(frames) - frames
    return Piece(raw, data, frames, first, order, starts, batch_of, payload_at, sel, [int(per[k]) for k in range(len(sel.channels))],
                 widths, 0 if anchor == NONE else int(per[anchor]), counts, measured)


def batch_spans(buf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the bytes of ``buf`` as uint8, where its data starts, its frames) of one valid batch, for
    :func:`gather`; raises :class:`BatchError` on anything malformed."""
    cols = unpack_columns(buf)
    return np.frombuffer(buf, np.uint8), np.zeros(1, np.int64), np.array([cols[0].size], np.int64)


@functools.cache
def _empty(c: Channel) -> Frames:
    """A channel with no frames (one per channel, shared: nothing ever writes into it)."""
    return Frames(np.zeros(0, np.int64) if c.times else None, np.zeros(0, np.uint32), np.zeros(0, np.uint8) if c.meta else None,
                  np.zeros(0, np.uint8) if c.meta else None, np.zeros((0, c.width if c.keep is None else c.row_bytes), np.uint8),
                  np.zeros(0, np.int64) if c.ordered else None, np.zeros((0, c.side), np.uint8) if c.side else None)


_NO_T, _NO_ID, _NO_U8 = np.zeros(0, np.int64), np.zeros(0, np.uint32), np.zeros(0, np.uint8)  # a column not wanted
_NO_ROWS = np.zeros((0, 0), np.uint8)


def _or_none(col, empty):
    """``col``, or ``empty`` (of the same dtype) for scatter_batches where the column is not kept."""
    return empty if col is None else col
_COLUMNS = ("t_ns", "id", "flags", "length", "data", "before")
_MADV_POPULATE_WRITE = 23  # Linux 5.14: fault a range in with one call (mmap has no name for it in Python 3.11)
#: bytes of a held array faulted in ahead of the rows being written
POPULATE_AHEAD = 8 << 20


class _Held:
    """An array a :class:`Collector` fills front to back, in memory of its own mapping: the pages
    ahead of the rows being written are faulted in by one madvise call a few MB at a time (on this
    project's virtual machines a page written the first time costs ~2 ns a byte faulted one by one,
    ~0.4 ns a byte this way, and numpy's huge-page advice for large arrays makes it slower still).
    Pages past the last row are never touched, so a capacity larger than needed costs nothing."""

    def __init__(self, shape: tuple, dtype):
        self.dtype = np.dtype(dtype)
        nbytes = max(int(np.prod(shape)) * self.dtype.itemsize, 1)
        try:
            self.map = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
            self.array = np.frombuffer(self.map, self.dtype, int(np.prod(shape))).reshape(shape)
        except (OSError, ValueError, AttributeError):  # no anonymous maps here: numpy's own memory
            self.map, self.array = None, np.zeros(shape, self.dtype)
        self.row_bytes = self.dtype.itemsize * (int(np.prod(shape[1:])) if len(shape) > 1 else 1)
        self.ready = 0  # bytes faulted in from the start

    def reserve(self, rows: int) -> None:
        """Fault in the pages of the rows up to ``rows`` (and POPULATE_AHEAD more)."""
        self.populate(self.claim(rows))

    def claim(self, rows: int) -> tuple[int, int] | None:
        """The pages to fault in for the rows up to ``rows`` (start, length), counted as faulted
        in from now on (by whoever calls :meth:`populate` with them); None where there are none."""
        if self.map is None:
            return None
        end = rows * self.row_bytes
        if end <= self.ready:
            return None
        stop = min(len(self.map), ((end + POPULATE_AHEAD) // mmap.PAGESIZE + 1) * mmap.PAGESIZE)
        start, self.ready = self.ready, stop
        return start, stop - start

    def populate(self, span: tuple[int, int] | None) -> None:
        if span is None or self.map is None:
            return
        try:
            self.map.madvise(_MADV_POPULATE_WRITE, *span)
        except (OSError, ValueError):  # an older kernel: the pages fault in as they are written
            self.map = None


class Collector:
    """Joins :func:`gather`'s pieces, chunk after chunk, into one :class:`Frames` per channel,
    copying each piece straight into arrays of the channel's expected final size: the share of
    the file read so far (``add``'s ``fraction``) says how many rows a channel will have, the
    arrays are made a tenth larger than that (pages never written are never resident) and grow
    by half again in the rare case they fill. :meth:`result` gives views of them: the frames are
    held once and copied once. (On a virtual machine a page touched the first time costs ten
    times a copy: a join through blocks of pieces cost a second an hour.) :attr:`nbytes`: the
    bytes of the rows held."""

    def __init__(self, sel: Selection):
        self.sel = sel
        self.cols: list[dict | None] = [None for _ in sel.channels]
        self.held: list[dict | None] = [None for _ in sel.channels]
        self.filled = [0 for _ in sel.channels]
        self.sides = [_Side(c.side) if c.side else None for c in sel.channels]
        self.anchors = 0
        self.counts = Counts()
        self.nbytes = 0
        self.placing: Placing | None = None  # the reading threads that write pieces' rows, where there are

    def _grow(self, k: int, need: int, width: int, fraction: float, keep: int | None = None, read: int | None = None) -> dict:
        """Channel ``k``'s arrays made to hold ``need`` rows of ``width``, and as many as the
        ``read`` rows (default ``need``) of the ``fraction`` of the file read say the whole will
        have; the rows filled copied over, or the first ``keep`` (a :class:`Placing`'s rows
        written ahead of those filled)."""
        c, old, n = self.sel.channels[k], self.cols[k], self.filled[k]
        cap = 0 if old is None else old["data"].shape[0]
        read = need if read is None else read
        rows = max(need, int(read / min(max(fraction, 1e-6), 1.0) * 1.1) + 1024, cap + cap // 2)
        n = min(n if keep is None else max(n, keep), cap)
        width = max(width, 0 if old is None else old["data"].shape[1])
        held = {"t_ns": _Held((rows,), np.int64) if c.times else None, "id": _Held((rows,), np.uint32) if len(c.ids) > 1 else None,
                "flags": _Held((rows,), np.uint8) if c.meta else None, "length": _Held((rows,), np.uint8) if c.meta else None,
                "data": _Held((rows, width), np.uint8), "before": _Held((rows,), np.int64) if c.ordered else None}
        new = {name: None if h is None else h.array for name, h in held.items()}
        if old is not None:
            for name, col in new.items():
                if col is None:
                    continue
                held[name].reserve(n)
                if name == "data":
                    col[:n, :old["data"].shape[1]] = old["data"][:n]
                else:
                    col[:n] = old[name][:n]
        self.cols[k], self.held[k] = new, held
        return new

    def add(self, piece: Piece, fraction: float = 1.0, placed: Placed | None = None) -> None:
        """A chunk's piece, written straight into the arrays held; ``fraction``: the share of the
        recording read with it. ``placed``: where a :class:`Placing` put it, its rows already
        written there where ``placed.written`` (pieces in file order either way)."""
        placing = self.placing
        here = placed is None or not placed.written or (placing is not None and placing.stopped)
        spans = placing.main_writes(piece, fraction) if here and placing is not None else None
        for held, span in spans or ():
            held.populate(span)
        for k in range(len(self.sel.channels)):
            m = piece.sizes[k]
            if m == 0:
                continue
            n, side = self.filled[k], self.sides[k]
            if here:
                cols = self._fit(k, n + m, piece.widths[k], fraction)
                to = self._rows(k, n, m, populate=spans is None)
                piece.write(k, to, self.anchors)
                rows = to.get("side")
            else:
                if placed.starts[k] != n:  # the placing's order is the file's: a bug if not
                    raise RuntimeError(f"framebatch: {self.sel.channels[k].name} rows placed at {placed.starts[k]}, expected {n}")
                cols, rows = self.cols[k], placed.side[k]
            if side is not None:
                side.add(rows)
            self.filled[k] = n + m
            self.nbytes += m * (sum(col.itemsize * (col.shape[1] if col.ndim > 1 else 1) for col in cols.values() if col is not None)
                                + (side.width if side is not None else 0))
        self.anchors += piece.anchors
        self.counts.add(piece.counts)

    def _room(self, k: int, rows: int, width: int) -> bool:
        """Whether channel ``k``'s arrays hold ``rows`` rows of ``width`` as they are."""
        cols = self.cols[k]
        return cols is not None and rows <= cols["data"].shape[0] and width <= cols["data"].shape[1]

    def _fit(self, k: int, need: int, width: int, fraction: float) -> dict:
        """Channel ``k``'s arrays, grown where they do not hold ``need`` rows of ``width``."""
        return self.cols[k] if self._room(k, need, width) else self._grow(k, need, width, fraction)

    def _rows(self, k: int, n: int, m: int, populate: bool) -> dict:
        """Where channel ``k``'s rows n..n+m go (``side``: an array of their own, to add in
        order, held as steps while they step evenly); with ``populate`` their pages faulted in
        here (else :meth:`_claims` says which)."""
        to = {name: None if col is None else col[n:n + m] for name, col in self.cols[k].items()}
        if populate:
            for name, col in to.items():
                if col is not None:
                    self.held[k][name].reserve(n + m)
        if self.sides[k] is not None:
            to["side"] = np.empty((m, self.sides[k].width), np.uint8)
        return to

    def _holds(self, piece: Piece, starts: list) -> bool:
        """Whether the arrays held take ``piece``'s rows from ``starts`` as they are (no growing)."""
        return all(self._room(k, starts[k] + m, piece.widths[k]) for k, m in enumerate(piece.sizes) if m)

    def _claims(self, piece: Piece, starts: list) -> list:
        """The pages to fault in for ``piece``'s rows from ``starts`` (:meth:`_Held.claim`)."""
        out = []
        for k, m in enumerate(piece.sizes):
            if m:
                out += [(h, h.claim(starts[k] + m)) for h in self.held[k].values() if h is not None]
        return out

    def result(self) -> dict:
        out = {}
        for k, c in enumerate(self.sel.channels):
            cols, n = self.cols[k], self.filled[k]
            self.cols[k] = self.held[k] = None
            if cols is None:
                out[c.name] = _empty(c)
                continue
            got = {name: (None if col is None else col[:n]) for name, col in cols.items()}
            if self.sides[k] is not None:
                got["side"] = self.sides[k].result()
                self.sides[k] = None
            if got["id"] is None:
                got["id"] = np.broadcast_to(np.uint32(c.ids[0]), (n,))
            out[c.name] = Frames(**got)
        return out


@dataclass
class Placed:
    """Where a :class:`Placing` put a piece: each channel's first row and the anchor frames
    before it; ``written`` where the thread that gathered it wrote its rows there (``side``:
    each channel's side bytes, for the :class:`Collector` to add in order)."""

    starts: list
    before0: int
    side: list
    written: bool = False


class Placing:
    """The rows of a :class:`Collector`'s pieces written by the threads that gathered them,
    while the thread that reads the file takes the next chunks: the writes of two chunks run at
    once, each with its chunk's bytes still in its core's cache (docs/recordings-speed.md).

    Each piece has a slot, handed out in file order (:meth:`slot`); a piece's rows go after the
    rows of every slot before it, so the threads take turns, in slot order, to learn where their
    rows go (:meth:`place`), and then write at once. A slot with no piece is passed (:meth:`skip`).
    Only the thread that reads grows the arrays, and only with no write in flight: a piece that
    does not fit the arrays held is left to it (``written`` False) and so is every later one,
    until it has grown them for every row placed so far (:meth:`main_writes`). :meth:`stop`: from
    here on the reading thread writes every piece (where it gathers one again, whose rows the
    slots' order no longer holds); :meth:`abort`: a read that ends early lets every waiting thread go."""

    def __init__(self, col: Collector):
        self.col = col
        col.placing = self
        self.stopped = False
        self._cond = threading.Condition()
        self._slots = self._turn = 0
        self._ends = [0] * len(col.sel.channels)  # rows placed so far, by channel
        self._widths = [0] * len(col.sel.channels)  # their widest row
        self._anchors = 0
        self._frozen = False  # a piece was left to the reading thread: no thread writes until it has grown the arrays
        self._inflight = 0  # writes under way
        self._aborted = False

    def slot(self) -> int:
        """The next piece's slot, in file order (the reading thread's)."""
        self._slots += 1
        return self._slots - 1

    def _take(self, slot: int) -> bool:
        while self._turn < slot and not self._aborted:
            self._cond.wait()
        return self._turn == slot and not self._aborted

    def skip(self, slot: int) -> None:
        """Slot ``slot`` has no piece (or already had its turn)."""
        with self._cond:
            if self._take(slot):
                self._turn += 1
                self._cond.notify_all()

    def place(self, slot: int, piece: Piece) -> Placed | None:
        """Place ``piece`` after the slots before ``slot`` (waiting for their turns) and write its
        rows here where the arrays hold them; None where the read was aborted."""
        col = self.col
        with self._cond:
            if not self._take(slot):
                return None
            placed = Placed(list(self._ends), self._anchors, [None] * len(piece.sizes))
            for k, m in enumerate(piece.sizes):
                if m:
                    self._ends[k] += m
                    self._widths[k] = max(self._widths[k], piece.widths[k])
            self._anchors += piece.anchors
            write = not (self._frozen or self.stopped) and col._holds(piece, placed.starts)
            if write:
                self._inflight += 1
                claims = col._claims(piece, placed.starts)
                rows = {k: col._rows(k, placed.starts[k], m, populate=False) for k, m in enumerate(piece.sizes) if m}
            else:
                self._frozen = True
            self._turn += 1
            self._cond.notify_all()
        if not write:
            return placed
        try:
            for held, span in claims:
                held.populate(span)
            for k, to in rows.items():
                piece.write(k, to, placed.before0)
                placed.side[k] = to.get("side")
            placed.written = True
        finally:
            with self._cond:
                self._inflight -= 1
                self._cond.notify_all()
        return placed

    def main_writes(self, piece: Piece, fraction: float) -> list | None:
        """Before the reading thread writes ``piece`` itself: grow, with no write in flight, every
        channel's arrays to hold every row placed so far, and let the threads write again. The
        pages to fault in for its rows (:meth:`Collector._claims`); None once stopped (no thread
        claims any then)."""
        col = self.col
        with self._cond:
            if self.stopped:
                return None
            ends = [max(e, col.filled[k] + piece.sizes[k]) for k, e in enumerate(self._ends)]
            widths = [max(w, piece.widths[k] if piece.sizes[k] else 0) for k, w in enumerate(self._widths)]
            short = [k for k, e in enumerate(ends) if e and not col._room(k, e, widths[k])]
            if short:
                while self._inflight:
                    self._cond.wait()
                for k in short:  # the rows written ahead of the pieces taken in so far are kept too
                    col._grow(k, ends[k], widths[k], fraction, keep=self._ends[k], read=col.filled[k] + piece.sizes[k])
            self._frozen = False
            return col._claims(piece, col.filled)

    def stop(self) -> None:
        """From here on the reading thread writes every piece (once the writes in flight are done)."""
        with self._cond:
            self.stopped = True
            while self._inflight:
                self._cond.wait()

    def abort(self) -> None:
        with self._cond:
            self._aborted = True
            self._cond.notify_all()


def piece_channels(piece: Piece, before0: int = 0) -> dict:
    """A chunk's piece as one :class:`Frames` per channel it has frames of, in arrays of its own
    (what a :class:`Collector` would add of it): for a reader that takes a recording chunk by
    chunk and lets each go."""
    out = {}
    for k, c in enumerate(piece.sel.channels):
        m = piece.sizes[k]
        if m == 0:
            continue
        cols = {"t_ns": np.empty(m, np.int64) if c.times else None, "id": np.empty(m, np.uint32) if len(c.ids) > 1 else None,
                "flags": np.empty(m, np.uint8) if c.meta else None, "length": np.empty(m, np.uint8) if c.meta else None,
                "data": np.empty((m, piece.widths[k]), np.uint8), "before": np.empty(m, np.int64) if c.ordered else None}
        if c.side:
            cols["side"] = np.empty((m, c.side), np.uint8)
        piece.write(k, cols, before0)
        if cols["id"] is None:
            cols["id"] = np.broadcast_to(np.uint32(c.ids[0]), (m,))
        out[c.name] = Frames(**cols)
    return out


def channels_of(frames: Frames, sel: Selection) -> tuple[dict, Counts]:
    """What reading ``sel`` from a recording would give, from frames already held whole: one
    :class:`Frames` per channel and the counts (the same as :func:`gather` over the file)."""
    raw, data, n = batch_spans(pack_arrays(frames.t_ns, frames.id, frames.flags, frames.length, frames.data))
    col = Collector(sel)
    col.add(gather(raw, data, n, sel))
    return col.result(), col.counts


def joined(batches: list) -> tuple | None:
    """The (t_ns, id, flags, length) columns of a chunk's frame batches (a visit of
    :func:`hil.recording.mcap_io.read_channels`) as one set of arrays; None for no frames."""
    batches = [b for b in batches if b[0].size]
    if not batches:
        return None
    return tuple(batches[0][k] if len(batches) == 1 else np.concatenate([b[k] for b in batches]) for k in range(4))


def bus_work(bus):
    """A ``work`` for :func:`hil.recording.mcap_io.read_channels` that measures a chunk's frames
    on ``bus`` (:class:`hil.protocol.busload.MeasuredBus`) in the thread that read it; merge the
    results in order with ``bus.merge``."""
    def work(t_ns, ids, flags, length):
        return bus.measure(t_ns, ids, length, (flags & FLAG_FD) != 0, (flags & FLAG_EXTENDED) != 0, (flags & FLAG_ERROR) != 0)
    return work


def add_to_bus(bus, t_ns, ids, flags, length) -> None:
    """Measure these frames on ``bus`` here and now (:func:`bus_work`'s measure, merged at once)."""
    bus.merge(bus_work(bus)(t_ns, ids, flags, length))
