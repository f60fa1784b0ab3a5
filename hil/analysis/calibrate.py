"""Learning the resolver's spatial-harmonic table from a recording (``hil calibrate``).

The angle is the arctangent method's raw angle, ``atan2(y_s, y_c)`` of the recorded envelope (no
loop, so no loop dynamics in the fit), unwrapped. Without truth (the default) the run must be at
constant speed: the table is what is left of that angle, at the mechanical orders asked for, once
a straight line is taken out (:func:`hil.core.harmonics.fit_constant_speed`). With
``truth="frames"`` the error against the recorded TRUTH frames is fitted instead
(:func:`hil.core.harmonics.fit_against_truth`), at any speed profile. A result against truth is
only computed when the caller names it.

**Constant speed, checked.** After the fit, the angle it leaves is cut into ``SEGMENTS`` equal
pieces and a line fitted to each: the slope of each is that piece's speed minus the mean speed.
The run is at constant speed when every piece's speed is within ``speed_tolerance`` (1 %) of the
mean speed; otherwise the calibration is refused with one line naming the speeds found (a ramp
left in the window would leak into the low orders). ``start_s``/``end_s`` choose the window.

Gaps (lost frames) are crossed with the mean speed: the angle advance over a gap is the speed's
advance plus the wrapped remainder, so a gap of any length unwraps right at constant speed.

Envelope errors that are not spatial harmonics look like them to this fit: amplitude imbalance
and quadrature error are electrical order 2, offsets electrical order 1 (mechanical orders ``p``
and ``2p``). So the envelope is fitted as the harmonic stage of the correction will see it: after
the scenario's other stages (``[correction]``'s excitation-phase compensation and online
offset/gain/quadrature estimation, :class:`hil.core.correction.Corrector`), when the recording's
scenario (with ``--set`` overrides) switches them on. The online stage passes samples unchanged
until its first whole-turn fit: the window then starts ``PRECORRECTION_SETTLE_TAUS`` time constants
after that fit. Calibrating a resolver with envelope errors but no online stage learns them as
harmonics (which is right when the table alone will correct them, and double-counts them when the
online stage is switched on later).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from hil.core.harmonics import HarmonicTable, fit_against_truth, fit_constant_speed
from hil.errors import UsageError, expect

SEGMENTS = 8
SPEED_TOLERANCE = 0.01
DEFAULT_ORDERS = (1, 2, 3, 4)
#: after the online stage's first fit, its filter has settled to exp(-5) = 0.7 % of the first fit's error
PRECORRECTION_SETTLE_TAUS = 5.0
PRECORRECTION_BLOCK = 256


@dataclass(frozen=True)
class Calibration:
    table: HarmonicTable
    method: str  # "constant speed, no truth" or "against TRUTH frames"
    samples: int
    start_s: float
    end_s: float
    speed_rad_s: float  # mean electrical speed over the window
    segment_speeds_rad_s: tuple  # each eighth's speed (constant-speed method only)
    residual_rms_rad: float  # what the fit leaves of the angle
    warnings: list = field(default_factory=list)
    precorrection: str = "none"  # the correction stages applied ahead of the fit

    def as_dict(self) -> dict:
        return {
            "method": self.method, "samples": self.samples, "start_s": self.start_s, "end_s": self.end_s,
            "speed_rad_s": self.speed_rad_s, "segment_speeds_rad_s": list(self.segment_speeds_rad_s),
            "residual_rms_rad": self.residual_rms_rad, "precorrection": self.precorrection, "table": self.table.to_degrees(),
            "overrides": overrides(self.table), "warnings": list(self.warnings),
        }


def parse_orders(text: str) -> tuple[int, ...]:
    """``1,2,3,4`` -> (1, 2, 3, 4); one line naming the flag otherwise."""
    try:
        orders = tuple(int(x) for x in str(text).split(","))
    except ValueError:
        raise UsageError(f"--orders: expected comma-separated harmonic orders such as 1,2,3,4, but got {text!r}") from None
    expect(all(1 <= k <= 1000 for k in orders) and len(set(orders)) == len(orders), "--orders", text,
           "distinct harmonic orders from 1 to 1000")
    return orders


def _window(run, start_s: float, end_s: float | None) -> tuple[np.ndarray, int, int]:
    idx = np.asarray(run.sample_index, dtype=np.int64)
    expect(idx.size > 0, "recording", "no envelope samples", "a recording with envelope samples")
    t = (idx - idx[0]) / run.sample_rate_hz
    expect(start_s < float(t[-1]), "--start-s", start_s, f"a time inside the recording's {float(t[-1]):g} s")
    end = float(t[-1]) if end_s is None else end_s
    expect(end > start_s, "--end-s", end_s, f"a time after --start-s ({start_s:g} s)")
    a = int(np.searchsorted(t, start_s, "left"))
    b = int(np.searchsorted(t, end, "right"))
    expect(b - a >= 100, "--start-s/--end-s", f"{b - a} samples in {start_s:g}..{end:g} s", "a window of at least 100 samples")
    return idx, a, b


def unwrap_across_gaps(theta_wrapped_rad: np.ndarray, sample_index: np.ndarray) -> np.ndarray:
    """The angle unwrapped, gaps crossed at the mean speed of the consecutive samples."""
    th = np.asarray(theta_wrapped_rad, dtype=float)
    idx = np.asarray(sample_index, dtype=np.int64)
    d = np.diff(th)
    di = np.diff(idx)
    step = np.remainder(d + math.pi, 2 * math.pi) - math.pi
    one = di == 1
    if np.all(one):
        return th[0] + np.concatenate(([0.0], np.cumsum(step)))
    expect(bool(np.any(one)), "recording", "no two consecutive samples", "consecutive envelope samples to measure the speed")
    w = float(np.median(step[one]))  # rad per sample
    adv = w * di + np.remainder(d - w * di + math.pi, 2 * math.pi) - math.pi
    adv[one] = step[one]
    return th[0] + np.concatenate(([0.0], np.cumsum(adv)))


def segment_speeds(t_s: np.ndarray, residual_rad: np.ndarray, speed_rad_s: float, segments: int = SEGMENTS) -> np.ndarray:
    """Each of ``segments`` equal pieces' speed: the mean speed plus the slope of what the fit left."""
    out = []
    for part_t, part_r in zip(np.array_split(t_s, segments), np.array_split(residual_rad, segments)):
        if part_t.size < 2:
            continue
        slope = np.polyfit(part_t - part_t.mean(), part_r, 1)[0]
        out.append(speed_rad_s + slope)
    return np.asarray(out)


