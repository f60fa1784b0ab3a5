"""Fault injection on a timeline: the scenario's ``[faults]`` section.

    [faults]
    seed = 7                      # every random choice below is a hash of (seed, event, sample index)
    [[faults.events]]
    kind = "signal_loss"          # one of SIGNAL_KINDS or BUS_KINDS
    start_s = 0.3                 # scenario time (sample index / sample rate), not wall time
    duration_s = 0.05
    level = 0.0                   # kind-specific parameters (PARAMS), every key checked

Signal-level faults change the envelope samples (volts, then re-quantised by the scenario's ADC), in
:func:`apply_signal`, a pure function of the samples and their sample indices: the simulator applies
it to each block it generates and the offline path to the whole run (:func:`simulate`), so both see
the same samples whatever the block size.

Bus-level faults change the simulator's outgoing ENVELOPE frames (:class:`BusInjector`), decided per
frame from its sample index and the seed, so a run is reproducible. Delays and reordering hold
frames back, so the injector has a queue; it is flushed at the end of the run.

An event is active for the sample indices [round(start_s fs), round((start_s + duration_s) fs)),
fs the sample rate (whole samples: no floating-point edge effects); a frame j is in it when its
first sample, 2 j, is.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from hil import scenario as scenario_mod
from hil import wire
from hil.core.resolver import Samples
from hil.errors import UsageError

SIGNAL_KINDS = ("signal_loss", "amplitude_mismatch", "dc_offset", "phase_drift", "noise_burst", "adc_clipping")
BUS_KINDS = ("drop", "duplicate", "reorder", "delay", "corrupt", "wrong_dlc", "unknown_id", "flood")

#: kind -> {parameter: (default, check, expected)}
_POS = (lambda v: v > 0, "a number > 0")
_NONNEG = (lambda v: v >= 0, "a number >= 0")
_PROB = (lambda v: 0 < v <= 1, "a probability in (0, 1]")
_ANY = (lambda v: math.isfinite(v), "a finite number")
PARAMS = {
    "signal_loss": {"level": (0.0, *_NONNEG)},  # both envelopes times level (0: no signal at all)
    "amplitude_mismatch": {"gain_s": (1.0, *_NONNEG), "gain_c": (0.8, *_NONNEG)},
    "dc_offset": {"offset_s_v": (0.3, *_ANY), "offset_c_v": (0.0, *_ANY)},
    # quadrature error growing at rate_rad_s on the cos winding: y_c = A cos(theta + phi(t))
    "phase_drift": {"rate_rad_s": (10.0, *_ANY), "max_rad": (math.pi, *_POS)},
    "noise_burst": {"std_v": (0.5, *_POS)},
    "adc_clipping": {"gain": (1.5, *_POS)},  # envelopes times gain, then the ADC clips at its rails
    "drop": {"probability": (1.0, *_PROB)},  # 1.0: a burst (every frame of the window)
    "duplicate": {"probability": (1.0, *_PROB)},
    "reorder": {"probability": (1.0, *_PROB)},  # frame held back and sent after the next one
    "delay": {"delay_s": (0.005, *_POS)},  # frame held back by delay_s of scenario time
    "corrupt": {"probability": (1.0, *_PROB), "bits": (1, lambda v: v == int(v) and 1 <= v <= 64, "an integer 1..64")},
    "wrong_dlc": {"dlc": (6, lambda v: v == int(v) and 0 <= v <= 7, "an integer 0..7")},
    "unknown_id": {"frame_id": (0x555, lambda v: v == int(v) and 0 <= v <= 0x7FF and wire.lookup(int(v)) is None,
                                "an 11-bit id the DBC does not define"),
                   "per_frame": (1, lambda v: v == int(v) and 1 <= v <= 100, "an integer 1..100")},
    "flood": {"frame_id": (0x7E0, lambda v: v == int(v) and 0 <= v <= 0x7FF and wire.lookup(int(v)) is None,
                           "an 11-bit id the DBC does not define"),
              "per_frame": (20, lambda v: v == int(v) and 1 <= v <= 1000, "an integer 1..1000")},
}
INT_PARAMS = {"bits", "dlc", "frame_id", "per_frame"}


@dataclass(frozen=True)
class Event:
    kind: str
    start_s: float
    duration_s: float
    params: dict = field(default_factory=dict)
    index: int = 0  # position in the list (part of the random key)

    def window(self, sample_rate_hz: float) -> tuple[int, int]:
        """[first, last + 1) sample index of the event (rounded to samples: no float edge effects)."""
        return int(round(self.start_s * sample_rate_hz)), int(round((self.start_s + self.duration_s) * sample_rate_hz))

    def active(self, sample_index: np.ndarray, sample_rate_hz: float) -> np.ndarray:
        a, b = self.window(sample_rate_hz)
        return (sample_index >= a) & (sample_index < b)

    def as_dict(self) -> dict:
        return {"kind": self.kind, "start_s": self.start_s, "duration_s": self.duration_s, **self.params}


@dataclass(frozen=True)
class Faults:
    seed: int = 0
    events: tuple = ()

    @property
    def signal_events(self) -> tuple:
        return tuple(e for e in self.events if e.kind in SIGNAL_KINDS)

    @property
    def bus_events(self) -> tuple:
        return tuple(e for e in self.events if e.kind in BUS_KINDS)

    def as_dict(self) -> dict:
        return {"seed": self.seed, "events": [e.as_dict() for e in self.events]}


def _number(key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise UsageError(f"{key}: expected a number, but got {value!r}")
    return float(value)


def _event(i: int, table) -> Event:
    where = f"faults.events[{i}]"
    if not isinstance(table, dict):
        raise UsageError(f"{where}: expected a table {{kind, start_s, duration_s, ...}}, but got {table!r}")
    kind = table.get("kind")
    if kind not in PARAMS:
        raise UsageError(f"{where}.kind: expected one of {', '.join(PARAMS)}, but got {kind!r}")
    spec = PARAMS[kind]
    for key in table:
        if key not in ("kind", "start_s", "duration_s") and key not in spec:
            raise UsageError(f"{where}.{key}: unknown key for kind {kind!r}; expected one of "
                             f"{', '.join(['start_s', 'duration_s', *spec])}")
    for key in ("start_s", "duration_s"):
        if key not in table:
            raise UsageError(f"{where}.{key}: expected a time in s, but got none")
    start = _number(f"{where}.start_s", table["start_s"])
    dur = _number(f"{where}.duration_s", table["duration_s"])
    if start < 0:
        raise UsageError(f"{where}.start_s: expected a time >= 0 s, but got {table['start_s']!r}")
    if dur <= 0:
        raise UsageError(f"{where}.duration_s: expected a duration > 0 s, but got {table['duration_s']!r}")
    params = {}
    for key, (default, check, expected) in spec.items():
        v = table.get(key, default)
        x = _number(f"{where}.{key}", v)
        if not check(x) or (key in INT_PARAMS and isinstance(v, float) and key in table):
            raise UsageError(f"{where}.{key}: expected {expected}, but got {v!r}")
        params[key] = int(x) if key in INT_PARAMS else x
    return Event(kind, start, dur, params, i)


def validate(table) -> Faults:
    """The ``[faults]`` section (registered in :data:`hil.scenario.SECTION_VALIDATORS`)."""
    if not isinstance(table, dict):
        raise UsageError(f"faults: expected a table, but got {table!r}")
    for key in table:
        if key not in ("seed", "events"):
            raise UsageError(f"faults.{key}: unknown key; expected one of events, seed")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UsageError(f"faults.seed: expected an integer >= 0, but got {seed!r}")
    events = table.get("events", [])
    if not isinstance(events, list):
        raise UsageError(f"faults.events: expected a list of tables ([[faults.events]]), but got {events!r}")
    return Faults(seed, tuple(_event(i, e) for i, e in enumerate(events)))


scenario_mod.SECTION_VALIDATORS["faults"] = validate


def of(scn) -> Faults:
    """The scenario's faults (none when it has no ``[faults]`` section)."""
    f = scn.sections.get("faults")
    return f if isinstance(f, Faults) else Faults()


