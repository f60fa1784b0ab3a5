"""Bit timing and bus load: the worst-case length of each frame with bit stuffing, and the load
the bench's messages put on each bus at a given bit rate (``hil protocol``)."""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import numpy as np

from hil.core import kernels
from hil.errors import UsageError
from hil.protocol import wire


def classic_frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case length in bits of a classic CAN data frame with ``dlc`` bytes, including the
    3-bit interframe space. Stuffable part (SOF .. CRC): 34 + 8 dlc bits (standard id), 54 + 8 dlc
    (extended); worst-case stuffing adds floor((g - 1) / 4) bits (Davis et al., 2007); then CRC
    delimiter, ACK slot and delimiter, 7-bit EOF and 3-bit IFS (13 bits) are never stuffed."""
    g = (54 if extended else 34) + 8 * dlc
    return g + (g - 1) // 4 + 13


FD_DLC_BYTES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def fd_frame_bits(n_bytes: int) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD frame with bit-rate switch and a
    standard id (ISO 11898-1:2015), an approximation documented here:
    arbitration phase SOF, id 11, RRS, IDE, FDF, res, BRS = 17 bits, +4 dynamic stuff bits;
    data phase ESI, DLC (5) + 8 n data bits with dynamic stuffing at worst one bit per 4,
    the stuff count (4) and CRC (17 up to 16 bytes, 21 above) with one fixed stuff bit per 4 bits
    (+1 before the stuff count), the CRC delimiter; back at the nominal rate ACK slot, ACK
    delimiter, EOF 7 and IFS 3 (12 bits)."""
    if n_bytes not in FD_DLC_BYTES:
        raise UsageError(f"n_bytes: expected a CAN FD length {FD_DLC_BYTES}, but got {n_bytes!r}")
    arb = 17 + 4 + 12
    g = 5 + 8 * n_bytes
    crc = 17 if n_bytes <= 16 else 21
    data = g + g // 4 + (4 + crc) + math.ceil((4 + crc) / 4) + 1
    return arb, data


@dataclass(frozen=True)
class StreamLoad:
    name: str
    frame_id: int
    fd: bool
    board_facing: bool
    frames_per_s: float
    bits_nominal: int  # worst case per frame at the nominal bit rate
    bits_data: int  # worst case per frame at the data bit rate (CAN FD only)
    why: str

    def seconds_per_frame(self, bitrate: float, data_bitrate: float) -> float:
        return self.bits_nominal / bitrate + (self.bits_data / data_bitrate if self.fd else 0.0)

    def load(self, bitrate: float, data_bitrate: float) -> float:
        return self.frames_per_s * self.seconds_per_frame(bitrate, data_bitrate)


def _every(n: int) -> str:
    return "one per envelope frame" if n == 1 else f"one per {n} envelope frames (decimated)"


def stream_loads(sample_rate_hz: float = 10e3, n_demodulators: int = 3, truth_every: int = 10,
                 estimate_every: int = 1, control_per_s: float = 1.0, status_hz: float = 10.0) -> list[StreamLoad]:
    """The messages of a bench run and their rates (see protocols/README.md)."""
    db = wire.database()
    env_fps = sample_rate_hz / wire.SAMPLES_PER_ENVELOPE
    rows = []

    def add(name, fps, board, why):
        m = db.get_message_by_name(name)
        if m.is_fd:
            nb, db_ = fd_frame_bits(m.length)
        else:
            nb, db_ = classic_frame_bits(m.length), 0
        rows.append(StreamLoad(name, m.frame_id, bool(m.is_fd), board, fps, nb, db_, why))

    add(wire.CONTROL, control_per_s, True, "classic: the board receives it (eCAN has no FD); event-driven, budgeted at 1/s")
    add(wire.ENVELOPE, env_fps, True, f"classic: board-facing; {wire.SAMPLES_PER_ENVELOPE} samples per 8-byte frame")
    add(wire.heartbeat_name("BOARD"), status_hz, True, "classic: sent by the board")
    add(wire.status_name("BOARD"), status_hz * len(wire.status_pages("BOARD")), True, f"classic: sent by the board, {len(wire.status_pages('BOARD'))} pages")
    add("ESTIMATE_BOARD", env_fps / wire.BOARD_ESTIMATE_EVERY, True,
        f"classic: the board's float32 loop, one per {wire.BOARD_ESTIMATE_EVERY} envelope frames (eCAN has no FD)")
    add(wire.TRUTH, env_fps / truth_every, False, "CAN FD, bench-internal: 32-bit angle+speed x2 do not fit 8 bytes; " + _every(truth_every))
    for k in range(n_demodulators):
        add(wire.estimate_name(k), env_fps / estimate_every, False,
            "CAN FD, bench-internal: 32-bit position+velocity+acceleration x2 per 32-byte frame; " + _every(estimate_every))
    for node in ("DEMOD", "LOGGER"):  # BENCH sends only CONTROL; SIM is not on the bus when a board is
        add(wire.heartbeat_name(node), status_hz, False, "classic, PC node: on the internal channel")
        add(wire.status_name(node), status_hz * len(wire.status_pages(node)), False,
            f"classic, PC node, {len(wire.status_pages(node))} pages: on the internal channel")
    return rows


