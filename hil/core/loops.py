"""Tracking loops as plain data: a linear forward path driven by the nonlinear phase detector.

Every PLL here has the structure of the paper's Figures 2-4:

    eps = y_s cos(theta_hat) - y_c sin(theta_hat)      (eq. 4, = A sin(theta - theta_hat))
    x'  = F x + G * (gain * eps)                       (loop filter and VCO integrators)
    theta_hat = x[0],  omega_hat = x[1]

The forward path is also kept as exact transfer-function polynomials from eps to theta_hat and to
omega_hat over one common denominator d(s), so that the analysis (eq. 6-9) uses exact zeros at
s = 0 (the loop type) rather than the round-off of a numerical conversion:

    theta_hat / eps = num_theta / d,   omega_hat / eps = num_omega * s / d

Discretisation (documented choice): the forward path is discretised exactly under a zero-order
hold on the phase-detector output (``scipy.signal.cont2discrete(method="zoh")``). At each sample
k the detector uses the estimate *before* sample k (theta_hat_k, the prediction for t_k from
samples < k), then the state advances one period:

    eps_k     = y_s[k] cos(x_k[0]) - y_c[k] sin(x_k[0])
    x_(k+1)   = Phi x_k + Gamma * gain * eps_k

The reported estimate for sample k is x_k. This is causal, needs one sin/cos pair per sample, and
the integrator chain of a type-n loop stays a chain of n poles at z = 1, so the discrete loop keeps
the continuous loop's type (zero steady-state error to t^(n-1) inputs). Its 3 dB bandwidth matches
the continuous design to well under 1 % at 10 kHz (see :mod:`hil.core.analysis`, tested).

Amplitude: with no normalisation the detector output is A sin(theta~), so the envelope amplitude A
multiplies the whole open-loop gain (the paper's case; A = 2.5 is inferred from its Table 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil.core.prototypes import prototype_coefficients
from hil.errors import UsageError, expect

# scipy's modules are imported where they are used: every command imports the core, and
# scipy.signal (with the scipy.stats it brings) and scipy.interpolate took 1.3 s of each start-up


@dataclass(frozen=True)
class TrackingLoop:
    """Continuous forward path of a tracking loop. State 0 is theta_hat (rad), state 1 omega_hat (rad/s)."""

    kind: str
    F: np.ndarray
    G: np.ndarray
    den: np.ndarray  # d(s), highest power first
    num_theta: np.ndarray  # theta_hat/eps = num_theta/d
    num_omega: np.ndarray  # omega_hat/eps = num_omega*s/d
    params: dict = field(default_factory=dict)

    @property
    def order(self) -> int:
        return self.F.shape[0]


@dataclass(frozen=True)
class DiscreteLoop:
    """ZOH discretisation of a :class:`TrackingLoop` at ``sample_rate_hz``, with the detector gain."""

    loop: TrackingLoop
    sample_rate_hz: float
    phi: np.ndarray
    gamma: np.ndarray
    gain: float  # linearised detector gain: A without normalisation, 1 with it

    @property
    def closed_loop_matrix(self) -> np.ndarray:
        """Linearised closed loop: x_(k+1) = (Phi - gain Gamma e0^T) x_k + gain Gamma theta_k."""
        e0 = np.zeros(self.loop.order)
        e0[0] = 1.0
        return self.phi - self.gain * np.outer(self.gamma, e0)

    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.closed_loop_matrix))))


def type2_loop(ka_per_s2: float = 46.3e3, t1_s: float = 8e-3, t2_s: float = 728e-6) -> TrackingLoop:
    """The AD2S1210-style type II loop (eq. 5): open loop ka/s^2 * (1 + s t1)/(1 + s t2).

    eps -> compensator (1 + s t1)/(1 + s t2) -> ka/s -> omega_hat -> 1/s -> theta_hat.
    States: theta_hat, omega_hat, c (the compensator's lag state).
    """
    expect(np.isfinite(ka_per_s2) and ka_per_s2 > 0, "ka_per_s2", ka_per_s2, "an open-loop gain > 0")
    expect(np.isfinite(t1_s) and t1_s > 0, "t1_s", t1_s, "a time constant > 0 s")
    expect(np.isfinite(t2_s) and t2_s > 0, "t2_s", t2_s, "a time constant > 0 s")
    expect(t1_s > t2_s, "t1_s", t1_s, f"t1_s > t2_s = {t2_s} (a lead compensator, eq. 5)")
    r = t1_s / t2_s
    F = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, ka_per_s2 * (1.0 - r)], [0.0, 0.0, -1.0 / t2_s]])
    G = np.array([0.0, ka_per_s2 * r, 1.0 / t2_s])
    den = np.array([t2_s, 1.0, 0.0, 0.0])  # s^2 (1 + s t2)
    num = np.array([ka_per_s2 * t1_s, ka_per_s2])  # ka (1 + s t1)
    params = {"ka_per_s2": ka_per_s2, "t1_s": t1_s, "t2_s": t2_s}
    return TrackingLoop("type2", F, G, den, num, num.copy(), params)


def typen_loop(q: np.ndarray) -> TrackingLoop:
    """A type-n loop with loop filter q_1 + q_2/s + ... + q_n/s^(n-1) and the VCO integrator (Fig. 4).

    For n = 3 this is the paper's type III PLL (eq. 8): theta_hat' = omega_hat + q1 eps,
    omega_hat' = alpha_hat + q2 eps, alpha_hat' = q3 eps. States: theta_hat, omega_hat, alpha_hat...
    """
    q = np.asarray(q, dtype=float)
    n = q.size
    expect(n >= 2, "order", n, "a loop order >= 2 (theta and omega states)")
    expect(bool(np.all(np.isfinite(q))), "q", q.tolist(), "finite loop gains")
    F = np.diag(np.ones(n - 1), 1)
    G = q.copy()
    den = np.zeros(n + 1)
    den[0] = 1.0  # s^n
    return TrackingLoop("type3" if n == 3 else f"type{n}", F, G, den, q.copy(), q[1:].copy(), {"q": q.tolist()})


def type3_loop(
    omega0_rad_s: float = 378.0, ripple_db: float = 1.0, order: int = 3, prototype: str = "chebyshev"
) -> TrackingLoop:
    """The paper's prototype-placed loop: q_i = a_i omega0^i (eq. 14), a_i from the prototype (eq. 12)."""
    expect(np.isfinite(omega0_rad_s) and omega0_rad_s > 0, "omega0_rad_s", omega0_rad_s, "a cut-off > 0 rad/s")
    expect(isinstance(order, (int, np.integer)) and order >= 2, "order", order, "an integer >= 2")
    a = prototype_coefficients(prototype, order, ripple_db)
    q = a * omega0_rad_s ** np.arange(1, order + 1)
    loop = typen_loop(q)
    params = {"omega0_rad_s": omega0_rad_s, "ripple_db": ripple_db, "order": order, "prototype": prototype}
    params["q"] = q.tolist()
    return TrackingLoop(loop.kind, loop.F, loop.G, loop.den, loop.num_theta, loop.num_omega, params)


def discretize(loop: TrackingLoop, sample_rate_hz: float, gain: float = 1.0, check: bool = True) -> DiscreteLoop:
    """ZOH-discretise the forward path at ``sample_rate_hz`` and (by default) refuse an unstable loop."""
    import scipy.signal
    expect(np.isfinite(sample_rate_hz) and sample_rate_hz > 0, "sample_rate_hz", sample_rate_hz, "a rate > 0 Hz")
    expect(np.isfinite(gain) and gain > 0, "detector gain", gain, "> 0 (the envelope amplitude A)")
    n = loop.order
    C = np.eye(n)[:1]
    phi, gamma, *_ = scipy.signal.cont2discrete((loop.F, loop.G.reshape(n, 1), C, np.zeros((1, 1))), 1.0 / sample_rate_hz, "zoh")
    d = DiscreteLoop(loop, float(sample_rate_hz), np.ascontiguousarray(phi), np.ascontiguousarray(gamma[:, 0]), float(gain))
    if check:
        rho = d.spectral_radius()
        if not rho < 1.0:
            raise UsageError(
                f"sample_rate_hz: expected a rate at which the discrete {loop.kind} loop is stable "
                f"(closed-loop spectral radius < 1), but got {sample_rate_hz!r} (radius {rho:.4f}); raise the rate"
            )
    return d
