import numpy as np
import pytest
import scipy.signal

from hil.analysis.paper import PAPER_TABLE1
from hil.core.prototypes import prototype_coefficients, ripple_factor
from hil.errors import UsageError


@pytest.mark.parametrize("ripple_db", sorted(PAPER_TABLE1))
def test_table1_to_all_printed_digits(ripple_db):
    # The paper prints 5 decimals: rounding ours to 5 decimals must give exactly its numbers.
    a = prototype_coefficients("chebyshev", 3, ripple_db)
    assert [round(float(x), 5) for x in a] == list(PAPER_TABLE1[ripple_db])


def test_ripple_factor_matches_paper_example():
    # Section 3.2.1: "1 dB Chebyshev filter means xi = 1 (eps = 0.50885)"
    assert round(ripple_factor(1.0), 5) == 0.50885


@pytest.mark.parametrize("ripple_db", [0.1, 1.0, 3.0])
def test_odd_order_chebyshev_is_minus_ripple_at_cutoff(ripple_db):
    # |H(j omega0)|^2 = 1/(1 + eps^2) for odd n (T_n(1) = 1): -xi dB at the pass-band edge.
    a = prototype_coefficients("chebyshev", 3, ripple_db)
    _, h = scipy.signal.freqs([a[-1]], np.concatenate([[1.0], a]), worN=[1.0])
    assert 20 * np.log10(abs(h[0])) == pytest.approx(-ripple_db, abs=1e-9)


def test_butterworth_and_bessel_placements():
    assert np.allclose(prototype_coefficients("butterworth", 3), [2.0, 2.0, 1.0])
    a = prototype_coefficients("bessel", 3)
    _, h = scipy.signal.freqs([a[-1]], np.concatenate([[1.0], a]), worN=[1.0])
    assert abs(h[0]) == pytest.approx(1 / np.sqrt(2), rel=1e-9)  # norm="mag": -3 dB at 1 rad/s


@pytest.mark.parametrize("kwargs, needle", [
    ({"ripple_db": 0.0}, "ripple_db"), ({"ripple_db": -1.0}, "ripple_db"),
    ({"prototype": "elliptic"}, "prototype"), ({"order": 0}, "order"),
])
def test_bad_prototype_parameters(kwargs, needle):
    with pytest.raises(UsageError, match=needle):
        prototype_coefficients(**{"prototype": "chebyshev", "order": 3, "ripple_db": 1.0, **kwargs})