# --- measured from recorded frames ----------------------------------------------------------------

#: SocketCAN error-frame classes (linux/can/error.h, in the error frame's id) that are a change of
#: the controller's state: warning/passive levels (CRTL), bus-off, restarted after bus-off
CAN_ERR_CRTL, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x004, 0x040, 0x100


def frame_bits(length, fd, extended) -> tuple[np.ndarray, np.ndarray]:
    """Worst-case (nominal-rate, data-rate) bits of each frame, as :func:`classic_frame_bits` and
    :func:`fd_frame_bits` count them (vectorised over whole recordings)."""
    length = np.asarray(length, np.int64)
    fd = np.asarray(fd, bool)
    extended = np.asarray(extended, bool)
    g = np.where(extended, 54, 34) + 8 * np.clip(length, 0, 8)
    classic = g + (g - 1) // 4 + 13
    fd_nom = np.full(length.shape, 17 + 4 + 12) + np.where(extended, 18, 0)  # an extended id: 18 more arbitration bits
    gd = 5 + 8 * length
    crc = np.where(length <= 16, 17, 21)
    fd_data = gd + gd // 4 + (4 + crc) + -(-(4 + crc) // 4) + 1
    return np.where(fd, fd_nom, classic), np.where(fd, fd_data, 0)


@functools.cache
def _busy_table(bitrate: float, data_bitrate: float) -> np.ndarray:
    """Seconds on the bus of a frame by (FD, extended) and payload length (:func:`frame_bits` at
    the bit rates), looked up per frame instead of counted: the bits depend on nothing else."""
    n = np.arange(65)
    out = np.empty((4, 65))
    for k, (fd, ext) in enumerate(((False, False), (False, True), (True, False), (True, True))):
        nom, dat = frame_bits(n, np.full(65, fd), np.full(65, ext))
        out[k] = nom / bitrate + dat / data_bitrate
    return out


@dataclass
class Chunk:
    """What a run of consecutive frames (a chunk of a recording) put on the bus: the part of
    :class:`MeasuredBus` made from it alone, so chunks are measured where they are read (in the
    reading threads) and joined in recording order (:meth:`MeasuredBus.merge`). ``ids``: per id,
    (id, frames, busy seconds, first and last receive time, its inter-arrival times as distinct
    integer nanoseconds, ascending, and how often each came)."""

    t_min: int
    t_max: int
    error_frames: int
    state_changes: int
    bus_off: int
    channels: dict
    ids: list