# --- deterministic randomness: a hash of (seed, event, sample index, stream) ---------------------

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser (bijective on uint64)."""
    with np.errstate(over="ignore"):
        x = x.astype(np.uint64)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def _hash(seed: int, event: int, index, stream: int) -> np.ndarray:
    with np.errstate(over="ignore"):
        key = _mix(np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(event * 1000 + stream))
        return _mix(np.asarray(index, dtype=np.int64).astype(np.uint64) ^ key)


def uniform(seed: int, event: int, index, stream: int = 0) -> np.ndarray:
    """Uniform in [0, 1) per index, a pure function of its arguments."""
    return (_hash(seed, event, index, stream) >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def normal(seed: int, event: int, index, stream: int = 0) -> np.ndarray:
    """Standard normal per index (Box-Muller on two hashed uniforms)."""
    u1 = uniform(seed, event, index, 2 * stream)
    u2 = uniform(seed, event, index, 2 * stream + 1)
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * math.pi * u2)


# --- signal-level faults -----------------------------------------------------------------------

def apply_signal(faults: Faults, samples: Samples, sample_rate_hz: float, adc) -> Samples:
    """The samples with the signal-level faults applied (volts, then the ADC again when it is on).
    Pure: the same sample index always gets the same value, whatever the block."""
    events = faults.signal_events
    if not events or samples.sample_index.size == 0:
        return samples
    t = samples.sample_index / sample_rate_hz
    ys, yc = samples.y_s.astype(np.float64).copy(), samples.y_c.astype(np.float64).copy()
    for e in events:
        m = e.active(samples.sample_index, sample_rate_hz)
        if not m.any():
            continue
        p = e.params
        if e.kind == "signal_loss":
            ys[m] *= p["level"]
            yc[m] *= p["level"]
        elif e.kind == "amplitude_mismatch":
            ys[m] *= p["gain_s"]
            yc[m] *= p["gain_c"]
        elif e.kind == "dc_offset":
            ys[m] += p["offset_s_v"]
            yc[m] += p["offset_c_v"]
        elif e.kind == "phase_drift":
            phi = np.clip(p["rate_rad_s"] * (t[m] - e.window(sample_rate_hz)[0] / sample_rate_hz), -p["max_rad"], p["max_rad"])
            yc[m] = yc[m] * np.cos(phi) - ys[m] * np.sin(phi)  # A cos(theta + phi)
        elif e.kind == "noise_burst":
            idx = samples.sample_index[m]
            ys[m] += p["std_v"] * normal(faults.seed, e.index, idx, 0)
            yc[m] += p["std_v"] * normal(faults.seed, e.index, idx, 1)
        elif e.kind == "adc_clipping":
            ys[m] *= p["gain"]
            yc[m] *= p["gain"]
    if adc is not None and adc.enabled and samples.code_s is not None:
        cs, cc = adc.to_codes(ys), adc.to_codes(yc)
        return dataclasses.replace(samples, y_s=adc.to_volts(cs), y_c=adc.to_volts(cc), code_s=cs, code_c=cc)
    return dataclasses.replace(samples, y_s=ys, y_c=yc)


def simulate(scn, start: int = 0, n: int | None = None) -> Samples:
    """:func:`hil.offline.simulate` with the scenario's signal-level faults applied."""
    from hil import offline

    return apply_signal(of(scn), offline.simulate(scn, start, n), scn.sample_rate_hz, scn.resolver.adc)


