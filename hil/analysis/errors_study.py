"""The resolver-error study beside Table 2 (``hil study``, docs/resolver-errors.md).

Each error source of the resolver is swept on the base case (``errors-base``: the paper's case 1,
constant 2 pi rad/s, 4 s, metrics from 2 s) and the three demodulators are scored without and with
the correction that answers it:

=================  ======================================  =====================================
source             the resolver's key                      the correction
=================  ======================================  =====================================
imbalance          ``resolver.amplitude_imbalance``        online offset/gain/quadrature
offsets            ``resolver.offset_sin_v``/``_cos_v``    online
quadrature         ``resolver.phase_shift_rad``            online
harmonic2          ``resolver.harmonic_*`` (order 2)       the table ``hil calibrate`` learns
                                                           from ANOTHER run (seed, speed)
sample_instant     ``resolver.sample_instant_deg``         excitation-phase compensation
noise              ``resolver.noise_std_v``                online (what it costs under noise)
=================  ======================================  =====================================

The metrics are Table 2's (:func:`hil.core.metrics.compute`) over the scenario's window, with the
RMS ``sqrt(avg^2 + std^2)`` of its mean and population standard deviation. Truth is the scenario
the study names (simulated), never assumed of a recording. The issue's three cases are rows of
their own (:func:`must_show`), and :func:`max_speed` measures the highest constant speed each loop
holds. A correction or a resolver key this hil does not have makes its rows "not available" with
the reason, never a number.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from hil import offline, scenario
from hil.analysis import calibrate as calibrate_mod
from hil.core import metrics as metrics_mod
from hil.core.harmonics import component_amplitude_rad
from hil.errors import UsageError
from hil.recording import model

BASE = "errors-base"
DEMODULATORS = ("type2", "type3", "atan")
ONLINE = ("correction.online=true",)


@dataclass(frozen=True)
class Source:
    name: str
    label: str
    unit: str
    values: tuple
    correction: str  # "online" | "table" | "compensation"

    def overrides(self, v: float) -> list[str]:
        if self.name == "imbalance":
            return [f"resolver.amplitude_imbalance={v!r}"]
        if self.name == "offsets":
            return [f"resolver.offset_sin_v={v!r}", f"resolver.offset_cos_v={v!r}"]
        if self.name == "quadrature":
            return [f"resolver.phase_shift_rad={math.radians(v)!r}"]
        if self.name == "harmonic2":
            return harmonic_overrides(v)
        if self.name == "sample_instant":
            return [f"resolver.sample_instant_deg={v!r}"]
        if self.name == "noise":
            return [f"resolver.noise_std_v={v!r}"]
        raise UsageError(f"study source: expected one of {', '.join(s.name for s in SOURCES)}, but got {self.name!r}")


SOURCES = (
    Source("imbalance", "amplitude imbalance", "fraction", (0.0, 0.01, 0.02, 0.05), "online"),
    Source("offsets", "DC offsets (both windings)", "V", (0.0, 0.01, 0.02, 0.05), "online"),
    Source("quadrature", "quadrature error", "deg", (0.0, 0.5, 1.0, 2.0), "online"),
    Source("harmonic2", "2nd spatial harmonic", "deg", (0.0, 0.25, 0.5, 1.0), "table"),
    Source("sample_instant", "sample instant off the peak", "deg of carrier", (0.0, 10.0, 20.0, 30.0), "compensation"),
    Source("noise", "white noise", "V", (0.0, 1e-3, 3e-3, 1e-2), "online"),
)


def harmonic_overrides(amplitude_deg: float, order: int = 2, phase_deg: float = 30.0) -> list[str]:
    return [f"resolver.harmonic_orders=[{order}]", f"resolver.harmonic_amplitudes_deg=[{amplitude_deg!r}]",
            f"resolver.harmonic_phases_deg=[{phase_deg!r}]"]


@functools.lru_cache(maxsize=256)
def _load(base: str, overrides: tuple):
    """The scenario, or the one line saying why not (loading checks every demodulator can be
    built, which discretises its loop: the study asks for each case twice)."""
    try:
        return scenario.load(base, list(overrides))
    except UsageError as e:
        return str(e)
    except ImportError as e:  # a part of hil being rebuilt
        return f"{type(e).__name__}: {e}"


def load(overrides, base: str = BASE) -> scenario.Scenario:
    got = _load(base, tuple(overrides))
    if isinstance(got, str):
        raise UsageError(got)
    return got


def unavailable(overrides, base: str = BASE) -> str | None:
    """Why a scenario with ``overrides`` cannot be run in this hil (None: it can)."""
    got = _load(base, tuple(overrides))
    return got if isinstance(got, str) else None


def summarise(m: metrics_mod.Metrics) -> dict:
    return {"pos_mean_rad": m.pos_avg, "pos_peak_rad": m.pos_peak, "pos_rms_rad": math.hypot(m.pos_avg, m.pos_std),
            "vel_peak_rad_s": m.vel_peak, "vel_rms_rad_s": math.hypot(m.vel_avg, m.vel_std)}


def run(overrides, base: str = BASE, ramp_to_rad_s: float | None = None) -> offline.OfflineResult:
    """The base case with ``overrides``; ``ramp_to_rad_s``: the speed ramped from standstill over
    1 s (a loop cannot lock onto a fast rotor from rest in one step) and held, metrics from 1.5 s."""
    scn = load(overrides, base)
    if ramp_to_rad_s is not None:
        scn = dataclasses.replace(scn, trajectory=RampHold(ramp_to_rad_s, 1.0), duration_s=3.0,
                                  window=dataclasses.replace(scn.window, start_s=1.5))
    return offline.run(scn)


def position_error(result: offline.OfflineResult, name: str) -> np.ndarray:
    return metrics_mod.errors(result.samples.theta_rad, result.samples.omega_rad_s, result.estimates[name].theta_rad,
                              result.estimates[name].omega_rad_s)[0]


def _window_slice(result: offline.OfflineResult) -> slice:
    scn = result.scenario
    k0, k1 = scn.window.indices(scn.n_samples, scn.sample_rate_hz)
    return slice(k0, k1)


def order_amplitude_rad(result: offline.OfflineResult, name: str, order: int = 2) -> float:
    """Amplitude of the mechanical ``order``'s sinusoid in the position error over the window."""
    w = _window_slice(result)
    p = result.scenario.resolver.pole_pairs if hasattr(result.scenario.resolver, "pole_pairs") else 1
    return component_amplitude_rad(result.samples.theta_rad[w], position_error(result, name)[w], order, p)


