"""The board's C float32 tracking loops against the host's float64 reference (hil.core.demodulators),
both bare (detection=BARE: no fault supervisor; tests/test_firmware_supervisor.py compares the two
with it).

Tolerance (stated and derived, not tuned): hil.board.float32.float32_deviation_bound, a worst-case
l1 bound on how far float32 rounding can move the loop's estimates from the float64 ones, computed
from the loop's own closed-loop matrix and the run's signal and state magnitudes. For the paper's
loops at 10 kHz it is ~2e-5 rad and ~1.3e-2 rad/s; the measured deviations are ~1.5e-6 rad and
~1.5e-3 rad/s (about 10x inside it; the velocity part is theta's float32 rounding, up to u pi per
sample, seen by the loop as a velocity bias of ~u pi fs = 1.9e-3 rad/s). A logic error (estimate
after instead of before the update, a missed wrap, a wrong coefficient) moves theta by at least
one sample's travel, omega T = 6e-4 rad in case 1, far outside the bound.
"""

import dataclasses
import math

import numpy as np
import pytest

from hil import offline, scenario
from hil.board.float32 import (
    BARE,
    Float32Loop,
    coefficients,
    coefficients_header,
    float32_deviation_bound,
    reference_loop,
)
from hil.core.demodulators import Type3Config
from hil.core.metrics import wrap_pi
from hil.core.trajectories import PositionStep

LOOPS = ("type2", "type3")


def _step_scenario():
    """Paper case 1's resolver and loops, rotor standing still then stepping by 179 degrees at 0.1 s."""
    scn = scenario.load("paper-case1")
    return dataclasses.replace(scn, name="step-179", trajectory=PositionStep(step_rad=math.radians(179.0), t_step_s=0.1), duration_s=0.6)


CASES = {"paper-case1": lambda: scenario.load("paper-case1"), "paper-case2": lambda: scenario.load("paper-case2"), "step-179": _step_scenario}


def _reference_with_states(cfg, fs, y_s, y_c):
    """The float64 reference estimates and max |x_i| over the run (sample by sample, for the bound)."""
    d = reference_loop(cfg, fs)
    est = d.process(y_s, y_c)
    d.reset()
    xmax = np.zeros(3)
    for k in range(0, y_s.size, 1):
        d.process(y_s[k:k + 1], y_c[k:k + 1])
        xmax = np.maximum(xmax, np.abs(d.x))
    xmax[0] = math.pi  # wrapped theta can reach pi at any time
    return est, xmax


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    scn = CASES[request.param]()
    return scn, offline.simulate(scn)


@pytest.mark.parametrize("name", LOOPS)
def test_float32_loop_tracks_float64_reference_within_the_rounding_bound(case, name):
    scn, s = case
    cfg = scn.demodulators[name]
    ref, xmax = _reference_with_states(cfg, scn.sample_rate_hz, s.y_s, s.y_c)
    f32 = Float32Loop(cfg, scn.sample_rate_hz, detection=BARE).process(s.y_s, s.y_c)
    y_max = float(np.max(np.abs(s.y_s)) + np.max(np.abs(s.y_c)))
    tol_th, tol_om = float32_deviation_bound(cfg, scn.sample_rate_hz, scn.resolver.amplitude_v, xmax, y_max)
    d_th = np.abs(wrap_pi(ref.theta_rad - f32.theta_rad))
    d_om = np.abs(ref.omega_rad_s - f32.omega_rad_s)
    assert d_th.max() <= tol_th, f"{scn.name}/{name}: theta deviation {d_th.max():.3g} rad > bound {tol_th:.3g}"
    assert d_om.max() <= tol_om, f"{scn.name}/{name}: omega deviation {d_om.max():.3g} rad/s > bound {tol_om:.3g}"
    # the bound is meaningful: well below one sample of rotor travel in case 1 (6.3e-4 rad)
    assert tol_th < 1e-4


