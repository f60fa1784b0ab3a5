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


def test_tune_sweeps_the_envelope_as_the_scenario_corrects_it():
    """hil tune on a scenario with [correction]: the stages ahead of the loops run once on the
    source's envelope, so a one-configuration sweep is the offline run with the correction (and
    not the uncorrected one); a stage that acts on each loop's estimate is refused."""
    from hil import offline, scenario
    from hil.analysis import tune
    from hil.errors import UsageError
    from hil.recording import model

    scn = scenario.load("errors-envelope", ["scenario.duration_s=2.5"])
    run = model.from_offline(offline.run(scn))
    src = tune.source_of("s", run, scn.window, scn.detection, scn.correction)
    (r,) = sweep([scn.demodulators["type3"]], *src.arrays, scn.sample_rate_hz, scn.window, scn.detection)
    corrected = offline.run(scn).metrics["type3"]
    uncorrected = offline.run(scenario.load("errors-envelope", ["scenario.duration_s=2.5", "correction.online=false"])).metrics["type3"]
    # the same recursion on the same corrected samples: the statistics' summation order differs only
    assert r["pos_peak"] == pytest.approx(corrected.pos_peak, rel=1e-8) and r["vel_std"] == pytest.approx(corrected.vel_std, rel=1e-8)
    assert r["pos_peak"] < uncorrected.pos_peak / 10  # what the correction is for: this is not the raw envelope's sweep
    delayed = scenario.load("errors-envelope", ["resolver.sample_instant_deg=20", "correction.sample_instant_deg=20",
                                                "correction.sample_delay_compensation=true"])
    with pytest.raises(UsageError, match="sample_delay_compensation"):
        tune.source_of("s", run, delayed.window, delayed.detection, delayed.correction)
