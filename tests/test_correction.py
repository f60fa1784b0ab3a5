"""The envelope correction ahead of the demodulators (hil.core.correction, [correction])."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil import offline
from hil.core import harmonics
from hil.core import trajectories as tr
from hil.core.correction import Correction, Corrector, corrector
from hil.core.demodulators import AtanConfig, DemodulatorBank, Type2Config, Type3Config, build_demodulator
from hil.core.metrics import errors
from hil.core.resolver import Resolver, sample
from hil.errors import UsageError
from hil.scenario import loader

FS = 10e3
ERRORS = dict(amplitude_imbalance=0.02, offset_sin_v=0.02, offset_cos_v=0.02, phase_shift_rad=math.radians(1.0))

SCENARIO = """
[scenario]
name = "correction"
duration_s = {duration_s}
sample_rate_hz = 10000.0
[trajectory]
kind = "constant_speed"
omega_rad_s = 6.283185307179586
theta0_rad = {theta0}
[resolver]
amplitude_v = 2.5
noise_std_v = 9.42e-4
seed = {seed}
{resolver}
[demodulators.type2]
kind = "type2"
[demodulators.type3]
kind = "type3"
[demodulators.atan]
kind = "atan"
[metrics]
start_s = 0.5
{correction}
"""


def _scn(resolver: str = "", correction: str = "", duration_s: float = 6.0, seed: int = 1, theta0: float = 0.0):
    return loader.loads(SCENARIO.format(resolver=resolver, correction=correction, duration_s=duration_s, seed=seed, theta0=theta0))


def _abs_errors(result) -> dict:
    out = {}
    for name, e in result.estimates.items():
        pe, _ = errors(result.samples.theta_rad, result.samples.omega_rad_s, e.theta_rad, e.omega_rad_s)
        out[name] = np.abs(pe)
    return out


ONLINE_ERRORS = "\n".join(f"{k} = {v!r}" for k, v in ERRORS.items())


def test_default_correction_is_off_and_builds_no_corrector():
    c = Correction()
    assert not c.active and corrector(c, FS) is None
    d = build_demodulator(Type3Config(), FS, correction=c)
    assert d.corrector is None
    scn = _scn(duration_s=1.0)
    assert scn.correction == Correction()


def test_an_explicit_all_default_correction_section_gives_the_same_bits():
    plain = offline.run(_scn(ONLINE_ERRORS, duration_s=1.0))
    explicit = offline.run(_scn(ONLINE_ERRORS, "[correction]\nonline = false\nexcitation_phase_deg = 0.0\nharmonic_orders = []",
                                duration_s=1.0))
    for n in plain.estimates:
        assert np.array_equal(plain.estimates[n].theta_rad, explicit.estimates[n].theta_rad)
        assert np.array_equal(plain.estimates[n].omega_rad_s, explicit.estimates[n].omega_rad_s)


def test_bad_correction_keys_are_usage_errors_naming_the_key():
    with pytest.raises(UsageError, match=r"correction\.online_time_constant_s"):
        _scn(correction="[correction]\nonline_time_constant_s = -1.0")
    with pytest.raises(UsageError, match=r"correction\.nonsense: unknown key"):
        _scn(correction="[correction]\nnonsense = 1")
    with pytest.raises(UsageError, match=r"correction\.sample_instant_deg"):
        _scn(correction="[correction]\nsample_instant_deg = 89.0")  # cos(89 deg) = 0.017: the carrier's zero
    with pytest.raises(UsageError, match=r"correction\.harmonic"):
        _scn(correction="[correction]\nharmonic_orders = [2]\nharmonic_amplitudes_deg = []\nharmonic_phases_deg = []")


def _all_stages() -> Correction:
    return Correction(online=True, online_time_constant_s=0.05, excitation_phase_deg=5.0, excitation_phase_diff_deg=2.0,
                      sample_instant_deg=20.0, harmonic_orders=(2, 3), harmonic_amplitudes_deg=(0.5, 0.1),
                      harmonic_phases_deg=(30.0, -60.0), pole_pairs=2)


def test_corrector_in_any_blocks_is_bit_identical_to_whole():
    s = sample(Resolver(noise_std_v=1e-3, seed=3, **ERRORS), tr.SinusoidalSpeed(), 0, 40000, FS)
    whole_s, whole_c = Corrector(_all_stages(), FS).process(s.y_s, s.y_c)
    c = Corrector(_all_stages(), FS)
    cuts = np.sort(np.random.default_rng(4).choice(np.arange(1, s.y_s.size), 300, replace=False))
    parts = [c.process(a, b) for a, b in zip(np.split(s.y_s, cuts), np.split(s.y_c, cuts))]
    assert np.array_equal(np.concatenate([p[0] for p in parts]), whole_s)
    assert np.array_equal(np.concatenate([p[1] for p in parts]), whole_c)
    assert c.fits >= 3  # the online stage did fit in those 4 s (a mean of 1 turn a second)


@pytest.mark.parametrize("config", [Type2Config(), Type3Config(), AtanConfig()], ids=["type2", "type3", "atan"])
def test_corrected_demodulator_in_blocks_and_in_a_bank_equals_whole(config):
    s = sample(Resolver(noise_std_v=1e-3, seed=5, **ERRORS), tr.ConstantSpeed(), 0, 25000, FS)
    whole = build_demodulator(config, FS, correction=_all_stages()).process(s.y_s, s.y_c)
    alone = build_demodulator(config, FS, correction=_all_stages())
    banked = [build_demodulator(c, FS, correction=_all_stages()) for c in (config, Type3Config(), AtanConfig())]
    bank = DemodulatorBank(banked, acceleration=True)
    cuts = np.sort(np.random.default_rng(6).choice(np.arange(1, s.y_s.size), 100, replace=False))
    th, om, th_b, al_b = [], [], [], []
    for a, b in zip(np.split(s.y_s, cuts), np.split(s.y_c, cuts)):
        e = alone.process(a, b)
        th.append(e.theta_rad)
        om.append(e.omega_rad_s)
        t_b, _, _ = bank.process(a, b)
        th_b.append(t_b[0])
        al_b.append(bank.alpha[0])
    assert np.array_equal(np.concatenate(th), whole.theta_rad) and np.array_equal(np.concatenate(om), whole.omega_rad_s)
    assert np.array_equal(np.concatenate(th_b), whole.theta_rad)
    assert np.array_equal(np.concatenate(al_b), whole.alpha_rad_s2)


def test_online_estimates_converge_to_the_resolver_errors_in_one_turn_noise_free():
    # noise-free, the conic through a turn's samples is the resolver's ellipse to round-off
    s = sample(Resolver(**ERRORS), tr.ConstantSpeed(), 0, 12000, FS)
    c = Corrector(Correction(online=True), FS)
    c.process(s.y_s, s.y_c)
    est = c.estimates()
    assert est["fits"] == 1
    assert est["offset_sin_v"] == pytest.approx(0.02, abs=1e-12) and est["offset_cos_v"] == pytest.approx(0.02, abs=1e-12)
    assert est["amplitude_sin_v"] == pytest.approx(2.5, rel=1e-12) and est["amplitude_cos_v"] == pytest.approx(2.55, rel=1e-12)
    assert est["quadrature_rad"] == pytest.approx(math.radians(1.0), rel=1e-9)


def test_online_estimates_are_not_biased_by_a_spatial_harmonic_or_a_varying_speed():
    # the samples of a harmonic move along the circle, and a varying speed spreads them unevenly:
    # neither changes the ellipse they lie on, so the conic fit still finds the errors alone
    r = Resolver(harmonic_orders=(2,), harmonic_amplitudes_deg=(0.5,), harmonic_phases_deg=(30.0,), **ERRORS)
    s = sample(r, tr.SinusoidalSpeed(), 0, 30000, FS)
    c = Corrector(Correction(online=True, online_time_constant_s=0.0), FS)
    c.process(s.y_s, s.y_c)
    est = c.estimates()
    assert est["amplitude_cos_v"] / est["amplitude_sin_v"] == pytest.approx(1.02, rel=1e-9)
    assert est["quadrature_rad"] == pytest.approx(math.radians(1.0), rel=1e-6)


def test_online_correction_reduces_the_position_error_peak_at_least_tenfold_for_every_demodulator():
    """The issue's case: 2 % imbalance, 20 mV offsets, 1 degree quadrature at 2 pi rad/s, with the
    paper's noise (9.42e-4 V). Uncorrected peak from 0.5 s, corrected peak once converged (from
    3 s: the first turn takes 1 s); measured 0.0326 -> 3.3e-4 rad (type II, 100x), 3.9e-4 (type
    III, 82x), 1.6e-3 (atan, 21x: its position is unfiltered, so the noise sets its floor)."""
    off = _abs_errors(offline.run(_scn(ONLINE_ERRORS)))
    on = _abs_errors(offline.run(_scn(ONLINE_ERRORS, "[correction]\nonline = true\nonline_time_constant_s = 0.1")))
    for name in off:
        before, after = off[name][5000:].max(), on[name][30000:].max()
        assert before > 0.03  # the errors are there: about 1.9 degrees of peak error
        assert after * 10 <= before, (name, before, after)
        # converged: from 1.1 s on (one turn plus the loops' settling), no 0.1 s window's peak is above a tenth of it
        windows = on[name][11000:60000].reshape(-1, 1000).max(axis=1)
        assert windows.max() < before / 10, (name, windows.max())


def test_excitation_phase_compensation_restores_the_envelope_amplitude():
    # a sample instant 20 deg of carrier off the peak leaves cos(20 deg) = 0.940 of each envelope;
    # the sin winding's carrier lagging 5 deg more leaves cos(25 deg) there, an imbalance
    r = Resolver(sample_instant_deg=20.0, excitation_phase_diff_deg=-5.0)
    s = sample(r, tr.ConstantSpeed(), 0, 10000, FS)
    c = Corrector(Correction(sample_instant_deg=20.0, excitation_phase_diff_deg=-5.0), FS)
    ys, yc = c.process(s.y_s, s.y_c)
    assert np.hypot(s.y_s, s.y_c).min() < 2.5 * math.cos(math.radians(25.0)) + 1e-9
    # restored to 2.5 V within round-off (1e-12 relative)
    assert np.allclose(np.hypot(ys, yc), 2.5, rtol=1e-12, atol=0)


def test_excitation_phase_compensation_restores_the_type2_loop_gain():
    """Type II at constant acceleration: position error alpha/(A ka) plus the lead of sampling
    delta / (2 pi f_s) late (the rotor's angle at the later instant, omega times 5.6 us at 20 deg).
    A 20 deg sample instant lowers A by cos(20 deg); compensated, the error equals that of the
    same late sampling at the full 2.5 V (the lead stays: it is a time shift, not a gain; within
    1e-6 relative, round-off of the two paths), and differs from it uncompensated."""
    base = """
[scenario]
name = "excitation"
duration_s = 1.5
sample_rate_hz = 10000.0
[trajectory]
kind = "constant_acceleration"
alpha_rad_s2 = 31.41592653589793
[resolver]
amplitude_v = {amplitude}
sample_instant_deg = 20.0
[demodulators.type2]
kind = "type2"
[metrics]
start_s = 0.5
{correction}
"""
    full = 2.5 / math.cos(math.radians(20.0))

    def pos_avg(amplitude, correction=""):
        return offline.run(loader.loads(base.format(amplitude=amplitude, correction=correction))).metrics["type2"].pos_avg

    reference = pos_avg(full)  # sampled at 20 deg, but 2.5 V there: what the compensation should give
    shifted = pos_avg(2.5)
    fixed = pos_avg(2.5, "[correction]\nsample_instant_deg = 20.0")
    assert fixed == pytest.approx(reference * 1.0, rel=1e-6)
    lag = 31.41592653589793 / (2.5 * 46.3e3)  # the type II loop's acceleration error at A = 2.5 V
    # uncompensated, the acceleration part grows by 1/cos(20 deg) = 6.4 %
    assert shifted - reference == pytest.approx(lag * (1.0 / math.cos(math.radians(20.0)) - 1.0), rel=0.02)


def _harmonic_run(seed: int, theta0: float, correction: str = ""):
    res = "harmonic_orders = [2]\nharmonic_amplitudes_deg = [0.5]\nharmonic_phases_deg = [30.0]"
    return offline.run(_scn(res, correction, duration_s=4.0, seed=seed, theta0=theta0))


def test_a_harmonic_table_fitted_on_one_run_removes_at_least_90_percent_of_it_on_another():
    """A 0.5 degree second spatial harmonic: the table is fitted without truth from one run's
    arctangent angle at constant speed (hil.core.harmonics.fit_constant_speed, what hil calibrate
    uses), then applied to a second run (another noise seed, another start angle). Measured: 99 %
    removed for each demodulator (the paper's noise leaves about 1e-5 rad of the fit)."""
    first = _harmonic_run(1, 0.0)
    th = np.unwrap(np.arctan2(first.samples.y_s, first.samples.y_c))
    table = harmonics.fit_constant_speed(first.samples.t_s, th, (2,), 1)
    assert math.degrees(table.amplitudes_rad[0]) == pytest.approx(0.5, rel=0.02)
    keys = table.to_degrees()
    corr = "[correction]\n" + "\n".join(f"{k} = {v!r}" for k, v in keys.items())
    before = _harmonic_run(2, 1.0)
    after = _harmonic_run(2, 1.0, corr)
    k0 = 5000
    for name in before.estimates:
        amp = []
        for r in (before, after):
            e = r.estimates[name]
            pe, _ = errors(r.samples.theta_rad, r.samples.omega_rad_s, e.theta_rad, e.omega_rad_s)
            amp.append(harmonics.component_amplitude_rad(r.samples.theta_rad[k0:], pe[k0:], 2))
        assert amp[0] == pytest.approx(math.radians(0.5), rel=0.05)  # a 2 Hz harmonic passes the loops whole
        assert amp[1] <= 0.1 * amp[0], (name, amp)


def test_harmonic_stage_counts_electrical_turns_for_pole_pairs():
    # p = 2, order 1 (not a multiple of p): the table needs the turn count; a rotor started at the
    # mechanical zero is corrected whole, in blocks as at once
    r = Resolver(pole_pairs=2, harmonic_orders=(1,), harmonic_amplitudes_deg=(0.5,), harmonic_phases_deg=(0.0,))
    s = sample(r, tr.ConstantSpeed(), 0, 30000, FS)
    table = harmonics.fit_against_truth(s.theta_rad, np.unwrap(np.arctan2(s.y_s, s.y_c)), (1,), 2)
    corr = dataclasses.replace(Correction(), **{k: tuple(v) if isinstance(v, list) else v for k, v in table.to_degrees().items()})
    ys, yc = Corrector(corr, FS).process(s.y_s, s.y_c)
    err = np.angle(np.exp(1j * (np.arctan2(ys, yc) - s.theta_rad)))
    raw = np.angle(np.exp(1j * (np.arctan2(s.y_s, s.y_c) - s.theta_rad)))
    assert np.abs(raw).max() == pytest.approx(math.radians(0.5), rel=1e-3)
    assert np.abs(err).max() < 0.01 * np.abs(raw).max()


LIVE_CASES = {
    "correction": ["correction.online=true", "correction.online_time_constant_s=0.2", "correction.sample_instant_deg=10.0",
                   "resolver.amplitude_imbalance=0.02", "resolver.offset_sin_v=0.02", "resolver.phase_shift_rad=0.0174"],
    "ad2s1210-12bit": ["demodulators.type2.resolution_bits=12"],
}


@pytest.mark.parametrize("case", sorted(LIVE_CASES))
def test_live_demodulator_with_correction_equals_offline_on_the_received_samples(case):
    """The live node's tick, with [correction] on (or an AD2S1210 preset: both take the tick's
    numpy path), against hil.offline.demodulate_all on the samples it received (a gap of lost
    frames included): bit for bit, positions, velocities and accelerations, and its ESTIMATE
    frames carry them."""
    from hil.bus.interface import Frame
    from hil.live.demodulator import DemodulatorNode
    from hil.protocol import wire

    scn = loader.load("bench-default", ["scenario.duration_s=2.5", *LIVE_CASES[case]])
    s = offline.simulate(scn)
    env = wire.frame_id(wire.ENVELOPE)
    t0, period = 10 * 1_000_000_000, int(2e9 / scn.sample_rate_hz)
    frames = [Frame(env, wire.envelope_payload(2 * j, s.code_s[2 * j:2 * j + 2], s.code_c[2 * j:2 * j + 2]), False, t0 + j * period)
              for j in range(s.y_s.size // 2) if not 3000 <= j < 3005]  # five frames lost
    node = DemodulatorNode(scn, warm_up=False)
    node.update(t0 - 1, [Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, t0 - 1)])
    out = []
    for i in range(0, len(frames), 7):
        out += node.update(frames[min(i + 6, len(frames) - 1)].t_ns, frames[i:i + 7])
    a = node.store.arrays()
    received = type(s)(a["sample_index"], s.t_s[a["sample_index"]], s.theta_rad[a["sample_index"]], s.omega_rad_s[a["sample_index"]],
                       scn.resolver.adc.to_volts(a["code_s"]), scn.resolver.adc.to_volts(a["code_c"]))
    ref = offline.demodulate_all(scn, received)
    for name, e in ref.items():
        assert np.array_equal(a[f"theta_rad.{name}"], e.theta_rad), name
        assert np.array_equal(a[f"omega_rad_s.{name}"], e.omega_rad_s), name
        assert np.array_equal(a[f"alpha_rad_s2.{name}"], e.alpha_rad_s2), name
    est0 = [d for fid, d, _ in out if fid == wire.frame_id(wire.estimate_name(0))]
    v = wire.unpack_fast(wire.estimate_name(0), est0[-1])
    assert v["EstAcceleration0"] == int(wire.acceleration_raw(a[f"alpha_rad_s2.{node.slots[0]}"][-2:])[0])


def test_a_window_with_the_signal_lost_is_not_fitted_and_a_gap_drops_the_window():
    s = sample(Resolver(**ERRORS), tr.ConstantSpeed(), 0, 25000, FS)
    c = Corrector(Correction(online=True, online_time_constant_s=0.0), FS)
    c.process(s.y_s[:10500], s.y_c[:10500])
    good = c.estimates()
    assert good["fits"] == 1
    for broken in ("lost", "weak", "sin stuck"):
        k = Corrector(Correction(online=True, online_time_constant_s=0.0), FS)
        k.process(s.y_s[:10500], s.y_c[:10500])
        # the second turn with a quarter of it broken: its conic is no resolver's ellipse (the
        # residual, or the shape), so the estimates in force stay
        ys, yc = s.y_s[10500:21000].copy(), s.y_c[10500:21000].copy()
        part = slice(2000, 4500)
        if broken == "lost":
            ys[part] = yc[part] = 0.0
        elif broken == "weak":
            ys[part] *= 0.1
            yc[part] *= 0.1
        else:
            ys[part] = 0.0
        k.process(ys, yc)
        assert k.estimates() == good, broken
    # a gap: the window in progress is dropped, so its turn starts again with the next sample
    c.process(s.y_s[10500:13000], s.y_c[10500:13000])
    assert c.state[0] > 0
    c.gap()
    assert c.state[0] == 0 and c.fits == good["fits"]


def test_a_bank_whose_correctors_were_fed_apart_runs_them_one_by_one():
    """One demodulator of a bank fed a block on its own: the correctors are no longer in step,
    so the bank runs each through its own corrector, and every row is still that demodulator's
    own process (bit for bit)."""
    s = sample(Resolver(noise_std_v=1e-3, seed=8, **ERRORS), tr.ConstantSpeed(), 0, 24000, FS)
    corr = Correction(online=True)
    mk = lambda: [build_demodulator(c, FS, correction=corr) for c in (Type2Config(), Type3Config(), AtanConfig())]
    banked, alone = mk(), mk()
    bank = DemodulatorBank(banked)
    a, b = np.array_split(s.y_s, 3), np.array_split(s.y_c, 3)
    bank.process(a[0], b[0])
    for d in alone:
        d.process(a[0], b[0])
    banked[1].process(a[1][:500], b[1][:500])  # fed apart
    alone[1].process(a[1][:500], b[1][:500])
    assert not bank._in_step()
    th, _, _ = bank.process(a[2], b[2])
    for p, d in enumerate(alone):
        assert np.array_equal(th[p], d.process(a[2], b[2]).theta_rad)


def test_replay_with_correction_equals_offline_on_both_paths(monkeypatch):
    """hil replay with [correction] switched on by override (--set): the batch path (blocks
    through a bank) and the process path (the live node) both give the offline demodulation of
    the recording's samples with that correction, bit for bit."""
    from hil.analysis import replay
    from hil.recording import reader as recording
    from tests.test_fast_read import REF

    monkeypatch.setattr(replay, "REPLAY_BLOCK", 1500)
    over = ["correction.online=true", "correction.online_time_constant_s=0.05", "correction.harmonic_orders=[2]",
            "correction.harmonic_amplitudes_deg=[0.2]", "correction.harmonic_phases_deg=[10.0]"]
    rec, run = recording.load(REF)
    scn = rec.scenario(over)
    assert scn.correction.online and scn.correction.harmonics
    ref = offline.demodulate_all(scn, dataclasses.replace(run, y_s=np.asarray(run.y_s), y_c=np.asarray(run.y_c)))
    for force in (False, True):
        got = replay.offline(rec, run, over, force_process=force)
        for name, e in ref.items():
            s = got.run.estimates[name]
            assert np.array_equal(s.theta_rad, e.theta_rad) and np.array_equal(s.omega_rad_s, e.omega_rad_s), (name, got.path)
        assert not any(got.identical.values())  # the recording was made without it: the replay differs from it


@pytest.mark.parametrize("omega, kinds", [(2000.0, ("type2", "type3", "atan")), (15708.0, ("type3", "atan"))], ids=["2000", "2500rev/s"])
def test_sample_delay_compensation_takes_the_late_instants_lead_out(omega, kinds):
    """Sampled 20 deg of carrier late at 10 kHz, the rotor has turned omega x 5.56 us further
    than at t_k (0.0873 rad at 2500 rev/s electrical): every demodulator's position leads the
    truth by that. With sample_delay_compensation each takes omega_hat x 5.56 us back out: the
    mean error is below 1e-6 rad at constant speed (the velocity estimates' error times the delay;
    noise-free). The type II loop acquires from rest only up to ~2800 rad/s, so it is checked at
    2000 rad/s."""
    text = f"""
[scenario]
name = "late"
duration_s = 0.6
sample_rate_hz = 10000.0
[trajectory]
kind = "constant_speed"
omega_rad_s = {omega}
[resolver]
sample_instant_deg = 20.0
[metrics]
start_s = 0.4
""" + "".join(f'[demodulators.{k}]\nkind = "{k}"\n' for k in kinds)
    lead = omega * 20.0 / 360.0 / 1e4
    plain = offline.run(loader.loads(text + "[correction]\nsample_instant_deg = 20.0\n"))
    fixed = offline.run(loader.loads(text + "[correction]\nsample_instant_deg = 20.0\nsample_delay_compensation = true\n"))
    for k in kinds:
        assert plain.metrics[k].pos_avg == pytest.approx(-lead, rel=1e-3), k  # truth minus a leading estimate
        assert abs(fixed.metrics[k].pos_avg) < 1e-6, (k, fixed.metrics[k].pos_avg)
    # the same in a bank and in blocks as whole
    scn = loader.loads(text + "[correction]\nsample_instant_deg = 20.0\nsample_delay_compensation = true\n")
    s = offline.simulate(scn)
    bank = DemodulatorBank([build_demodulator(c, FS, n, scn.detection, scn.correction) for n, c in scn.demodulators.items()])
    th = np.concatenate([bank.process(a, b)[0] for a, b in zip(np.array_split(s.y_s, 5), np.array_split(s.y_c, 5))], axis=1)
    for p, k in enumerate(kinds):
        assert np.array_equal(th[p], fixed.estimates[k].theta_rad), k
