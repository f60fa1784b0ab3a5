"""A bench run as arrays: what a recording holds once decoded, or what an offline run produced.

Replay, report and tune work on a :class:`Run`, whatever it came from. Sample times are
``sample_index / sample_rate_hz`` (the counter, never the arrival time); receive times are integer
nanoseconds.

The long columns of a run decoded from a recording are :class:`Column` objects rather than
arrays: an hour at 10 kHz is 36 M samples, 288 MB per float64 column, and a run has a dozen of
them. A column computes its values from what the recording holds (the frames' payload rows, the
scenario's trajectory) for the elements asked for, with the same floating-point operations the
whole array would be computed with, so a slice of a column is bit for bit the slice of the array.
Index it (``col[a:b]``, ``col[mask]``, ``col[k]``) or take it whole with ``np.asarray(col)``;
:func:`blocks` walks any array-like a slice at a time, which is how the report and replay read an
hour in bounded memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil.core.resolver import electrical


class Column(np.lib.mixins.NDArrayOperatorsMixin):
    """A 1-D array computed a slice at a time (subclasses define ``_range(a, b)``, the elements
    a..b-1, and may define ``_take(indices)``). Operators, numpy functions and ndarray methods
    work on it as on the array (they make it whole first: what reads a long run in blocks slices
    it instead)."""

    dtype = np.dtype(np.float64)
    ndim = 1

    def __init__(self, n: int):
        self.n = int(n)

    def __len__(self) -> int:
        return self.n

    @property
    def size(self) -> int:
        return self.n

    @property
    def shape(self) -> tuple:
        return (self.n,)

    def _range(self, a: int, b: int) -> np.ndarray:
        raise NotImplementedError

    def _take(self, k: np.ndarray) -> np.ndarray:
        """Elements at sorted or unsorted indices ``k`` (default: through the range they span)."""
        if k.size == 0:
            return np.zeros(0, self.dtype)
        lo, hi = int(k.min()), int(k.max()) + 1
        return self._range(lo, hi)[k - lo]

    def __getitem__(self, key):
        if isinstance(key, (int, np.integer)):
            k = int(key) + (self.n if key < 0 else 0)
            if not 0 <= k < self.n:
                raise IndexError(f"index {int(key)} out of range for a column of {self.n}")
            return self._range(k, k + 1)[0]
        if isinstance(key, slice):
            a, b, step = key.indices(self.n)
            if step == 1:
                return self._range(a, max(a, b))
            return self._take(np.arange(a, b, step, dtype=np.int64))
        k = np.asarray(key)
        if k.dtype == bool:
            if k.shape != (self.n,):
                raise IndexError(f"boolean index of shape {k.shape} for a column of {self.n}")
            k = np.flatnonzero(k)
        k = k.astype(np.int64, copy=False)
        if k.size and (int(k.min()) < -self.n or int(k.max()) >= self.n):
            raise IndexError(f"index out of range for a column of {self.n}")
        return self._take(np.where(k < 0, k + self.n, k))

    def __array__(self, dtype=None, copy=None):
        out = self._range(0, self.n)
        return out if dtype is None else out.astype(dtype, copy=False)

    def tolist(self) -> list:
        return np.asarray(self).tolist()

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        inputs = tuple(np.asarray(x) if isinstance(x, Column) else x for x in inputs)
        if "out" in kwargs:
            kwargs["out"] = tuple(np.asarray(x) if isinstance(x, Column) else x for x in kwargs["out"])
        return getattr(ufunc, method)(*inputs, **kwargs)

    def __getattr__(self, name: str):
        if name.startswith("_") or name in ("n", "dtype", "a", "b", "e", "rows", "frames", "index", "word"):
            raise AttributeError(name)
        return getattr(np.asarray(self), name)  # an ndarray method (min, astype, ...) on the whole array

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.n} x {self.dtype})"


class Arange(Column):
    """``start, start + 1, ...`` (int64): the sample indices of a run without gaps."""

    dtype = np.dtype(np.int64)

    def __init__(self, start: int, n: int):
        super().__init__(n)
        self.start = int(start)

    def _range(self, a, b):
        return np.arange(self.start + a, self.start + b, dtype=np.int64)

    def _take(self, k):
        return self.start + k


class Stepped(Column):
    """``start, start + step, ...`` (int64)."""

    dtype = np.dtype(np.int64)

    def __init__(self, start: int, n: int, step: int):
        super().__init__(n)
        self.start, self.step = int(start), int(step)

    def _range(self, a, b):
        return self.start + self.step * np.arange(a, b, dtype=np.int64)

    def _take(self, k):
        return self.start + self.step * k


class Pairs(Column):
    """Two values per frame in sample order, ``a[0], b[0], a[1], b[1], ...``, of the frames at
    ``frames`` (positions in ``a`` and ``b``; None: ``first``, ``first + 1``, ...), as
    ``raw * scale + offset`` when a scale is given (the float64 operations of
    :func:`hil.protocol.columns.columns`). ``a`` and ``b`` are per-frame arrays or views (a signal
    of the frames' payload rows)."""

    def __init__(self, a, b, n_frames: int, frames=None, first: int = 0, scale=None, offset=None, dtype=None):
        super().__init__(2 * int(n_frames))
        self.a, self.b, self.frames, self.first = a, b, frames, int(first)
        self.scale, self.offset = scale, offset
        raw_dtype = np.result_type(getattr(a, "dtype", np.int64))
        self.dtype = np.dtype(np.float64) if scale is not None else np.dtype(dtype or raw_dtype)

    def _rows(self, r0: int, r1: int):
        if self.frames is None:
            return slice(self.first + r0, self.first + r1)
        return np.asarray(self.frames[r0:r1], np.int64)

    def values(self, raw: np.ndarray) -> np.ndarray:
        """The column's values of these integers (elements of :meth:`raw`)."""
        return self._finish(raw)

    def _finish(self, raw: np.ndarray) -> np.ndarray:
        if self.scale is None:
            return raw.astype(self.dtype, copy=False)
        # int64(raw) * scale + offset as hil.protocol.columns computes it, in fewer passes: an
        # integer of up to 53 bits converts to float64 exactly either way, and adding an offset of
        # 0 changes nothing but -0.0 (which a positive scale never makes: 0 * scale is +0.0)
        v = np.multiply(raw, float(self.scale), dtype=np.float64)
        if self.offset != 0 or self.scale < 0 or np.signbit(self.scale):
            v += self.offset
        return v

    def raw(self, a: int, b: int) -> np.ndarray:
        """Elements a..b-1 before the scale: the integers the frames carry."""
        r0, r1 = a // 2, (b + 1) // 2
        rows = self._rows(r0, r1)
        out = np.empty((r1 - r0, 2), np.result_type(self.a.dtype, self.b.dtype))
        out[:, 0] = self.a[rows]
        out[:, 1] = self.b[rows]
        return out.reshape(-1)[a - 2 * r0:b - 2 * r0]

    def _range(self, a, b):
        return self._finish(self.raw(a, b))

    def _take(self, k):
        rows = k // 2
        rows = rows + self.first if self.frames is None else np.asarray(self.frames[rows], np.int64)
        odd = (k % 2).astype(bool)
        raw = np.where(odd, np.asarray(self.b[rows]), np.asarray(self.a[rows]))
        return self._finish(raw)


class Difference(Column):
    """``a - b`` of two arrays of one length (int64 receive times: a latency), a slice at a time."""

    def __init__(self, a: np.ndarray, b: np.ndarray):
        super().__init__(len(a))
        self.a, self.b = a, b
        self.dtype = np.result_type(a.dtype, b.dtype)

    def _range(self, a, b):
        return np.subtract(self.a[a:b], self.b[a:b], dtype=self.dtype)

    def _take(self, k):
        return np.subtract(self.a[k], self.b[k], dtype=self.dtype)


class _Evaluated:
    """A trajectory at the times of a sample-index column, evaluated once per block for both of
    its outputs (the report reads theta and omega of a block in turn)."""

    def __init__(self, trajectory, sample_index, sample_rate_hz: float, pole_pairs: int = 1):
        self.trajectory, self.index, self.rate = trajectory, sample_index, float(sample_rate_hz)
        self.pole_pairs = pole_pairs
        self._last: tuple | None = None

    def range(self, a: int, b: int) -> tuple:
        if self._last is None or self._last[0] != (a, b):
            self._last = ((a, b), electrical(self.pole_pairs, *self.trajectory.evaluate(np.asarray(self.index[a:b]) / self.rate)))
        return self._last[1]

    def take(self, k: np.ndarray) -> tuple:
        return electrical(self.pole_pairs, *self.trajectory.evaluate(np.asarray(self.index[k]) / self.rate))


class TrajectoryColumn(Column):
    """Output ``which`` (0 theta, 1 omega) of a trajectory at a run's sample times: the same
    ``trajectory.evaluate(sample_index / rate)`` as on the whole array, a block at a time (every
    trajectory of hil.core.trajectories is elementwise)."""

    def __init__(self, evaluated: _Evaluated, which: int):
        super().__init__(len(evaluated.index))
        self.e, self.which = evaluated, which

    def _range(self, a, b):
        return self.e.range(a, b)[self.which]

    def _take(self, k):
        return self.e.take(k)[self.which]


def trajectory_columns(trajectory, sample_index, sample_rate_hz: float, pole_pairs: int = 1) -> tuple[Column, Column]:
    """(theta, omega) of ``trajectory`` at ``sample_index / sample_rate_hz``, as columns: the
    electrical truth, ``pole_pairs`` times the trajectory's mechanical angle and speed (the
    scenario's ``resolver.pole_pairs``; what TRUTH frames carry and a demodulator estimates)."""
    e = _Evaluated(trajectory, sample_index, sample_rate_hz, pole_pairs)
    return TrajectoryColumn(e, 0), TrajectoryColumn(e, 1)


def same_index(a, b) -> bool:
    """Whether two sample-index columns are the same indices (cheaply where they are one object or
    both gap-free)."""
    if a is b:
        return True
    if len(a) != len(b):
        return False
    if isinstance(a, Arange) and isinstance(b, Arange):
        return a.start == b.start
    return bool(np.array_equal(np.asarray(a), np.asarray(b)))


#: elements per block when a long column is walked (:func:`blocks`): 2 MB of float64, so a block's
#: temporaries stay in the CPU's caches and an hour is ~140 blocks
BLOCK = 1 << 18


def blocks(n: int, size: int = BLOCK):
    """(a, b) bounds of the blocks of ``n`` elements."""
    for a in range(0, n, size):
        yield a, min(n, a + size)


@dataclass
class Stream:
    """Per-sample estimates of one demodulator (or the truth)."""

    sample_index: np.ndarray  # int64 (or a Column)
    theta_rad: np.ndarray
    omega_rad_s: np.ndarray
    status: np.ndarray | None = None  # uint8 flags per sample (estimates only)
    t_ns: np.ndarray | None = None  # receive time of the frame that carried each sample, where kept
    alpha_rad_s2: np.ndarray | None = None  # acceleration estimates, where the frames carry them (ESTIMATE_k)


@dataclass
class Run:
    sample_rate_hz: float
    sample_index: np.ndarray  # int64, envelope samples in order of sample index (deduplicated)
    y_s: np.ndarray  # volts
    y_c: np.ndarray
    t_ns: np.ndarray | None = None  # receive time of each envelope sample's frame
    truth: Stream | None = None
    estimates: dict = field(default_factory=dict)  # name -> Stream
    frame_stats: dict = field(default_factory=dict)  # received, lost, duplicated, out_of_order, ...
    latency_ns: np.ndarray | None = None  # envelope arrival to estimate sent, per estimate frame
    metadata: dict = field(default_factory=dict)
    scenario_text: str = ""
    warnings: list = field(default_factory=list)
    truth_source: str = "none"  # where ``truth`` came from: TRUTH frames, a scenario named for it, or none
    bus: dict | None = None  # the bus measured from the recorded frames, where the reader was asked to (hil.protocol.busload)

    @property
    def n_samples(self) -> int:
        return int(len(self.sample_index))

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    def contiguous(self) -> bool:
        """True when the envelope samples are consecutive indices with no gap."""
        if isinstance(self.sample_index, Arange):
            return self.n_samples > 0
        return self.n_samples > 0 and bool(np.all(np.diff(np.asarray(self.sample_index)) == 1))

    def clean(self) -> bool:
        """Contiguous, and no envelope frame lost, duplicated or out of order."""
        f = self.frame_stats
        return self.contiguous() and f.get("lost", 0) == 0 and f.get("duplicated", 0) == 0 and f.get("out_of_order", 0) == 0


def from_offline(result) -> Run:
    """A :class:`Run` from a :class:`hil.offline.OfflineResult` (no frames, no latency)."""
    s = result.samples
    est = {n: Stream(s.sample_index, e.theta_rad, e.omega_rad_s) for n, e in result.estimates.items()}
    return Run(result.scenario.sample_rate_hz, s.sample_index, s.y_s, s.y_c, None,
               Stream(s.sample_index, s.theta_rad, s.omega_rad_s), est, {}, None, {"source": "offline"}, result.scenario.source_text,
               truth_source=f"scenario {result.scenario.name} (simulated)")