@pytest.mark.parametrize("name", LOOPS)
def test_float32_loop_gives_the_same_table2_metrics(case, name):
    """Table 2 from the board's float32 loop matches the host's to within the same bound."""
    scn, s = case
    cfg = scn.demodulators[name]
    ref = offline.score(scn, s, {name: reference_loop(cfg, scn.sample_rate_hz).process(s.y_s, s.y_c)})[name]
    got = offline.score(scn, s, {name: Float32Loop(cfg, scn.sample_rate_hz, detection=BARE).process(s.y_s, s.y_c)})[name]
    # the mean/STD of errors move by at most the max deviation (~2e-6 rad, ~2e-3 rad/s measured);
    # the paper's values are 1e-4..1e-1, so float32 changes no reported digit that matters
    assert abs(got.pos_avg - ref.pos_avg) <= 1e-5 and abs(got.pos_std - ref.pos_std) <= 1e-5
    assert abs(got.vel_avg - ref.vel_avg) <= 1e-2 and abs(got.vel_std - ref.vel_std) <= 1e-2


def test_step_179_is_followed_the_right_way_round_on_board():
    """After a 179-degree step both loops settle on the new angle, not 2 degrees the other way."""
    scn = _step_scenario()
    s = offline.simulate(scn)
    for name in LOOPS:
        est = Float32Loop(scn.demodulators[name], scn.sample_rate_hz, detection=BARE).process(s.y_s, s.y_c)
        err = wrap_pi(s.theta_rad - est.theta_rad)
        assert np.max(np.abs(err[-1000:])) < 1e-2, name


def test_streaming_in_blocks_equals_one_call():
    scn = scenario.load("paper-case1")
    s = offline.simulate(scn, 0, 5000)
    cfg = scn.demodulators["type3"]
    whole = Float32Loop(cfg, scn.sample_rate_hz, detection=BARE).process(s.y_s, s.y_c)
    loop = Float32Loop(cfg, scn.sample_rate_hz, detection=BARE)
    parts = [loop.process(s.y_s[i:i + 333], s.y_c[i:i + 333]) for i in range(0, 5000, 333)]
    assert np.array_equal(whole.theta_rad, np.concatenate([p.theta_rad for p in parts]))
    assert np.array_equal(whole.omega_rad_s, np.concatenate([p.omega_rad_s for p in parts]))


def test_init_atan2_and_estimate_before_update():
    """The first estimate is atan2 of the first sample (float32), with omega 0: output before the update."""
    cfg = Type3Config()
    loop = Float32Loop(cfg, 10e3)
    est = loop.process(np.array([1.0, 1.0]), np.array([-1.0, -1.0]))
    assert est.theta_rad[0] == float(np.float32(math.atan2(1.0, -1.0)))
    assert est.omega_rad_s[0] == 0.0
    loop.reset()
    assert loop.state["started"] is False


def test_coefficients_header_compiles_and_holds_the_same_float32(tmp_path):
    """The generated header, compiled by the C compiler, holds exactly the coefficients the host uses."""
    import subprocess

    from hil.board import firmware

    scn = scenario.load("paper-case1")
    loops = {k: v for k, v in scn.demodulators.items() if k != "atan"}
    (tmp_path / "loop_coeffs.h").write_text(coefficients_header(loops, scn.sample_rate_hz, "paper-case1"))
    (tmp_path / "dump.c").write_text(
        '#include <stdio.h>\n#include "loop_coeffs.h"\n'
        "static void dump(const hil_loop_coeffs_t *c) { int i, j;\n"
        '  for (i = 0; i < 3; ++i) for (j = 0; j < 3; ++j) printf("%a\\n", (double)c->phi[i][j]);\n'
        '  for (i = 0; i < 3; ++i) printf("%a\\n", (double)c->gamma[i]);\n'
        '  printf("%d %a %d\\n", (int)c->mode, (double)c->scale, (int)c->init); }\n'
        "int main(void) { dump(&HIL_LOOP_TYPE2); dump(&HIL_LOOP_TYPE3); return 0; }\n"
    )
    exe = tmp_path / "dump"
    subprocess.run([firmware._compiler(), "-std=c99", "-Wall", "-Werror", f"-I{firmware.FIRMWARE_DIR / 'include'}", "-o", str(exe),
                    str(tmp_path / "dump.c")], check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split("\n")
    want = []
    for name in ("type2", "type3"):
        c = coefficients(loops[name], scn.sample_rate_hz)
        want += [float(c.phi[i][j]).hex() for i in range(3) for j in range(3)] + [float(c.gamma[i]).hex() for i in range(3)]
        want.append(f"{c.mode} {float(c.scale).hex()} {c.init}")
    got = [float.fromhex(v).hex() if " " not in v else " ".join([v.split()[0], float.fromhex(v.split()[1]).hex(), v.split()[2]]) for v in out if v]
    assert got == want
