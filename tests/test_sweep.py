import pytest

from hil.core import trajectories as tr
from hil.core.demodulators import LoopOptions, Type2Config, Type3Config, demodulate
from hil.core.metrics import Window, compute
from hil.core.resolver import Resolver, sample
from hil.core.sweep import grid, sweep

FS = 10e3


def test_sweep_equals_one_run_per_configuration():
    s = sample(Resolver(noise_std_v=1e-3, seed=2), tr.ConstantAcceleration(), 0, 15000, FS)
    configs = grid(Type3Config(), ripple_db=[0.5, 1.0, 2.0], omega0_rad_s=[250.0, 378.0]) + [
        Type2Config(), Type3Config(loop=LoopOptions(normalization="instantaneous")), Type3Config(order=4, prototype="butterworth")]
    window = Window(start_s=0.5)
    results = sweep(configs, s.y_s, s.y_c, s.theta_rad, s.omega_rad_s, FS, window)
    assert len(results) == len(configs)
    for cfg, r in zip(configs, results):
        e = demodulate(cfg, s.y_s, s.y_c, FS)
        m = compute(s.theta_rad, s.omega_rad_s, e.theta_rad, e.omega_rad_s, FS, window)
        # same recursion; only the summation order of the statistics differs (shifted sums vs numpy)
        for key in ("pos_avg", "pos_std", "vel_avg", "vel_std", "pos_peak", "vel_peak"):
            assert r[key] == pytest.approx(getattr(m, key), rel=1e-8, abs=1e-15), (cfg, key)


def test_grid_is_the_cartesian_product():
    g = grid(Type3Config(), ripple_db=[0.5, 1.0], omega0_rad_s=[1.0, 2.0, 3.0])
    assert len(g) == 6 and {(c.ripple_db, c.omega0_rad_s) for c in g} == {(a, b) for a in (0.5, 1.0) for b in (1.0, 2.0, 3.0)}
    assert all(c.order == 3 for c in g)
