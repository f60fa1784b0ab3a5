"""Tuning: sweep loop parameters over a run's envelope samples and pick the best by a metric,
subject to bounds on others (for example velocity STD subject to |position AVG| <= 1e-6 rad).

Works on any :class:`~hil.recording.model.Run` with truth on every sample (a recording or an offline run).
"""

from __future__ import annotations

import dataclasses
import operator
import re
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from hil.core.correction import Correction, corrector
from hil.core.demodulators import AtanConfig
from hil.core.faults import Detection
from hil.core.metrics import Window
from hil.core.sweep import grid, sweep
from hil.errors import UsageError
from hil.recording.model import Run

METRICS = ("pos_avg", "pos_std", "vel_avg", "vel_std", "pos_peak", "vel_peak")
_OPS = {"<=": operator.le, "<": operator.lt, ">=": operator.ge, ">": operator.gt}


def parse_constraint(text: str) -> tuple[str, str, float]:
    """``pos_peak<=1e-3`` -> ("pos_peak", "<=", 1e-3); the metric's absolute value is compared."""
    m = re.fullmatch(r"\s*(\w+)\s*(<=|>=|<|>)\s*([-+0-9.eE]+)\s*", text)
    if not m or m.group(1) not in METRICS:
        raise UsageError(f"constraint: expected METRIC<=VALUE with METRIC one of {', '.join(METRICS)}, but got {text!r}")
    try:
        value = float(m.group(3))
    except ValueError:
        raise UsageError(f"constraint: expected a number after {m.group(2)}, but got {m.group(3)!r}") from None
    return m.group(1), m.group(2), value


def signal_arrays(run: Run):
    """(y_s, y_c, theta_true, omega_true) on the run's contiguous envelope samples."""
    if run.truth is None:
        raise UsageError("recording: expected truth for every sample (TRUTH frames, or --truth scenario where the attached "
                         "scenario's trajectory is what the rotor did), but got none")
    if not run.contiguous():
        raise UsageError("recording: expected contiguous envelope samples to sweep over, but got gaps (lost frames)")
    pos = np.searchsorted(run.truth.sample_index, run.sample_index)
    pos = np.clip(pos, 0, max(run.truth.sample_index.size - 1, 0))
    if run.truth.sample_index.size == 0 or not np.array_equal(run.truth.sample_index[pos], run.sample_index):
        raise UsageError("recording: expected truth for every envelope sample, but some are missing")
    return run.y_s, run.y_c, run.truth.theta_rad[pos], run.truth.omega_rad_s[pos]


SLICE_CONFIGS = 32  # configurations per vectorised pass: big enough to keep the pass efficient, small enough to report progress


class Source(NamedTuple):
    """One signal to sweep over: a recording or a simulated scenario, with truth on every sample."""

    name: str
    arrays: tuple  # (y_s, y_c, theta_true, omega_true), contiguous float64
    sample_rate_hz: float
    window: Window
    detection: Detection


def source_of(name: str, run: Run, window: Window, detection: Detection = Detection(), correction: Correction | None = None) -> Source:
    """A run to sweep over, its envelope through the scenario's ``[correction]`` first (the stages
    ahead of the loops are the same for every configuration of the grid, so they run once)."""
    y_s, y_c, theta, omega = signal_arrays(run)
    c = corrector(correction, run.sample_rate_hz)
    if c is not None:
        if correction.delay_compensated:
            raise UsageError(f"{name}: expected a [correction] the sweeps can apply ahead of the loops, but "
                             "sample_delay_compensation acts on each loop's own estimate: set correction.sample_delay_compensation=false "
                             "to tune")
        y_s, y_c = c.process(np.asarray(y_s, dtype=float), np.asarray(y_c, dtype=float))
    arrays = tuple(np.ascontiguousarray(a, dtype=float) for a in (y_s, y_c, theta, omega))
    return Source(name, arrays, run.sample_rate_hz, window, detection)


def sweep_task(arrays: tuple, sample_rate_hz: float, configs: list, window: Window, detection: Detection) -> list[dict]:
    """One task: a slice of the grid over one source. Pure (its result depends on its arguments
    only), so it runs the same in this process or on any cluster worker."""
    return sweep(configs, *arrays, sample_rate_hz, window, detection)


class TaskRunner(Protocol):
    """Runs tasks ``(fn, args)``; yields ``(task index, result)`` as each finishes."""

    def run(self, fn, tasks: list[tuple]) -> Iterator[tuple[int, object]]: ...


class LocalRunner:
    """Every task in this process, one after the other (numba's threads share the cores)."""

    def run(self, fn, tasks: list[tuple]) -> Iterator[tuple[int, object]]:
        for i, args in enumerate(tasks):
            yield i, fn(*args)