def run_offline(scn):
    """:func:`hil.offline.run` on the faulted samples (the offline twin of a faulted live run)."""
    from hil import offline

    return offline.run(scn, simulate(scn))


# --- bus-level faults --------------------------------------------------------------------------

@dataclass
class BusCounts:
    """What the injector did (frames are ENVELOPE frames unless said otherwise)."""

    envelope_in: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0
    corrupted: int = 0
    truncated: int = 0
    foreign: int = 0  # extra frames with ids the DBC does not define (unknown_id, flood)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class BusInjector:
    """Applies the bus-level faults to the simulator's ENVELOPE frames, frame by frame in send order.

    ``apply(items)`` takes ``[(frame_j, (frame_id, payload, fd)), ...]`` (ENVELOPE frames only) and
    returns the frames to send now. ``flush()`` returns what is still held back (end of the run)."""

    def __init__(self, faults: Faults, sample_rate_hz: float):
        self.faults = faults
        self.events = faults.bus_events
        self.rate = float(sample_rate_hz)
        self.counts = BusCounts()
        self._delayed: list = []  # (release sample time, item)
        self._reorder: list = []  # held until the next frame has gone

    def _t(self, j: int) -> float:
        return wire.SAMPLES_PER_ENVELOPE * j / self.rate

    def _active(self, e: Event, j: int) -> bool:
        a, b = e.window(self.rate)
        return a <= wire.SAMPLES_PER_ENVELOPE * j < b

    def _u(self, e: Event, j: int, stream: int = 0) -> float:
        return float(uniform(self.faults.seed, e.index, j, stream))

    def apply(self, items: list) -> list:
        out = []
        for j, item in items:
            self.counts.envelope_in += 1
            t = self._t(j)
            # held frames whose time has come go first (delay is measured in sample time)
            due = [d for d in self._delayed if d[0] <= t]
            if due:
                self._delayed = [d for d in self._delayed if d[0] > t]
                out += [it for _, it in due]
            send = [item]
            extra = []
            for e in self.events:
                if not self._active(e, j) or not send:
                    continue
                p = e.params
                k = e.kind
                if k == "drop" and self._u(e, j) < p["probability"]:
                    send = []
                    self.counts.dropped += 1
                elif k == "duplicate" and self._u(e, j) < p["probability"]:
                    send = send + [send[-1]]
                    self.counts.duplicated += 1
                elif k == "corrupt" and self._u(e, j) < p["probability"]:
                    send = [self._corrupt(e, j, it) for it in send]
                    self.counts.corrupted += 1
                elif k == "wrong_dlc":
                    send = [(fid, data[:p["dlc"]], fd) for fid, data, fd in send]
                    self.counts.truncated += 1
                elif k in ("unknown_id", "flood"):
                    n = p["per_frame"]
                    extra += [(p["frame_id"], bytes(8), False)] * n
                    self.counts.foreign += n
                elif k == "delay":
                    self._delayed += [(t + p["delay_s"], it) for it in send]
                    self.counts.delayed += len(send)
                    send = []
                elif k == "reorder" and self._u(e, j) < p["probability"] and not self._reorder:
                    self._reorder = send
                    self.counts.reordered += 1
                    send = []
                    break
            out += extra + send
            if send and self._reorder:  # the held frame goes after the next one
                out += self._reorder
                self._reorder = []
        return out

    def _corrupt(self, e: Event, j: int, item: tuple) -> tuple:
        fid, data, fd = item
        b = bytearray(data)
        if not b:  # truncated to nothing by an earlier wrong_dlc: no bit to flip
            return item
        for s in range(e.params["bits"]):
            bit = int(_hash(self.faults.seed, e.index, j, 100 + s) % np.uint64(8 * len(b)))
            b[bit // 8] ^= 1 << (bit % 8)
        return fid, bytes(b), fd

    def flush(self) -> list:
        out = [it for _, it in sorted(self._delayed, key=lambda d: d[0])] + self._reorder
        self._delayed, self._reorder = [], []
        return out

    @property
    def holding(self) -> bool:
        return bool(self._delayed or self._reorder)


# --- what was detected, per injected event (for the bench's report) ------------------------------

DETECTION_HORIZON_S = 0.1  # flags up to this long after an event's end are credited to it


#: the demodulator's counters that show each bus fault (whole run: counters are not per window)
COUNTED_BY = {"drop": ("frames_lost",), "duplicate": ("frames_duplicated",), "reorder": ("frames_out_of_order",),
              "delay": ("frames_out_of_order",), "corrupt": ("frames_lost", "frames_duplicated", "frames_out_of_order"),
              "wrong_dlc": ("unknown_frames", "frames_lost"), "unknown_id": ("unknown_frames",), "flood": ("unknown_frames",)}


def detections(scn, dump: dict, demod_report: dict | None = None) -> list[dict]:
    """Each injected event beside what the live demodulator made of it, from the demodulator's
    dump (``sample_index``, ``flags.NAME``): the detector flags seen from the event's start to
    DETECTION_HORIZON_S after its end, the first of them (latency in samples and ms from the
    start), the first gap in the received sample indices (bus faults show as missing samples), and
    for bus faults the demodulator's counters that count them (from ``demod_report``, whole run).
    Overlapping events share what is seen in their windows."""
    from hil.core import faults as core_faults

    fs = scn.sample_rate_hz
    idx = np.asarray(dump["sample_index"], dtype=np.int64)
    gap_at = np.flatnonzero(np.diff(idx) != 1) + 1 if idx.size else np.empty(0, np.int64)
    out = []
    for e in of(scn).events:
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