def precorrect(run, correction) -> tuple[np.ndarray, np.ndarray, float | None, str]:
    """The run's envelope through ``correction``'s stages other than the harmonic table, a block at
    a time; (y_s, y_c, time from which it is settled or None, what was applied)."""
    y_s = np.asarray(run.y_s, dtype=float)
    y_c = np.asarray(run.y_c, dtype=float)
    if correction is None:
        return y_s, y_c, 0.0, "none"
    import dataclasses

    from hil.core.correction import corrector

    c = dataclasses.replace(correction, harmonic_orders=(), harmonic_amplitudes_deg=(), harmonic_phases_deg=())
    cor = corrector(c, run.sample_rate_hz)
    if cor is None:
        return y_s, y_c, 0.0, "none"
    applied = ", ".join(x for x, on in (("excitation-phase compensation", c.carrier_shifted), ("online offset/gain/quadrature", c.online)) if on)
    out_s, out_c = np.empty_like(y_s), np.empty_like(y_c)
    settled_k = 0 if not c.online else None
    for i in range(0, y_s.size, PRECORRECTION_BLOCK):
        j = min(i + PRECORRECTION_BLOCK, y_s.size)
        out_s[i:j], out_c[i:j] = cor.process(y_s[i:j], y_c[i:j])
        if settled_k is None and cor.fits:
            settled_k = j
    if settled_k is None:
        return out_s, out_c, None, applied
    idx = np.asarray(run.sample_index, dtype=np.int64)
    t_fit = (idx[min(settled_k, idx.size - 1)] - idx[0]) / run.sample_rate_hz
    return out_s, out_c, t_fit + (PRECORRECTION_SETTLE_TAUS * c.online_time_constant_s if c.online else 0.0), applied


