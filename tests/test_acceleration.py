"""Acceleration estimates (Estimates.alpha_rad_s2): the type III loop's third state, the type II
loop's velocity differenced and low-passed, the arctangent method's low-passed second difference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil import offline
from hil.core import trajectories as tr
from hil.core.demodulators import AtanConfig, DemodulatorBank, Type2Config, Type3Config, build_demodulator
from hil.core.resolver import Resolver, sample
from hil.scenario import loader

FS = 10e3
ALPHA = 10.0 * math.pi  # the paper's case 2


@pytest.mark.parametrize("config, rel", [(Type3Config(), 1e-6), (Type2Config(), 1e-6), (AtanConfig(), 1e-4)],
                         ids=["type3", "type2", "atan"])
def test_constant_acceleration_is_estimated(config, rel):
    """Noise-free, from 0.5 s (every loop settled, the low-passes too): the type III loop tracks a
    t^2 angle with no error, so its third state is alpha; the type II loop's velocity has no error
    at constant acceleration, so its difference is alpha; the arctangent method's is the second
    difference of a quadratic. Tolerances: 1e-6 relative for the loops (round-off of a
    difference of velocities of ~50 rad/s times 10^4), 1e-4 for atan (its raw velocity is the
    difference of atan2 angles, whose round-off is differenced again)."""
    s = sample(Resolver(), tr.ConstantAcceleration(ALPHA), 0, 15000, FS)
    e = build_demodulator(config, FS).process(s.y_s, s.y_c)
    assert e.alpha_rad_s2 is not None and e.alpha_rad_s2.shape == e.theta_rad.shape
    assert np.allclose(e.alpha_rad_s2[5000:], ALPHA, rtol=rel, atol=0), np.abs(e.alpha_rad_s2[5000:] - ALPHA).max()


def test_constant_speed_gives_zero_acceleration_and_noise_averages_out():
    """At constant speed with the paper's noise (9.42e-4 V) the mean over 1.5 s is 0 within the
    noise's standard error; the type III loop's is the quietest (its third state is filtered twice)."""
    s = sample(Resolver(noise_std_v=9.42e-4, seed=1), tr.ConstantSpeed(), 0, 20000, FS)
    std = {}
    for cfg in (Type3Config(), Type2Config(), AtanConfig()):
        a = build_demodulator(cfg, FS).process(s.y_s, s.y_c).alpha_rad_s2[5000:]
        std[cfg.kind] = a.std()
        assert abs(a.mean()) < 5 * a.std() / math.sqrt(a.size / 100)  # correlated over ~100 samples: a generous standard error
    assert std["type3"] < std["type2"] and std["type3"] < std["atan"]


def test_acceleration_in_blocks_in_a_bank_and_offline_equals_whole():
    s = sample(Resolver(noise_std_v=1e-3, seed=4), tr.SinusoidalSpeed(), 0, 12000, FS)
    configs = [Type2Config(), Type3Config(), AtanConfig()]
    whole = [build_demodulator(c, FS).process(s.y_s, s.y_c).alpha_rad_s2 for c in configs]
    bank = DemodulatorBank([build_demodulator(c, FS) for c in configs], acceleration=True)
    got = [[] for _ in configs]
    for a, b in zip(np.array_split(s.y_s, 13), np.array_split(s.y_c, 13)):
        bank.process(a, b)
        for p in range(len(configs)):
            got[p].append(bank.alpha[p].copy())
    for p in range(len(configs)):
        assert np.array_equal(np.concatenate(got[p]), whole[p])


def test_offline_run_carries_acceleration_across_gaps():
    scn = loader.load("paper-case2")
    samples = offline.simulate(scn, 0, 8000)
    keep = np.ones(8000, bool)
    keep[3000:3010] = False  # a gap the loops coast through
    cut = type(samples)(**{k: (v[keep] if isinstance(v, np.ndarray) else v) for k, v in samples.__dict__.items()})
    est = offline.demodulate_all(scn, cut)
    for name, e in est.items():
        assert e.alpha_rad_s2 is not None and e.alpha_rad_s2.size == keep.sum(), name
        assert np.all(np.isfinite(e.alpha_rad_s2)), name


def test_compiled_acceleration_counts_equal_the_dbc_quantisation():
    from hil.core import kernels
    from hil.protocol import wire

    lsb = wire.acceleration_lsb_rad_s2()
    alpha = np.array([[0.5 * lsb, 1.5 * lsb, -0.5 * lsb, -2.5 * lsb, 0.0, 1e12, -1e12, 31.4159, (2**31 - 0.5) * lsb, -(2**31 + 0.5) * lsb]])
    out = np.empty(alpha.shape, np.int64)
    kernels.saturated_counts(alpha, lsb, out)
    assert np.array_equal(out[0], wire.acceleration_raw(alpha[0]))


def test_replay_keeps_the_accelerations_of_the_batch_and_the_process_paths(monkeypatch):
    """hil replay's held estimates carry each demodulator's acceleration: on the batch path
    (blocks through a bank) and the process path (the live node) alike, equal to the offline
    demodulation of the recording's samples, bit for bit."""
    import dataclasses

    from hil.analysis import replay
    from hil.recording import reader as recording
    from tests.test_fast_read import REF

    monkeypatch.setattr(replay, "REPLAY_BLOCK", 1500)  # several blocks
    rec, run = recording.load(REF)
    scn = rec.scenario()
    ref = offline.demodulate_all(scn, dataclasses.replace(run, y_s=np.asarray(run.y_s), y_c=np.asarray(run.y_c)))
    for force in (False, True):
        got = replay.offline(rec, run, force_process=force)
        assert got.path == ("process" if force else "batch")
        for name, e in ref.items():
            assert np.array_equal(got.alpha[name], e.alpha_rad_s2), (name, got.path)