def learn_table(overrides, seed: int, omega_rad_s: float, orders=calibrate_mod.DEFAULT_ORDERS) -> calibrate_mod.Calibration:
    """``hil calibrate``'s table from a separate constant-speed run (its own seed and speed), fitted
    without truth from the run's envelope, as from a recording."""
    scn = load(list(overrides) + [f"resolver.seed={seed}", f"trajectory.omega_rad_s={omega_rad_s!r}"])
    run_ = model.from_offline(offline.run(scn))
    return calibrate_mod.calibrate(run_, orders, "none", getattr(scn.resolver, "pole_pairs", 1))


def correction_overrides(src: Source, v: float) -> tuple[list[str], dict]:
    """The overrides that switch on ``src``'s correction at value ``v``, and notes about it."""
    if src.correction == "online":
        return list(ONLINE), {}
    if src.correction == "compensation":
        return [f"correction.sample_instant_deg={v!r}", "correction.sample_delay_compensation=true"], {}
    cal = learn_table(src.overrides(v), seed=101, omega_rad_s=3 * math.pi)
    return calibrate_mod.overrides(cal.table), {"table": cal.table.to_degrees(), "learnt_from": "seed 101 at 3 pi rad/s, no truth"}


def sweep(sources=SOURCES, progress=None) -> list[dict]:
    """Every source's values, without and with its correction: one row per (source, value)."""
    rows = []
    total = sum(len(s.values) for s in sources)
    done = 0
    for src in sources:
        for v in src.values:
            ov = src.overrides(v)
            row = {"source": src.name, "label": src.label, "unit": src.unit, "value": v, "correction": src.correction}
            done += 1
            if progress is not None:
                progress(done, total)
            why = unavailable(ov)
            if why is not None:
                row.update(available=False, reason=why)
                rows.append(row)
                continue
            res_off = run(ov)
            row["off"] = {n: summarise(m) for n, m in res_off.metrics.items()}
            if src.name == "harmonic2":
                row["off_order2_rad"] = {n: order_amplitude_rad(res_off, n) for n in res_off.estimates}
            try:
                cov, notes = correction_overrides(src, v)
                why = unavailable(ov + cov)
            except UsageError as e:
                cov, notes, why = [], {}, str(e)
            if why is not None:
                row.update(available=True, corrected=False, reason=f"correction not available: {why}")
            else:
                res_on = run(ov + cov)
                row.update(available=True, corrected=True, correction_overrides=cov, **notes)
                row["on"] = {n: summarise(m) for n, m in res_on.metrics.items()}
                if src.name == "harmonic2":
                    row["on_order2_rad"] = {n: order_amplitude_rad(res_on, n) for n in res_on.estimates}
            rows.append(row)
    return rows


