"""Fault detection wired into the live demodulator node (no bus, made-up time): the scenario's
[detection] table reaches the loops, the per-sample flags go out in EstFaults and are counted,
short gaps are coasted through exactly like ``demod.coast(n)``, and a clean run is still
bit-identical to the offline path, flags included."""

import numpy as np

from hil import offline, scenario
from hil.bus.interface import Frame
from hil.core import faults
from hil.core.demodulators import build_demodulator
from hil.live.demodulator import DemodulatorNode
from hil.protocol import wire

T0 = 10 * 1_000_000_000
MS = 1_000_000
ENV = wire.frame_id("ENVELOPE")


def _scn(extra=()):
    return scenario.load("bench-default", ["scenario.duration_s=0.3", "metrics.start_s=0.1", *extra])


def _frames(codes_s, codes_c, counters):
    return [Frame(ENV, wire.envelope_payload(k, codes_s[k:k + 2], codes_c[k:k + 2]), False, 0) for k in counters]


def _estimates(out, slot=0):
    return [wire.decode(i, d)[1] for i, d, _ in out if i == wire.frame_id(wire.estimate_name(slot))]


def test_clean_run_flags_and_estimates_equal_offline_bit_for_bit():
    scn = _scn()
    s = offline.simulate(scn)
    dem = DemodulatorNode(scn, warm_up=False)
    frames = _frames(s.code_s, s.code_c, range(0, scn.n_samples, 2))
    for i in range(0, len(frames), 37):  # uneven batches
        dem.update(T0 + i * MS, frames[i:i + 37])
    ref = offline.run(scn, s)
    got = dem.store.arrays()
    for n in scn.demodulators:
        assert np.array_equal(got[f"theta_rad.{n}"], ref.estimates[n].theta_rad), n
        assert np.array_equal(got[f"flags.{n}"], ref.estimates[n].flags), n
    # a clean run at the nominal 2.5 V raises no fault at all once started
    assert dem.report()["fault_onsets"] == {n: {} for n in scn.demodulators}


def test_loss_of_signal_goes_out_in_est_faults_and_is_counted():
    scn = _scn()
    s = offline.simulate(scn)
    cs, cc = s.code_s.copy(), s.code_c.copy()
    cs[1000:1200] = cc[1000:1200] = 2048  # 0 V on both windings for 20 ms
    dem = DemodulatorNode(scn, warm_up=False)
    out = dem.update(T0, _frames(cs, cc, range(0, 2000, 2)))
    est = _estimates(out, 1)  # slot 1 = type3
    los = [e["EstCounter"] for e in est if int(e["EstFaults"]) & wire.EST_FAULTS["LOS"]]
    assert los[0] == 1000 and los[-1] == 1198 and len(los) == 100  # flagged from its first sample, throughout
    reacq = [e["EstCounter"] for e in est if int(e["EstFaults"]) & wire.EST_FAULTS["REACQUIRED"]]
    assert reacq == [1200]
    r = dem.report()
    for n in scn.demodulators:
        assert r["fault_samples"][n]["LOS"] == 200 and r["fault_onsets"][n]["LOS"] == 1


def test_detection_table_of_the_scenario_reaches_the_loops():
    scn = _scn(["detection.enabled=false"])
    s = offline.simulate(scn)
    cs, cc = s.code_s.copy(), s.code_c.copy()
    cs[1000:1200] = cc[1000:1200] = 2048
    dem = DemodulatorNode(scn, warm_up=False)
    out = dem.update(T0, _frames(cs, cc, range(0, 2000, 2)))
    assert all(int(e["EstFaults"]) == 0 for e in _estimates(out))


def test_a_short_gap_is_coasted_through_like_demod_coast():
    scn = _scn()
    s = offline.simulate(scn)
    counters = [k for k in range(0, 2000, 2) if not 1000 <= k < 1020]  # 10 frames (20 samples) lost
    dem = DemodulatorNode(scn, warm_up=False)
    out = dem.update(T0, _frames(s.code_s, s.code_c, counters))
    ref = build_demodulator(scn.demodulators["type3"], scn.sample_rate_hz, "type3", scn.detection)
    a = ref.process(s.y_s[:1000], s.y_c[:1000])
    ref.coast(20)
    b = ref.process(s.y_s[1020:2000], s.y_c[1020:2000])
    got = dem.store.arrays()["theta_rad.type3"]
    assert np.array_equal(got, np.concatenate([a.theta_rad, b.theta_rad]))
    est = {e["EstCounter"]: e for e in _estimates(out, 1)}
    assert int(est[1020]["EstStatus"]) & wire.EST_FLAGS["COAST"] and int(est[1020]["EstStatus"]) & wire.EST_FLAGS["GAP"]
    assert not int(est[1022]["EstStatus"]) & wire.EST_FLAGS["COAST"]
    r = dem.report()
    assert (r["frames_lost"], r["coasted_samples"], r["held_samples"]) == (10, 20, 0)