def measure_chunk(t_ns, frame_id, length, fd, extended, error, bitrate: float, data_bitrate: float,
                  internal: np.ndarray) -> Chunk | None:
    """:class:`Chunk` of these frames (None for none). ``internal``: the bench-internal ids, sorted."""
    t = np.asarray(t_ns, np.int64)
    if t.size == 0:
        return None
    ids = np.asarray(frame_id, np.int64)
    err = np.asarray(error, bool)
    out = Chunk(int(t.min()), int(t.max()), 0, 0, 0, {}, [])
    if err.any():
        e_ids = ids[err]
        out.error_frames = int(e_ids.size)
        out.state_changes = int(((e_ids & (CAN_ERR_CRTL | CAN_ERR_BUSOFF | CAN_ERR_RESTARTED)) != 0).sum())
        out.bus_off = int(((e_ids & CAN_ERR_BUSOFF) != 0).sum())
        ok = ~err
        t, ids = t[ok], ids[ok]
        length, fd, extended = np.asarray(length)[ok], np.asarray(fd)[ok], np.asarray(extended)[ok]
        if t.size == 0:
            return out
    kind = 2 * np.asarray(fd, np.intp) + np.asarray(extended, np.intp)
    table = _busy_table(float(bitrate), float(data_bitrate))
    if int(ids.min()) >= 0 and int(ids.max()) < _GROUPED_IDS:  # standard ids (the common case): compiled
        t_s, busy_s, d, counts = np.empty_like(t), np.empty(t.size), np.empty(max(t.size - 1, 0), np.int64), np.zeros(_GROUPED_IDS, np.int64)
        if kernels.by_id(t, ids, np.asarray(length), kind, table, t_s, busy_s, d, counts):
            present = np.flatnonzero(counts)
            ends = np.cumsum(counts)[present]
            return _by_id(out, present, ends - counts[present], ends, t_s, busy_s, d, internal)
    busy = table[kind, np.clip(np.asarray(length, np.intp), 0, 64)]
    # one stable sort by id (arrival order kept within an id), then each id is a run of it
    # (as uint16 where every id fits: numpy's stable sort is then a radix sort, ~10x faster)
    order = np.argsort(ids.astype(np.uint16) if int(ids.max()) < (1 << 16) and int(ids.min()) >= 0 else ids, kind="stable")
    ids_s, t_s, busy_s = ids[order], t[order], busy[order]
    starts = np.flatnonzero(np.r_[True, ids_s[1:] != ids_s[:-1]])
    ends = np.r_[starts[1:], ids_s.size]
    d = np.diff(t_s)  # within an id's run, its inter-arrival times (the one across two ids is never read)
    late = np.flatnonzero(d < 0)
    if late.size:  # arrival order is time order but for the odd late frame: those ids' times sorted
        same = ids_s[late] == ids_s[late + 1]
        for i in np.unique(ids_s[late[same]]).tolist():
            a = int(np.searchsorted(ids_s, i))
            b = int(np.searchsorted(ids_s, i, side="right"))
            t_s[a:b] = np.sort(t_s[a:b])
        if same.any():
            d = np.diff(t_s)
    return _by_id(out, ids_s[starts], starts, ends, t_s, busy_s, d, internal)


#: ids below this are grouped by a compiled counting sort (kernels.by_id): every standard one
_GROUPED_IDS = 2048


def _by_id(out: Chunk, ids: np.ndarray, starts: np.ndarray, ends: np.ndarray, t_s: np.ndarray, busy_s: np.ndarray, d: np.ndarray,
           internal: np.ndarray) -> Chunk:
    """``out`` with its channels and ids, from the frames grouped by id: id ``ids[k]``'s are
    ``starts[k]:ends[k]`` of the times ``t_s``, bus seconds ``busy_s`` and inter-arrival
    nanoseconds ``d``."""
    busy_id = np.add.reduceat(busy_s, starts)
    internal_id = np.isin(ids, internal)
    counts = ends - starts
    for name, sel in (("board-facing", ~internal_id), ("bench-internal", internal_id)):
        out.channels[name] = (int(counts[sel].sum()), float(busy_id[sel].sum()))
    for i, a, b, busy_i in zip(ids.tolist(), starts.tolist(), ends.tolist(), busy_id.tolist()):
        out.ids.append((i, b - a, busy_i, int(t_s[a]), int(t_s[b - 1]), *np.unique(d[a:b - 1], return_counts=True)))
    return out


#: distinct values an id's inter-arrival histogram holds exactly (16 MB); past this its bins are
#: merged in pairs, as often as it takes (a recording whose times jitter over more than a
#: millisecond at nanosecond resolution, for hours)
INTERVAL_VALUES = 1 << 20


