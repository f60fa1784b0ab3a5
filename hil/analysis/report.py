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
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hil.core import metrics as metrics_mod
from hil.recording.model import Run, Stream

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


def first_sample(run: Run) -> int:
    """The sample index the metric window counts from: the first envelope sample received."""
    return int(run.sample_index[0]) if run.n_samples else 0


def window_positions(run: Run, k: np.ndarray, window: metrics_mod.Window) -> tuple[int, int]:
    """[k0, k1) positions in the sorted sample indices ``k`` of the window's sample times, counted
    from the first sample received (the samples may start late or have gaps)."""
    t = (k - first_sample(run)) / run.sample_rate_hz
    k0 = int(np.searchsorted(t, window.start_s - 0.5 / run.sample_rate_hz))
    k1 = k.size if window.end_s is None else int(np.searchsorted(t, window.end_s - 0.5 / run.sample_rate_hz))
    return k0, k1


def compare(run: Run, window: metrics_mod.Window) -> dict:
    """Metrics per demodulator against the truth: {name: Metrics.as_dict()}.

    The window is in seconds of sample time from the first sample received (:func:`first_sample`).
    """
    out = {}
    for name, stream in run.estimates.items():
        k, th, om, th_hat, om_hat = aligned(run, stream)
        if k.size == 0:
            continue
        # metrics.compute windows by array position
        k0, k1 = window_positions(run, k, window)
        if k1 <= k0:
            continue
        w = metrics_mod.Window(start_s=k0 / run.sample_rate_hz, end_s=None if window.end_s is None else k1 / run.sample_rate_hz,
                               settle_pos_rad=window.settle_pos_rad, settle_vel_rad_s=window.settle_vel_rad_s)
        out[name] = metrics_mod.compute(th, om, th_hat, om_hat, run.sample_rate_hz, w).as_dict()
    return out


def windowed(run: Run, stream: Stream, window: metrics_mod.Window) -> Stream:
    """The part of an estimate stream inside the metric window."""
    order = np.argsort(stream.sample_index, kind="stable")
    k = stream.sample_index[order]
    k0, k1 = window_positions(run, k, window)
    sel = order[k0:k1]
    return Stream(stream.sample_index[sel], stream.theta_rad[sel], stream.omega_rad_s[sel])


def stream_rate_hz(run: Run, stream: Stream) -> float:
    """Samples per second of an estimate stream: the run's rate, or less for a decimated one (the
    board's ESTIMATE_BOARD carries one sample in a hundred)."""
    step = np.median(np.diff(stream.sample_index)) if stream.sample_index.size > 1 else 1.0
    return run.sample_rate_hz / max(float(step), 1.0)


def _windowed_streams(run: Run, window: metrics_mod.Window) -> dict:
    streams = {n: windowed(run, s, window) for n, s in run.estimates.items()}
    return {n: s for n, s in streams.items() if s.sample_index.size}


def velocity_stats(run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None, streams=None) -> dict:
    """The paper's Table 4 per demodulator over the metric window: {name: VelocityStats.as_dict()}."""
    streams = _windowed_streams(run, window) if streams is None else streams
    return {n: metrics_mod.velocity_stats(s.omega_rad_s, commanded_rad_s).as_dict() for n, s in streams.items()}


def without_truth(run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None) -> dict:
    """What needs no truth, per demodulator over the metric window: the paper's Table 4 (velocity
    AVG and STD; with ``commanded_rad_s``, the offset from it and the RMS about it), velocity noise
    by band, and each pair of demodulators against each other on their common samples."""
    streams = _windowed_streams(run, window)
    velocity = velocity_stats(run, window, commanded_rad_s, streams)
    noise = {n: metrics_mod.velocity_noise_bands(s.omega_rad_s, stream_rate_hz(run, s)) for n, s in streams.items()
             if s.sample_index.size >= 256}
    pairs = {}
    names = list(streams)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            common, ia, ib = np.intersect1d(streams[a].sample_index, streams[b].sample_index, assume_unique=False, return_indices=True)
            if common.size:
                sa, sb = streams[a], streams[b]
                pairs[f"{a} - {b}"] = metrics_mod.difference_stats(sa.theta_rad[ia], sa.omega_rad_s[ia], sb.theta_rad[ib], sb.omega_rad_s[ib])
    return {"velocity": velocity, "noise_bands": noise, "pairs": pairs, "commanded_rad_s": commanded_rad_s}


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


