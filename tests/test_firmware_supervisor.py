"""The board's C fault supervisor (firmware_stub/src/fault_supervisor.c) against the host's
(hil.core.faults), on the fault timeline.

bench-default (2 pi rad/s, 12-bit ADC) runs 4.5 s with signal faults on its timeline; the float32 C
loop with the supervisor and the float64 LoopDemodulator, both with the scenario's [detection],
take the same faulted samples (hil.offline.simulate_with_faults).

Flags. The two supervisors make the same decisions in the same order, so they can differ only where
float32 rounding puts a decision's quantity on the other side of its threshold. For each decision
the test derives how far float32 can move the quantity from the float64 one (u = 2^-24, first
order; the inputs are the same samples, rounded to float32 at most once):

- amplitude a = sqrt(y_s^2 + y_c^2) (LOS, DOS_OVERRANGE): inputs u each, squares and sum 2u, the
  square root u: |a32 - a64| <= 3u a, and the float32 threshold T is u T from the float64 one;
- |y_s|, |y_c| against clip_v (CLIP): u |y| + u clip_v;
- cos te = (y_c cos th + y_s sin th) / a (LOT, FALSE_LOCK): the C's theta_hat is within the float32
  deviation bound b_th of the host's (hil.board.float32.float32_deviation_bound; checked below),
  which moves cos te by |sin te| b_th + b_th^2 / 2; cosf/sinf (1 ulp, 2u), products, sum,
  amplitude, division and the threshold's rounding add at most 12u;
- |omega_hat| against overspeed_rad_s: the deviation bound b_om plus u of the threshold;
- DOS_MISMATCH is judged when theta_hat's summed steps reach a full turn. The C's sum differs from
  the host's by its accumulation rounding (u |sum| per step, u |step| per step's subtraction), by
  theta_hat's deviation at each end of every stretch the loop ran without re-acquiring (2 b_th
  each: the steps telescope) and by the float32 2 pi of each wrap and of the comparison
  (|2 pi_f32 - 2 pi| + 2 pi u each). That moves the verdict by ceil(delta / smallest step) samples;
  the C starts its next turn where it ended this one, so the shifts add up over the run. The
  verdict itself is compared with its peaks taken over the windows so shifted.

A sample is ambiguous when a quantity is within its bound of a threshold. The flags must agree at
every sample except: a bit whose threshold crossing was ambiguous at that sample; for the
hysteresis flags (LOS, LOT) the stretch after it until the quantity leaves the hysteresis band
(either decision is then held), every bit while LOS may differ (a held sample carries LOS only);
DOS_MISMATCH within the accumulated shift of each completed turn. On this timeline one sample is
ambiguous (an amplitude of exactly 0.75 V = los_set_v during the 0.3-level signal loss: 512 ADC
codes on one winding and 0 on the other) and the two supervisors agree there as everywhere else:
0 flag differences in 45 000 samples per loop.

Theta and omega, where no fault is active and neither supervisor flags the sample, must stay within
the float32 deviation bound of the bare loops (hil.board.float32.float32_deviation_bound, from this
run's own state and signal magnitudes): the supervisor changes no arithmetic of the loop.
"""

from __future__ import annotations

import ctypes
import math
import re
from dataclasses import dataclass

import numpy as np
import pytest

from hil import offline, scenario
from hil.board import firmware
from hil.board.float32 import (
    BARE,
    FaultThresholds,
    Float32Loop,
    LoopState,
    coefficients_header,
    float32_deviation_bound,
    reference_loop,
    thresholds,
)
from hil.core import faults
from hil.core.demodulators import Estimates
from hil.core.faults import FLAGS, Detection
from hil.core.metrics import wrap_pi
from hil.scenario import faults as timeline

U = 2.0**-24
TWO_PI = 2.0 * math.pi
TWO_PI_F32_ERR = abs(float(np.float32(TWO_PI)) - TWO_PI)
LOOPS = ("type2", "type3")