def tune(run: Run, base, axes: dict, window: Window, by: str = "vel_std", constraints=(), detection: Detection = Detection(),
         progress=None) -> dict:
    """Sweep ``axes`` over ``base`` (a loop config) on one run; rank feasible configurations by |by|."""
    return tune_many([source_of("run", run, window, detection)], base, axes, by, constraints, progress=progress)


def tune_many(sources: list[Source], base, axes: dict, by: str = "vel_std", constraints=(), runner: TaskRunner | None = None,
              progress=None) -> dict:
    """Sweep ``axes`` over ``base`` on every source; rank configurations by their worst |by|.

    A configuration is feasible when the constraints hold on every source, and is ranked by the
    largest |by| it gives on any of them (the settings that work on all the recordings). With one
    source the rows are that source's metrics. The work is one task per (source, slice of
    ``SLICE_CONFIGS`` configurations), run by ``runner`` (this process by default, or a cluster:
    :mod:`hil.analysis.cluster`); ``progress(done, total)`` in configurations swept, after each task. Each configuration's
    result depends on nothing else in its task, so the answer is the same however it is cut.
    """
    if isinstance(base, AtanConfig):
        raise UsageError("--demod: expected a tracking loop (type2 or type3), but got an atan demodulator")
    if by not in METRICS:
        raise UsageError(f"--by: expected one of {', '.join(METRICS)}, but got {by!r}")
    if not sources:
        raise UsageError("source: expected at least one recording or scenario, but got none")
    fields = {f.name for f in dataclasses.fields(base)} - {"kind", "loop"}
    for name in axes:
        if name not in fields:
            raise UsageError(f"--grid: expected a parameter of {base.kind} ({', '.join(sorted(fields))}), but got {name!r}")
    axes = {n: [int(v) if n == "order" else float(v) for v in vals] for n, vals in axes.items()}
    configs = grid(base, **axes)
    slices = [(i, configs[i:i + SLICE_CONFIGS]) for i in range(0, len(configs), SLICE_CONFIGS)]
    tasks, where = [], []
    for s, src in enumerate(sources):
        for start, part in slices:
            tasks.append((src.arrays, src.sample_rate_hz, part, src.window, src.detection))
            where.append((s, start))
    per_source: list[list] = [[None] * len(configs) for _ in sources]
    done = 0
    for k, result in (runner or LocalRunner()).run(sweep_task, tasks):
        s, start = where[k]
        per_source[s][start:start + len(result)] = result
        done += len(result)
        if progress is not None:
            progress(done, len(configs) * len(sources))
    rows = []
    for i, c in enumerate(configs):
        each = [per_source[s][i] for s in range(len(sources))]
        # the worst case over the sources, signed as it was measured
        worst = {m: max((r[m] for r in each), key=abs) for m in METRICS}
        ok = all(_OPS[op](abs(r[m]), v) for r in each for m, op, v in constraints)
        row = {**{n: getattr(c, n) for n in axes}, **worst, "feasible": ok}
        if len(sources) > 1:
            row["by_source"] = {src.name: r for src, r in zip(sources, each)}
        rows.append(row)
    feasible = sorted((r for r in rows if r["feasible"]), key=lambda r: abs(r[by]))
    return {"by": by, "constraints": [f"{m}{op}{v:g}" for m, op, v in constraints], "axes": list(axes),
            "configurations": len(rows), "feasible": len(feasible), "best": feasible[0] if feasible else None,
            "ranked": feasible, "rows": rows, "samples": int(sum(src.arrays[0].size for src in sources)),
            "sources": [src.name for src in sources], "tasks": len(tasks)}


def plot_tradeoff(result: dict, path: Path, x_metric: str = "pos_peak") -> Path:
    """Scatter of |by| against |x_metric| for every configuration; feasible ones filled, best ringed."""
    from hil.analysis.figures import _save, plt

    rows = result["rows"]
    by = result["by"]
    color_axis = result["axes"][-1]
    fig, ax = plt.subplots(figsize=(7.5, 5))
    xs = np.array([abs(r[x_metric]) for r in rows])
    ys = np.array([abs(r[by]) for r in rows])
    cs = np.array([float(r[color_axis]) for r in rows])
    feas = np.array([r["feasible"] for r in rows])
    sc = ax.scatter(xs[feas], ys[feas], c=cs[feas], cmap="viridis", s=22, label="feasible")
    ax.scatter(xs[~feas], ys[~feas], facecolors="none", edgecolors="grey", s=22, label="violates a bound")
    if result["best"] is not None:
        b = result["best"]
        ax.scatter([abs(b[x_metric])], [abs(b[by])], s=160, facecolors="none", edgecolors="red", linewidths=2, label="best")
    if feas.any():
        fig.colorbar(sc, ax=ax, label=color_axis)
    ax.set_xlabel(f"|{x_metric}|")
    ax.set_ylabel(f"|{by}|")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Tuning trade-off" + (f" subject to {', '.join(result['constraints'])}" if result["constraints"] else ""))
    return _save(fig, path)
