"""The live run against the offline path: is what the live demodulator gave what the offline
demodulators give on the same received samples?

The demodulator keeps the samples it received (indices, ADC codes) and its in-process float64
estimates. The offline path (:mod:`hil.offline`) runs the same demodulators over the same samples,
coasting the same gaps; live == offline is checked bit for bit on the in-process values, and the
ESTIMATE frames in the recording are checked against the offline estimates quantised as the DBC
says (raw integers equal). Each injected fault is listed beside what was detected and when.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from hil import offline
from hil.core import faults as core_faults
from hil.core import metrics as metrics_mod
from hil.core.demodulators import Estimates
from hil.core.resolver import Samples
from hil.errors import HilError
from hil.protocol import counters, wire
from hil.recording import mcap_io
from hil.scenario import faults


def received_samples(scn, dump: dict) -> tuple[Samples, dict]:
    """The samples the demodulator received, rebuilt from the scenario (truth and volts), checked
    against the ADC codes that came over the wire; and the live estimates."""
    idx = np.asarray(dump["sample_index"], dtype=np.int64)
    full = offline.simulate_with_faults(scn, 0, int(idx.max()) + 1 if idx.size else 0)  # with the [faults] signal faults
    sel = idx
    s = Samples(full.sample_index[sel], full.t_s[sel], full.theta_rad[sel], full.omega_rad_s[sel], full.y_s[sel], full.y_c[sel],
                full.code_s[sel], full.code_c[sel])
    codes_ok = bool(np.array_equal(s.code_s, dump["code_s"]) and np.array_equal(s.code_c, dump["code_c"]))
    if not codes_ok:  # what the demodulator saw is what counts: volts from the received codes
        adc = scn.resolver.adc
        s = dataclasses.replace(s, code_s=np.asarray(dump["code_s"]), code_c=np.asarray(dump["code_c"]),
                                y_s=adc.to_volts(dump["code_s"]), y_c=adc.to_volts(dump["code_c"]))
    live = {n: Estimates(np.asarray(dump[f"theta_rad.{n}"]), np.asarray(dump[f"omega_rad_s.{n}"])) for n in scn.demodulators}
    return s, {"codes_match_scenario": codes_ok, "estimates": live}


def wire_check(path: Path, slots: list, reference: dict, sample_index: np.ndarray) -> dict:
    """ESTIMATE frames in the recording vs the reference estimates quantised by the DBC."""
    pos_of = {int(i): k for k, i in enumerate(sample_index)}
    ids = {wire.frame_id(wire.estimate_name(k)): n for k, n in enumerate(slots)}
    ref_raw = {n: (wire.angle_raw(e.theta_rad), wire.velocity_raw(e.omega_rad_s)) for n, e in reference.items()}
    counts = {n: 0 for n in slots}
    mismatches = {n: 0 for n in slots}
    before = 0
    unmatched = 0
    last_full = {n: -2 for n in slots}
    for _t, f in mcap_io.iter_raw_frames(path):
        name = ids.get(f["id"])
        if name is None:
            continue
        _, v = wire.decode(f["id"], bytes.fromhex(f["data"]), scaling=False)
        full = counters.nearest(v["EstCounter"], last_full[name] + wire.SAMPLES_PER_ENVELOPE, 16)  # after this slot's last frame
        last_full[name] = full
        k = pos_of.get(full)
        if k is None and sample_index.size and full < sample_index[0]:
            before += 1  # sent by an earlier instance of a restarted demodulator: its samples were not kept
            continue
        if k is None or k + 1 >= sample_index.size:
            unmatched += 1
            continue
        counts[name] += 1
        p, w = ref_raw[name]
        if (v["EstPosition0"], v["EstVelocity0"], v["EstPosition1"], v["EstVelocity1"]) != (p[k], w[k], p[k + 1], w[k + 1]):
            mismatches[name] += 1
    return {"frames": counts, "mismatches": mismatches, "unmatched": unmatched, "before_first_sample": before,
            "identical": all(m == 0 for m in mismatches.values()) and unmatched == 0}


def compare(scn, dump: dict, recording: Path | None, slots: list, verify_wire: bool, demod_report: dict | None = None) -> dict:
    samples, live = received_samples(scn, dump)
    same = offline.demodulate_all(scn, samples)  # the offline path on exactly the received samples (coasting gaps)
    identical = {n: bool(np.array_equal(live["estimates"][n].theta_rad, same[n].theta_rad)
                         and np.array_equal(live["estimates"][n].omega_rad_s, same[n].omega_rad_s)) for n in scn.demodulators}
    full = offline.run_with_faults(scn)
    # a demodulator started late (a restart) may have received fewer samples than the window skips
    enough = samples.sample_index.size > int(round(scn.window.start_s * scn.sample_rate_hz))
    out = {
        "samples_received": int(samples.sample_index.size),
        "samples_scenario": scn.n_samples,
        "codes_match_scenario": live["codes_match_scenario"],
        "bit_identical": identical,
        "bit_identical_basis": "in-process float64 estimates of the live demodulator vs the offline demodulators on the received "
                               "samples, coasting the same gaps (hil.offline.demodulate_all)",
        "live_metrics": {n: m.as_dict() for n, m in offline.score(scn, samples, live["estimates"]).items()} if enough else {},
        "offline_metrics": full.metrics_dict(),
    }
    out["metrics_equal"] = same_values(out["live_metrics"], out["offline_metrics"])
    if not enough:
        out["live_metrics_note"] = (f"{samples.sample_index.size} samples received: fewer than the metric window's start "
                                    f"({scn.window.start_s:g} s) skips")
    if verify_wire and recording is not None and recording.exists():
        out["wire"] = wire_check(recording, slots, same, samples.sample_index)
    if faults.of(scn).events:
        out["faults"] = detections(scn, dump, demod_report)
    return out


def same_values(a, b) -> bool:
    """``a == b`` for nested dicts and lists of numbers, where NaN equals NaN: a metric that is
    undefined in both (a settling time that never came) is the same in both."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_values(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_values(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@dataclasses.dataclass(frozen=True)