#: one of each signal fault the board's supervisor has a flag for, apart in time; the amplitude
#: mismatch covers a whole turn of the rotor (1 s at 2 pi rad/s) so DOS_MISMATCH is judged on it
TIMELINE = {"seed": 11, "events": [
    {"kind": "signal_loss", "start_s": 0.3, "duration_s": 0.02},                  # LOS, hold, REACQUIRED
    {"kind": "amplitude_mismatch", "start_s": 0.5, "duration_s": 2.0},            # DOS_MISMATCH, LOT
    {"kind": "dc_offset", "start_s": 3.3, "duration_s": 0.05},                    # LOT
    {"kind": "adc_clipping", "start_s": 3.6, "duration_s": 0.02},                 # CLIP, DOS_OVERRANGE
    {"kind": "noise_burst", "start_s": 3.8, "duration_s": 0.03, "std_v": 0.3},    # LOT, DOS_OVERRANGE
    {"kind": "signal_loss", "start_s": 4.0, "duration_s": 0.01, "level": 0.3},    # amplitude at los_set_v
]}


def _scenario():
    base = scenario.load("bench-default", ["scenario.duration_s=4.5"])
    return scenario.from_dict({**base.data, "faults": TIMELINE}, None, "")


@dataclass
class Run:
    scn: object
    y_s: np.ndarray
    y_c: np.ndarray
    ref: Estimates            # float64 host loop with the supervisor
    state: np.ndarray         # (n, N_STATE): the host supervisor's state after each sample
    f32: Estimates            # float32 C loop with the supervisor
    b_th: float               # float32 deviation bound, rad
    b_om: float               # rad/s
    fault_active: np.ndarray  # a timeline event covers the sample


@pytest.fixture(scope="module")
def faulted():
    scn = _scenario()
    return scn, offline.simulate_with_faults(scn)


@pytest.fixture(scope="module", params=LOOPS)
def run(request, faulted) -> Run:
    return _run(*faulted, request.param)


def _run(scn, s, name) -> Run:
    cfg = scn.demodulators[name]
    ref = reference_loop(cfg, scn.sample_rate_hz, scn.detection).process(s.y_s, s.y_c)
    # sample by sample (bit-identical to one call) for the supervisor's state and the loop's
    # state magnitudes, which the deviation bound needs
    d = reference_loop(cfg, scn.sample_rate_hz, scn.detection)
    n = s.y_s.size
    state, xmax = np.empty((n, faults.N_STATE)), np.zeros(3)
    for k in range(n):
        d.process(s.y_s[k:k + 1], s.y_c[k:k + 1])
        state[k] = d.fault_state
        xmax = np.maximum(xmax, np.abs(d.x))
    xmax[0] = math.pi
    y_max = float(np.max(np.abs(s.y_s)) + np.max(np.abs(s.y_c)))
    b_th, b_om = float32_deviation_bound(cfg, scn.sample_rate_hz, scn.resolver.amplitude_v, xmax, y_max)
    f32 = Float32Loop(cfg, scn.sample_rate_hz, detection=scn.detection).process(s.y_s, s.y_c)
    active = np.zeros(n, dtype=bool)
    for e in timeline.of(scn).signal_events:
        active |= e.active(s.sample_index, scn.sample_rate_hz)
    return Run(scn, s.y_s, s.y_c, ref, state, f32, b_th, b_om, active)


def _bit(flags, name):
    return (np.asarray(flags).astype(np.int64) & FLAGS[name]) != 0


def _held_until(q, start, forced):
    """From ``start``, the first index at which ``forced`` (a decision both supervisors must take
    whatever their state) holds: the end of a hysteresis stretch that may differ."""
    after = np.flatnonzero(forced[start:])
    return start + int(after[0]) if after.size else q.size - 1


