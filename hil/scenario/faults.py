"""The fault timeline: a scenario's ``[faults]`` section, validated.

    [faults]
    seed = 7                      # every random choice is a hash of (seed, event, sample index)
    [[faults.events]]
    kind = "signal_loss"          # one of SIGNAL_KINDS or BUS_KINDS
    start_s = 0.3                 # scenario time (sample index / sample rate), not wall time
    duration_s = 0.05
    level = 0.0                   # kind-specific parameters (PARAMS), every key checked

An event is active for the sample indices [round(start_s fs), round((start_s + duration_s) fs)),
fs the sample rate (whole samples: no floating-point edge effects); a frame j is in it when its
first sample, 2 j, is. How the events act on samples and frames is :mod:`hil.scenario.inject`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.errors import UsageError
from hil.protocol import wire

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
    if not isinstance(kind, str) or kind not in PARAMS:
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
    """The ``[faults]`` section of a scenario."""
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



def of(scn) -> Faults:
    """The scenario's faults (none when it has no ``[faults]`` section)."""
    f = scn.sections.get("faults")
    return f if isinstance(f, Faults) else Faults()