class Received:
    """The envelope samples a demodulator received from a source with no model behind it: the ADC
    codes, in volts by the scenario's ADC (what :func:`hil.offline.demodulate_all` takes)."""

    sample_index: np.ndarray
    y_s: np.ndarray
    y_c: np.ndarray


def compare_external(scn, dump: dict, recording: Path | None, slots: list, verify_wire: bool,
                     commanded_rad_s: float | None = None) -> dict:
    """The live run of an external source (a board) against the offline path, with no truth: the
    offline demodulators on the received codes, bit for bit; the recorded ESTIMATE frames; and what
    needs no truth, the velocity estimates' AVG and STD (the paper's Table 4) from the scenario's
    metric window, counted from the first sample received."""
    idx = np.asarray(dump["sample_index"], dtype=np.int64)
    adc = scn.resolver.adc
    samples = Received(idx, adc.to_volts(dump["code_s"]), adc.to_volts(dump["code_c"]))
    live = {n: Estimates(np.asarray(dump[f"theta_rad.{n}"]), np.asarray(dump[f"omega_rad_s.{n}"])) for n in scn.demodulators}
    same = offline.demodulate_all(scn, samples)
    identical = {n: bool(np.array_equal(live[n].theta_rad, same[n].theta_rad) and np.array_equal(live[n].omega_rad_s, same[n].omega_rad_s))
                 for n in scn.demodulators}
    k0 = int(round(scn.window.start_s * scn.sample_rate_hz))
    if idx.size <= k0:
        raise HilError(f"samples: expected more than the metric window's start ({k0} samples) from the board, but got {idx.size}")
    velocity = {n: {src: metrics_mod.velocity_stats(e[n].omega_rad_s[k0:], commanded_rad_s).as_dict() for src, e in
                    (("live", live), ("offline", same))} for n in scn.demodulators}
    out = {
        "truth": "none (an external source: no TRUTH frames, no model named)",
        "samples_received": int(idx.size),
        "first_sample": int(idx[0]) if idx.size else None,
        "bit_identical": identical,
        "bit_identical_basis": "in-process float64 estimates of the live demodulator vs the offline demodulators on the received "
                               "ADC codes, coasting the same gaps (hil.offline.demodulate_all)",
        "velocity": velocity,
        "commanded_rad_s": commanded_rad_s,
    }
    if verify_wire and recording is not None and recording.exists():
        out["wire"] = wire_check(recording, slots, same, samples.sample_index)
    return out


# --- what was detected, per injected event (for the bench's report) ------------------------------

DETECTION_HORIZON_S = 0.1  # flags up to this long after an event's end are credited to it


#: the demodulator's counters that show each bus fault (whole run: counters are not per window)
COUNTED_BY = {"drop": ("frames_lost",), "duplicate": ("frames_duplicated",), "reorder": ("frames_reordered", "frames_out_of_order"),
              "delay": ("frames_out_of_order",), "corrupt": ("frames_corrupt", "frames_lost"),
              "wrong_dlc": ("frames_corrupt", "frames_lost"), "unknown_id": ("unknown_frames",), "flood": ("unknown_frames",)}


def detections(scn, dump: dict, demod_report: dict | None = None) -> list[dict]:
    """Each injected event beside what the live demodulator made of it, from the demodulator's
    dump (``sample_index``, ``flags.NAME``): the detector flags seen from the event's start to
    DETECTION_HORIZON_S after its end, the first of them (latency in samples and ms from the
    start), the first gap in the received sample indices (bus faults show as missing samples), and
    for bus faults the demodulator's counters that count them (from ``demod_report``, whole run).
    Overlapping events share what is seen in their windows."""
    fs = scn.sample_rate_hz
    idx = np.asarray(dump["sample_index"], dtype=np.int64)
    gap_at = np.flatnonzero(np.diff(idx) != 1) + 1 if idx.size else np.empty(0, np.int64)
    out = []
    for e in faults.of(scn).events:
        i0, i1 = e.window(fs)
        i_end = i1 + int(round(DETECTION_HORIZON_S * fs))
        win = (idx >= i0) & (idx < i_end)
        seen, first, first_names = set(), None, []
        for n in scn.demodulators:
            f = np.asarray(dump.get(f"flags.{n}", np.zeros(idx.size)), dtype=np.int64)
            hit = np.flatnonzero(win & (f != 0))
            for v in np.unique(f[win]):
                seen.update(core_faults.names(int(v)))
            if hit.size and (first is None or idx[hit[0]] - i0 < first):
                first, first_names = int(idx[hit[0]] - i0), core_faults.names(int(f[hit[0]]))
        gaps = [int(idx[g] - i0) for g in gap_at if i0 <= idx[g] < i_end]
        lat = min([x for x in (first, gaps[0] if gaps else None) if x is not None], default=None)
        counted = {k: demod_report[k] for k in COUNTED_BY.get(e.kind, ()) if demod_report and demod_report.get(k)}
        out.append({**e.as_dict(), "detected": bool(seen or gaps or counted), "flags": sorted(seen), "counted_by": counted,
                    "first_flags": first_names,
                    "first_flag_samples": first, "first_gap_samples": gaps[0] if gaps else None,
                    "latency_samples": lat, "latency_ms": None if lat is None else lat / fs * 1e3})
    return out