def _mismatch_excused(r: Run, decided: np.ndarray) -> tuple[np.ndarray, list[int], int]:
    """Samples where DOS_MISMATCH may differ: around each turn the host completed, by the
    accumulated float32 shift of the completion (and a whole turn more where the verdict itself is
    within rounding of the threshold). Also the shifts and the number of such verdicts, for the record."""
    n = r.y_s.size
    det = r.scn.detection
    st, prev = r.state, np.vstack([np.zeros((1, faults.N_STATE)), r.state[:-1]])
    peaks_zero = (st[:, faults.S_PEAK_S] == 0.0) & (st[:, faults.S_PEAK_C] == 0.0)
    done = np.flatnonzero(decided & peaks_zero & ~((prev[:, faults.S_PEAK_S] == 0.0) & (prev[:, faults.S_PEAK_C] == 0.0)))
    step = prev[:, faults.S_LAST_STEP]  # the step the host accumulated at each sample
    turned = prev[:, faults.S_TURNED] + step
    reinit = _bit(r.ref.flags, "REACQUIRED")
    wraps = np.abs(np.diff(r.ref.theta_rad, prepend=r.ref.theta_rad[0])) > math.pi
    # the shift of each completion: this turn's bound in samples, added to the shifts before it
    shifts, total, start = [], 0, 0
    for c in done:
        rev = slice(start, c + 1)
        acc = decided[rev]
        delta = (U * float(np.sum(np.abs(turned[rev][acc])) + np.sum(np.abs(step[rev][acc])))
                 + 2.0 * r.b_th * (1 + int(np.count_nonzero(reinit[rev])))
                 + (int(np.count_nonzero(wraps[rev])) + 1) * (TWO_PI_F32_ERR + TWO_PI * U))
        m = 1
        while True:  # the smallest step near the completion, over the window it gives
            near = slice(max(c - m, 0), min(c + m + 1, n))
            smin = float(np.min(np.abs(step[near][decided[near]])))
            w = int(math.ceil(delta / smin)) if smin > 0.0 else n  # at rest: anywhere
            if w <= m:
                break
            m = w
        total += w
        shifts.append(total)
        start = c + 1
    excused, unsure = np.zeros(n, dtype=bool), 0
    starts = np.concatenate([[0], done[:-1] + 1]).astype(int)
    for i, (c, a) in enumerate(zip(done, starts)):
        before, shift = (shifts[i - 1] if i else 0), shifts[i]
        # the C's turn starts within `before` samples of the host's and ends within `shift`: its
        # peaks lie between those over the inner and the outer window (samples that accumulate)
        inner = np.arange(a + before, max(c - shift + 1, a + before))
        outer = np.arange(max(a - before, 0), min(c + shift + 1, n))
        inner, outer = inner[decided[inner]], outer[decided[outer]]
        ps_in, pc_in = (float(np.max(np.abs(r.y_s[inner]))), float(np.max(np.abs(r.y_c[inner])))) if inner.size else (0.0, 0.0)
        ps_out, pc_out = float(np.max(np.abs(r.y_s[outer]))), float(np.max(np.abs(r.y_c[outer])))
        hi = max(ps_out - pc_in, pc_out - ps_in)
        lo = max(0.0, ps_in - pc_out, pc_in - ps_out)
        d_mis = U * (ps_out + pc_out + hi + det.dos_mismatch_v)
        sure = lo > det.dos_mismatch_v + d_mis or hi < det.dos_mismatch_v - d_mis
        unsure += not sure
        # a verdict within rounding of the threshold may differ until the next turn is judged
        end = c + shift if sure else (done[i + 1] + shifts[i + 1] if i + 1 < len(done) else n - 1)
        excused[max(c - shift, 0):min(end + 1, n)] = True
    return excused, shifts, unsure


