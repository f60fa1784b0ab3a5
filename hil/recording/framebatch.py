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
"""

from __future__ import annotations

from dataclasses import dataclass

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

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def select(self, mask) -> Frames:
        return Frames(self.t_ns[mask], self.id[mask], self.flags[mask], self.length[mask], self.data[mask])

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


def unpack_columns(buf: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, id, flags, length, concatenated payload bytes) of one batch, as views of ``buf``;
    raises :class:`BatchError` on anything malformed."""
    if len(buf) < HEADER or buf[:4] != MAGIC:
        raise BatchError("not a hil.frames.v1 batch (bad magic)")
    if buf[4] != VERSION:
        raise BatchError(f"hil.frames version {buf[4]} is not supported (expected {VERSION})")
    n = int(np.frombuffer(buf, "<u4", 1, 8)[0])
    # the count is checked against the bytes before anything is sized by it
    fixed = HEADER + n * FIXED_BYTES_PER_FRAME
    if len(buf) < fixed:
        raise BatchError(f"batch of {n} frames needs at least {fixed} bytes, but has {len(buf)} (truncated or damaged)")
    o = HEADER
    t = np.frombuffer(buf, "<i8", n, o)
    o += 8 * n
    ids = np.frombuffer(buf, "<u4", n, o)
    o += 4 * n
    flags = np.frombuffer(buf, np.uint8, n, o)
    o += n
    length = np.frombuffer(buf, np.uint8, n, o)
    o += n
    total = int(length.sum(dtype=np.int64))
    if len(buf) != o + total or (length > MAX_PAYLOAD).any():
        raise BatchError(f"batch of {n} frames: payload bytes {len(buf) - o} do not match the lengths ({total})")
    return t, ids, flags, length, np.frombuffer(buf, np.uint8, total, o)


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
