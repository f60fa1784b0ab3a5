"""Small running statistics for the nodes: integer-ns samples, percentiles on demand."""

from __future__ import annotations

import numpy as np


class Durations:
    """A growing int64 array of durations in ns, with a bounded recent window for status frames."""

    def __init__(self, capacity: int = 1 << 16, recent: int = 8192):
        self._a = np.empty(capacity, dtype=np.int64)
        self.n = 0
        self.recent = recent

    def add(self, value_ns: int) -> None:
        if self.n == self._a.size:
            self._a = np.concatenate([self._a, np.empty(self._a.size, dtype=np.int64)])
        self._a[self.n] = value_ns
        self.n += 1

    def add_many(self, values_ns) -> None:
        """Several durations at once (one numpy copy instead of a call per value)."""
        v = np.asarray(values_ns, dtype=np.int64).ravel()
        need = self.n + v.size
        if need > self._a.size:
            grown = np.empty(max(need, 2 * self._a.size), dtype=np.int64)
            grown[:self.n] = self._a[:self.n]
            self._a = grown
        self._a[self.n:need] = v
        self.n = need

    @property
    def values(self) -> np.ndarray:
        return self._a[:self.n]

    def percentiles_s(self, qs=(50, 99, 99.9), recent_only: bool = False) -> list[float]:
        v = self.values[-self.recent:] if recent_only else self.values
        if v.size == 0:
            return [0.0 for _ in qs]
        return [x * 1e-9 for x in percentiles(v, qs)]

    def max_s(self, recent_only: bool = False) -> float:
        v = self.values[-self.recent:] if recent_only else self.values
        return float(v.max()) * 1e-9 if v.size else 0.0

    def summary(self) -> dict:
        p50, p99, p999 = self.percentiles_s()
        return {"count": self.n, "p50_s": p50, "p99_s": p99, "p999_s": p999, "max_s": self.max_s(),
                "mean_s": float(self.values.mean()) * 1e-9 if self.n else 0.0}


def percentiles(v: np.ndarray, qs) -> list[float]:
    """``np.percentile(v, qs)`` (its default, linear method), the same floats, from one
    ``np.partition`` at the ranks needed: np.percentile of the 8192 recent values took 0.3 ms after
    a sleep, this 0.18, and the nodes take it for every STATUS page in the time of the frames due
    next (tests/test_live_fast_path.py holds the two equal)."""
    n = v.size
    at = [q / 100 * (n - 1) for q in qs]
    lo = [int(x) for x in at]
    part = np.partition(v, sorted({k for i in lo for k in (i, min(i + 1, n - 1))}))
    out = []
    for x, i in zip(at, lo):
        a, b, t = float(part[i]), float(part[min(i + 1, n - 1)]), x - i
        # numpy's interpolation, from whichever end is nearer (numpy/lib/_function_base_impl._lerp)
        out.append(b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t)
    return out