def _excused(r: Run) -> tuple[dict, dict]:
    """Per flag, the samples where float32 rounding may make the C's flag differ (module doc), and
    what was found (for the messages)."""
    n = r.y_s.size
    det = r.scn.detection
    amp = np.hypot(r.y_s, r.y_c)
    held = _bit(r.ref.flags, "LOS")
    decided = ~held & ~_bit(r.ref.flags, "REACQUIRED")  # the samples that judge everything after LOS
    ex = {name: np.zeros(n, dtype=bool) for name in FLAGS}
    found = {}

    def excuse_all(a, b):
        for m in ex.values():
            m[a:b + 1] = True

    # LOS (hysteresis on the amplitude): a differing decision is held until the amplitude is
    # beyond one threshold by more than its bound, where both must decide alike
    d_set = 3 * U * amp + U * det.los_set_v
    d_clear = 3 * U * amp + U * det.los_clear_v
    amb = (np.abs(amp - det.los_set_v) <= d_set) | (np.abs(amp - det.los_clear_v) <= d_clear)
    forced = (amp < det.los_set_v - d_set) | (amp > det.los_clear_v + d_clear)
    for j in np.flatnonzero(amb):
        excuse_all(j, _held_until(amp, j, forced))
    found["LOS"] = int(np.count_nonzero(amb))
    d_over = 3 * U * amp + U * det.dos_overrange_v
    amb = decided & (np.abs(amp - det.dos_overrange_v) <= d_over)
    ex["DOS_OVERRANGE"] |= amb
    found["DOS_OVERRANGE"] = int(np.count_nonzero(amb))
    amb = decided & ((np.abs(np.abs(r.y_s) - det.clip_v) <= U * (np.abs(r.y_s) + det.clip_v))
                     | (np.abs(np.abs(r.y_c) - det.clip_v) <= U * (np.abs(r.y_c) + det.clip_v)))
    ex["CLIP"] |= amb
    found["CLIP"] = int(np.count_nonzero(amb))
    # LOT and FALSE_LOCK from cos te with the host's theta_hat before the update (on a decided
    # sample that is the estimate written: no re-acquisition happened there)
    with np.errstate(invalid="ignore", divide="ignore"):
        c0, s0 = np.cos(r.ref.theta_rad), np.sin(r.ref.theta_rad)
        cos_te = np.where(decided, (r.y_c * c0 + r.y_s * s0) / amp, 1.0)
        sin_te = np.where(decided, np.abs(r.y_s * c0 - r.y_c * s0) / amp, 0.0)
    d_cos = sin_te * r.b_th + r.b_th**2 / 2 + 12 * U
    cos_set, cos_clear, cos_fl = math.cos(det.lot_set_rad), math.cos(det.lot_clear_rad), math.cos(det.false_lock_rad)
    amb = decided & ((np.abs(cos_te - cos_set) <= d_cos) | (np.abs(cos_te - cos_clear) <= d_cos))
    forced = decided & ((cos_te < cos_set - d_cos) | (cos_te > cos_clear + d_cos))
    for j in np.flatnonzero(amb):
        ex["LOT"][j:_held_until(cos_te, j, forced) + 1] = True
    found["LOT"] = int(np.count_nonzero(amb))
    amb = decided & (np.abs(cos_te - cos_fl) <= d_cos)
    for j in np.flatnonzero(amb):  # a false lock decided differently re-acquires on another sample
        excuse_all(j, min(j + det.false_lock_samples, n - 1))
    found["FALSE_LOCK"] = int(np.count_nonzero(amb))
    amb = decided & (np.abs(np.abs(r.ref.omega_rad_s) - det.overspeed_rad_s) <= r.b_om + U * det.overspeed_rad_s)
    ex["OVERSPEED"] |= amb
    found["OVERSPEED"] = int(np.count_nonzero(amb))
    mis, found["DOS_MISMATCH shifts"], found["DOS_MISMATCH verdicts near the threshold"] = _mismatch_excused(r, decided)
    ex["DOS_MISMATCH"] |= mis
    return ex, found