class Intervals:
    """An id's inter-arrival times as a histogram of integer nanoseconds (distinct values and how
    often each came), not one value per frame: an hour's ENVELOPE stream is 18 M intervals but,
    from a periodic sender, a few thousand distinct ones. Exact (the recording's resolution) while
    it holds up to :data:`INTERVAL_VALUES` values; past that, ``shift`` bits of resolution are
    given up (bins of ``2**shift`` ns). Chunks' histograms are gathered and merged every so often."""

    __slots__ = ("values", "counts", "shift", "_pending", "_pending_n")

    def __init__(self):
        self.values, self.counts, self.shift = np.zeros(0, np.int64), np.zeros(0, np.int64), 0
        self._pending: list = []
        self._pending_n = 0

    def add(self, values: np.ndarray, counts: np.ndarray) -> None:
        """Intervals ``values`` (ns, full resolution) that came ``counts`` times."""
        if values.size == 0:
            return
        self._pending.append((values >> self.shift if self.shift else values, counts))
        self._pending_n += int(values.size)
        if self._pending_n >= max(self.values.size, 1 << 16) or len(self._pending) >= 1024:
            self.merge()

    def merge(self) -> None:
        """The gathered histograms merged into one (distinct values ascending)."""
        if not self._pending:
            return
        v = np.concatenate([self.values] + [p[0] for p in self._pending])
        c = np.concatenate([self.counts] + [p[1] for p in self._pending])
        self._pending, self._pending_n = [], 0
        order = np.argsort(v, kind="stable")
        v, c = v[order], c[order]
        while True:
            first = np.flatnonzero(np.r_[True, v[1:] != v[:-1]])
            v, c = v[first], np.add.reduceat(c, first)
            if v.size <= INTERVAL_VALUES:
                break
            v >>= 1  # bins twice as wide: a floor, so the values stay in order (negative ones too)
            self.shift += 1
        self.values, self.counts = v, c


def _quantile(x: np.ndarray, counts: np.ndarray, n: int, q: float) -> float:
    """numpy's default (linear) quantile ``q`` of the ``n`` values ``x`` (ascending) repeated
    ``counts`` times."""
    cum = np.cumsum(counts)
    pos = q * (n - 1)
    lo = int(math.floor(pos))
    hi = min(lo + 1, n - 1)
    a, b = (float(x[j]) for j in np.searchsorted(cum, [lo, hi], side="right"))
    return a + (b - a) * (pos - lo)


class MeasuredBus:
    """:func:`measured`, a batch of frames at a time (a recording of any length is streamed): the
    per-id counts, times and bits are summed; the inter-arrival times are kept as a histogram of
    integer nanoseconds (:class:`Intervals`) for the median and percentiles. Batches are
    measured here (:meth:`add`) or where they were read (:func:`measure_chunk`, then
    :meth:`merge` in order)."""

    def __init__(self, bitrate: float, data_bitrate: float, internal_ids: frozenset = frozenset()):
        self.bitrate, self.data_bitrate = bitrate, data_bitrate
        self.internal = np.array(sorted(internal_ids), np.int64)
        self.t_min = self.t_max = None
        self._ids: dict[int, dict] = {}
        self._channels = {"board-facing": [0, 0.0], "bench-internal": [0, 0.0]}  # frames, busy seconds
        self.error_frames = self.state_changes = self.bus_off = 0
        self._result: dict | None = None

    def measure(self, t_ns, frame_id, length, fd, extended, error) -> Chunk | None:
        """:func:`measure_chunk` at this bus's rates (safe in any thread: it changes nothing here)."""
        return measure_chunk(t_ns, frame_id, length, fd, extended, error, self.bitrate, self.data_bitrate, self.internal)

    def add(self, t_ns, frame_id, length, fd, extended, error) -> None:
        self.merge(self.measure(t_ns, frame_id, length, fd, extended, error))

    def merge(self, c: Chunk | None) -> None:
        """The frames of ``c``, which come after every frame merged before."""
        if c is None:
            return
        if self._result is not None:
            raise RuntimeError("measured bus: frames merged after its result was taken (result() ends the measuring)")
        self.t_min = c.t_min if self.t_min is None else min(self.t_min, c.t_min)
        self.t_max = c.t_max if self.t_max is None else max(self.t_max, c.t_max)
        self.error_frames += c.error_frames
        self.state_changes += c.state_changes
        self.bus_off += c.bus_off
        for name, (n, busy) in c.channels.items():
            self._channels[name][0] += n
            self._channels[name][1] += busy
        for i, n, busy_i, first, last, values, counts in c.ids:
            row = self._ids.setdefault(i, {"frames": 0, "busy_s": 0.0, "first": first, "last": None, "intervals": Intervals()})
            prev = row["last"]
            if prev is not None:  # the interval across the two chunks
                row["intervals"].add(np.array([first - prev], np.int64), np.ones(1, np.int64))
            row["intervals"].add(values, counts)
            row["frames"] += n
            row["busy_s"] += busy_i
            row["last"] = last

    def result(self) -> dict:
        """What was measured (the same dict if asked again: taking it ends the measuring, and lets
        the inter-arrival histograms go)."""
        if self._result is None:
            self._result = self._compute()
        return copy.deepcopy(self._result)

    def _compute(self) -> dict:
        span_s = (self.t_max - self.t_min) / 1e9 if self.t_min is not None else 0.0
        per_id = {}
        for i in sorted(self._ids):
            r = self._ids[i]
            n, first, last = r["frames"], r["first"], r["last"]
            rate = (n - 1) / ((last - first) / 1e9) if n > 1 and last > first else None
            # load: the stream's share of the bus while it is sent (its rate times its bits), what
            # hil protocol budgets; share: its part of the whole recording's time (a stream that
            # starts late, or a recording that starts before the run, makes the two differ)
            row = {"frames": n, "rate_hz": rate,
                   "load": rate * r["busy_s"] / n if rate is not None else (r["busy_s"] / span_s if span_s > 0 else None),
                   "share": r["busy_s"] / span_s if span_s > 0 else None}
            if n > 2:
                row.update(_period_stats(r["intervals"]))
            r["intervals"] = None
            per_id[f"0x{i:03x}"] = row
        channels = {name: {"frames": n, "load": busy / span_s if span_s > 0 else None, "bitrate": self.bitrate,
                           "data_bitrate": self.data_bitrate}
                    for name, (n, busy) in self._channels.items() if n}
        return {"span_s": span_s, "by_id": per_id, "channels": channels, "error_frames": self.error_frames,
                "state_changes": self.state_changes, "bus_off": self.bus_off}


