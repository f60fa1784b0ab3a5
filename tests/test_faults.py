"""Fault detection shared by the demodulators (AD2S1210-style LOS, DOS, LOT, clipping, over-speed,
false lock) and the defined behaviour under a fault: coast, hold, re-acquire."""

import dataclasses
import math

import numpy as np
import pytest

from hil.core import faults, kernels
from hil.core import trajectories as tr
from hil.core.demodulators import (
    AtanConfig,
    Type2Config,
    Type3Config,
    build_demodulator,
    demodulate,
)
from hil.core.faults import FLAGS, Detection
from hil.core.metrics import errors
from hil.core.resolver import Adc, Resolver, sample

FS = 10e3
LOOPS = [Type2Config(), Type3Config()]
ALL = LOOPS + [AtanConfig()]
ids = lambda c: c.kind  # noqa: E731


def signal(traj=tr.ConstantSpeed(2 * math.pi), seconds=1.0, **resolver):
    return sample(Resolver(**resolver), traj, 0, int(seconds * FS), FS)


def with_amplitude(s, scale: np.ndarray):
    return dataclasses.replace(s, y_s=s.y_s * scale, y_c=s.y_c * scale)


def test_kernel_flag_bits_are_the_documented_ones():
    for name, bit in FLAGS.items():
        assert getattr(kernels, f"F_{name}") == bit


def test_no_flags_on_the_paper_cases():
    from hil import offline, scenario

    for case in ("paper-case1", "paper-case2"):
        r = offline.run(scenario.load(case))
        for name, e in r.estimates.items():
            assert not np.any(e.flags), (case, name, faults.counts(e.flags))


@pytest.mark.parametrize("config", ALL, ids=ids)
def test_loss_of_signal_holds_then_reacquires(config):
    s = signal(seconds=0.6)
    scale = np.ones(s.y_s.size)
    scale[2000:3000] = 0.02  # the envelope collapses for 100 ms
    s = with_amplitude(s, scale)
    e = demodulate(config, s.y_s, s.y_c, FS)
    los = (e.flags & FLAGS["LOS"]) > 0
    assert np.array_equal(np.flatnonzero(los), np.arange(2000, 3000))  # flagged exactly while lost
    assert np.all(e.theta_rad[2000:3000] == e.theta_rad[2000]) and np.all(e.omega_rad_s[2000:3000] == e.omega_rad_s[2000])  # held
    assert e.flags[3000] & FLAGS["REACQUIRED"]
    pe, _ = errors(s.theta_rad, s.omega_rad_s, e.theta_rad, e.omega_rad_s)
    assert abs(pe[3000]) < 1e-9  # restarted from atan2: exact at once (noise-free)
    assert np.max(np.abs(pe[3100:])) < 5e-3  # the loops re-acquire within 10 ms


def test_los_hysteresis():
    det = Detection(los_set_v=0.75, los_clear_v=0.85)
    s = signal(seconds=0.3)
    scale = np.ones(s.y_s.size)
    scale[500:1000] = 0.32  # 0.8 V: between the thresholds, coming from a good signal
    scale[1000:1500] = 0.2  # lost
    scale[1500:2000] = 0.32  # 0.8 V again, coming from a lost signal: still lost
    e = demodulate(Type3Config(), *(with_amplitude(s, scale).y_s, with_amplitude(s, scale).y_c), FS, det)
    los = (e.flags & FLAGS["LOS"]) > 0
    assert not los[500:1000].any() and los[1000:2000].all() and not los[2001:].any()


def test_dos_overrange_and_clipping_at_the_adc_rails():
    s = signal(seconds=0.2, amplitude_v=3.2, adc=Adc(enabled=True))  # beyond the +-3 V ADC
    e = demodulate(Type3Config(), s.y_s, s.y_c, FS)
    clip = (e.flags & FLAGS["CLIP"]) > 0
    rails = (s.code_s == 0) | (s.code_s == 4095) | (s.code_c == 0) | (s.code_c == 4095)
    assert np.array_equal(clip, rails) and rails.any()
    assert np.all(e.flags[np.hypot(s.y_s, s.y_c) > 2.95] & FLAGS["DOS_OVERRANGE"])
    ok = demodulate(Type3Config(), *(lambda q: (q.y_s, q.y_c))(signal(seconds=0.2, adc=Adc(enabled=True))), FS)
    assert not np.any(ok.flags & (FLAGS["CLIP"] | FLAGS["DOS_OVERRANGE"]))


@pytest.mark.parametrize("config", ALL, ids=ids)
def test_dos_mismatch_after_one_revolution(config):
    bad = signal(seconds=2.5, amplitude_imbalance=0.15)  # cos amplitude 2.875 V: 0.375 V mismatch
    fine = signal(seconds=2.5, amplitude_imbalance=0.05)  # 0.125 V, below the 0.25 V threshold
    still = signal(tr.ConstantSpeed(0.0, 0.3), seconds=2.5, amplitude_imbalance=0.15)  # at rest
    fb = demodulate(config, bad.y_s, bad.y_c, FS).flags & FLAGS["DOS_MISMATCH"]
    assert not fb[:9900].any() and fb[10100:].all()  # judged when the first revolution (1 s) completes
    assert not np.any(demodulate(config, fine.y_s, fine.y_c, FS).flags & FLAGS["DOS_MISMATCH"])
    assert not np.any(demodulate(config, still.y_s, still.y_c, FS).flags & FLAGS["DOS_MISMATCH"])