def test_the_timeline_raises_the_flags_the_board_must_match(run):
    """Not vacuous: the host's supervisor raises each flag the comparison is about."""
    c = faults.counts(run.ref.flags)
    for name in ("LOS", "DOS_OVERRANGE", "DOS_MISMATCH", "LOT", "CLIP", "REACQUIRED"):
        assert c[name] > 0, (name, c)
    assert c["REACQUIRED"] == 2  # one per signal loss


def test_flags_agree_with_the_host_supervisor_except_where_float32_can_move_a_crossing(run):
    # the cos te and omega bounds assume the C's estimates within the deviation bound wherever
    # the supervisor judges them (during faults too)
    decided = ~_bit(run.ref.flags, "LOS") & ~_bit(run.ref.flags, "REACQUIRED")
    d_th = np.abs(wrap_pi(run.ref.theta_rad - run.f32.theta_rad))[decided]
    d_om = np.abs(run.ref.omega_rad_s - run.f32.omega_rad_s)[decided]
    assert d_th.max() <= run.b_th and d_om.max() <= run.b_om, (d_th.max(), run.b_th, d_om.max(), run.b_om)
    ex, found = _excused(run)
    for name in FLAGS:
        if name == "COAST":
            continue
        a, b = _bit(run.ref.flags, name), _bit(run.f32.flags, name)
        differ = np.flatnonzero(a != b)
        outside = differ[~ex[name][differ]]
        assert outside.size == 0, f"{name}: C and host differ at samples {outside[:10]} (ambiguous: {found})"
        # the tolerance does not swallow the comparison: nearly every flagged sample is compared
        assert np.count_nonzero(a & ~ex[name]) >= 0.9 * np.count_nonzero(a), (name, found)
    # the derived DOS_MISMATCH shift is a few samples a turn (3, 6, 10, 14 over the four turns),
    # a small part of a turn: the verdict is still compared at the sample scale
    per_turn = TWO_PI / run.scn.trajectory.omega_rad_s * run.scn.sample_rate_hz
    assert 0 < max(found["DOS_MISMATCH shifts"]) < 0.01 * per_turn, found


def test_theta_and_omega_stay_within_the_float32_bound_where_no_fault_is_active(run):
    quiet = ~run.fault_active & (run.ref.flags == 0) & (run.f32.flags == 0)
    assert np.count_nonzero(quiet) > 0.3 * quiet.size  # 1.8 s of the 4.5 (mismatch and its latch take 3)
    d_th = np.abs(wrap_pi(run.ref.theta_rad - run.f32.theta_rad))[quiet]
    d_om = np.abs(run.ref.omega_rad_s - run.f32.omega_rad_s)[quiet]
    assert d_th.max() <= run.b_th, f"theta deviation {d_th.max():.3g} rad > bound {run.b_th:.3g}"
    assert d_om.max() <= run.b_om, f"omega deviation {d_om.max():.3g} rad/s > bound {run.b_om:.3g}"
    # the bound is tight enough to matter: below one sample of rotor travel (6.3e-4 rad)
    assert run.b_th < 1e-4


def test_the_c_loop_holds_during_loss_of_signal_and_reacquires_from_atan2(run):
    """The loop's reaction, not only the flag: held estimates while LOS is set, then theta_hat
    from atan2 of the sample on which the signal is back, as on the host."""
    los = _bit(run.f32.flags, "LOS")
    starts = np.flatnonzero(np.diff(los.astype(np.int8)) == 1) + 1
    ends = np.flatnonzero(np.diff(los.astype(np.int8)) == -1) + 1
    assert starts.size == ends.size == 2
    for a, b in zip(starts, ends):
        for est in (run.f32, run.ref):
            assert np.all(est.theta_rad[a:b] == est.theta_rad[a]) and np.all(est.omega_rad_s[a:b] == est.omega_rad_s[a])
        assert run.f32.flags[b] & FLAGS["REACQUIRED"]
        want = math.atan2(float(np.float32(run.y_s[b])), float(np.float32(run.y_c[b])))
        assert abs(run.f32.theta_rad[b] - want) <= 2 * np.spacing(np.float32(abs(want)))  # atan2f: within an ulp
        # the held estimate is where the loop was when the signal went
        assert run.f32.theta_rad[a] != run.f32.theta_rad[b]


