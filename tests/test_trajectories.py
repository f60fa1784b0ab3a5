import math

import numpy as np
import pytest

from hil.core import trajectories as tr
from hil.errors import UsageError

SMOOTH = [tr.ConstantSpeed(3.0, 0.5), tr.ConstantAcceleration(10 * math.pi, 1.0), tr.SinusoidalSpeed(2.0, 1.5, 3.0, 0.4),
          tr.SpeedReversal(5.0, 0.3, 0.2), tr.Table((0.0, 0.5, 1.0, 2.0), (0.0, 1.0, 3.0, 2.0))]


@pytest.mark.parametrize("traj", SMOOTH, ids=lambda t: t.kind)
def test_omega_is_the_derivative_of_theta(traj):
    # central differences with h = 1e-6 s: truncation error h^2/6 |theta'''| and round-off
    # ~1e-16 |theta| / h, both far below 1e-6 rad/s here; kinks of the reversal are skipped.
    t = np.linspace(0.01, 1.99, 997)
    h = 1e-6
    num = (traj.evaluate(t + h)[0] - traj.evaluate(t - h)[0]) / (2 * h)
    _, omega = traj.evaluate(t)
    ok = np.ones_like(t, bool)
    if traj.kind == "speed_reversal":
        ok = (np.abs(t - 0.3) > 2e-3) & (np.abs(t - 0.5) > 2e-3)
    assert np.allclose(num[ok], omega[ok], atol=1e-5)


def test_paper_cases():
    th, om = tr.ConstantAcceleration().evaluate(np.array([0.0, 1.0]))
    assert om.tolist() == [0.0, 10 * math.pi] and th[1] == pytest.approx(5 * math.pi)
    _, om = tr.ConstantSpeed().evaluate(np.array([0.7]))
    assert om[0] == 2 * math.pi


def test_reversal_passes_through_zero_speed():
    r = tr.SpeedReversal(4.0, 0.5, 0.4)
    _, om = r.evaluate(np.array([0.0, 0.7, 1.5]))
    assert om.tolist() == pytest.approx([4.0, 0.0, -4.0])


def test_step_jumps_by_step():
    s = tr.PositionStep(math.radians(179.0), 0.1)
    th, om = s.evaluate(np.array([0.0999, 0.1]))
    assert th[1] - th[0] == pytest.approx(math.radians(179.0)) and om.tolist() == [0.0, 0.0]


def test_table_passes_through_its_points_and_rejects_bad_tables():
    t = tr.Table((0.0, 1.0, 2.0), (0.0, 2.0, 3.0))
    assert t.evaluate(np.array([0.0, 1.0, 2.0]))[0] == pytest.approx([0.0, 2.0, 3.0])
    with pytest.raises(UsageError, match="t_s"):
        tr.Table((0.0, 0.0), (1.0, 2.0))
    with pytest.raises(UsageError, match="theta_rad"):
        tr.Table((0.0, 1.0), (1.0,))
