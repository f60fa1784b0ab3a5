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

A reader that needs only some ids names them in a :class:`Selection`: :func:`gather` sorts the
frames of a chunk's batches into one :class:`Frames` per :class:`Channel` (fixed-width payload
rows, copied straight out of the batches), and :class:`Collector` joins the chunks' pieces, so
the frames of ids nobody asked for are counted and never held.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from hil.bus.interface import Frame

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

    def __len__(self) -> int:
        return int(self.id.size)

    def select(self, mask) -> Frames:
        return Frames(self.t_ns[mask], self.id[mask], self.flags[mask], self.length[mask], self.data[mask],
                      None if self.before is None else self.before[mask])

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
    (:attr:`Frames.before`), to put rare frames (CONTROL, STATUS) back among the anchor's."""

    name: str
    ids: tuple
    width: int
    times: bool = True
    meta: bool = True
    ordered: bool = False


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
            seen |= set(c.ids)
        if self.anchor is not None and self.anchor not in {c.name for c in self.channels}:
            raise ValueError(f"anchor {self.anchor!r}: not a channel of the selection")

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
    """What :func:`gather` took from one chunk: per channel a :class:`Frames` (``before`` counts
    from the chunk's start), the anchor frames in it, and the counts of every frame."""

    channels: list
    anchors: int
    counts: Counts


def _counts(ids: np.ndarray, flags: np.ndarray, odd: bool) -> Counts:
    """The counts of a chunk's frames; ``odd``: some are extended, error frames, or have a
    "standard" id above 0x7FF (else every frame is a plain standard one, the common case)."""
    c = Counts(int(ids.size))
    if not odd:
        c.standard = np.bincount(ids, minlength=2048).astype(np.int64)
        c.every = c.standard.copy()
        return c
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


def _rows(padded: np.ndarray, start: np.ndarray, length: np.ndarray, width: int) -> np.ndarray:
    """(n, width) uint8: the payload of each frame (``start`` offsets in ``padded``, the batches'
    payloads followed by MAX_PAYLOAD zeros), zero padded."""
    n = int(start.size)
    if n == 0:
        return np.zeros((0, width), np.uint8)
    # every byte offset as the start of a width-byte item: one item copy per frame (a sliding
    # window of uint8 rows copies byte by byte, ~2x slower)
    items = np.ndarray((padded.size - width + 1,), np.dtype((np.void, width)), padded, 0, (1,))
    rows = items[start].view(np.uint8).reshape(n, width)
    short = np.flatnonzero(length < width)
    if short.size:  # the item ran into the next frame's bytes: zero them
        rows[short] = np.where(np.arange(width)[None, :] < length[short, None], rows[short], 0)
    return rows


def gather(parts: list, sel: Selection, table: np.ndarray | None = None) -> Piece:
    """The frames of ``parts`` (:func:`unpack_columns` of a chunk's batches, in order) that
    ``sel``'s channels keep, and the counts of all of them."""
    table = sel.table if table is None else table
    t, ids, flags, length = (parts[0][k] if len(parts) == 1 else np.concatenate([p[k] for p in parts]) for k in range(4))
    padded = np.concatenate([p[4] for p in parts] + [np.zeros(MAX_PAYLOAD, np.uint8)])
    ids = ids.astype(np.uint32, copy=False)
    odd = bool(ids.size) and (int(ids.max()) > 2047 or bool(np.bitwise_or.reduce(flags) & (FLAG_EXTENDED | FLAG_ERROR)))
    counts = _counts(ids, flags, odd)
    counts.first_t_ns = int(t[0]) if t.size else None
    code = np.take(table, ids & 2047)
    if odd:
        code[(ids > 2047) | ((flags & (FLAG_EXTENDED | FLAG_ERROR)) != 0)] = NONE
    order = np.argsort(code, kind="stable")  # the frames of each channel together, in recording order
    edges = np.concatenate([[0], np.cumsum(np.bincount(code, minlength=NONE + 1))])
    start = None
    anchor = None if sel.anchor is None else [c.name for c in sel.channels].index(sel.anchor)
    a_at = order[edges[anchor]:edges[anchor + 1]] if anchor is not None else None
    out = []
    for k, c in enumerate(sel.channels):
        if edges[k] == edges[k + 1]:
            out.append(_empty(c))
            continue
        if start is None:
            start = np.cumsum(length, dtype=np.int64)
            start -= length
        at = order[edges[k]:edges[k + 1]]
        ln = length[at]
        width = max(c.width, int(ln.max()))
        whole = np.flatnonzero(ln == c.width)
        if whole.size:
            g = int(at[whole[0]])
            counts.first_whole[c.name] = (g, bytes(padded[start[g]:start[g] + c.width]))
        fr = Frames(np.asarray(t[at], np.int64) if c.times else None,
                    np.broadcast_to(np.uint32(c.ids[0]), at.shape) if len(c.ids) == 1 else ids[at],
                    flags[at] if c.meta else None, ln if c.meta else None,
                    _rows(padded, start[at], ln, width),
                    np.searchsorted(a_at, at).astype(np.int64) if c.ordered and a_at is not None else None)
        out.append(fr)
    return Piece(out, 0 if a_at is None else int(a_at.size), counts)