# --- the three cases ----------------------------------------------------------------------

#: the issue's first case as a shipped scenario: errors-base with 2 % imbalance, 20 mV offsets and
#: 1 degree quadrature, the online correction on
ENVELOPE_CASE = "errors-envelope"
OFF = ("correction.online=false",)


def case_online() -> dict:
    """2 % imbalance, 20 mV offsets, 1 degree quadrature at 2 pi rad/s (``errors-envelope``): the
    online correction's reduction of the position error peak (metric window, after convergence; at
    least 10x asked) and its convergence time: when |position error| last leaves a tenth of the
    uncorrected peak."""
    out = {"case": "imbalance 2 %, offsets 20 mV, quadrature 1 deg at 2 pi rad/s; online correction", "base": ENVELOPE_CASE,
           "overrides": list(OFF), "correction_overrides": [], "criterion": "peak reduced >= 10x"}
    why = unavailable(OFF, ENVELOPE_CASE) or unavailable((), ENVELOPE_CASE)
    if why is not None:
        return {**out, "available": False, "reason": why}
    off, on = run(OFF, ENVELOPE_CASE), run((), ENVELOPE_CASE)
    fs = off.scenario.sample_rate_hz
    out["available"] = True
    out["window_start_s"] = off.scenario.window.start_s
    out["demodulators"] = {}
    for n in off.estimates:
        p_off, p_on = off.metrics[n].pos_peak, on.metrics[n].pos_peak
        band = p_off / 10.0
        out["demodulators"][n] = {
            "off": summarise(off.metrics[n]), "on": summarise(on.metrics[n]), "peak_ratio": p_off / p_on if p_on > 0 else math.inf,
            "convergence_s": metrics_mod.settling_time_s(position_error(on, n), band, fs), "convergence_band_rad": band,
        }
    out["passed"] = all(d["peak_ratio"] >= 10 for d in out["demodulators"].values())
    return out


def case_harmonic(amplitude_deg: float = 0.5) -> dict:
    """A 0.5 degree second spatial harmonic: the table learnt (no truth) from one run (seed 1,
    2 pi rad/s) applied to a second (seed 2, 4 pi rad/s, another start angle); the order-2
    amplitude of the position error without and with it (at least 90 % removed asked)."""
    h = harmonic_overrides(amplitude_deg)
    out = {"case": f"{amplitude_deg:g} deg 2nd spatial harmonic; table calibrated on another run", "overrides": h,
           "criterion": "order-2 error amplitude reduced >= 90 %"}
    why = unavailable(h)
    if why is not None:
        return {**out, "available": False, "reason": why}
    cal = learn_table(h, seed=1, omega_rad_s=2 * math.pi)
    second = h + ["resolver.seed=2", f"trajectory.omega_rad_s={4 * math.pi!r}", "trajectory.theta0_rad=0.7"]
    cov = calibrate_mod.overrides(cal.table)
    out.update(table=cal.table.to_degrees(), calibration={k: v for k, v in cal.as_dict().items() if k not in ("table", "overrides")},
               correction_overrides=cov, second_run=second[3:])
    why = unavailable(second + cov)
    off = run(second)
    out["available"] = True
    out["demodulators"] = {}
    for n in off.estimates:
        out["demodulators"][n] = {"off_order2_rad": order_amplitude_rad(off, n), "off": summarise(off.metrics[n])}
    if why is not None:
        out.update(corrected=False, reason=f"correction not available: {why}", passed=None)
        return out
    on = run(second + cov)
    for n, d in out["demodulators"].items():
        d["on_order2_rad"] = order_amplitude_rad(on, n)
        d["on"] = summarise(on.metrics[n])
        d["removed"] = 1.0 - d["on_order2_rad"] / d["off_order2_rad"]
    out["corrected"] = True
    out["passed"] = all(d["removed"] >= 0.9 for d in out["demodulators"].values())
    return out