def calibrate(run, orders=DEFAULT_ORDERS, truth: str = "none", pole_pairs: int = 1, start_s: float = 0.0,
              end_s: float | None = None, speed_tolerance: float = SPEED_TOLERANCE, correction=None) -> Calibration:
    """The harmonic table of ``run`` (a :class:`hil.recording.model.Run`) over [start_s, end_s],
    its envelope first through ``correction``'s other stages (a :class:`hil.core.correction.Correction`:
    the recording's scenario's; None: as recorded)."""
    expect(truth in ("none", "frames"), "--truth", truth, "none or frames")
    expect(isinstance(speed_tolerance, float) and 0 < speed_tolerance < 1, "--speed-tolerance", speed_tolerance, "a fraction in (0, 1)")
    ys_all, yc_all, settled_s, applied = precorrect(run, correction)
    warnings = []
    if settled_s is None:
        raise UsageError("recording: expected the online correction to complete a fit of a whole electrical turn, but it never did "
                         "in this recording; calibrate a longer run or without it (--set correction.online=false)")
    if settled_s > start_s:
        warnings.append(f"the window starts at {settled_s:.3g} s, once the online correction has settled")
        start_s = settled_s
    idx, a, b = _window(run, start_s, end_s)
    k = idx[a:b]
    t = (k - idx[0]) / run.sample_rate_hz
    y_s = ys_all[a:b]
    y_c = yc_all[a:b]
    expect(bool(np.all(np.isfinite(y_s)) and np.all(np.isfinite(y_c))), "recording", "non-finite envelope samples", "finite samples")
    amp = np.hypot(y_s, y_c)
    expect(float(np.median(amp)) > 0, "recording", "an envelope of zero amplitude", "a resolver signal on both windings")
    low = amp < 0.5 * float(np.median(amp))
    if np.any(low):
        warnings.append(f"{int(low.sum())} samples with the envelope under half its median amplitude (a fault?) are left out")
    keep = ~low
    theta = unwrap_across_gaps(np.arctan2(y_s, y_c), k)
    if truth == "frames":
        expect(run.truth is not None, "--truth frames", run.truth_source, "a recording with TRUTH frames")
        tr = run.truth
        tk = np.asarray(tr.sample_index, dtype=np.int64)
        pos = np.searchsorted(tk, k)
        ok = (pos < tk.size) & (tk[np.minimum(pos, tk.size - 1)] == k) & keep
        expect(int(ok.sum()) >= 100, "--truth frames", f"{int(ok.sum())} samples with truth in the window", "at least 100")
        tru = np.asarray(tr.theta_rad[pos[ok]], dtype=float)
        table = fit_against_truth(tru, theta[ok], orders, pole_pairs)
        err = np.remainder(theta[ok] - tru + math.pi, 2 * math.pi) - math.pi
        resid = err - table.error_rad(theta[ok])
        resid -= resid.mean()
        w = float(np.polyfit(t[ok], np.unwrap(tru), 1)[0])
        return Calibration(table, "against TRUTH frames", int(ok.sum()), float(t[0]), float(t[-1]), w, (),
                           float(np.sqrt(np.mean(resid ** 2))), warnings, applied)
    table = fit_constant_speed(t[keep], theta[keep], orders, pole_pairs)
    line = theta[keep] - table.error_rad(theta[keep] - math.floor(theta[keep][0] / (2 * math.pi)) * 2 * math.pi)
    c1, c0 = np.polyfit(t[keep], line, 1)
    resid = line - (c0 + c1 * t[keep])
    speeds = segment_speeds(t[keep], resid, float(c1))
    worst = float(np.max(np.abs(speeds - c1))) if speeds.size else 0.0
    if not abs(c1) > 0 or worst > speed_tolerance * abs(c1):
        raise UsageError(f"recording: expected a run at constant speed (each eighth of the window within {speed_tolerance:.0%} of the mean "
                         f"speed {c1:.4g} rad/s), but got speeds from {speeds.min():.4g} to {speeds.max():.4g} rad/s; choose a "
                         f"constant-speed window with --start-s/--end-s or fit against truth with --truth frames")
    return Calibration(table, "constant speed, no truth", int(keep.sum()), float(t[0]), float(t[-1]), float(c1),
                       tuple(float(s) for s in speeds), float(np.sqrt(np.mean(resid ** 2))), warnings, applied)


def _toml_list(xs, sep: str = ", ") -> str:
    return "[" + sep.join(repr(x) if isinstance(x, int) else f"{x:.9g}" for x in xs) + "]"


def overrides(table: HarmonicTable) -> list[str]:
    """The ``--set`` overrides that apply the table in a scenario's ``[correction]``."""
    d = table.to_degrees()
    # no spaces: each override is one shell word
    return [f"correction.{key}={_toml_list(d[key], ',') if isinstance(d[key], list) else d[key]}"
            for key in ("harmonic_orders", "harmonic_amplitudes_deg", "harmonic_phases_deg", "pole_pairs")]


def toml_fragment(cal: Calibration, source: str = "") -> str:
    d = cal.table.to_degrees()
    head = f"# hil calibrate {source}: {cal.method}, {cal.samples} samples, {cal.start_s:g}..{cal.end_s:g} s, " \
           f"{cal.speed_rad_s:.6g} rad/s; fit residual {cal.residual_rms_rad:.3g} rad RMS; ahead of the fit: {cal.precorrection}\n"
    body = "".join(f"{key} = {_toml_list(d[key]) if isinstance(d[key], list) else d[key]}\n"
                   for key in ("harmonic_orders", "harmonic_amplitudes_deg", "harmonic_phases_deg", "pole_pairs"))
    return head + "[correction]\n" + body


def write(cal: Calibration, path, source: str = "") -> None:
    """A TOML fragment (``.toml``) or JSON (anything else) of the calibration."""
    from pathlib import Path

    p = Path(path)
    if p.suffix.lower() == ".toml":
        p.write_text(toml_fragment(cal, source))
    else:
        p.write_text(json.dumps(cal.as_dict(), indent=2) + "\n")
