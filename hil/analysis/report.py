"""Reports on a :class:`~hil.recording.model.Run`: with truth, the Table-2-style comparison of the
demodulators; always, what needs no truth (the paper's Table 4: velocity AVG and STD, against a
commanded speed when one is given; the demodulators against each other; velocity noise by band);
frame statistics, latency percentiles, figures (errors over time as the paper's Figures 9-10 where
there is truth, estimates as its Figure 12, error histograms, velocity spectra) and a Markdown
summary that links them.

The metric window counts from the first sample received, not from sample 0: a capture that starts
mid-run skips its own start-up transient as a run from sample 0 does.

Long runs are plotted through a min/max envelope per pixel column, so an hour at 10 kHz draws as
fast as a second and loses no excursion.

A run of up to ``SMALL`` samples is computed on whole arrays, as it always was. A longer one
(an hour at 10 kHz is 36 M samples a stream, its columns computed from the recording's rows) is
read in one pass of blocks (:class:`Scan`): every estimate stream that shares the run's sample
indices (and the truth's) is read once, block by block, into every number and figure the report
needs (moments merged by Chan's formulas, peaks, settling, the min/max envelope of the figures, a
fine histogram, the pairs), and the velocity spectra are taken a Welch segment at a time. The
numbers are the whole-array ones to rounding (tested); a stream with indices of its own (the
board's decimated one) is computed whole as before.
"""

from __future__ import annotations

import json
import math
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.analysis import forking
from hil.core import kernels
from hil.core import metrics as metrics_mod
from hil.errors import TooLarge
from hil.protocol import wire
from hil.recording.model import Arange, Column, Run, Stream, blocks, same_index

PLOT_COLUMNS = 2000
#: runs of up to this many samples are computed on whole arrays (a 10 kHz run of 100 s)
SMALL = 1 << 20
#: samples per block of the long-run scan: a block's temporaries stay in the CPU's caches
SCAN_BLOCK = 1 << 16
#: bins of the scan's error histograms before they are cut to the figure's 100
FINE_BINS = 1 << 14


def _arr(x) -> np.ndarray:
    return np.asarray(x)


def aligned(run: Run, stream: Stream) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(sample_index, theta_true, omega_true, theta_hat, omega_hat) on the samples both cover."""
    truth = run.truth
    if truth is None:
        raise ValueError("the run has no truth")
    if same_index(truth.sample_index, stream.sample_index):
        return _arr(stream.sample_index), _arr(truth.theta_rad), _arr(truth.omega_rad_s), _arr(stream.theta_rad), _arr(stream.omega_rad_s)
    t_idx, s_idx = _arr(truth.sample_index), _arr(stream.sample_index)
    pos = np.searchsorted(t_idx, s_idx)
    pos = np.clip(pos, 0, t_idx.size - 1)
    ok = t_idx[pos] == s_idx
    p = pos[ok]
    return s_idx[ok], _arr(truth.theta_rad)[p], _arr(truth.omega_rad_s)[p], _arr(stream.theta_rad)[ok], _arr(stream.omega_rad_s)[ok]


def first_sample(run: Run) -> int:
    """The sample index the metric window counts from: the first envelope sample received."""
    return int(run.sample_index[0]) if run.n_samples else 0


def _t_below(k, first: int, fs: float, x: float) -> int:
    """How many of the sorted sample indices ``k`` have (k - first) / fs < x: numpy's searchsorted
    on those times, for a gap-free column without making the times."""
    if not isinstance(k, Arange):
        return int(np.searchsorted((_arr(k) - first) / fs, x))
    n = len(k)

    def t(i):
        return (k.start + i - first) / fs

    if not n or not math.isfinite(x):
        return 0 if (not n or x < 0) else n
    i = min(max(int(math.ceil(x * fs)) + first - k.start, 0), n)  # close; then exact by the same division
    while i > 0 and t(i - 1) >= x:
        i -= 1
    while i < n and t(i) < x:
        i += 1
    return i


def window_positions(run: Run, k, window: metrics_mod.Window) -> tuple[int, int]:
    """[k0, k1) positions in the sorted sample indices ``k`` of the window's sample times, counted
    from the first sample received (the samples may start late or have gaps)."""
    first, fs = first_sample(run), run.sample_rate_hz
    k0 = _t_below(k, first, fs, window.start_s - 0.5 / fs)
    k1 = len(k) if window.end_s is None else _t_below(k, first, fs, window.end_s - 0.5 / fs)
    return k0, k1


def _metric_window(run: Run, k, window: metrics_mod.Window) -> tuple[metrics_mod.Window, int]:
    k0, k1 = window_positions(run, k, window)
    return metrics_mod.Window(start_s=k0 / run.sample_rate_hz, end_s=None if window.end_s is None else k1 / run.sample_rate_hz,
                              settle_pos_rad=window.settle_pos_rad, settle_vel_rad_s=window.settle_vel_rad_s), k1 - k0


def compare(run: Run, window: metrics_mod.Window) -> dict:
    """Metrics per demodulator against the truth: {name: Metrics.as_dict()}.

    The window is in seconds of sample time from the first sample received (:func:`first_sample`).
    """
    scan = _scan(run, window, spectra=False)
    out = {}
    for name in _names(run, scan):
        if scan is not None and name in scan.names:
            if scan.metrics.get(name) is not None:
                out[name] = scan.metrics[name]
            continue
        k, th, om, th_hat, om_hat = aligned(run, run.estimates[name])
        if k.size == 0:
            continue
        # metrics.compute windows by array position
        k0, k1 = window_positions(run, k, window)
        if k1 <= k0:
            continue
        w, _ = _metric_window(run, k, window)
        out[name] = metrics_mod.compute(th, om, th_hat, om_hat, run.sample_rate_hz, w).as_dict()
    return out


def windowed(run: Run, stream: Stream, window: metrics_mod.Window) -> Stream:
    """The part of an estimate stream inside the metric window."""
    idx = _arr(stream.sample_index)
    order = np.argsort(idx, kind="stable")
    k = idx[order]
    k0, k1 = window_positions(run, k, window)
    sel = order[k0:k1]
    return Stream(idx[sel], _arr(stream.theta_rad)[sel], _arr(stream.omega_rad_s)[sel])


def stream_rate_hz(run: Run, stream: Stream) -> float:
    """Samples per second of an estimate stream: the run's rate, or less for a decimated one (the
    board's ESTIMATE_BOARD carries one sample in a hundred)."""
    if isinstance(stream.sample_index, Arange):
        return run.sample_rate_hz
    idx = _arr(stream.sample_index)
    step = np.median(np.diff(idx)) if idx.size > 1 else 1.0
    return run.sample_rate_hz / max(float(step), 1.0)


def _windowed_streams(run: Run, window: metrics_mod.Window, skip=()) -> dict:
    streams = {n: windowed(run, s, window) for n, s in run.estimates.items() if n not in skip}
    return {n: s for n, s in streams.items() if s.sample_index.size}


def velocity_stats(run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None, streams=None) -> dict:
    """The paper's Table 4 per demodulator over the metric window: {name: VelocityStats.as_dict()}."""
    scan = _scan(run, window, commanded_rad_s, spectra=False) if streams is None else None
    skip = scan.names if scan is not None else ()
    streams = _windowed_streams(run, window, skip) if streams is None else streams
    out = {}
    for n in _names(run, scan):
        if n in skip:
            if scan.velocity.get(n) is not None:
                out[n] = scan.velocity[n]
        elif n in streams:
            out[n] = metrics_mod.velocity_stats(streams[n].omega_rad_s, commanded_rad_s).as_dict()
    return out