def test_streaming_with_the_supervisor_equals_one_call(faulted):
    """The supervisor's state (hysteresis, peaks, turn, last step) is carried across calls."""
    scn, s = faulted
    cfg = scn.demodulators["type3"]
    whole = Float32Loop(cfg, scn.sample_rate_hz, detection=scn.detection).process(s.y_s, s.y_c)
    loop = Float32Loop(cfg, scn.sample_rate_hz, detection=scn.detection)
    parts = [loop.process(s.y_s[i:i + 777], s.y_c[i:i + 777]) for i in range(0, s.y_s.size, 777)]
    for field in ("theta_rad", "omega_rad_s", "flags"):
        assert np.array_equal(getattr(whole, field), np.concatenate([getattr(p, field) for p in parts])), field
    loop.reset()
    again = loop.process(s.y_s, s.y_c)
    assert np.array_equal(again.flags, whole.flags) and np.array_equal(again.theta_rad, whole.theta_rad)


def test_bare_loop_has_no_flags_and_the_supervisor_changes_no_arithmetic():
    """BARE runs the loop alone (what reference_loop compares); with the supervisor on and nothing
    holding or re-acquiring, the estimates are bitwise those of the bare loop."""
    scn = scenario.load("paper-case1")
    s = offline.simulate(scn, 0, 8000)
    for name in LOOPS:
        cfg = scn.demodulators[name]
        bare = Float32Loop(cfg, scn.sample_rate_hz, detection=BARE).process(s.y_s, s.y_c)
        on = Float32Loop(cfg, scn.sample_rate_hz, detection=scn.detection).process(s.y_s, s.y_c)
        assert not np.any(bare.flags)
        assert not np.any(on.flags & (FLAGS["LOS"] | FLAGS["FALSE_LOCK"] | FLAGS["REACQUIRED"]))
        assert np.array_equal(bare.theta_rad, on.theta_rad) and np.array_equal(bare.omega_rad_s, on.omega_rad_s)
        # the same flags as the host's on the clean run (acquisition's LOT included)
        ref = reference_loop(cfg, scn.sample_rate_hz, scn.detection).process(s.y_s, s.y_c)
        assert np.array_equal(on.flags, ref.flags)


def test_c28x_model_build_runs_the_supervisor_bitwise_alike(faulted):
    scn, s = faulted
    n = 20_000
    for name in LOOPS:
        cfg = scn.demodulators[name]
        a = Float32Loop(cfg, scn.sample_rate_hz, detection=scn.detection).process(s.y_s[:n], s.y_c[:n])
        b = Float32Loop(cfg, scn.sample_rate_hz, detection=scn.detection, c28x_model=True).process(s.y_s[:n], s.y_c[:n])
        assert np.array_equal(a.flags, b.flags) and np.array_equal(a.theta_rad, b.theta_rad), name


def test_thresholds_are_the_detection_table_in_float32():
    d = Detection(los_set_v=0.5, los_clear_v=0.6, dos_overrange_v=2.8, dos_mismatch_v=0.3, lot_set_rad=0.2,
                  lot_clear_rad=0.1, overspeed_rad_s=500.0, clip_v=2.9, false_lock_rad=2.5, false_lock_samples=7)
    t = thresholds(d)
    p = d.params(10e3)
    f32 = lambda v: float(np.float32(v))  # noqa: E731
    assert t.enabled == 1 and t.false_lock_samples == 7
    assert (t.los_set_v, t.los_clear_v) == (f32(p[faults.P_LOS_SET]), f32(p[faults.P_LOS_CLEAR]))
    assert (t.dos_overrange_v, t.dos_mismatch_v) == (f32(2.8), f32(0.3))
    assert (t.cos_lot_set, t.cos_lot_clear) == (f32(math.cos(0.2)), f32(math.cos(0.1)))
    assert (t.overspeed_rad_s, t.clip_v, t.cos_false_lock) == (f32(500.0), f32(2.9), f32(math.cos(2.5)))
    assert thresholds(BARE).enabled == 0