def case_sample_instant(delta_deg: float = 20.0, omega_rad_s: float | None = None) -> dict:
    """The ADC sampling 20 degrees of carrier after the excitation peak: errors without and with the
    excitation-phase compensation (the envelopes' gain and the position's lead: ``on``; the gain
    alone: ``gain_only``), and sampled at the peak for reference. At the base case's
    2 pi rad/s, or ramped up to ``omega_rad_s`` (the rotor's angle at the late instant leads the
    truth at the peak by omega delta / (2 pi f_s), which grows with speed: see pos_mean_rad)."""
    ov = [f"resolver.sample_instant_deg={delta_deg!r}"]
    gain = [f"correction.sample_instant_deg={delta_deg!r}"]  # each envelope's cos(delta - phi) divided out
    cov = gain + ["correction.sample_delay_compensation=true"]  # and the late instant's lead taken out of the position
    speed = "2 pi rad/s" if omega_rad_s is None else f"{omega_rad_s:.6g} rad/s ({omega_rad_s / (2 * math.pi):.5g} rev/s, ramped)"
    out = {"case": f"sample instant {delta_deg:g} deg of carrier off the peak at {speed}; excitation-phase compensation", "overrides": ov,
           "correction_overrides": cov, "omega_rad_s": omega_rad_s}
    why = unavailable(ov)
    if why is not None:
        return {**out, "available": False, "reason": why}
    off = run(ov, ramp_to_rad_s=omega_rad_s)
    ref = run([], ramp_to_rad_s=omega_rad_s)
    fs = off.scenario.sample_rate_hz
    w = 2 * math.pi if omega_rad_s is None else omega_rad_s
    out["available"] = True
    out["lead_rad"] = w * delta_deg / 360.0 / fs  # what the late instant alone makes of the angle
    out["demodulators"] = {n: {"off": summarise(off.metrics[n]), "at_peak": summarise(ref.metrics[n])} for n in off.estimates}
    why = unavailable(ov + cov)
    if why is not None:
        out.update(corrected=False, reason=f"correction not available: {why}")
        return out
    on = run(ov + cov, ramp_to_rad_s=omega_rad_s)
    gain_only = run(ov + gain, ramp_to_rad_s=omega_rad_s)
    for n, d in out["demodulators"].items():
        d["on"] = summarise(on.metrics[n])
        d["gain_only"] = summarise(gain_only.metrics[n])
    out["corrected"] = True
    return out


#: 2500 rev/s of the electrical angle, the issue's top speed
TOP_SPEED_RAD_S = 2500 * 2 * math.pi


def must_show() -> list[dict]:
    return [case_online(), case_harmonic(), case_sample_instant(), case_sample_instant(omega_rad_s=TOP_SPEED_RAD_S)]


# --- the highest constant speed each loop holds -----------------------------------------------------

#: the speed is ramped from 0 at ALPHA_MAX_RAD_S2 (over RAMP_S at least), the loop then has
#: SETTLE_S to settle and is scored over HOLD_S. ALPHA_MAX_RAD_S2 leaves the paper's type II loop
#: an acceleration error alpha / (A Ka) of 0.17 rad, well inside its lock range
RAMP_S, SETTLE_S, HOLD_S = 1.0, 0.3, 0.5
ALPHA_MAX_RAD_S2 = 20_000.0
#: "holds": every sample's |position error| under this bound over the hold window (a cycle slip
#: passes through pi), and the mean speed estimate within VEL_REL of the truth plus the output's
#: velocity LSB where it is quantised (an estimate that aliases by 2 pi f_s would keep the wrapped
#: position right; an output saturated at a tracking rate shows here too)
POS_BOUND_RAD = 0.05
VEL_REL = 0.002
#: the scan's top, in units of pi f_s (the arctangent method's Nyquist limit is pi f_s)
SCAN_TOP_PI_FS = 4.0