def test_a_long_gap_holds_then_reacquires():
    scn = _scn()
    s = offline.simulate(scn)
    lim = scn.detection.coast_max_samples
    counters = [k for k in range(0, 2000, 2) if not 1000 <= k < 1000 + 2 * lim]  # 2 x coast_max samples lost
    dem = DemodulatorNode(scn, warm_up=False)
    out = dem.update(T0, _frames(s.code_s, s.code_c, counters))
    r = dem.report()
    assert (r["coasted_samples"], r["held_samples"]) == (lim, lim)
    est = {e["EstCounter"]: e for e in _estimates(out, 1)}
    assert int(est[1000 + 2 * lim]["EstFaults"]) & wire.EST_FAULTS["REACQUIRED"]


def test_foreign_ids_are_counted_as_unknown():
    scn = _scn()
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, [Frame(0x555, bytes(8), False, 0), Frame(wire.frame_id("HEARTBEAT_SIM"), bytes(8), False, 0)])
    assert dem.unknown_frames == 1  # the heartbeat is in the DBC: someone else's, not unknown


def test_est_faults_maps_every_detector_flag_but_coast():
    for name, bit in wire.EST_FAULTS.items():
        assert wire.est_faults([faults.FLAGS[name]]) == bit
    assert wire.est_faults([faults.FLAGS["COAST"]]) == 0
    # the table the live path uses (one frame's OR of flags) agrees with est_faults for every value
    width = max(faults.FLAGS.values()).bit_length()
    assert all(wire.est_faults_of(v) == wire.est_faults([v]) for v in range(1 << width))
    assert wire.est_faults_of(faults.FLAGS["LOS"] | faults.FLAGS["LOT"]) == wire.EST_FAULTS["LOS"] | wire.EST_FAULTS["LOT"]


def test_status_page_faults_counts_what_the_detector_flagged():
    scn = _scn()
    s = offline.simulate(scn)
    cs, cc = s.code_s.copy(), s.code_c.copy()
    cs[1000:1200] = cc[1000:1200] = 2048
    dem = DemodulatorNode(scn, warm_up=False)
    dem.update(T0, _frames(cs, cc, range(0, 2000, 2)))
    pages = [wire.decode(i, d)[1] for i, d, _ in dem.final_status(T0 + MS) if i == wire.frame_id("STATUS_DEMOD")]
    v = next(p for p in pages if p["StPage"] == wire.STATUS_PAGE_FAULTS)
    n = len(scn.demodulators)
    assert v["StFaultFlags"] == faults.FLAGS["LOS"] | faults.FLAGS["REACQUIRED"]
    assert v["StFaultSamples"] == n * 201  # 200 LOS samples + the re-acquiring one, per demodulator
    assert v["StFaultOnsets"] == n * 2  # LOS rises once, REACQUIRED once


def test_live_with_lost_frames_equals_the_offline_path_that_coasts_the_same_gaps():
    from hil import offline

    scn = _scn()
    s = offline.simulate(scn)
    rng = np.random.default_rng(11)
    counters = [k for k in range(0, scn.n_samples, 2) if rng.random() > 0.05]  # 5 % of frames lost, some in runs
    counters = [k for k in counters if not 1500 <= k < 1700]  # and one gap longer than coast_max_samples
    dem = DemodulatorNode(scn, warm_up=False)
    frames = _frames(s.code_s, s.code_c, counters)
    for i in range(0, len(frames), 23):
        dem.update(T0 + i * MS, frames[i:i + 23])
    got = dem.store.arrays()
    idx = got["sample_index"]
    import dataclasses
    rec = dataclasses.replace(s, sample_index=s.sample_index[idx], y_s=s.y_s[idx], y_c=s.y_c[idx])
    ref = offline.demodulate_all(scn, rec)
    assert dem.report()["held_samples"] > 0 and dem.report()["coasted_samples"] > 0
    for n in scn.demodulators:
        assert np.array_equal(got[f"theta_rad.{n}"], ref[n].theta_rad), n
        assert np.array_equal(got[f"omega_rad_s.{n}"], ref[n].omega_rad_s), n
        assert np.array_equal(got[f"flags.{n}"], ref[n].flags), n