def test_c_flag_bits_and_struct_layout_are_the_hosts():
    text = (firmware.FIRMWARE_DIR / "include" / "fault_supervisor.h").read_text()
    bits = {m[0]: int(m[1], 16) for m in re.findall(r"#define HIL_FLAG_(\w+) 0x([0-9a-fA-F]+)u", text)}
    assert bits == {k: v for k, v in FLAGS.items() if k != "COAST"}  # COAST: the board has no gaps
    lib = firmware.load()
    Float32Loop(scenario.load("paper-case1").demodulators["type3"], 10e3)  # types the library's loop calls
    assert lib.hil_loop_sizeof() == ctypes.sizeof(LoopState)


def test_header_carries_the_scenarios_detection_thresholds(tmp_path):
    """HIL_DETECTION in the generated header, compiled, holds exactly thresholds(detection)."""
    import subprocess

    scn = scenario.load("paper-case1")
    loops = {k: v for k, v in scn.demodulators.items() if k != "atan"}
    d = Detection(los_set_v=0.6, los_clear_v=0.7, lot_set_rad=0.15, false_lock_samples=12)
    (tmp_path / "loop_coeffs.h").write_text(coefficients_header(loops, scn.sample_rate_hz, "paper-case1", detection=d))
    fields = [name for name, _ in FaultThresholds._fields_]
    body = "".join(f'  printf("%a\\n", (double)HIL_DETECTION.{f});\n' for f in fields)
    (tmp_path / "dump.c").write_text('#include <stdio.h>\n#include "loop_coeffs.h"\nint main(void) {\n' + body + "  return 0;\n}\n")
    exe = tmp_path / "dump"
    subprocess.run([firmware._compiler(), "-std=c99", "-Wall", "-Werror", f"-I{firmware.FIRMWARE_DIR / 'include'}", "-o", str(exe),
                    str(tmp_path / "dump.c")], check=True)
    got = [float.fromhex(v) for v in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()]
    t = thresholds(d)
    assert got == [float(getattr(t, f)) for f in fields]


if __name__ == "__main__":  # the figures in docs/faults.md: .venv/bin/python tests/test_firmware_supervisor.py
    scn_ = _scenario()
    s_ = offline.simulate_with_faults(scn_)
    for loop in LOOPS:
        r_ = _run(scn_, s_, loop)
        ex_, found_ = _excused(r_)
        quiet_ = ~r_.fault_active & (r_.ref.flags == 0) & (r_.f32.flags == 0)
        d_th_ = np.abs(wrap_pi(r_.ref.theta_rad - r_.f32.theta_rad))
        d_om_ = np.abs(r_.ref.omega_rad_s - r_.f32.omega_rad_s)
        print(f"{loop}: {s_.y_s.size} samples, {np.count_nonzero(r_.ref.flags != r_.f32.flags)} with different flags; "
              f"host flags {({k: v for k, v in faults.counts(r_.ref.flags).items() if v})}; near a threshold {found_}")
        print(f"  no fault active ({np.count_nonzero(quiet_)} samples): max |dtheta| {d_th_[quiet_].max():.3g} rad (bound {r_.b_th:.3g}), "
              f"max |domega| {d_om_[quiet_].max():.3g} rad/s (bound {r_.b_om:.3g}); whole run {d_th_.max():.3g} rad, {d_om_.max():.3g} rad/s")
