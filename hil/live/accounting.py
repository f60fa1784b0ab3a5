"""CPU and latency accounting for the bench's processes: figures read from outside the nodes."""

from __future__ import annotations

import os

import numpy as np

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process in seconds (Linux /proc), None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _TICK
    except (OSError, IndexError, ValueError):
        return None



def latency_by_second(latency_ns: np.ndarray, samples_per_frame: int, sample_rate_hz: float) -> dict:
    """p50, p99 and max latency (s) of the estimate frames in each second of scenario time."""
    per_s = {}
    t = np.arange(latency_ns.size) * samples_per_frame / sample_rate_hz
    for sec in range(int(t[-1]) + 1):
        v = latency_ns[(t >= sec) & (t < sec + 1)]
        per_s[sec] = {"p50_s": float(np.percentile(v, 50)) * 1e-9, "p99_s": float(np.percentile(v, 99)) * 1e-9,
                      "max_s": float(v.max()) * 1e-9}
    return per_s