@dataclass(frozen=True)
class RampHold:
    """Speed ramped from 0 to ``omega_rad_s`` over ``ramp_s`` at constant acceleration, then held."""

    omega_rad_s: float
    ramp_s: float = RAMP_S
    kind: str = "ramp_hold"

    def evaluate(self, t_s):
        t = np.asarray(t_s, dtype=float)
        a = self.omega_rad_s / self.ramp_s
        tr = np.minimum(t, self.ramp_s)
        theta = 0.5 * a * tr * tr + self.omega_rad_s * np.maximum(t - self.ramp_s, 0.0)
        omega = a * tr
        return theta, omega


def ramp_s(omega_rad_s: float) -> float:
    return max(RAMP_S, abs(omega_rad_s) / ALPHA_MAX_RAD_S2)


def holds(scn: scenario.Scenario, name: str, omega_rad_s: float, sample_rate_hz: float, config=None) -> dict:
    """One run of demodulator ``name`` (``config`` in place of the scenario's when given) at
    ``omega_rad_s`` (electrical) after the ramp: whether it holds."""
    ramp = ramp_s(omega_rad_s)
    resolver = dataclasses.replace(scn.resolver, pole_pairs=1) if hasattr(scn.resolver, "pole_pairs") else scn.resolver
    s = dataclasses.replace(scn, trajectory=RampHold(omega_rad_s, ramp), sample_rate_hz=sample_rate_hz, duration_s=ramp + SETTLE_S + HOLD_S,
                            demodulators={name: config if config is not None else scn.demodulators[name]}, resolver=resolver,
                            window=metrics_mod.Window(start_s=ramp + SETTLE_S, settle_pos_rad=POS_BOUND_RAD))
    res = offline.run(s)
    w = _window_slice(res)
    pe, ve = metrics_mod.errors(res.samples.theta_rad[w], res.samples.omega_rad_s[w], res.estimates[name].theta_rad[w],
                                res.estimates[name].omega_rad_s[w])
    peak = float(np.max(np.abs(pe)))
    vel_err = abs(float(np.mean(ve)))
    preset = getattr(s.demodulators[name], "preset", None)
    lsb = preset.velocity_lsb_rad_s if preset is not None else 0.0
    held = bool(peak < POS_BOUND_RAD and vel_err <= VEL_REL * omega_rad_s + lsb)
    return {"omega_rad_s": omega_rad_s, "held": held, "pos_peak_rad": peak, "vel_mean_error_rad_s": vel_err}


def max_speed(scn: scenario.Scenario, name: str, sample_rate_hz: float, config=None, hi_rad_s: float | None = None,
              coarse: int = 12, bisections: int = 10) -> dict:
    """The highest constant speed ``name`` holds at ``sample_rate_hz``: a coarse geometric scan
    from 100 rad/s up to ``hi_rad_s`` (default SCAN_TOP_PI_FS pi f_s), then bisection between the
    last speed held and the first that was not (the answer is below the lowest failure seen:
    speeds above one are not tried). Resolution: the coarse step over 2^bisections."""
    hi = SCAN_TOP_PI_FS * math.pi * sample_rate_hz if hi_rad_s is None else float(hi_rad_s)
    grid = np.geomspace(100.0, hi, coarse)
    tried = []
    lo_ok, hi_bad = None, None
    base = {"demodulator": name, "sample_rate_hz": sample_rate_hz, "scan_top_rad_s": hi}
    for w in grid:
        r = holds(scn, name, float(w), sample_rate_hz, config)
        tried.append(r)
        if r["held"]:
            lo_ok = float(w)
        else:
            hi_bad = float(w)
            break
    if lo_ok is None:
        t = tried[0]
        return {**base, "max_rad_s": None, "below_rad_s": hi_bad, "runs": len(tried),
                "note": f"not held even at {grid[0]:g} rad/s (position error peak {t['pos_peak_rad']:.3g} rad, mean velocity error "
                        f"{t['vel_mean_error_rad_s']:.3g} rad/s)"}
    if hi_bad is None:
        return {**base, "max_rad_s": lo_ok, "below_rad_s": None, "runs": len(tried), "note": f"held up to the scan's top, {hi:.6g} rad/s"}
    for _ in range(bisections):
        mid = 0.5 * (lo_ok + hi_bad)
        r = holds(scn, name, mid, sample_rate_hz, config)
        tried.append(r)
        if r["held"]:
            lo_ok = mid
        else:
            hi_bad = mid
    last_bad = next(t for t in reversed(tried) if not t["held"])
    why = "position error" if last_bad["pos_peak_rad"] >= POS_BOUND_RAD else "velocity estimate"
    return {**base, "max_rad_s": lo_ok, "below_rad_s": hi_bad, "runs": len(tried), "note": f"fails on the {why} above"}


