"""Normalised low-pass prototypes whose poles place the type III PLL's eigenvalues (paper 3.2).

A prototype of order n with cut-off 1 rad/s has the denominator (paper eq. 12, omega0 = 1)

    s^n + a_1 s^(n-1) + ... + a_(n-1) s + a_n

and eq. 14 scales it: q_i = a_i * omega0^i. The coefficients come from scipy.signal's analogue
prototypes (``cheb1ap``, ``buttap``, ``besselap``), never from a copied table.
"""

from __future__ import annotations

import numpy as np

from hil.errors import expect

# scipy's modules are imported where they are used: every command imports the core, and
# scipy.signal (with the scipy.stats it brings) and scipy.interpolate took 1.3 s of each start-up

PROTOTYPES = ("chebyshev", "butterworth", "bessel")


MAX_RIPPLE_DB = 20.0

def prototype_coefficients(prototype: str = "chebyshev", order: int = 3, ripple_db: float = 1.0) -> np.ndarray:
    """Return ``[a_1, ..., a_n]`` of the monic normalised prototype denominator (paper eq. 12).

    ``ripple_db`` is the Chebyshev pass-band ripple xi of eq. 11 (ignored by the other prototypes).
    Chebyshev is normalised so that its ripple band ends at 1 rad/s (scipy's ``cheb1ap``, as in the
    paper's Table 1); Butterworth has its -3 dB point at 1 rad/s; Bessel is normalised for a phase
    -3 dB point at 1 rad/s (``besselap(norm="mag")``), so omega0 means the same for both.
    """
    import scipy.signal
    expect(prototype in PROTOTYPES, "prototype", prototype, f"one of {', '.join(PROTOTYPES)}")
    expect(isinstance(order, (int, np.integer)) and 1 <= order <= 8, "order", order, "an integer from 1 to 8")
    if prototype == "chebyshev":
        # beyond a few dB the pass band is no pass band (the paper's Table 1 spans 0.1-3 dB); 1e308 dB overflows
        expect(np.isfinite(ripple_db) and 0 < ripple_db <= MAX_RIPPLE_DB, "ripple_db", ripple_db,
               f"a pass-band ripple in (0, {MAX_RIPPLE_DB:g}] dB")
        _, poles, _ = scipy.signal.cheb1ap(order, ripple_db)
    elif prototype == "butterworth":
        _, poles, _ = scipy.signal.buttap(order)
    else:
        # "mag": -3 dB at 1 rad/s, so omega0 means the same thing as for Butterworth.
        _, poles, _ = scipy.signal.besselap(order, norm="mag")
    return np.real(np.poly(poles))[1:]


def ripple_factor(ripple_db: float) -> float:
    """The ripple factor epsilon of eq. 10 from xi in dB (eq. 11): xi = 10 lg(1 + eps^2)."""
    return float(np.sqrt(10.0 ** (ripple_db / 10.0) - 1.0))
