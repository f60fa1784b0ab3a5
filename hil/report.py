"""Reports on a :class:`~hil.run.Run`: the Table-2-style comparison of the demodulators, frame
statistics, latency percentiles, figures (errors over time as the paper's Figures 9-10, estimates as
its Figure 12, error histograms) and a Markdown summary that links them.

Long runs are plotted through a min/max envelope per pixel column, so an hour at 10 kHz draws as
fast as a second and loses no excursion.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hil.core import metrics as metrics_mod
from hil.run import Run, Stream

PLOT_COLUMNS = 2000


def aligned(run: Run, stream: Stream) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(sample_index, theta_true, omega_true, theta_hat, omega_hat) on the samples both cover."""
    truth = run.truth
    if truth is None:
        raise ValueError("the run has no truth")
    if truth.sample_index.size == stream.sample_index.size and np.array_equal(truth.sample_index, stream.sample_index):
        return stream.sample_index, truth.theta_rad, truth.omega_rad_s, stream.theta_rad, stream.omega_rad_s
    pos = np.searchsorted(truth.sample_index, stream.sample_index)
    pos = np.clip(pos, 0, truth.sample_index.size - 1)
    ok = truth.sample_index[pos] == stream.sample_index
    p = pos[ok]
    return stream.sample_index[ok], truth.theta_rad[p], truth.omega_rad_s[p], stream.theta_rad[ok], stream.omega_rad_s[ok]


def compare(run: Run, window: metrics_mod.Window) -> dict:
    """Metrics per demodulator against the truth: {name: Metrics.as_dict()}.

    The window is in seconds of sample time (sample_index / rate) from sample 0.
    """
    out = {}
    for name, stream in run.estimates.items():
        k, th, om, th_hat, om_hat = aligned(run, stream)
        if k.size == 0:
            continue
        # metrics.compute windows by array position; the samples may start late or have gaps,
        # so find the positions of the window's sample times first (k is sorted)
        t = k / run.sample_rate_hz
        k0 = int(np.searchsorted(t, window.start_s - 0.5 / run.sample_rate_hz))
        k1 = k.size if window.end_s is None else int(np.searchsorted(t, window.end_s - 0.5 / run.sample_rate_hz))
        if k1 <= k0:
            continue
        w = metrics_mod.Window(start_s=k0 / run.sample_rate_hz, end_s=None if window.end_s is None else k1 / run.sample_rate_hz,
                               settle_pos_rad=window.settle_pos_rad, settle_vel_rad_s=window.settle_vel_rad_s)
        out[name] = metrics_mod.compute(th, om, th_hat, om_hat, run.sample_rate_hz, w).as_dict()
    return out


def latency_summary(latency_ns: np.ndarray | None) -> dict:
    """p50 / p99 / p99.9 / max of the envelope-arrival-to-estimate-sent latency, in microseconds."""
    if latency_ns is None or len(latency_ns) == 0:
        return {"count": 0}
    lat = np.asarray(latency_ns, dtype=float) / 1e3
    p50, p99, p999 = np.percentile(lat, [50, 99, 99.9])
    return {"count": int(lat.size), "p50_us": float(p50), "p99_us": float(p99), "p999_us": float(p999), "max_us": float(lat.max())}


def minmax_envelope(t: np.ndarray, y: np.ndarray, columns: int = PLOT_COLUMNS):
    """Decimate a long series to (t, ymin, ymax) per column; short series come back unchanged."""
    n = y.size
    if n <= 2 * columns:
        return t, y, y
    b = n // columns
    m = b * columns
    yy = y[:m].reshape(columns, b)
    return t[:m].reshape(columns, b)[:, 0], yy.min(axis=1), yy.max(axis=1)


def _plot_series(ax, t, y, label):
    tt, lo, hi = minmax_envelope(t, y)
    if lo is hi:
        ax.plot(tt, y, lw=0.6, label=label)
    else:
        (line,) = ax.plot(tt, hi, lw=0.6, label=label)
        ax.plot(tt, lo, lw=0.6, color=line.get_color())


