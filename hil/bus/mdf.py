"""ASAM MDF4 (.mf4) bus logging, written in batches (asammdf, the only asammdf import; the
optional extra ``hil[mdf]``).

The layout is the ASAM CAN bus-logging one (:func:`data_frame`: ``CAN_DataFrame`` channel
groups on a CAN bus source, one per payload width, with the DBC attached to it), field for field the one python-can's MF4
writer and reader use (tests/test_mdf.py reads our files with python-can's reader), so asammdf's own ``extract_bus_logging`` with the DBC decodes every
signal, CANape and asammdf's GUI show the bus as a bus, and ``hil import F.mf4`` reads it back
(vectorised, a channel group at a time). python-can writes one frame per asammdf call, which takes hours for an hour
of bus; here 128 Ki frames are one call, and every asammdf call runs in a thread of its own
while the caller reads on. Beside the bus, channel groups of decoded values a user plots without
a DBC (each demodulator's position, velocity, acceleration and status, the truth), handed over a
slice at a time. The data blocks are plain by default (``COMPRESSION``).
"""

from __future__ import annotations

import collections
import contextlib
import functools
import hashlib
import io
import json
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from hil.errors import UsageError

EXTRA = "pip install 'hil[mdf]'"
#: the payload widths of the CAN_DataFrame groups: a frame goes to the narrowest that holds it (the
#: CAN FD lengths from 8 on), so an 8-byte ENVELOPE frame costs 25 bytes a record, not 81; each
#: message id (one length in a DBC) lands in one group, and readers merge the groups by time as
#: python-can's MF4 reader and asammdf's extract_bus_logging do
WIDTHS = (8, 12, 16, 20, 24, 32, 48, 64)
#: samples of a decoded group handed to asammdf at a time
GROUP_SLICE = 1 << 20
#: MDF 4.10 data blocks as asammdf's save writes them: plain (DT, what every MDF4 reader reads and
#: asammdf's own default) or deflated (DZ). Measured on a 1 h hil-3 recording (74 M frames, the
#: decoded groups with it), this machine quiet: none 93-97 s and 5.8 GB, deflate 121-136 s and 3.5 GB;
#: the deflate of every block (~40 s, one thread) is most of the difference. Transposition before
#: deflate (2) measured 4x slower at 0.25 h; zstd and LZ4 need MDF 4.30, which older readers refuse.
COMPRESSION = {"none": 0, "deflate": 1}
#: asammdf calls that may wait for the writer's thread (each holds ~6-60 MB of records)
INFLIGHT = 2
#: frames gathered before they are made records and handed to asammdf (one call per payload
#: width): each call costs ~0.7 ms whatever its size (measured: 14 454 calls of ~500 frames took
#: 11 s of a 0.1 h export), and so does making a batch's records (72 360 calls of ~1000 frames:
#: 55 s of a 1 h export), so a recording's /can/frames batches are taken 128 Ki frames at a time
FRAME_BATCH = 1 << 17