def without_truth(run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None) -> dict:
    """What needs no truth, per demodulator over the metric window: the paper's Table 4 (velocity
    AVG and STD; with ``commanded_rad_s``, the offset from it and the RMS about it), velocity noise
    by band, and each pair of demodulators against each other on their common samples."""
    scan = _scan(run, window, commanded_rad_s)
    skip = scan.names if scan is not None else ()
    streams = _windowed_streams(run, window, skip)
    velocity = velocity_stats(run, window, commanded_rad_s)
    noise = {}
    for n in _names(run, scan):
        if n in skip:
            if scan.noise.get(n) is not None:
                noise[n] = scan.noise[n]
        elif n in streams and streams[n].sample_index.size >= 256:
            noise[n] = metrics_mod.velocity_noise_bands(streams[n].omega_rad_s, stream_rate_hz(run, streams[n]))
    pairs = {}
    names = [n for n in _names(run, scan) if n in skip or n in streams]
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if a in skip and b in skip:
                if scan.pairs.get((a, b)) is not None:
                    pairs[f"{a} - {b}"] = scan.pairs[(a, b)]
                continue
            sa = streams[a] if a in streams else windowed(run, run.estimates[a], window)
            sb = streams[b] if b in streams else windowed(run, run.estimates[b], window)
            common, ia, ib = np.intersect1d(sa.sample_index, sb.sample_index, assume_unique=False, return_indices=True)
            if common.size:
                pairs[f"{a} - {b}"] = metrics_mod.difference_stats(sa.theta_rad[ia], sa.omega_rad_s[ia], sb.theta_rad[ib], sb.omega_rad_s[ib])
    return {"velocity": velocity, "noise_bands": noise, "pairs": pairs, "commanded_rad_s": commanded_rad_s}


def latency_summary(latency_ns: np.ndarray | None) -> dict:
    """p50 / p99 / p99.9 / max of the envelope-arrival-to-estimate-sent latency, in microseconds:
    numpy's (linear) percentiles of the integer nanoseconds, from a copy of their own type (an
    hour's are 72 MB as int32; a float copy was twice that, at the report's peak), partitioned in
    place."""
    if latency_ns is None or len(latency_ns) == 0:
        return {"count": 0}
    if isinstance(latency_ns, Column):  # made a block at a time, straight into the one copy
        lat = np.empty(len(latency_ns), np.asarray(latency_ns[:1]).dtype)
        for a, b in blocks(len(latency_ns)):
            lat[a:b] = latency_ns[a:b]
    else:
        lat = np.array(latency_ns)
    top = float(lat.max()) / 1e3
    p50, p99, p999 = np.percentile(lat, [50, 99, 99.9], overwrite_input=True) / 1e3
    return {"count": int(lat.size), "p50_us": float(p50), "p99_us": float(p99), "p999_us": float(p999), "max_us": top}


def minmax_envelope(t: np.ndarray, y: np.ndarray, columns: int = PLOT_COLUMNS):
    """Decimate a long series to (t, ymin, ymax) per column; short series come back unchanged."""
    n = y.size
    if n <= 2 * columns:
        return t, y, y
    b = n // columns
    m = b * columns
    yy = y[:m].reshape(columns, b)
    return t[:m].reshape(columns, b)[:, 0], yy.min(axis=1), yy.max(axis=1)


# --- long runs: one pass of blocks ------------------------------------------------------------

