"""Loop design and analysis: closed-loop and error transfer functions (eq. 6-9), 3 dB bandwidth,
bandwidth matching, final-value steady-state errors and Bode data (Figures 5-7).

A transfer function is a pair ``(num, den)`` of polynomial coefficients, highest power first, as
scipy.signal uses. ``gain`` is the linearised phase-detector gain (the envelope amplitude A when the
loop is not normalised, 1 when it is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.core.loops import DiscreteLoop, TrackingLoop, type3_loop
from hil.errors import HilError

# scipy's modules are imported where they are used: every command imports the core, and
# scipy.signal (with the scipy.stats it brings) and scipy.interpolate took 1.3 s of each start-up

Tf = tuple[np.ndarray, np.ndarray]


def _trim(p: np.ndarray) -> np.ndarray:
    p = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(p != 0.0)
    return p[nz[0]:] if nz.size else np.zeros(1)


@dataclass(frozen=True)
class ClosedLoop:
    """The four transfer functions of a loop closed with detector gain ``gain``."""

    position: Tf  # theta_hat/theta  (G_theta, eq. 6 / 8)
    velocity: Tf  # omega_hat/omega  (G_omega)
    position_error: Tf  # theta~/theta  (E_theta, eq. 7 / 9)
    velocity_error: Tf  # omega~/omega  (E_omega)


def closed_loop(loop: TrackingLoop, gain: float = 1.0) -> ClosedLoop:
    """Close the forward path: char(s) = d(s) + gain num_theta(s).

    G_theta = gain num_theta / char,  G_omega = gain num_omega / char (omega_hat/eps = num_omega s/d),
    E_theta = d / char,  E_omega = 1 - G_omega = (char - gain num_omega) / char.
    """
    d = loop.den
    char = np.polyadd(d, gain * loop.num_theta)
    g_th = (_trim(gain * loop.num_theta), char)
    g_om = (_trim(gain * loop.num_omega), char)
    e_th = (_trim(d), char)
    e_om = (_trim(np.polysub(char, gain * loop.num_omega)), char)
    return ClosedLoop(g_th, g_om, e_th, e_om)


def freq_response(tf: Tf, w_rad_s: np.ndarray) -> np.ndarray:
    """Complex response of a continuous transfer function at ``w_rad_s``."""
    import scipy.signal
    return scipy.signal.freqs(tf[0], tf[1], worN=np.asarray(w_rad_s, dtype=float))[1]


def _bandwidth(mag, w_lo: float, w_hi: float) -> float:
    """First frequency where mag(w)/mag(dc) falls to 1/sqrt(2), found by a log scan and brentq."""
    import scipy.optimize
    ref = mag(w_lo * 1e-3)
    f = lambda lw: mag(np.exp(lw)) / ref - 1.0 / np.sqrt(2.0)
    grid = np.linspace(np.log(w_lo), np.log(w_hi), 2000)
    vals = np.array([f(g) for g in grid])
    below = np.flatnonzero(vals < 0)
    if below.size == 0:
        raise HilError(f"bandwidth: no -3 dB point below {w_hi:.6g} rad/s")
    i = below[0]
    if i == 0:
        raise HilError(f"bandwidth: already below -3 dB at {w_lo:.6g} rad/s")
    return float(np.exp(scipy.optimize.brentq(f, grid[i - 1], grid[i], xtol=1e-13)))


def bandwidth_rad_s(tf: Tf, w_max_rad_s: float = 1e7) -> float:
    """3 dB bandwidth of a continuous low-pass transfer function (rad/s)."""
    mag = lambda w: float(np.abs(freq_response(tf, [w])[0]))
    return _bandwidth(mag, 1e-2, w_max_rad_s)


def discrete_response(dl: DiscreteLoop, w_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frequency response of the *discrete* closed loop as run by the kernel.

    For theta_k = exp(j w k T): returns (theta_hat_k/theta_k, omega_hat_k/omega_k) with omega = j w theta,
    directly comparable with the continuous G_theta(jw) and G_omega(jw).
    """
    w = np.atleast_1d(np.asarray(w_rad_s, dtype=float))
    A = dl.closed_loop_matrix
    b = dl.gain * dl.gamma
    n = A.shape[0]
    z = np.exp(1j * w / dl.sample_rate_hz)
    pos = np.empty(w.size, complex)
    vel = np.empty(w.size, complex)
    for i, zi in enumerate(z):
        x = np.linalg.solve(zi * np.eye(n) - A, b)
        pos[i] = x[0]
        vel[i] = x[1] / (1j * w[i])
    return pos, vel


def discrete_bandwidth_rad_s(dl: DiscreteLoop, which: str = "velocity") -> float:
    """3 dB bandwidth of the discrete closed loop's position or velocity response (rad/s)."""
    k = 0 if which == "position" else 1
    mag = lambda w: float(np.abs(discrete_response(dl, [w])[k][0]))
    return _bandwidth(mag, 1e-2, 0.999 * np.pi * dl.sample_rate_hz)


def match_omega0(target_bandwidth_rad_s: float, ripple_db: float = 1.0, order: int = 3, prototype: str = "chebyshev", gain: float = 1.0) -> float:
    """The omega0 that gives the prototype-placed loop a velocity bandwidth equal to the target."""
    import scipy.optimize

    def f(log_w0):
        loop = type3_loop(float(np.exp(log_w0)), ripple_db, order, prototype)
        return np.log(bandwidth_rad_s(closed_loop(loop, gain).velocity)) - np.log(target_bandwidth_rad_s)

    lo, hi = np.log(target_bandwidth_rad_s) - 6.0, np.log(target_bandwidth_rad_s) + 6.0
    return float(np.exp(scipy.optimize.brentq(f, lo, hi, xtol=1e-14)))


def final_value(tf: Tf, input_order: int, magnitude: float = 1.0) -> float:
    """Steady-state output of ``tf`` driven by magnitude * t^m / m! (m = input_order), by the
    final-value theorem: lim s->0 s * H(s) * magnitude / s^(m+1). Infinite if the output grows.

    With an error transfer function: m=1 is a constant speed, m=2 a constant acceleration.
    Requires a stable ``tf`` (checked).
    """
    num, den = (np.asarray(p, dtype=float) for p in tf)
    if np.any(np.real(np.roots(den)) >= 0):
        raise HilError("final_value: the transfer function is not stable")
    low = num[::-1]  # ascending powers
    nz = np.flatnonzero(low != 0.0)
    if nz.size == 0:
        return 0.0
    k = int(nz[0])  # lowest power of s in the numerator
    if k > input_order:
        return 0.0
    if k < input_order:
        return float("inf")
    return float(magnitude * low[k] / den[-1])


def bode(tf: Tf, w_rad_s: np.ndarray) -> dict:
    """Bode data: ``w_rad_s``, ``mag_db`` and ``phase_deg`` (unwrapped)."""
    h = freq_response(tf, w_rad_s)
    return {
        "w_rad_s": np.asarray(w_rad_s, dtype=float),
        "mag_db": 20.0 * np.log10(np.abs(h)),
        "phase_deg": np.degrees(np.unwrap(np.angle(h))),
    }


def prototype_filter(ripple_db: float, omega0_rad_s: float, order: int = 3, prototype: str = "chebyshev") -> Tf:
    """The low-pass filter H(s) of eq. 12-13 (unity DC gain) for Figure 5."""
    from hil.core.prototypes import prototype_coefficients

    a = prototype_coefficients(prototype, order, ripple_db)
    den = np.concatenate([[1.0], a * omega0_rad_s ** np.arange(1, order + 1)])
    return (np.array([den[-1]]), den)
