"""Figures as PNG files (matplotlib, Agg backend). Each function draws one figure, saves it and
returns the data it plotted, so tests can check the numbers behind the picture."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hil.core import analysis, loops, metrics  # noqa: E402

LABELS = {"type2": "type II tracking loop", "type3": "Chebyshev type III PLL", "atan": "arctangent"}


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def figure5(path: Path, ripples_db=(0.1, 0.5, 1.0, 2.0, 3.0), omega0_rad_s: float = 100.0) -> dict:
    """Bode diagram of the third-order Chebyshev filter for several ripples (paper Figure 5)."""
    w = np.union1d(np.logspace(0, 4, 800), [omega0_rad_s])  # omega0 itself is on the grid
    data = {"w_rad_s": w, "curves": {}}
    fig, (am, ph) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for xi in ripples_db:
        b = analysis.bode(analysis.prototype_filter(xi, omega0_rad_s), w)
        data["curves"][xi] = b
        am.semilogx(w, b["mag_db"], label=f"xi = {xi:g} dB")
        ph.semilogx(w, b["phase_deg"])
    am.set_ylabel("magnitude (dB)")
    am.set_ylim(-80, 5)
    am.legend()
    am.grid(True, which="both", alpha=0.3)
    ph.set_ylabel("phase (deg)")
    ph.set_xlabel("frequency (rad/s)")
    ph.grid(True, which="both", alpha=0.3)
    am.set_title(f"Figure 5: third-order Chebyshev low-pass, omega0 = {omega0_rad_s:g} rad/s")
    data["path"] = _save(fig, path)
    return data


def _pair(path: Path, type2: loops.TrackingLoop, type3: loops.TrackingLoop, which: tuple[str, str], title: str, gain: float) -> dict:
    w = np.logspace(0, 5, 1000)
    c2, c3 = analysis.closed_loop(type2, gain), analysis.closed_loop(type3, gain)
    data = {"w_rad_s": w}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, attr, sub in zip(axes, which, "ab"):
        m2 = analysis.bode(getattr(c2, attr), w)["mag_db"]
        m3 = analysis.bode(getattr(c3, attr), w)["mag_db"]
        data[attr] = {"type2": m2, "type3": m3}
        ax.semilogx(w, m2, label=LABELS["type2"])
        ax.semilogx(w, m3, label=LABELS["type3"])
        ax.axhline(-3.0, color="grey", lw=0.8, ls=":")
        ax.set_title(f"({sub}) {attr.replace('_', ' ')}")
        ax.set_xlabel("frequency (rad/s)")
        ax.set_ylabel("magnitude (dB)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    data["path"] = _save(fig, path)
    return data


def figure6(path: Path, type2: loops.TrackingLoop, type3: loops.TrackingLoop, gain: float = 1.0) -> dict:
    """Amplitude-frequency characteristics of G_theta and G_omega (paper Figure 6)."""
    return _pair(path, type2, type3, ("position", "velocity"), "Figure 6: closed-loop position and velocity transfer functions", gain)


def figure7(path: Path, type2: loops.TrackingLoop, type3: loops.TrackingLoop, gain: float = 1.0) -> dict:
    """Amplitude-frequency characteristics of E_theta and E_omega (paper Figure 7)."""
    return _pair(path, type2, type3, ("position_error", "velocity_error"), "Figure 7: position and velocity error transfer functions", gain)


def error_traces(path: Path, result, names=("type2", "type3"), title: str = "") -> dict:
    """Position and velocity estimation errors over time (paper Figures 9 and 10)."""
    s = result.samples
    data = {"t_s": s.t_s}
    fig, (ap, av) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for name in names:
        e = result.estimates[name]
        pe, ve = metrics.errors(s.theta_rad, s.omega_rad_s, e.theta_rad, e.omega_rad_s)
        data[name] = {"pos_err_rad": pe, "vel_err_rad_s": ve}
        ap.plot(s.t_s, pe, lw=0.6, label=LABELS.get(name, name))
        av.plot(s.t_s, ve, lw=0.6, label=LABELS.get(name, name))
    # zoom on steady state: the transient would dwarf the noise
    k0 = int(result.scenario.window.start_s * result.scenario.sample_rate_hz)
    for ax, key in ((ap, "pos_err_rad"), (av, "vel_err_rad_s")):
        vals = np.concatenate([data[n][key][k0:] for n in names])
        lim = 1.2 * float(np.max(np.abs(vals))) if vals.size else 1.0
        ax.set_ylim(-lim, lim)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    ap.set_ylabel("(a) position error (rad)")
    av.set_ylabel("(b) velocity error (rad/s)")
    av.set_xlabel("time (s)")
    ap.set_title(title)
    data["path"] = _save(fig, path)
    return data