@functools.cache
def data_frame(width: int) -> np.dtype:
    """One CAN data frame of the ASAM MDF4 bus-logging layout, with ``width`` data bytes."""
    return np.dtype([("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "<u1"),
                     ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", f"({width},)u1"),
                     ("CAN_DataFrame.Dir", "<u1"), ("CAN_DataFrame.EDL", "<u1"), ("CAN_DataFrame.BRS", "<u1"),
                     ("CAN_DataFrame.ESI", "<u1")])


#: CAN FD payload lengths -> DLC codes (ISO 11898-1)
_FD_DLC = np.zeros(65, np.uint8)
for _dlc, _n in enumerate((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)):
    _FD_DLC[_n] = _dlc


@contextlib.contextmanager
def _quiet():
    """asammdf 8.8 prints a throughput line to stdout when it reads its own data back for longer
    than 10 s (an hour's export does): it would break ``--json``'s one JSON document."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def _asammdf():
    try:
        import asammdf
        from asammdf.blocks import v4_constants
    except ImportError:
        raise UsageError(f"MDF4: expected the mdf extra ({EXTRA}), but asammdf is not installed") from None
    return asammdf, v4_constants


def require() -> None:
    _asammdf()


class MF4Writer:
    """``with MF4Writer(path, dbc_path, start_ns) as w: w.write_frames(t_ns, id, flags, length, payload, start)``
    for each batch (columns as a recording's ``/can/frames`` batch stores them), then
    ``w.add_group(name, t_ns, {channel: (values, unit) or (raw, unit, lsb)})`` for decoded values."""

    def __init__(self, path, dbc_path, start_ns: int, flag_fd: int, flag_brs: int, flag_extended: int, compression: str = "none"):
        if compression not in COMPRESSION:
            raise ValueError(f"compression {compression!r}: expected one of {', '.join(COMPRESSION)}")
        am, c = _asammdf()
        self.compression = compression
        self._am, self.path = am, Path(path)
        self._flags = (flag_fd, flag_brs, flag_extended)
        self.start_ns = int(start_ns)
        self._mdf = am.MDF(version="4.10")
        self._mdf.header.start_time = datetime.fromtimestamp(self.start_ns / 1e9, UTC)
        self._dbc = Path(dbc_path).read_bytes()
        self._dbc_name = Path(dbc_path).name
        self._source = am.Source(name="hil", path="hil", comment="hil bench", source_type=c.SOURCE_BUS, bus_type=c.BUS_TYPE_CAN)
        self._groups: dict[int, int] = {}  # payload width -> channel group index
        self._pending: list = []  # frames' columns not yet handed to asammdf
        self._pending_n = 0
        self.frames = 0
        # every asammdf call is made in this one thread, in order, while the caller makes the next
        # records or reads on: an export is otherwise one core's work on a two-core machine
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mf4-write")
        self._inflight: collections.deque = collections.deque()

    def _submit(self, fn, *args) -> None:
        """``fn(*args)`` in the writer's thread, after what was submitted before; at most
        INFLIGHT calls wait (each holds its records), and an error in one is raised here."""
        self._inflight.append(self._pool.submit(fn, *args))
        while len(self._inflight) > INFLIGHT:
            self._inflight.popleft().result()

    def _drain(self) -> None:
        while self._inflight:
            self._inflight.popleft().result()

    def _group(self, width: int) -> int:
        if width not in self._groups:
            # the DBC is attached to the first group's frame channel (where python-can's writer puts it)
            attachment = (self._dbc, self._dbc_name, hashlib.md5(self._dbc).digest()) if not self._groups else None
            self._mdf.append(self._am.Signal(name="CAN_DataFrame", samples=np.array([], dtype=data_frame(width)),
                                             timestamps=np.array([], dtype="<f8"), attachment=attachment, source=self._source))
            self._groups[width] = len(self._mdf.groups) - 1
        return self._groups[width]

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.abort()

    def write_frames(self, t_ns, frame_id, flags, length, payload, start) -> None:
        """Frames as columns: receive times (ns), ids, flags, payload lengths, and their payloads as
        one flat uint8 array with each frame's offset in it (``start``): a recording's batch as it
        is stored, so no (frames x 64) padded copy is made on the way. The columns are copied (the
        caller may reuse them) and turned into records FRAME_BATCH frames at a time."""
        n = int(np.asarray(t_ns).size)
        if n == 0:
            return
        self._pending.append((np.array(t_ns, np.int64), np.array(frame_id, np.uint32), np.array(flags, np.uint8),
                              np.minimum(np.asarray(length, np.uint8), 64), np.array(payload, np.uint8), np.array(start, np.int64)))
        self._pending_n += n
        self.frames += n
        if self._pending_n >= FRAME_BATCH:
            self._flush()

    def _flush(self) -> None:
        parts, self._pending, self._pending_n = self._pending, [], 0
        if parts:
            self._submit(self._write_parts, parts)

    def _write_parts(self, parts: list) -> None:
        """Frames' columns as CAN_DataFrame records, one asammdf call per payload width."""
        t_ns, frame_id, flags, length = (np.concatenate([p[k] for p in parts]) for k in range(4))
        # the payloads one after the other, followed by 64 zeros: every frame's bytes as one item of its group's width
        shift = np.cumsum([0] + [p[4].size for p in parts[:-1]])
        start = np.concatenate([p[5] + o for p, o in zip(parts, shift.tolist())])
        padded = np.concatenate([p[4] for p in parts] + [np.zeros(64, np.uint8)])
        fd_bit, brs_bit, ext_bit = self._flags
        t_s = (t_ns - self.start_ns) / 1e9
        cls = np.searchsorted(WIDTHS, length)  # the narrowest width that holds each frame
        present = np.flatnonzero(np.bincount(cls, minlength=len(WIDTHS)))
        for k in present.tolist():
            sel = np.flatnonzero(cls == k) if present.size > 1 else slice(None)
            width = WIDTHS[k]
            f, ln = flags[sel], length[sel]
            n_k = int(ln.size)
            fd = (f & fd_bit) != 0
            rec = np.zeros(n_k, dtype=data_frame(width))
            rec["CAN_DataFrame.BusChannel"] = 1
            rec["CAN_DataFrame.ID"] = frame_id[sel]
            rec["CAN_DataFrame.IDE"] = (f & ext_bit) != 0
            rec["CAN_DataFrame.DataLength"] = ln
            rec["CAN_DataFrame.DLC"] = np.where(fd, _FD_DLC[ln], ln)
            items = np.ndarray((padded.size - width + 1,), np.dtype((np.void, width)), padded, 0, (1,))
            rows = items[start[sel]].view(np.uint8).reshape(n_k, width)
            short = np.flatnonzero(ln < width)
            if short.size:  # the item ran into the next frame's bytes: zero them, as the frame has none there
                rows[short] = np.where(np.arange(width)[None, :] < ln[short, None], rows[short], 0)
            rec["CAN_DataFrame.DataBytes"] = rows
            rec["CAN_DataFrame.EDL"] = fd
            rec["CAN_DataFrame.BRS"] = fd & ((f & brs_bit) != 0)
            self._mdf.extend(self._group(width), [(t_s[sel], None), (rec, None)])

    def add_group(self, name: str, t_ns, channels: dict, comment: str = "") -> None:
        """One channel group of decoded values on its own time base (receive times, ns), handed to
        asammdf a slice at a time: a whole hour at once would be copied into one record array.
        ``t_ns`` and the values may be anything sliced to arrays (a
        :class:`hil.recording.model.Column`): each slice is made here while the writer's thread
        stores the one before."""
        n = len(t_ns)
        if not channels or not n:
            return
        self._flush()  # the bus's groups first, in the order they were made
        # (values, unit) or (raw integers, unit, LSB): the latter stored as the wire carries them,
        # with MDF's linear conversion to the physical value (half the bytes of a float64)
        cols = [(f"{name}.{ch}", spec[0], spec[1], spec[2] if len(spec) > 2 else None) for ch, spec in channels.items()]
        for a in range(0, n, GROUP_SLICE):
            part = slice(a, a + GROUP_SLICE)
            t_s = (np.asarray(t_ns[part], np.int64) - self.start_ns) / 1e9
            values = [np.asarray(v[part]) for _, v, _, _ in cols]
            self._submit(self._add_slice, a == 0, name, comment, cols, t_s, values)

    def _add_slice(self, first: bool, name: str, comment: str, cols: list, t_s, values: list) -> None:
        if first:
            self._mdf.append([self._am.Signal(samples=v, timestamps=t_s, name=n, unit=unit,
                                              conversion=None if lsb is None else {"a": float(lsb), "b": 0.0})
                              for (n, _, unit, lsb), v in zip(cols, values)],
                             comment=comment or name, common_timebase=True)
            self._decoded_group = len(self._mdf.groups) - 1
        else:
            self._mdf.extend(self._decoded_group, [(t_s, None)] + [(v, None) for v in values])

    def attach_json(self, name: str, value) -> None:
        data = json.dumps(value, indent=1, default=str).encode()
        self._flush()
        self._drain()
        self._mdf.attach(data, file_name=name, comment=name, embedded=True)

    def close(self) -> None:
        self._flush()
        self._drain()
        self._pool.shutdown()
        with _quiet():
            self._mdf.save(self.path, overwrite=True, compression=COMPRESSION[self.compression])
        self._mdf.close()

    def abort(self) -> None:
        """Nothing written: an interrupted export leaves no partial file."""
        for f in self._inflight:
            f.cancel()
        self._pool.shutdown(wait=True)  # the call under way ends before the file it writes goes
        self._mdf.close()
        self.path.unlink(missing_ok=True)


def read_frames(path, flag_fd: int, flag_brs: int, flag_extended: int, max_frames: int):
    """The CAN data frames of an MF4 bus-logging file as columns (t_ns, id, flags, length, data),
    in the file's order; a file that is not one is a one-line UsageError."""
    am, c = _asammdf()
    p = Path(path)
    try:
        mdf = am.MDF(str(p))
    except Exception as e:  # noqa: BLE001 - asammdf raises many types for a damaged file
        raise UsageError(f"MDF4: expected a readable .mf4 file, but got {type(e).__name__} in {str(p)!r}: {e}") from None
    with mdf, _quiet():
        start_ns = int(mdf.header.start_time.timestamp() * 1e9)
        cols = []
        total = 0
        for gi, group in enumerate(mdf.groups):
            names = [ch.name for ch in group.channels]
            if "CAN_DataFrame.ID" not in names and "CAN_DataFrame" not in names:
                continue
            try:
                ids = mdf.get("CAN_DataFrame.ID", group=gi)
                t_s = np.asarray(ids.timestamps, float)
                get = lambda name, g=gi: np.asarray(mdf.get(name, group=g).samples)  # noqa: E731
                n = t_s.size
                total += n
                if total > max_frames:
                    raise UsageError(f"MDF4: expected at most {max_frames} frames (the memory budget), but {str(p)!r} holds more")
                data = get("CAN_DataFrame.DataBytes").reshape(n, -1)
                length = get("CAN_DataFrame.DataLength").astype(np.int64)
                ide = get("CAN_DataFrame.IDE").astype(bool)
                edl = get("CAN_DataFrame.EDL").astype(bool) if "CAN_DataFrame.EDL" in names else np.zeros(n, bool)
                brs = get("CAN_DataFrame.BRS").astype(bool) if "CAN_DataFrame.BRS" in names else np.zeros(n, bool)
            except UsageError:
                raise
            except Exception as e:  # noqa: BLE001
                raise UsageError(f"MDF4: expected CAN_DataFrame channels in group {gi} of {str(p)!r}, but got {type(e).__name__}: {e}") from None
            flags = np.where(edl, flag_fd, 0) | np.where(brs & edl, flag_brs, 0) | np.where(ide, flag_extended, 0)
            width = min(data.shape[1], 64)
            d = np.zeros((n, 64), np.uint8)
            d[:, :width] = data[:, :width]
            t_ns = start_ns + np.round(t_s * 1e9).astype(np.int64)
            cols.append((t_ns, np.asarray(ids.samples, np.int64) & 0x1FFFFFFF, flags.astype(np.uint8), np.clip(length, 0, 64), d))
    if not cols:
        raise UsageError(f"MDF4: expected a CAN bus-logging file (a CAN_DataFrame channel group), but {str(p)!r} has none")
    if len(cols) == 1:  # the file's own order (a recording's is arrival order, not always time order)
        return cols[0]
    t = np.concatenate([x[0] for x in cols])
    order = np.argsort(t, kind="stable")  # several groups (several buses): merged by time
    return tuple(np.concatenate([x[k] for x in cols])[order] for k in range(5))