def _period_stats(iv: Intervals) -> dict:
    """Median, standard deviation and jitter (p99 and largest deviation from the median) of an
    id's inter-arrival times, from their histogram: numpy's (linear) median and percentile of the
    nanosecond values, and their standard deviation, in float64 (bins of more than a nanosecond
    stand for their centres); ``period_resolution_s``, the histogram's bin (1 ns: exact)."""
    iv.merge()
    width = 1 << iv.shift
    x = iv.values.astype(np.float64) * width + (width - 1) / 2
    c = iv.counts
    n = int(c.sum())
    mean = float(np.dot(c, x)) / n
    std = math.sqrt(float(np.dot(c, np.square(x - mean))) / n)
    med = _quantile(x, c, n, 0.5)
    dev = np.abs(x - med)
    order = np.argsort(dev, kind="stable")
    return {"period_median_s": med / 1e9, "jitter_p99_s": _quantile(dev[order], c[order], n, 0.99) / 1e9,
            "jitter_max_s": float(dev.max()) / 1e9, "period_std_s": std / 1e9, "period_resolution_s": width / 1e9}


def measured(t_ns, frame_id, length, fd, extended, error, bitrate: float, data_bitrate: float,
             internal_ids: frozenset = frozenset()) -> dict:
    """What a recording's frames put on the bus, measured: per message id its count, rate, load
    while sent (rate x bits, what hil protocol budgets), share of the recording and jitter
    (inter-arrival times against their median), per channel (board-facing, bench-internal)
    the bus load at the bit rates (worst-case bits with stuffing, as ``hil protocol`` counts
    them), and error frames and controller state changes counted."""
    m = MeasuredBus(bitrate, data_bitrate, internal_ids)
    m.add(t_ns, frame_id, length, fd, extended, error)
    return m.result()


def beside_budget(m: dict, loads: list[StreamLoad]) -> dict:
    """``m`` (:meth:`MeasuredBus.result`) with the DBC's budget beside what was measured: each
    message's budgeted rate and load (``stream_loads``, at the bit rates ``m`` was measured at) and
    each channel's budgeted load (of the streams the recording has), so a stream sent too often or
    too seldom stands out."""
    out = dict(m, by_id={k: dict(v) for k, v in m["by_id"].items()}, channels={k: dict(v) for k, v in m["channels"].items()})
    rates = next(iter(m["channels"].values()), None)
    if rates is None:
        return out
    bitrate, data_bitrate = rates["bitrate"], rates["data_bitrate"]
    # only the streams the recording has: a run without a board has no board's frames to budget
    seen = [r for r in loads if f"0x{r.frame_id:03x}" in out["by_id"]]
    for r in seen:
        row = out["by_id"][f"0x{r.frame_id:03x}"]
        row["budget_rate_hz"] = r.frames_per_s
        row["budget_load"] = r.load(bitrate, data_bitrate)
    for name, board in (("board-facing", True), ("bench-internal", False)):
        if name in out["channels"]:
            out["channels"][name]["budget_load"] = sum(r.load(bitrate, data_bitrate) for r in seen if r.board_facing == board)
    return out