def presets() -> dict:
    """{label: (base demodulator name, config)} of the AD2S1210 resolution presets, where this hil has them."""
    scn = scenario.load(BASE)
    t2 = scn.demodulators["type2"]
    if not hasattr(t2, "resolution_bits"):
        return {}
    from hil.core import ad2s1210

    return {f"ad2s1210-{b}bit": ("type2", dataclasses.replace(t2, resolution_bits=b)) for b in sorted(ad2s1210.PRESETS)}


def datasheet_rate_rad_s(label: str) -> float | None:
    if not label.startswith("ad2s1210-"):
        return None
    from hil.core import ad2s1210

    return ad2s1210.PRESETS[int(label.split("-")[1].removesuffix("bit"))].tracking_rate_rad_s


def max_speeds(rates_hz=(10_000.0, 20_000.0), base: str = BASE, with_presets: bool = True, progress=None) -> list[dict]:
    """:func:`max_speed` of the base scenario's three demodulators and the AD2S1210 presets at each rate."""
    scn = scenario.load(base)
    jobs = [(n, n, None) for n in scn.demodulators]
    if with_presets:
        jobs += [(label, n, cfg) for label, (n, cfg) in presets().items()]
    out = []
    total = len(jobs) * len(rates_hz)
    for fs in rates_hz:
        for label, n, cfg in jobs:
            t0 = time.perf_counter()
            try:
                r = max_speed(scn, n, fs, cfg)
            except UsageError as e:  # a preset whose loop this rate cannot run
                r = {"demodulator": n, "sample_rate_hz": fs, "max_rad_s": None, "below_rad_s": None, "runs": 0, "note": f"not available: {e}"}
            r["label"] = label
            r["datasheet_rad_s"] = datasheet_rate_rad_s(label)
            r["seconds"] = time.perf_counter() - t0
            out.append(r)
            if progress is not None:
                progress(len(out), total)
    return out


# --- the whole study ---------------------------------------------------------------------------------

def select_sources(text: str) -> tuple:
    """``imbalance,noise`` -> those sources; one line naming the unknown name otherwise."""
    by_name = {s.name: s for s in SOURCES}
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    bad = [n for n in names if n not in by_name]
    if bad or not names:
        raise UsageError(f"--sources: expected names from {','.join(by_name)}, but got {text!r}")
    return tuple(by_name[n] for n in dict.fromkeys(names))


def study(with_max_speed: bool = True, progress=None, sources=SOURCES) -> dict:
    t0 = time.perf_counter()
    out = {"base": BASE, "demodulators": list(DEMODULATORS), "rows": sweep(sources, progress=progress), "must_show": must_show()}
    if with_max_speed:
        out["max_speed"] = max_speeds()
        out["max_speed_rule"] = {"ramp_s": RAMP_S, "alpha_max_rad_s2": ALPHA_MAX_RAD_S2, "settle_s": SETTLE_S, "hold_s": HOLD_S,
                                 "pos_bound_rad": POS_BOUND_RAD, "vel_rel": VEL_REL, "scan_top_pi_fs": SCAN_TOP_PI_FS}
    out["seconds"] = time.perf_counter() - t0
    return out


def _fmt(x, digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float) and (math.isnan(x) or math.isinf(x)):
        return str(x)
    return f"{x:.{digits}g}"