def figures(run: Run, out: Path, window: metrics_mod.Window) -> dict:
    """Write errors.png, estimates.png and histograms.png; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    series = {}
    for name, stream in run.estimates.items():
        k, th, om, th_hat, om_hat = aligned(run, stream)
        pe, ve = metrics_mod.errors(th, om, th_hat, om_hat)
        series[name] = (k / run.sample_rate_hz, pe, ve, th, om, th_hat, om_hat)
    # errors over time (paper Figures 9 and 10)
    fig, (ap, av) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for name, (t, pe, ve, *_rest) in series.items():
        _plot_series(ap, t, pe, name)
        _plot_series(av, t, ve, name)
    steady = [np.abs(s[1][s[0] >= window.start_s]) for s in series.values()]
    lim = 1.2 * max((float(x.max()) for x in steady if x.size), default=1.0)
    ap.set_ylim(-lim, lim)
    steady_v = [np.abs(s[2][s[0] >= window.start_s]) for s in series.values()]
    lim_v = 1.2 * max((float(x.max()) for x in steady_v if x.size), default=1.0)
    av.set_ylim(-lim_v, lim_v)
    ap.set_ylabel("position error (rad)")
    av.set_ylabel("velocity error (rad/s)")
    av.set_xlabel("sample time (s)")
    for ax in (ap, av):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    ap.set_title("Estimation errors (truth - estimate), as the paper's Figures 9 and 10")
    fig.tight_layout()
    paths["errors"] = out / "errors.png"
    fig.savefig(paths["errors"], dpi=100)
    plt.close(fig)
    # estimates (paper Figure 12)
    fig, (ap, av) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    first = next(iter(series.values()), None)
    if first is not None:
        t, _, _, th, om, _, _ = first
        _plot_series(ap, t, metrics_mod.wrap_pi(th), "truth")
        _plot_series(av, t, om, "truth")
    for name, (t, _, _, _, _, th_hat, om_hat) in series.items():
        _plot_series(ap, t, th_hat, name)
        _plot_series(av, t, om_hat, name)
    ap.set_ylabel("position (rad)")
    av.set_ylabel("velocity (rad/s)")
    av.set_xlabel("sample time (s)")
    for ax in (ap, av):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    ap.set_title("Estimated rotor position and velocity, as the paper's Figure 12")
    fig.tight_layout()
    paths["estimates"] = out / "estimates.png"
    fig.savefig(paths["estimates"], dpi=100)
    plt.close(fig)
    # error histograms over the steady-state window
    fig, (hp, hv) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, (t, pe, ve, *_rest) in series.items():
        sel = t >= window.start_s
        if sel.any():
            hp.hist(pe[sel], bins=100, histtype="step", label=name, density=True)
            hv.hist(ve[sel], bins=100, histtype="step", label=name, density=True)
    hp.set_xlabel("position error (rad)")
    hv.set_xlabel("velocity error (rad/s)")
    for ax in (hp, hv):
        ax.set_ylabel("density")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle(f"Error distributions from {window.start_s:g} s")
    fig.tight_layout()
    paths["histograms"] = out / "histograms.png"
    fig.savefig(paths["histograms"], dpi=100)
    plt.close(fig)
    return paths


def summary(run: Run, window: metrics_mod.Window) -> dict:
    """Everything the report prints, as plain data (the ``--json`` twin)."""
    return {
        "samples": run.n_samples,
        "duration_s": run.duration_s,
        "sample_rate_hz": run.sample_rate_hz,
        "contiguous": run.contiguous(),
        "window": {"start_s": window.start_s, "end_s": window.end_s},
        "metrics": compare(run, window) if run.truth is not None else {},
        "frame_stats": run.frame_stats,
        "latency": latency_summary(run.latency_ns),
        "warnings": list(run.warnings),
    }


def markdown(s: dict, figure_paths: dict | None = None, title: str = "Bench run report") -> str:
    lines = [f"# {title}", "", f"{s['samples']} envelope samples, {s['duration_s']:.3f} s at {s['sample_rate_hz']:g} Hz"
             f"{'' if s['contiguous'] else ' (with gaps)'}; metrics from {s['window']['start_s']:g} s.", ""]
    if s["warnings"]:
        lines += ["Warnings:", ""] + [f"- {w}" for w in s["warnings"]] + [""]
    lines += ["## Estimation errors (Table 2 style)", "", "| demodulator | pos AVG (rad) | pos STD (rad) | vel AVG (rad/s) | vel STD (rad/s) | pos peak | vel peak |",
              "|---|---|---|---|---|---|---|"]
    for name, m in s["metrics"].items():
        lines.append(f"| {name} | {m['pos_avg']:.4g} | {m['pos_std']:.4g} | {m['vel_avg']:.4g} | {m['vel_std']:.4g} | {m['pos_peak']:.4g} | {m['vel_peak']:.4g} |")
    if s["frame_stats"]:
        lines += ["", "## Frames", "", "| statistic | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in s["frame_stats"].items()]
    lat = s["latency"]
    if lat.get("count"):
        lines += ["", "## Latency (envelope arrival to estimate sent)", "",
                  f"p50 {lat['p50_us']:.1f} us, p99 {lat['p99_us']:.1f} us, p99.9 {lat['p999_us']:.1f} us, max {lat['max_us']:.1f} us over {lat['count']} frames."]
    if figure_paths:
        lines += ["", "## Figures", ""] + [f"- {k}: ![{k}]({Path(v).name})" for k, v in figure_paths.items()]
    lines.append("")
    return "\n".join(lines)


def write(run: Run, out: Path, window: metrics_mod.Window, title: str = "Bench run report") -> dict:
    """Summary, figures and summary.md (+ summary.json) in ``out``; returns the summary with file paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = summary(run, window)
    paths = figures(run, out, window) if run.truth is not None and run.estimates else {}
    (out / "summary.md").write_text(markdown(s, paths, title))
    s["files"] = {k: str(v) for k, v in paths.items()} | {"summary": str(out / "summary.md")}
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=float))
    return s