def _empty(c: Channel) -> Frames:
    return Frames(np.zeros(0, np.int64) if c.times else None, np.zeros(0, np.uint32), np.zeros(0, np.uint8) if c.meta else None,
                  np.zeros(0, np.uint8) if c.meta else None, np.zeros((0, c.width), np.uint8),
                  np.zeros(0, np.int64) if c.ordered else None)


#: bytes of payload rows per block a :class:`Collector` fills (large enough that freeing one
#: gives its pages back to the system: small pieces would stay in the heap beside the result)
COLLECT_BLOCK_BYTES = 8 << 20
_COLUMNS = ("t_ns", "id", "flags", "length", "data", "before")


class Collector:
    """Joins :func:`gather`'s pieces, chunk after chunk, into one :class:`Frames` per channel.
    Each piece is copied into blocks of COLLECT_BLOCK_BYTES as it comes (and let go), and
    :meth:`result` copies the blocks into arrays of the final size one at a time, freeing each:
    the join holds the channels once and a block, not once more in small pieces.
    :attr:`nbytes` is what it holds."""

    def __init__(self, sel: Selection):
        self.sel = sel
        self.blocks: list[list] = [[] for _ in sel.channels]  # per channel: [(columns dict, rows filled)]
        self.anchors = 0
        self.counts = Counts()
        self.nbytes = 0

    def _block(self, k: int, width: int) -> dict:
        c = self.sel.channels[k]
        # blocks double from 4 k rows up to COLLECT_BLOCK_BYTES: a short recording holds little
        have = self.blocks[k][-1][0]["data"].shape[0] if self.blocks[k] else 1 << 11
        rows = max(1 << 12, min(2 * have, COLLECT_BLOCK_BYTES // max(width, 1)))
        cols = {"t_ns": np.empty(rows, np.int64) if c.times else None, "id": np.empty(rows, np.uint32) if len(c.ids) > 1 else None,
                "flags": np.empty(rows, np.uint8) if c.meta else None, "length": np.empty(rows, np.uint8) if c.meta else None,
                "data": np.zeros((rows, width), np.uint8), "before": np.empty(rows, np.int64) if c.ordered else None}
        self.nbytes += sum(a.nbytes for a in cols.values() if a is not None)
        self.blocks[k].append([cols, 0])
        return self.blocks[k][-1]

    def add(self, piece: Piece) -> None:
        for k, fr in enumerate(piece.channels):
            m = len(fr)
            if m == 0:
                continue
            if fr.before is not None:
                fr.before += self.anchors
            done = 0
            while done < m:
                blk = self.blocks[k][-1] if self.blocks[k] else None
                if blk is None or blk[1] == blk[0]["data"].shape[0] or blk[0]["data"].shape[1] < fr.data.shape[1]:
                    width = max(fr.data.shape[1], blk[0]["data"].shape[1] if blk is not None else 0)
                    blk = self._block(k, width)
                cols, filled = blk
                take = min(m - done, cols["data"].shape[0] - filled)
                for name in _COLUMNS:
                    col = cols[name]
                    if col is None:
                        continue
                    src = getattr(fr, name)[done:done + take]
                    if name == "data":
                        col[filled:filled + take, :src.shape[1]] = src
                    else:
                        col[filled:filled + take] = src
                blk[1] = filled + take
                done += take
        self.anchors += piece.anchors
        self.counts.add(piece.counts)

    def result(self) -> dict:
        out = {}
        for k, c in enumerate(self.sel.channels):
            blocks, self.blocks[k] = self.blocks[k], []
            if not blocks:
                out[c.name] = _empty(c)
                continue
            n = sum(f for _cols, f in blocks)
            width = max(cols["data"].shape[1] for cols, _f in blocks)
            final = {"t_ns": np.empty(n, np.int64) if c.times else None, "id": np.empty(n, np.uint32) if len(c.ids) > 1 else None,
                     "flags": np.empty(n, np.uint8) if c.meta else None, "length": np.empty(n, np.uint8) if c.meta else None,
                     "data": np.zeros((n, width), np.uint8), "before": np.empty(n, np.int64) if c.ordered else None}
            o = 0
            while blocks:
                cols, f = blocks.pop(0)
                for name, col in final.items():
                    if col is None:
                        continue
                    if name == "data":
                        col[o:o + f, :cols["data"].shape[1]] = cols["data"][:f]
                    else:
                        col[o:o + f] = cols[name][:f]
                o += f
                del cols
            if final["id"] is None:
                final["id"] = np.broadcast_to(np.uint32(c.ids[0]), (n,))
            out[c.name] = Frames(**final)
        self.nbytes = 0
        return out


def channels_of(frames: Frames, sel: Selection) -> tuple[dict, Counts]:
    """What reading ``sel`` from a recording would give, from frames already held whole: one
    :class:`Frames` per channel and the counts (the same as :func:`gather` over the file)."""
    fl = np.asarray(frames.flags, np.uint8)
    piece = gather([(np.asarray(frames.t_ns, np.int64), np.asarray(frames.id, np.uint32), fl, np.asarray(frames.length, np.uint8),
                     frames.data[np.arange(frames.data.shape[1])[None, :] < np.asarray(frames.length)[:, None]])], sel)
    col = Collector(sel)
    col.add(piece)
    return col.result(), col.counts