def markdown(s: dict) -> str:
    lines = ["# Resolver-error study", "", f"Base case `{s['base']}`; truth: the scenario (simulated). "
             "Position errors in rad, velocity errors in rad/s; off / on = without / with the correction named.", ""]
    lines += ["## The issue's cases", ""]
    for c in s["must_show"]:
        lines.append(f"### {c['case']}")
        lines.append("")
        if not c.get("available"):
            lines += [f"not available: {c.get('reason')}", ""]
            continue
        if c.get("corrected") is False:
            lines += [f"{c.get('reason')}", ""]
        head = "| demodulator | pos peak off | pos peak on | pos RMS off | pos RMS on | vel RMS off | vel RMS on | extra |"
        lines += [head, "|---|---|---|---|---|---|---|---|"]
        for n, d in c["demodulators"].items():
            on = d.get("on", {})
            extra = ""
            if "peak_ratio" in d:
                extra = f"peak / {d['peak_ratio']:.3g}, converged at {_fmt(d['convergence_s'])} s"
            if "off_order2_rad" in d:
                extra = f"order 2: {_fmt(d['off_order2_rad'])} -> {_fmt(d.get('on_order2_rad'))} rad"
                if "removed" in d:
                    extra += f" ({d['removed']:.1%} removed)"
            if "at_peak" in d:
                extra = (f"pos mean off {_fmt(d['off']['pos_mean_rad'])}, on {_fmt(on.get('pos_mean_rad'))}; sampled at the peak: pos peak "
                         f"{_fmt(d['at_peak']['pos_peak_rad'])}, pos mean {_fmt(d['at_peak']['pos_mean_rad'])}, "
                         f"vel RMS {_fmt(d['at_peak']['vel_rms_rad_s'])}")
            lines.append(f"| {n} | {_fmt(d['off']['pos_peak_rad'])} | {_fmt(on.get('pos_peak_rad'))} | {_fmt(d['off']['pos_rms_rad'])} | "
                         f"{_fmt(on.get('pos_rms_rad'))} | {_fmt(d['off']['vel_rms_rad_s'])} | {_fmt(on.get('vel_rms_rad_s'))} | {extra} |")
        if c.get("passed") is not None and "criterion" in c:
            lines.append("")
            lines.append(f"{c['criterion']}: {'passed' if c['passed'] else 'FAILED'}")
        lines.append("")
    lines += ["## Each error source swept", ""]
    lines += ["| source | value | demodulator | pos peak off | pos peak on | pos RMS off | pos RMS on | vel peak off | vel peak on | "
              "vel RMS off | vel RMS on |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in s["rows"]:
        head = f"| {r['label']} | {r['value']:g} {r['unit']} "
        if not r.get("available"):
            lines.append(head + f"| all | not available: {r['reason']} | | | | | | | |")
            continue
        for n, off in r["off"].items():
            on = r.get("on", {}).get(n, {})
            lines.append(head + f"| {n} | {_fmt(off['pos_peak_rad'])} | {_fmt(on.get('pos_peak_rad'))} | {_fmt(off['pos_rms_rad'])} | "
                         f"{_fmt(on.get('pos_rms_rad'))} | {_fmt(off['vel_peak_rad_s'])} | {_fmt(on.get('vel_peak_rad_s'))} | "
                         f"{_fmt(off['vel_rms_rad_s'])} | {_fmt(on.get('vel_rms_rad_s'))} |")
        if not r.get("corrected", True) or "reason" in r:
            lines.append(head + f"| | {r['reason']} | | | | | | | |")
    if "max_speed" in s:
        rule = s["max_speed_rule"]
        lines += ["", "## Highest constant speed held", "",
                  f"Ramp from 0 at {rule['alpha_max_rad_s2']:g} rad/s^2 (over {rule['ramp_s']:g} s at least), then constant; held when, "
                  f"{rule['settle_s']:g} s after the ramp and for "
                  f"{rule['hold_s']:g} s, every |position error| < {rule['pos_bound_rad']:g} rad and the mean velocity error is "
                  f"within {rule['vel_rel']:.1%} of the speed (plus the output's velocity LSB for a preset); the scan goes up to "
                  f"{rule['scan_top_pi_fs']:g} pi f_s.", "",
                  "| demodulator | sample rate (Hz) | held (rad/s) | not held (rad/s) | held (rev/s) | datasheet tracking rate (rev/s) | "
                  "runs | note |", "|---|---|---|---|---|---|---|---|"]
        for m in s["max_speed"]:
            rev = m["max_rad_s"] / (2 * math.pi) if m["max_rad_s"] else None
            ds = m["datasheet_rad_s"] / (2 * math.pi) if m.get("datasheet_rad_s") else None
            lines.append(f"| {m.get('label', m['demodulator'])} | {m['sample_rate_hz']:g} | {_fmt(m['max_rad_s'], 5)} | "
                         f"{_fmt(m['below_rad_s'], 5)} | {_fmt(rev, 5)} | {_fmt(ds, 5)} | {m['runs']} | {m.get('note', '')} |")
    lines.append("")
    return "\n".join(lines)


CONVERGENCE_BLOCK_S = 0.01


def figures(s: dict, out_dir) -> dict:
    """One figure of the sweeps (position peak and velocity RMS against each source's value, each
    demodulator without (solid) and with (dashed) correction) and one of the online correction's
    convergence. Returns {name: path}."""
    from pathlib import Path

    from hil.analysis.figures import LABELS, _save, plt

    out_dir = Path(out_dir)
    files = {}
    srcs = [src for src in SOURCES if any(r["source"] == src.name and r.get("available") for r in s["rows"])]
    if srcs:
        fig, axes = plt.subplots(len(srcs), 2, figsize=(11, 2.6 * len(srcs)), squeeze=False)
        for (ax_p, ax_v), src in zip(axes, srcs):
            rows = [r for r in s["rows"] if r["source"] == src.name and r.get("available")]
            if src.name == "noise":  # without noise the errors are round-off (1e-15): off a log scale
                rows = [r for r in rows if r["value"] > 0] or rows
            x = [r["value"] for r in rows]
            for i, n in enumerate(DEMODULATORS):
                color = f"C{i}"
                for key, style in (("off", "-"), ("on", "--")):
                    if all(key in r and n in r[key] for r in rows):
                        ax_p.plot(x, [r[key][n]["pos_peak_rad"] for r in rows], style, color=color, marker="o",
                                  label=f"{LABELS.get(n, n)} ({key})")
                        ax_v.plot(x, [r[key][n]["vel_rms_rad_s"] for r in rows], style, color=color, marker="o")
            ax_p.set_ylabel("pos. error peak (rad)")
            ax_v.set_ylabel("vel. error RMS (rad/s)")
            for ax in (ax_p, ax_v):
                ax.set_xlabel(f"{src.label} ({src.unit})")
                ax.set_yscale("log")
                ax.grid(True, which="both", alpha=0.3)
            ax_p.set_title(f"{src.label}: correction {src.correction}")
        axes[0][0].legend(fontsize=7)
        files["sweeps"] = str(_save(fig, out_dir / "sweeps.png"))
    case = next((c for c in s["must_show"] if c.get("available") and "peak_ratio" in next(iter(c["demodulators"].values()), {})), None)
    if case is not None:
        base = case.get("base", BASE)
        off, on = run(case["overrides"], base), run(case["correction_overrides"], base)
        fig, ax = plt.subplots(1, 1, figsize=(9, 4))
        block = max(1, int(round(CONVERGENCE_BLOCK_S * off.scenario.sample_rate_hz)))
        n_blocks = off.samples.t_s.size // block
        t = off.samples.t_s[:n_blocks * block:block] + CONVERGENCE_BLOCK_S / 2
        for i, n in enumerate(DEMODULATORS):
            if n in off.estimates:
                for res, style, what in ((off, ":", "off"), (on, "-", "online correction")):
                    peak = np.abs(position_error(res, n)[:n_blocks * block]).reshape(n_blocks, block).max(axis=1)
                    ax.plot(t, peak, style, color=f"C{i}", lw=1.0, label=f"{LABELS.get(n, n)} {what}")
        ax.axvline(off.scenario.window.start_s, color="k", lw=0.6, alpha=0.5)
        ax.set_yscale("log")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"|position error|, max per {CONVERGENCE_BLOCK_S * 1e3:g} ms (rad)")
        ax.set_title("2 % imbalance, 20 mV offsets, 1 deg quadrature at 2 pi rad/s")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        files["convergence"] = str(_save(fig, out_dir / "convergence.png"))
    return files