@pytest.mark.parametrize("config", LOOPS, ids=ids)
def test_loss_of_tracking_with_hysteresis(config):
    s = signal(tr.PositionStep(math.radians(20.0), 0.1), seconds=0.4)
    e = demodulate(config, s.y_s, s.y_c, FS)
    lot = (e.flags & FLAGS["LOT"]) > 0
    pe, _ = errors(s.theta_rad, s.omega_rad_s, e.theta_rad, e.omega_rad_s)
    assert not lot[:1000].any() and lot[1000]  # set by the step itself
    on = np.flatnonzero(lot)
    last = on[-1]
    assert abs(pe[last + 1]) < 0.05 + 1e-3  # cleared only below lot_clear_rad ...
    assert np.any(np.abs(pe[on]) < 0.1)  # ... so it stays set below lot_set_rad on the way down
    assert not lot[last + 1:].any()


@pytest.mark.parametrize("config", ALL, ids=ids)
def test_overspeed(config):
    fast = signal(tr.ConstantSpeed(1200.0), seconds=0.3)
    slow = signal(tr.ConstantSpeed(900.0), seconds=0.3)
    assert np.all(demodulate(config, fast.y_s, fast.y_c, FS).flags[1500:] & FLAGS["OVERSPEED"])
    assert not np.any(demodulate(config, slow.y_s, slow.y_c, FS).flags[1500:] & FLAGS["OVERSPEED"])


@pytest.mark.parametrize("config", LOOPS, ids=ids)
def test_coasting_through_a_short_gap_predicts_the_missing_samples(config):
    s = signal(seconds=0.5)
    d = build_demodulator(config, FS)
    d.process(s.y_s[:3000], s.y_c[:3000])
    gap = d.coast(30)  # samples 3000..3029 never arrived
    assert np.all(gap.flags == FLAGS["COAST"])
    pe, _ = errors(s.theta_rad[3000:3030], s.omega_rad_s[3000:3030], gap.theta_rad, gap.omega_rad_s)
    assert np.max(np.abs(pe)) < 1e-3  # constant speed: the loop model extrapolates it (noise-free)
    after = d.process(s.y_s[3030:], s.y_c[3030:])
    pe, _ = errors(s.theta_rad[3030:], s.omega_rad_s[3030:], after.theta_rad, after.omega_rad_s)
    assert np.max(np.abs(pe)) < 1e-3 and not np.any(after.flags & FLAGS["REACQUIRED"])


def test_atan_coasting_keeps_the_velocity_smooth_after_the_gap():
    s = signal(seconds=0.5)
    d = build_demodulator(AtanConfig(), FS)
    before = d.process(s.y_s[:3000], s.y_c[:3000])
    d.coast(50)  # samples 3000..3049 missing
    after = d.process(s.y_s[3050:], s.y_c[3050:])
    # the first difference after the gap spans one sample, as it should: no spike (without moving
    # the unwrap state on it would span 51 samples and read 51 times the speed)
    assert np.max(np.abs(after.omega_rad_s - 2 * math.pi)) < 1e-6
    assert abs(before.omega_rad_s[-1] - 2 * math.pi) < 1e-6


def test_a_gap_longer_than_the_coasting_limit_holds_and_reacquires():
    s = signal(seconds=0.5)
    det = Detection(coast_max_samples=50)
    d = build_demodulator(Type3Config(), FS, detection=det)
    d.process(s.y_s[:3000], s.y_c[:3000])
    gap = d.coast(500)
    assert np.all(gap.theta_rad[50:] == gap.theta_rad[50])  # held after the limit
    after = d.process(s.y_s[3500:], s.y_c[3500:])
    assert after.flags[0] & FLAGS["REACQUIRED"]
    pe, _ = errors(s.theta_rad[3500:], s.omega_rad_s[3500:], after.theta_rad, after.omega_rad_s)
    assert abs(pe[0]) < 1e-9


@pytest.mark.parametrize("config", ALL, ids=ids)
def test_streaming_with_faults_is_bit_identical(config):
    s = signal(seconds=1.2, noise_std_v=1e-3, seed=3, amplitude_imbalance=0.15)
    scale = np.ones(s.y_s.size)
    scale[4000:4500] = 0.1
    s = with_amplitude(s, scale)
    whole = demodulate(config, s.y_s, s.y_c, FS)
    d = build_demodulator(config, FS)
    cuts = np.arange(333, s.y_s.size, 777)
    parts = [d.process(a, b) for a, b in zip(np.split(s.y_s, cuts), np.split(s.y_c, cuts))]
    for field in ("theta_rad", "omega_rad_s", "flags"):
        assert np.array_equal(np.concatenate([getattr(p, field) for p in parts]), getattr(whole, field)), field


@pytest.mark.parametrize("kwargs, key", [
    ({"los_set_v": 0.0}, "los_set_v"), ({"los_clear_v": 0.5}, "los_clear_v"), ({"lot_clear_rad": 0.2}, "lot_clear_rad"),
    ({"false_lock_samples": 0}, "false_lock_samples"), ({"lot_set_rad": 4.0}, "lot_set_rad"),
])
def test_bad_thresholds(kwargs, key):
    from hil.errors import UsageError

    with pytest.raises(UsageError, match=key):
        Detection(**kwargs)


def test_detection_thresholds_come_from_the_scenario():
    from hil import scenario

    s = scenario.load("paper-case1", ["detection.los_set_v=0.5", "detection.los_clear_v=0.6"])
    assert s.detection.los_set_v == 0.5
    from hil.errors import UsageError

    with pytest.raises(UsageError, match=r"detection\.los_sets: unknown key"):
        scenario.load("paper-case1", ["detection.los_sets=1"])