def _time_figure(plt, path: Path, top: dict, bottom: dict, ylabels: tuple, title: str, zoom_from_s: float | None) -> Path:
    """Two stacked time series panels of {label: (t_s, y)}; with ``zoom_from_s`` the y range is
    fitted to the values from that time on (the start-up transient would dwarf the noise)."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for ax, panel, ylabel in zip(axes, (top, bottom), ylabels):
        for label, (t, y) in panel.items():
            _plot_series(ax, t, y, label)
        if zoom_from_s is not None:
            tail = [np.abs(y[t >= zoom_from_s]) for t, y in panel.values()]
            lim = 1.2 * max((float(x.max()) for x in tail if x.size), default=1.0)
            ax.set_ylim(-lim, lim)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    axes[1].set_xlabel("sample time (s)")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def figures(run: Run, out: Path, window: metrics_mod.Window) -> dict:
    """Write the figures into ``out``; return their paths. Always estimates.png (the paper's Figure
    12) and spectra.png (velocity noise); with truth also errors.png (Figures 9 and 10) and
    histograms.png, and the truth in estimates.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    t0 = first_sample(run)
    series = {}
    if run.truth is not None:
        for name, stream in run.estimates.items():
            k, th, om, th_hat, om_hat = aligned(run, stream)
            pe, ve = metrics_mod.errors(th, om, th_hat, om_hat)
            series[name] = ((k - t0) / run.sample_rate_hz, pe, ve, th, om, th_hat, om_hat)
        # errors over time (paper Figures 9 and 10), zoomed on the steady state
        pos = {n: (v[0], v[1]) for n, v in series.items()}
        vel = {n: (v[0], v[2]) for n, v in series.items()}
        paths["errors"] = _time_figure(plt, out / "errors.png", pos, vel, ("position error (rad)", "velocity error (rad/s)"),
                                       "Estimation errors (truth - estimate), as the paper's Figures 9 and 10", window.start_s)
    # estimates (paper Figure 12), with the truth where there is truth
    first = next(iter(series.values()), None)
    pos = {"truth": (first[0], metrics_mod.wrap_pi(first[3]))} if first is not None else {}
    vel = {"truth": (first[0], first[4])} if first is not None else {}
    for n, stream in run.estimates.items():
        t = (stream.sample_index - t0) / run.sample_rate_hz
        pos[n], vel[n] = (t, stream.theta_rad), (t, stream.omega_rad_s)
    paths["estimates"] = _time_figure(plt, out / "estimates.png", pos, vel, ("position (rad)", "velocity (rad/s)"),
                                      "Estimated rotor position and velocity, as the paper's Figure 12", None)
    if series:  # error histograms over the steady-state window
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
    # velocity noise spectra over the window: what separates the loops without a reference
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for name, stream in run.estimates.items():
        w = windowed(run, stream, window)
        if w.sample_index.size >= 256:
            f, asd = metrics_mod.velocity_spectrum(w.omega_rad_s, stream_rate_hz(run, w))
            ax.loglog(f[1:], asd[1:], lw=0.8, label=name)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("velocity noise ((rad/s)/sqrt(Hz))")
    ax.set_title(f"Velocity estimate spectra from {window.start_s:g} s (Welch)")
    ax.grid(True, which="both", alpha=0.3)
    if ax.lines:
        ax.legend()
    fig.tight_layout()
    paths["spectra"] = out / "spectra.png"
    fig.savefig(paths["spectra"], dpi=100)
    plt.close(fig)
    return paths


def summary(run: Run, window: metrics_mod.Window, commanded_rad_s: float | None = None) -> dict:
    """Everything the report prints, as plain data (the ``--json`` twin)."""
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
    }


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
    lat = s["latency"]
    if lat.get("count"):
        lines += ["", "## Latency (envelope arrival to estimate sent)", "",
                  f"p50 {lat['p50_us']:.1f} us, p99 {lat['p99_us']:.1f} us, p99.9 {lat['p999_us']:.1f} us, max {lat['max_us']:.1f} us "
                  f"over {lat['count']} frames."]
    if figure_paths:
        lines += ["", "## Figures", ""] + [f"- {k}: ![{k}]({Path(v).name})" for k, v in figure_paths.items()]
    lines.append("")
    return "\n".join(lines)


def write(run: Run, out: Path, window: metrics_mod.Window, title: str = "Bench run report", commanded_rad_s: float | None = None) -> dict:
    """Summary, figures and summary.md (+ summary.json) in ``out``; returns the summary with file paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = summary(run, window, commanded_rad_s)
    paths = figures(run, out, window) if run.estimates else {}
    (out / "summary.md").write_text(markdown(s, paths, title))
    s["files"] = {k: str(v) for k, v in paths.items()} | {"summary": str(out / "summary.md")}
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=float))
    return s