def _wrapped_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`hil.core.metrics.wrap_pi` of a - b, bit for bit, in one compiled pass."""
    if a.shape != b.shape:  # what numpy's subtraction would refuse; the compiled loop would read past b
        raise ValueError(f"operands could not be broadcast together with shapes {a.shape} {b.shape}")
    out = np.empty(a.shape)
    kernels.wrap_diff(a, b, out)
    return out


class _Moments:
    """Count, mean and sum of squared deviations of values added a block at a time (Chan et al.'s
    pairwise update: what one pass over the whole array gives, to rounding)."""

    __slots__ = ("n", "mean", "m2")

    def __init__(self):
        self.n, self.mean, self.m2 = 0, 0.0, 0.0

    def add(self, x: np.ndarray) -> None:
        nb = int(x.size)
        if nb == 0:
            return
        mb = float(np.add.reduce(x)) / nb  # numpy's pairwise sum, as the whole-array mean
        m2b = kernels.squared_deviations(x, mb)
        n = self.n + nb
        delta = mb - self.mean
        self.mean += delta * nb / n
        self.m2 += m2b + delta * delta * self.n * nb / n
        self.n = n

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / self.n) if self.n else float("nan")


class _Settle:
    """The last sample outside a band, over samples [0, stop): hil.core.metrics.settling_time_s."""

    def __init__(self, band: float, stop: int):
        self.band, self.stop, self.last = band, stop, -1

    def add(self, a: int, x: np.ndarray) -> None:
        x = x[:max(0, self.stop - a)]
        if x.size and (float(x.max()) > self.band or float(x.min()) < -self.band):
            self.last = a + int(np.flatnonzero(np.abs(x) > self.band)[-1])

    def seconds(self, fs: float) -> float:
        if self.last < 0:
            return 0.0
        return float("nan") if self.last == self.stop - 1 else float((self.last + 1) / fs)


class _Envelope:
    """min and max per column of a series of ``n`` samples, columns of ``width`` samples (the
    first ``n // width * width``, as :func:`minmax_envelope`), blocks given column-aligned."""

    def __init__(self, columns: int, width: int):
        self.lo, self.hi = np.empty(columns), np.empty(columns)
        self.width, self.columns = width, columns

    def add(self, a: int, y: np.ndarray) -> None:
        c0 = a // self.width
        m = min(y.size // self.width, self.columns - c0)
        if m > 0:
            yy = y[:m * self.width].reshape(m, self.width)
            self.lo[c0:c0 + m] = yy.min(axis=1)
            self.hi[c0:c0 + m] = yy.max(axis=1)


class _FineHist:
    """A histogram of values added a block at a time, on FINE_BINS bins whose range doubles (bins
    merged in pairs) as the values need: cut to the figure's bins at the end (:meth:`density`)."""

    def __init__(self):
        self.counts = None
        self.lo = self.width = 0.0
        self.min, self.max, self.n = math.inf, -math.inf, 0

    def add(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        mn, mx = float(x.min()), float(x.max())
        if not (math.isfinite(mn) and math.isfinite(mx)):
            x = x[np.isfinite(x)]
            if x.size == 0:
                return
            mn, mx = float(x.min()), float(x.max())
        self.min, self.max, self.n = min(self.min, mn), max(self.max, mx), self.n + int(x.size)
        if self.counts is None:
            self.counts = np.zeros(FINE_BINS, np.int64)
            self.lo, self.width = mn, max(mx - mn, abs(mn) * 1e-12, 1e-300) * (1 + 1e-9)
        while mn < self.lo or mx >= self.lo + self.width:  # twice as wide, towards the values outside
            pair = self.counts.reshape(-1, 2).sum(axis=1)
            z = np.zeros(FINE_BINS // 2, np.int64)
            if mn < self.lo:
                self.counts = np.concatenate([z, pair])
                self.lo -= self.width
            else:
                self.counts = np.concatenate([pair, z])
            self.width *= 2
        kernels.histogram_add(x, self.lo, FINE_BINS / self.width, self.counts)

    def density(self, bins: int = 100) -> tuple[np.ndarray, np.ndarray] | None:
        """(density, edges) on ``bins`` equal bins from the least value to the largest, as
        np.histogram(density=True) gives them, the fine bins split where an edge cuts them."""
        if not self.n:
            return None
        lo, hi = self.min, self.max
        if hi == lo:
            lo, hi = lo - 0.5, hi + 0.5
        edges = np.linspace(lo, hi, bins + 1)
        fine = self.lo + self.width * np.arange(FINE_BINS + 1) / FINE_BINS
        cum = np.interp(edges, fine, np.concatenate([[0], np.cumsum(self.counts)]))
        cum[0], cum[-1] = 0.0, float(self.n)  # every value is in [min, max]: none cut off at the ends
        return np.diff(cum) / (self.n * np.diff(edges)), edges


def _welch_nper(n: int) -> int:
    """hil.core.metrics' Welch segment: about an eighth of the series, a power of two, 256 at least."""
    return int(min(n, max(256, 2 ** int(np.log2(max(n // 8, 1))))))


@dataclass
class _Feed:
    """A stream's Welch segments as its samples are pushed (:meth:`_Welch.push`): the last
    segment's worth of them in a ring, each segment copied out of it in order when its last
    sample has come, for the worker."""

    starts: range  # each segment's first sample
    nper: int
    rate_hz: float
    ring: np.ndarray | None  # sample s at (s - starts[0]) % nper (None once the scan is done)
    total: np.ndarray  # the segments' power, summed in order by the worker
    at: int = 0  # the next sample to come
    full: int = 0  # segments given to the worker
    jobs: list = field(default_factory=list)  # their futures


class _Welch:
    """scipy.signal.welch's density (Hann window, half overlap, constant detrend, one-sided) of
    long streams, one segment at a time in one worker thread (numpy's FFT lets go of the GIL, so
    the scan goes on beside it), the segments of a stream summed in order. Two ways in, the same
    segments summed in the same order, so the same sums:

    - ``add``: a column held whole, its segments read by the worker; a stream the worker has not
      begun when the scan is done is taken by the thread that asks for it (the spectra are half
      an hour's report: both cores then). Each thread's segment array is made once and written
      again for every segment (on a virtual machine a page touched the first time costs ten
      times a copy, and an hour's segments are 4 M samples).
    - ``open``, then ``push`` block after block in sample order: a stream as it is read, never
      held whole (:func:`streamed`). Each stream's last segment of samples is a ring; a segment,
      once its last sample has come, is copied out of it into one of a few arrays kept for the
      worker (one a stream).

    The window is made once. What is kept of each stream is its noise bands and its spectrum
    thinned for the figure (:func:`_spectrum_points`)."""

    def __init__(self, pool: ThreadPoolExecutor):
        self.pool = pool
        self.buffers: dict = {}  # (thread, nper) -> (segment, sum)
        self.windows: dict = {}  # nper -> (window, the sum of its squares, twiddle)
        self.lock = threading.Lock()
        self.futures: dict = {}  # name -> future of (bands, thinned spectrum); None for a pushed stream
        self.jobs: dict = {}  # name -> the arguments of its _stream
        self.feeds: dict = {}  # name -> _Feed
        self.free: dict = {}  # nper -> queue of the pushed streams' segment arrays free to fill again
        self.made: dict = {}  # nper -> how many such arrays there are

    def add(self, name: str, column, a: int, b: int, rate_hz: float) -> None:
        self.jobs[name] = (column, a, b, rate_hz)
        self.futures[name] = self.pool.submit(self._stream, column, a, b, rate_hz)

    def _window(self, nper: int) -> tuple:
        import scipy.signal

        with self.lock:
            if nper not in self.windows:
                win = scipy.signal.get_window("hann", nper)
                twiddle = np.exp(-2j * np.pi * np.arange(nper // 4 + 1) / nper)  # kernels.real_power_add's W^k
                self.windows[nper] = (win, float((win * win).sum()), twiddle)
            return self.windows[nper]

    def _segment(self, z: np.ndarray, total: np.ndarray, nper: int) -> None:
        """One segment (its reals in ``z``, in pairs) detrended and windowed, its power added to ``total``."""
        import scipy.fft

        win, _, twiddle = self._window(nper)
        x = z.view(np.float64)  # the segment's reals, in pairs: the complex values of a transform of half the length
        x -= x.mean()
        x *= win
        # scipy's transform in place (numpy's rfft takes a spectrum-sized scratch array besides
        # its output: an hour's segments are 4 M values, two threads at it); half the length
        # and in place, it is also twice as fast here
        kernels.real_power_add(scipy.fft.fft(z, overwrite_x=True), twiddle, total)

    def _spectrum(self, total: np.ndarray, segments: int, nper: int, fs: float):
        psd = total * (1.0 / (fs * self._window(nper)[1]) / segments)
        if nper % 2:
            psd[1:] *= 2
        else:
            psd[1:-1] *= 2
        f = np.fft.rfftfreq(nper, 1.0 / fs)
        return _bands(f, psd, fs), _spectrum_points(f[1:], np.sqrt(psd[1:]))

    def _stream(self, column, a: int, b: int, rate_hz: float):
        n = b - a
        nper = _welch_nper(n)  # a power of two (the streams given here have 256 values at least): even
        key = (threading.get_ident(), nper)
        if key not in self.buffers:
            self.buffers[key] = (np.empty(nper // 2, np.complex128), np.empty(nper // 2 + 1))
        z, total = self.buffers[key]
        x = z.view(np.float64)
        starts = range(a, a + n - nper + 1, nper - nper // 2)
        total[:] = 0.0
        for s0 in starts:
            for c in range(0, nper, SCAN_BLOCK):  # the column a block at a time into the one segment array
                e = min(nper, c + SCAN_BLOCK)
                x[c:e] = column[s0 + c:s0 + e]
            self._segment(z, total, nper)
        return self._spectrum(total, len(starts), nper, rate_hz)

    def open(self, name: str, a: int, b: int, rate_hz: float) -> None:
        """A stream whose samples ``a .. b - 1`` will be pushed, in order (:meth:`push`)."""
        nper = _welch_nper(b - a)
        self.feeds[name] = _Feed(range(a, b - nper + 1, nper - nper // 2), nper, rate_hz, np.empty(nper), np.zeros(nper // 2 + 1), a)
        self.futures[name] = None

    @staticmethod
    def pushed_bytes(streams: int, n: int) -> int:
        """What :meth:`open` and :meth:`push` hold for ``streams`` streams of ``n`` samples: each
        stream's ring and a segment array for the worker."""
        return 2 * streams * _welch_nper(n) * 8

    def push(self, name: str, a: int, values: np.ndarray) -> None:
        """The stream's next samples, ``a .. a + len(values) - 1`` (those past its last segment are let go)."""
        fd = self.feeds[name]
        if a != fd.at:
            raise ValueError(f"spectrum of {name!r}: expected sample {fd.at} next, but got {a}")
        nper, e = fd.nper, a + values.size
        s = a
        while s < e and fd.full < len(fd.starts):
            end = fd.starts[fd.full] + nper  # where the next segment is full
            b = min(e, end)
            p = (s - fd.starts[0]) % nper
            m = min(b - s, nper - p)  # up to the ring's end, then on from its start
            fd.ring[p:p + m] = values[s - a:s - a + m]
            fd.ring[:b - s - m] = values[s - a + m:b - a]
            s = b
            if s == end:  # to the worker, which sums a stream's segments in the order given
                z = self._take(nper)
                off = (fd.starts[fd.full] - fd.starts[0]) % nper
                x = z.view(np.float64)
                x[:nper - off] = fd.ring[off:]
                x[nper - off:] = fd.ring[:off]
                fd.jobs.append(self.pool.submit(self._pushed, z, fd))
                fd.full += 1
        fd.at = e

    def _take(self, nper: int) -> np.ndarray:
        """A free segment array for the worker: one a stream (their segments are full at the same
        samples); with every one at work, the next the worker gives back."""
        q = self.free.setdefault(nper, queue.Queue())
        try:
            return q.get_nowait()
        except queue.Empty:
            if self.made.get(nper, 0) < len(self.feeds):
                self.made[nper] = self.made.get(nper, 0) + 1
                return np.empty(nper // 2, np.complex128)
        return q.get()

    def _pushed(self, z: np.ndarray, fd: _Feed) -> None:
        try:
            self._segment(z, fd.total, fd.nper)
        finally:
            self.free[fd.nper].put(z)

    def result(self, name: str):
        fd = self.feeds.get(name)
        if fd is not None:
            if fd.full < len(fd.starts):
                raise ValueError(f"spectrum of {name!r}: expected every sample of its segments pushed, but "
                                 f"{len(fd.starts) - fd.full} segments are not full")
            for job in fd.jobs:
                job.result()
            return self._spectrum(fd.total, len(fd.starts), fd.nper, fd.rate_hz)
        if self.futures[name].cancel():  # not begun: here, beside the worker
            return self._stream(*self.jobs[name])
        return self.futures[name].result()


def _bands(f: np.ndarray, psd: np.ndarray, fs: float) -> dict:
    """hil.core.metrics.velocity_noise_bands from a PSD."""
    df = f[1] - f[0] if f.size > 1 else 0.0
    nyquist = fs / 2
    out = {}
    for lo, hi in metrics_mod.NOISE_BANDS_HZ:
        if lo >= nyquist:
            continue
        sel = (f >= lo) & (f < hi) if hi < nyquist else f >= lo
        out[f"{lo:g}-{min(hi, nyquist):g} Hz"] = float(np.sqrt(np.sum(psd[sel]) * df))
    return out


class Tables:
    """Table 2 metrics (:func:`compare`) and Table 4 velocity statistics (:func:`velocity_stats`)
    of one estimate stream whose sample indices are the run's (and the truth's), taken a block
    at a time in order (``add``): a stream made as it is read (a replay) need never be held."""

    def __init__(self, run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None):
        fs, k, n = run.sample_rate_hz, run.sample_index, run.n_samples
        self.fs, self.commanded = fs, commanded_rad_s
        self.w0, self.w1 = window_positions(run, k, window)  # the metric window, as windowed() and compare() take it
        self.m0, self.m1 = _metric_window(run, k, window)[0].indices(n, fs) if self.w1 > self.w0 else (0, 0)
        self.pos, self.vel, self.peak = _Moments(), _Moments(), [0.0, 0.0]
        self.settle = (_Settle(window.settle_pos_rad, self.m1), _Settle(window.settle_vel_rad_s, self.m1))
        self.omega, self.about = _Moments(), 0.0

    def add(self, a: int, theta_hat: np.ndarray, omega_hat: np.ndarray, theta=None, omega=None) -> tuple | None:
        """Samples a .. a + len - 1; ``theta``, ``omega``: the truth there (None: no truth).
        Returns the errors (pe, ve) when there is truth, for the caller's figures."""
        e = a + omega_hat.size
        lo, hi = max(self.w0, a) - a, min(self.w1, e) - a
        if hi > lo:
            part = omega_hat[lo:hi]
            self.omega.add(part)
            if self.commanded is not None:
                dv = part - self.commanded
                self.about += float(np.einsum("i,i->", dv, dv))
        if theta is None:
            return None
        pe = _wrapped_difference(theta, theta_hat)
        ve = omega - omega_hat
        ml, mh = max(self.m0, a) - a, min(self.m1, e) - a
        if mh > ml:
            wp, wv = pe[ml:mh], ve[ml:mh]
            self.pos.add(wp)
            self.vel.add(wv)
            self.peak[0] = max(self.peak[0], float(wp.max()), -float(wp.min()))
            self.peak[1] = max(self.peak[1], float(wv.max()), -float(wv.min()))
        self.settle[0].add(a, pe)
        self.settle[1].add(a, ve)
        return pe, ve

    def metrics(self) -> dict | None:
        if not self.pos.n:
            return None
        return metrics_mod.Metrics(pos_avg=self.pos.mean, pos_std=self.pos.std, vel_avg=self.vel.mean, vel_std=self.vel.std,
                                   pos_peak=self.peak[0], vel_peak=self.peak[1], settling_pos_s=self.settle[0].seconds(self.fs),
                                   settling_vel_s=self.settle[1].seconds(self.fs), samples=int(self.m1 - self.m0)).as_dict()

    def velocity(self) -> dict | None:
        v, c = self.omega, self.commanded
        if not v.n:
            return None
        return metrics_mod.VelocityStats(v.mean, v.std, None if c is None else float(c), None if c is None else v.mean - c,
                                         None if c is None else float(np.sqrt(self.about / v.n)), v.n).as_dict()


def _scan_names(run: Run) -> tuple:
    """The estimate streams the long-run scan computes: those whose sample indices are the run's
    (and the truth's, where there is truth); none for a run of up to SMALL samples."""
    if run.n_samples <= SMALL:
        return ()
    idx = run.sample_index
    if run.truth is not None and not same_index(run.truth.sample_index, idx):
        return ()
    return tuple(n for n, s in run.estimates.items() if same_index(s.sample_index, idx))


#: ``commanded_rad_s`` of a caller that reads nothing that depends on it (Table 2, the figures)
ANY = object()


def _scan(run: Run, window: metrics_mod.Window, commanded_rad_s=ANY, progress=None, figures: bool = False, spectra: bool = True):
    """The long-run scan of ``run`` for this window (kept on the run: the summary, the figures
    and replay's comparison read the same one), or None when the run is computed whole.
    ``spectra`` False: a caller that needs only Tables 2 and 4 (replay's comparison) is spared
    the Welch segments (an hour's are a third of the scan). A run scanned as its estimates were
    read (:func:`streamed`) has that scan, made with everything, and no other."""
    got = _streamed(run, window)
    if got is not None:
        if commanded_rad_s is not ANY and got.commanded != commanded_rad_s:
            raise ValueError(f"commanded speed: expected the {got.commanded} rad/s the run's estimates were scanned for as they "
                             f"were read, but got {commanded_rad_s}")
        return got
    names = _scan_names(run)
    if not names:
        return None
    cache = run.__dict__.setdefault("_report_scans", {})
    got = cache.get(window)
    fits = (got is not None and (commanded_rad_s is ANY or got.commanded == commanded_rad_s) and (got.with_figures or not figures)
            and (got.with_spectra or not spectra))
    if not fits:
        c = None if commanded_rad_s is ANY else commanded_rad_s
        got = Scan(run, names, window, c, progress, figures or (got is not None and got.with_figures),
                    spectra or (got is not None and got.with_spectra))
        got.columns({nm: run.estimates[nm] for nm in names})
        cache[window] = got
    return got


def _streamed(run: Run, window: metrics_mod.Window):
    """The scan of the run's estimates made as they were read (:func:`streamed`), or None."""
    got = run.__dict__.get("_report_scans", {}).get(window)
    return got if got is not None and got.streamed else None


def _names(run: Run, scan) -> list:
    """The run's estimate streams and, after them, those a scan made as they were read holds
    (the run has none of its own then)."""
    return list(run.estimates) + [n for n in (scan.names if scan is not None else ()) if n not in run.estimates]


class Scan:
    """Everything the report computes of the streams ``names`` (sharing the run's sample indices),
    in one pass of column-aligned blocks: Table 2 metrics, Table 4, the pairs, the noise bands
    and spectra (Welch, a segment at a time in a worker thread) and, with ``figures``, the error
    and estimate envelopes, the error histograms and the zoom of the error figure. The blocks come
    from the run's columns (:meth:`columns`) or, in order, from wherever they are read
    (:meth:`stream`, then :meth:`add` block after block of :attr:`grid`, then :meth:`finish`)."""

    def __init__(self, run: Run, names: tuple, window: metrics_mod.Window, commanded_rad_s: float | None, progress, figures: bool,
                 spectra: bool = True):
        fs = run.sample_rate_hz
        k = run.sample_index
        n = len(k)
        self.run, self.n, self.progress = run, n, progress
        self.names, self.with_figures, self.with_spectra, self.commanded = names, figures, spectra, commanded_rad_s
        self.streamed = False
        self.w0, self.w1 = window_positions(run, k, window)  # the metric window, as windowed() and compare() take it
        self.h0 = _t_below(k, first_sample(run), fs, window.start_s)  # t >= start_s: histograms and the error figure's zoom
        self.metrics: dict = {}
        self.velocity: dict = {}
        self.noise: dict = {}
        self.spectra: dict = {}
        self.pairs: dict = {}
        truth = run.truth
        self.tables = {nm: Tables(run, window, commanded_rad_s) for nm in names}
        self.pair_names = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
        self.pmom = {p: (_Moments(), _Moments()) for p in self.pair_names}
        width = n // PLOT_COLUMNS
        self.width = width
        self.env = {}
        if figures:
            for nm in names:
                self.env[nm] = [_Envelope(PLOT_COLUMNS, width) for _ in range(4 if truth is not None else 2)]  # theta_hat, omega_hat[, pe, ve]
            if truth is not None:
                self.env["truth"] = [_Envelope(PLOT_COLUMNS, width), _Envelope(PLOT_COLUMNS, width)]
        self.hist = {nm: (_FineHist(), _FineHist()) for nm in names} if figures and truth is not None else {}
        self.tail = {nm: [0.0, 0.0] for nm in names}
        block = width * max(1, SCAN_BLOCK // width)
        #: the blocks (first sample, end), in order
        self.grid = [(a, min(n, a + block)) for a in range(0, n, block)]
        self.done = 0
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="report-welch")
        self.welch = _Welch(self.pool)
        self.rate_hz = None
        if spectra and self.w1 - self.w0 >= 256:
            self.rate_hz = fs  # stream_rate_hz of the windowed stream: every sample (the streams share the run's indices)

    def columns(self, streams: dict) -> None:
        """The whole scan, of the streams' held columns."""
        try:
            if self.rate_hz is not None:
                idx = streams[self.names[0]].sample_index
                w0, w1 = self.w0, self.w1
                step = 1.0 if isinstance(idx, Arange) else float(np.median(np.diff(np.asarray(idx[w0:w1]))))
                for nm in self.names:  # stream_rate_hz of the windowed stream
                    self.welch.add(nm, streams[nm].omega_rad_s, w0, w1, self.run.sample_rate_hz / max(step, 1.0))
            for a, e in self.grid:
                self._block(a, e, {nm: np.asarray(streams[nm].theta_rad[a:e]) for nm in self.names},
                            {nm: np.asarray(streams[nm].omega_rad_s[a:e]) for nm in self.names})
            self._finish()
        finally:
            self._let_go()

    def stream(self) -> None:
        """Blocks to come by :meth:`add`, in order: the spectra taken as they come."""
        self.streamed = True
        if self.rate_hz is not None:
            for nm in self.names:
                self.welch.open(nm, self.w0, self.w1, self.rate_hz)

    def add(self, a: int, e: int, th_hat: dict, om_hat: dict) -> None:
        """The next block of the grid: each stream's estimates of samples ``a .. e - 1``."""
        if (a, e) != self.grid[self.done]:
            raise ValueError(f"scan: expected block {self.grid[self.done]}, but got ({a}, {e})")
        if self.rate_hz is not None:
            lo, hi = max(self.w0, a), min(self.w1, e)
            if hi > lo:
                for nm in self.names:
                    self.welch.push(nm, lo, om_hat[nm][lo - a:hi - a])
        self._block(a, e, th_hat, om_hat)

    def add_ready(self, buffers: dict, upto: int) -> int:
        """Every block of the grid not yet added that ends by sample ``upto``, from ``buffers``
        (name -> a stream as it is read: :class:`hil.recording.reader.EstimateBuffer`); the first
        sample not yet scanned, which the buffers need not hold any more before."""
        while self.done < len(self.grid) and self.grid[self.done][1] <= upto:
            a, e = self.grid[self.done]
            self.add(a, e, {nm: buffers[nm].take("theta", a, e, False) for nm in self.names},
                     {nm: buffers[nm].take("omega", a, e, False) for nm in self.names})
        return self.grid[self.done][0] if self.done < len(self.grid) else self.n

    def finish(self) -> None:
        """After the last block of :meth:`add`; or, before it, to let the worker go (the scan is then not done)."""
        try:
            if self.done == len(self.grid):
                self._finish()
        finally:
            self._let_go()

    def _let_go(self) -> None:
        """The worker and the spectra's arrays (an hour's are 32 MB each, six of them): the scan is kept on the run."""
        self.pool.shutdown(wait=True, cancel_futures=True)
        self.welch.buffers.clear()
        self.welch.free.clear()
        for fd in self.welch.feeds.values():
            fd.ring = None

    def _block(self, a: int, e: int, th_hat: dict, om_hat: dict) -> None:
        names, truth, h0, env, hist, tail = self.names, self.run.truth, self.h0, self.env, self.hist, self.tail
        figures = self.with_figures
        lo, hi = max(self.w0, a) - a, min(self.w1, e) - a  # the metric window (windowed())
        for pa, pb in self.pair_names:
            if hi > lo:
                self.pmom[(pa, pb)][0].add(_wrapped_difference(th_hat[pa][lo:hi], th_hat[pb][lo:hi]))
                self.pmom[(pa, pb)][1].add(om_hat[pa][lo:hi] - om_hat[pb][lo:hi])
        if figures:
            for nm in names:
                env[nm][0].add(a, th_hat[nm])
                env[nm][1].add(a, om_hat[nm])
        if truth is not None:
            th = np.asarray(truth.theta_rad[a:e])
            om = np.asarray(truth.omega_rad_s[a:e])
            if figures:
                env["truth"][0].add(a, th - 2 * math.pi * np.rint(th / (2 * math.pi)))  # only drawn: a cheaper wrap
                env["truth"][1].add(a, om)
            tl = max(h0, a) - a
        for nm in names:
            errors = self.tables[nm].add(a, th_hat[nm], om_hat[nm], *((th, om) if truth is not None else ()))
            if figures and errors is not None:
                pe, ve = errors
                env[nm][2].add(a, pe)
                env[nm][3].add(a, ve)
                if e > h0:
                    hist[nm][0].add(pe[tl:])
                    hist[nm][1].add(ve[tl:])
                    tl_ = tail[nm]
                    tl_[0] = max(tl_[0], float(pe[tl:].max()), -float(pe[tl:].min()))
                    tl_[1] = max(tl_[1], float(ve[tl:].max()), -float(ve[tl:].min()))
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, len(self.grid) + len(self.welch.futures))

    def _finish(self) -> None:
        total, welch = len(self.grid), self.welch
        got = {}
        for j, nm in enumerate(reversed(welch.futures)):  # the last first: the worker is not at it yet
            got[nm] = welch.result(nm)
            if self.progress is not None:
                self.progress(total + j + 1, total + len(welch.futures))
        for nm in welch.futures:
            self.noise[nm], self.spectra[nm] = got[nm]
        for nm in self.names:
            if self.tables[nm].metrics() is not None:
                self.metrics[nm] = self.tables[nm].metrics()
            if self.tables[nm].velocity() is not None:
                self.velocity[nm] = self.tables[nm].velocity()
        for p, (dp, dv) in self.pmom.items():
            if dp.n:
                self.pairs[p] = {"pos_diff_avg": dp.mean, "pos_diff_std": dp.std, "vel_diff_avg": dv.mean, "vel_diff_std": dv.std,
                                 "samples": dp.n}
        if self.with_figures:
            run = self.run
            cols = np.arange(PLOT_COLUMNS, dtype=np.int64) * self.width
            self.t_columns = (np.asarray(run.sample_index[cols]) - first_sample(run)) / run.sample_rate_hz
            self.envelopes = {nm: [(x.lo, x.hi) for x in v] for nm, v in self.env.items()}
            self.histograms = {nm: (h[0].density(), h[1].density()) for nm, h in self.hist.items()}
            self.tails = self.tail
            self.hist_start = self.h0
        del self.run, self.env, self.hist  # kept on the run: nothing of it but the results


def streamable(rec, run: Run) -> bool:
    """Whether a recording read with its estimates ``"placing"`` (:func:`hil.recording.reader.load`)
    can have them taken as they are read again (:func:`streamed`, and
    :func:`hil.analysis.replay.streamed`): a long, clean run of one START at most, without gaps,
    whose truth (if any) is at its samples, with no board stream, and whose ESTIMATE_k streams each
    have one frame per envelope frame or none. (That their counters are the envelope's in turn,
    which decoding also asks, is checked as they are read.)"""
    idx = run.sample_index
    counts = rec.counts.standard
    frames = run.n_samples // wire.SAMPLES_PER_ENVELOPE
    return (run.clean() and rec.starts() <= 1 and run.n_samples > SMALL and isinstance(idx, Arange)
            and (run.truth is None or same_index(run.truth.sample_index, idx)) and counts[wire.frame_id("ESTIMATE_BOARD")] == 0
            and all(int(counts[wire.frame_id(wire.estimate_name(k))]) in (0, frames) for k in range(wire.MAX_ESTIMATE_SLOTS)))


def streamed(path, rec, run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None, progress=None,
             figures: bool = True) -> bool:
    """The long-run scan of a run read without its estimates (:func:`streamable` says which),
    made as the file's ESTIMATE streams are read again, chunk by chunk
    (:func:`hil.recording.reader.stream_estimates`): each block of the scan's grid as soon as
    every stream's estimates of it have been read, then let go; the spectra segment by segment as
    they fill; slot 0's latency from its receive times. Kept on the run (and its latency set),
    so :func:`summary`, :func:`figures` and :func:`write` then report what they would of the run
    read whole, the same numbers, without an hour's estimates (1.1 GB) ever held. False (nothing
    kept) where a stream's frames turn out not to be the envelope's in turn, which decoding would
    place otherwise; :class:`~hil.errors.TooLarge` where the run read and what the scan holds
    (each stream's spectrum ring and segment, the latency: an hour's are 0.26 GB) pass the memory
    budget. ``progress(done, total)``: the scan's blocks."""
    from hil.recording import mcap_io, reader

    if not streamable(rec, run):
        return False
    n, s0 = run.n_samples, run.sample_index.start
    slot_names = rec.slot_names(rec.scenario(held=False))  # as decoding names them
    recorded = {k: slot_names[k] for k in range(wire.MAX_ESTIMATE_SLOTS) if rec.counts.standard[wire.frame_id(wire.estimate_name(k))]}
    if not recorded:
        return True  # nothing to read again: the run is what decoding makes of it
    scan = Scan(run, tuple(recorded.values()), window, commanded_rad_s, progress, figures)
    # what the scan holds besides the run (its spectra's rings and segments, the latency) within
    # what the read was allowed: streamed, a run is read once whole and its estimates never
    budget = mcap_io.memory_budget_bytes()
    need = rec.held_bytes() + _Welch.pushed_bytes(len(recorded), scan.w1 - scan.w0) * (scan.rate_hz is not None) + 4 * (n // 2) * (0 in recorded)
    if need > budget:
        scan.finish()
        raise TooLarge(f"recording: expected one whose run and scan fit the memory budget of {budget / 1e6:.0f} MB (half this machine's "
                       f"memory), but reporting {str(path)!r} as it is read needs {need / 1e6:.0f} MB")
    bufs = {k: reader.EstimateBuffer(s0, n) for k in recorded}
    by_name = {recorded[k]: b for k, b in bufs.items()}
    scan.stream()
    env_t = run.t_ns.a  # each envelope frame's receive time (the run's frames in turn, from the first)
    latency: list = []
    _, chunks = reader.stream_estimates(path, latency=0 in recorded)
    try:
        for got in chunks:
            for k, c in got.items():
                if k not in bufs:
                    continue
                m0 = bufs[k].hi // wire.SAMPLES_PER_ENVELOPE
                if not bufs[k].push(c):
                    return False
                if k == 0:
                    latency.append(reader.frame_latency(c.t_ns, env_t[m0:m0 + c.counter.size]))
            scanned = scan.add_ready(by_name, min(b.hi for b in bufs.values()))
            for b in bufs.values():
                b.drop(scanned)
        if scan.done < len(scan.grid):
            return False  # the file ended before the run's estimates did
    finally:
        chunks.close()
        scan.finish()
    run.__dict__.setdefault("_report_scans", {})[window] = scan
    if latency:
        run.latency_ns = np.concatenate(latency)
    return True


def summary(run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None, progress=None) -> dict:
    """Everything the report prints, as plain data (the ``--json`` twin). ``progress(done,
    total)``: the blocks of a long run's scan."""
    _scan(run, window, commanded_rad_s, progress)
    return {
        "samples": run.n_samples,
        "duration_s": run.duration_s,
        "sample_rate_hz": run.sample_rate_hz,
        "contiguous": run.contiguous(),
        "window": {"start_s": window.start_s, "end_s": window.end_s, "from_sample": first_sample(run)},
        "truth": run.truth_source,
        "metrics": compare(run, window) if run.truth is not None else {},
        "without_truth": without_truth(run, window, commanded_rad_s),
        "frame_stats": run.frame_stats,
        "latency": latency_summary(run.latency_ns),
        "warnings": list(run.warnings),
    } | ({"bus": run.bus} if run.bus is not None else {})


# --- figures ----------------------------------------------------------------------------------

def _envelope_of(t: np.ndarray, y: np.ndarray, zoom_from_s: float | None = None) -> tuple:
    """(t, lo, hi, largest |y| from ``zoom_from_s`` on) of a whole series (lo is hi when short)."""
    tt, lo, hi = minmax_envelope(t, y)
    tail = None
    if zoom_from_s is not None:
        x = np.abs(y[t >= zoom_from_s])
        tail = float(x.max()) if x.size else None
    return tt, lo, hi, tail


def _plot_series(ax, series: tuple, label):
    tt, lo, hi = series[:3]
    if lo is hi:
        ax.plot(tt, lo, lw=0.6, label=label)
    else:
        (line,) = ax.plot(tt, hi, lw=0.6, label=label)
        ax.plot(tt, lo, lw=0.6, color=line.get_color())


def _time_figure(plt, path: Path, top: dict, bottom: dict, ylabels: tuple, title: str, zoom_from_s: float | None) -> Path:
    """Two stacked time series panels of {label: (t_s, lo, hi, tail)} (:func:`_envelope_of`);
    with ``zoom_from_s`` the y range is fitted to the values from that time on (the start-up
    transient would dwarf the noise): ``tail``, the largest of them."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for ax, panel, ylabel in zip(axes, (top, bottom), ylabels):
        for label, series in panel.items():
            _plot_series(ax, series, label)
        if zoom_from_s is not None:
            tails = [s[3] for s in panel.values() if s[3] is not None]
            lim = 1.2 * max(tails, default=1.0)
            ax.set_ylim(-lim, lim)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    axes[1].set_xlabel("sample time (s)")
    axes[0].set_title(title)
    from hil.analysis.figures import _save

    return _save(fig, path)


def _figure_data(run: Run, window: metrics_mod.Window, progress=None) -> dict:
    """Per stream: errors (pe and ve envelopes, with tails), estimates (theta and omega
    envelopes), histograms ((density, edges) of pe and ve from the window's start), spectrum; and
    the truth's envelopes: from the scan for long streams, from whole arrays for the rest."""
    scan = _scan(run, window, ANY, progress, figures=True)
    skip = scan.names if scan is not None else ()
    t0 = first_sample(run)
    fs = run.sample_rate_hz
    out: dict = {"errors": {}, "estimates": {}, "histograms": {}, "spectra": {}, "truth": None}
    for name in _names(run, scan):
        if name in skip:
            tc, ev = scan.t_columns, scan.envelopes[name]
            out["estimates"][name] = ((tc, ev[0][0], ev[0][1], None), (tc, ev[1][0], ev[1][1], None))
            if run.truth is not None:
                tails = scan.tails[name]
                has_tail = scan.hist_start < run.n_samples
                out["errors"][name] = ((tc, ev[2][0], ev[2][1], tails[0] if has_tail else None),
                                       (tc, ev[3][0], ev[3][1], tails[1] if has_tail else None))
                h = scan.histograms[name]
                if h[0] is not None:
                    out["histograms"][name] = h
                if out["truth"] is None:
                    tv = scan.envelopes["truth"]
                    out["truth"] = ((tc, tv[0][0], tv[0][1], None), (tc, tv[1][0], tv[1][1], None))
            if name in scan.spectra:
                out["spectra"][name] = scan.spectra[name]
            continue
        stream = run.estimates[name]
        if run.truth is not None:
            k, th, om, th_hat, om_hat = aligned(run, stream)
            pe, ve = metrics_mod.errors(th, om, th_hat, om_hat)
            t = (k - t0) / fs
            out["errors"][name] = (_envelope_of(t, pe, window.start_s), _envelope_of(t, ve, window.start_s))
            sel = t >= window.start_s
            if sel.any():
                out["histograms"][name] = tuple(np.histogram(x[sel], bins=100, density=True) for x in (pe, ve))
            if out["truth"] is None:
                out["truth"] = (_envelope_of(t, metrics_mod.wrap_pi(th)), _envelope_of(t, om))
        t = (_arr(stream.sample_index) - t0) / fs
        out["estimates"][name] = (_envelope_of(t, _arr(stream.theta_rad)), _envelope_of(t, _arr(stream.omega_rad_s)))
        w = windowed(run, stream, window)
        if w.sample_index.size >= 256:
            f, asd = metrics_mod.velocity_spectrum(w.omega_rad_s, stream_rate_hz(run, w))
            out["spectra"][name] = _spectrum_points(f[1:], asd[1:])
    return out


def _draw_errors(plt, path: Path, data: dict, window: metrics_mod.Window) -> Path:
    """Errors over time (the paper's Figures 9 and 10), zoomed on the steady state."""
    pos = {n: v[0] for n, v in data["errors"].items()}
    vel = {n: v[1] for n, v in data["errors"].items()}
    return _time_figure(plt, path, pos, vel, ("position error (rad)", "velocity error (rad/s)"),
                        "Estimation errors (truth - estimate), as the paper's Figures 9 and 10", window.start_s)


def _draw_estimates(plt, path: Path, data: dict, window: metrics_mod.Window) -> Path:
    """The estimates (the paper's Figure 12), with the truth where there is truth."""
    pos = {"truth": data["truth"][0]} if data["truth"] is not None and data["errors"] else {}
    vel = {"truth": data["truth"][1]} if data["truth"] is not None and data["errors"] else {}
    for n, (p_, v_) in data["estimates"].items():
        pos[n], vel[n] = p_, v_
    return _time_figure(plt, path, pos, vel, ("position (rad)", "velocity (rad/s)"),
                        "Estimated rotor position and velocity, as the paper's Figure 12", None)


def _draw_histograms(plt, path: Path, data: dict, window: metrics_mod.Window) -> Path:
    """The error histograms over the steady-state window."""
    fig, (hp, hv) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, (hpos, hvel) in data["histograms"].items():
        hp.stairs(hpos[0], hpos[1], label=name)
        hv.stairs(hvel[0], hvel[1], label=name)
    hp.set_xlabel("position error (rad)")
    hv.set_xlabel("velocity error (rad/s)")
    for ax in (hp, hv):
        ax.set_ylabel("density")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle(f"Error distributions from {window.start_s:g} s")
    from hil.analysis.figures import _save

    return _save(fig, path)


def _draw_spectra(plt, path: Path, data: dict, window: metrics_mod.Window) -> Path:
    """The velocity noise spectra over the window: what separates the loops without a reference."""
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for name, (f, asd) in data["spectra"].items():
        ax.loglog(f, asd, lw=0.8, label=name)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("velocity noise ((rad/s)/sqrt(Hz))")
    ax.set_title(f"Velocity estimate spectra from {window.start_s:g} s (Welch)")
    ax.grid(True, which="both", alpha=0.3)
    if ax.lines:
        ax.legend()
    from hil.analysis.figures import _save

    return _save(fig, path)


#: each figure's drawing, in the order the figures are listed
_DRAW = {"errors": _draw_errors, "estimates": _draw_estimates, "histograms": _draw_histograms, "spectra": _draw_spectra}


def _draw(names: list, data: dict, window: metrics_mod.Window, out: Path) -> dict:
    """Draw the figures ``names`` of ``data`` into ``out``: name -> path."""
    from hil.analysis.figures import plt

    return {n: _DRAW[n](plt, out / f"{n}.png", data, window) for n in names}


def figures(run: Run, out: Path, window: metrics_mod.Window, progress=None) -> dict:
    """Write the figures into ``out``; return their paths. Always estimates.png (the paper's Figure
    12) and spectra.png (velocity noise); with truth also errors.png (Figures 9 and 10) and
    histograms.png, and the truth in estimates.png. The figures are drawn by two processes at
    once where there are two cores (one forked, sharing the figures' data): matplotlib spends a
    third of a second a figure, most of a short run's report."""
    import hil.analysis.figures  # noqa: F401 - matplotlib (Agg) here, before a fork, so that the child need not import it

    out.mkdir(parents=True, exist_ok=True)
    data = _figure_data(run, window, progress)
    names = [n for n in _DRAW if n != "errors" or run.truth is not None]
    if not data["errors"]:
        names.remove("histograms")
    jobs = [(names[0::2], data, window, out), (names[1::2], data, window, out)] if forking.WORKERS > 1 and len(names) > 1 else []
    drawn = forking.forked(_draw, jobs) if jobs else None
    if drawn is None:
        drawn = [_draw(names, data, window, out)]
    got = {k: v for d in drawn for k, v in d.items()}
    return {n: got[n] for n in names}


#: points a spectrum is drawn with at most (log-spaced columns, min and max of each): a long run's
#: Welch segment has millions of bins, more than a figure has pixels
SPECTRUM_POINTS = 4000


def _spectrum_points(f: np.ndarray, asd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A log-frequency spectrum thinned to SPECTRUM_POINTS: the bins of each of SPECTRUM_POINTS / 2
    log-spaced columns drawn as their least and largest value, so no peak is lost."""
    if f.size <= SPECTRUM_POINTS or f[0] <= 0:
        return f, asd
    edges = np.geomspace(f[0], f[-1] * (1 + 1e-12), SPECTRUM_POINTS // 2 + 1)
    at = np.searchsorted(f, edges)
    starts = np.unique(at[:-1][at[:-1] < f.size])
    lo, hi = np.minimum.reduceat(asd, starts), np.maximum.reduceat(asd, starts)
    fc = f[starts]
    return np.repeat(fc, 2), np.stack([lo, hi], axis=1).ravel()


def markdown(s: dict, figure_paths: dict | None = None, title: str = "Bench run report") -> str:
    lines = [f"# {title}", "", f"{s['samples']} envelope samples, {s['duration_s']:.3f} s at {s['sample_rate_hz']:g} Hz"
             f"{'' if s['contiguous'] else ' (with gaps)'}; metrics from {s['window']['start_s']:g} s after the first sample "
             f"received (sample {s['window']['from_sample']}). Truth: {s['truth']}.", ""]
    if s["warnings"]:
        lines += ["Warnings:", ""] + [f"- {w}" for w in s["warnings"]] + [""]
    if s["metrics"]:
        lines += ["## Estimation errors (Table 2 style)", "",
                  "| demodulator | pos AVG (rad) | pos STD (rad) | vel AVG (rad/s) | vel STD (rad/s) | pos peak | vel peak |",
                  "|---|---|---|---|---|---|---|"]
        for name, m in s["metrics"].items():
            lines.append(f"| {name} | {m['pos_avg']:.4g} | {m['pos_std']:.4g} | {m['vel_avg']:.4g} | {m['vel_std']:.4g} "
                         f"| {m['pos_peak']:.4g} | {m['vel_peak']:.4g} |")
    nt = s["without_truth"]
    cmd = nt["commanded_rad_s"]
    lines += ["", "## Velocity estimates (Table 4 style: needs no truth)", "",
              "| demodulator | vel AVG (rad/s) | vel STD (rad/s) |" + (f" AVG - {cmd:g} (rad/s) | RMS about {cmd:g} (rad/s) |" if cmd is not None else ""),
              "|---|---|---|" + ("---|---|" if cmd is not None else "")]
    for name, v in nt["velocity"].items():
        lines.append(f"| {name} | {v['vel_avg']:.4g} | {v['vel_std']:.4g} |"
                     + (f" {v['vel_avg_minus_commanded']:.4g} | {v['vel_rms_about_commanded']:.4g} |" if cmd is not None else ""))
    if nt["pairs"]:
        lines += ["", "## The demodulators against each other", "",
                  "| pair | pos diff AVG (rad) | pos diff STD (rad) | vel diff AVG (rad/s) | vel diff STD (rad/s) |", "|---|---|---|---|---|"]
        lines += [f"| {k} | {d['pos_diff_avg']:.4g} | {d['pos_diff_std']:.4g} | {d['vel_diff_avg']:.4g} | {d['vel_diff_std']:.4g} |"
                  for k, d in nt["pairs"].items()]
    if nt["noise_bands"]:
        bands = list(dict.fromkeys(b for v in nt["noise_bands"].values() for b in v))  # a decimated stream has fewer
        lines += ["", "## Velocity noise by band (RMS, rad/s)", "", "| demodulator | " + " | ".join(bands) + " |",
                  "|---|" + "---|" * len(bands)]
        lines += [f"| {n} | " + " | ".join(f"{v[b]:.3g}" if b in v else "-" for b in bands) + " |" for n, v in nt["noise_bands"].items()]
    if s["frame_stats"]:
        fs = s["frame_stats"]
        lines += ["", "## Frames", "",
                  "ENVELOPE frames by what the demodulator's sequence check made of them (the same check a live demodulator "
                  "runs: docs/wire-integrity.md); corrupt = wrong DLC or E2E CRC, never demodulated.", "",
                  "| statistic | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in fs.items() if not isinstance(v, dict)]
        if fs.get("frames_by_id"):
            lines += ["", "| id | frames |", "|---|---|"] + [f"| {k} | {v} |" for k, v in fs["frames_by_id"].items()]
    if s.get("bus"):
        lines += ["", "## The bus, measured", "", bus_markdown(s["bus"])]
    lat = s["latency"]
    if lat.get("count"):
        lines += ["", "## Latency (envelope arrival to estimate sent)", "",
                  f"p50 {lat['p50_us']:.1f} us, p99 {lat['p99_us']:.1f} us, p99.9 {lat['p999_us']:.1f} us, max {lat['max_us']:.1f} us "
                  f"over {lat['count']} frames."]
    if figure_paths:
        lines += ["", "## Figures", ""] + [f"- {k}: ![{k}]({Path(v).name})" for k, v in figure_paths.items()]
    lines.append("")
    return "\n".join(lines)


def bus_markdown(b: dict) -> str:
    """The measured bus (:meth:`hil.protocol.busload.MeasuredBus.result`, beside the DBC's budget
    where the recording says which run it is) as Markdown tables."""
    lines = [f"Over {b['span_s']:.3f} s, worst-case bits with stuffing as `hil protocol` counts them; the budget: the DBC's "
             "streams at the recording's sample rate, TRUTH and ESTIMATE at the bench's default decimation.", "",
             "| channel | frames | load | budget | bit rate |", "|---|---|---|---|---|"]
    for name, c in b["channels"].items():
        budget = f"{100 * c['budget_load']:.2f} %" if "budget_load" in c else "-"
        rate = f"{c['bitrate'] / 1e6:g} Mbit/s" + (f" ({c['data_bitrate'] / 1e6:g} data)" if name == "bench-internal" else "")
        lines.append(f"| {name} | {c['frames']} | {100 * (c['load'] or 0):.2f} % | {budget} | {rate} |")
    lines += ["", "| message | frames | rate (Hz) | budget (Hz) | load | period | jitter p99 | jitter max |",
              "|---|---|---|---|---|---|---|---|"]
    for fid, r in b["by_id"].items():
        m = wire.lookup(int(fid, 16))
        lines.append(f"| {m.name if m else fid} | {r['frames']} | {r['rate_hz'] or 0:.1f} | "
                     + (f"{r['budget_rate_hz']:.1f}" if "budget_rate_hz" in r else "-")
                     + f" | {100 * (r['load'] or 0):.3f} % | "
                     + (f"{1e3 * r['period_median_s']:.3f} ms | {1e6 * r['jitter_p99_s']:.0f} us | {1e6 * r['jitter_max_s']:.0f} us |"
                        if "period_median_s" in r else "- | - | - |"))
    lines += ["", f"Error frames {b['error_frames']}, controller state changes {b['state_changes']}, bus-off {b['bus_off']}."]
    return "\n".join(lines)


def _import_matplotlib():
    """Import matplotlib (Agg) in a thread of its own; the thread, to join before drawing."""
    def load():
        import hil.analysis.figures  # noqa: F401 - matplotlib (Agg), imported for figures()

    t = threading.Thread(target=load, name="report-matplotlib", daemon=True)
    t.start()
    return t


def write(run: Run, out: Path, window: metrics_mod.Window, title: str = "Bench run report", commanded_rad_s: float | None = None,
          progress=None) -> dict:
    """Summary, figures and summary.md (+ summary.json) in ``out``; returns the summary with file
    paths. ``progress(done, total)``: the blocks of a long run's scan (one scan gives both)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    streams = bool(run.estimates) or _streamed(run, window) is not None
    if streams:
        importing = _import_matplotlib()  # a second of importing, while the scan runs
        _scan(run, window, commanded_rad_s, progress, figures=True)
        importing.join()
    s = summary(run, window, commanded_rad_s)
    paths = figures(run, out, window) if streams else {}
    (out / "summary.md").write_text(markdown(s, paths, title))
    s["files"] = {k: str(v) for k, v in paths.items()} | {"summary": str(out / "summary.md")}
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=float))
    return s
