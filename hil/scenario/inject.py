"""How the fault timeline (:mod:`hil.scenario.faults`) acts on samples and frames.

Signal-level faults change the envelope samples (volts, then re-quantised by the scenario's ADC), in
:func:`apply_signal`, a pure function of the samples and their sample indices: the simulator applies
it to each block it generates and the offline path to the whole run
(:func:`hil.offline.simulate_with_faults`), so both see the same samples whatever the block size.

Bus-level faults change the simulator's outgoing ENVELOPE frames (:class:`BusInjector`), decided per
frame from its sample index and the seed, so a run is reproducible. Delays and reordering hold
frames back, so the injector has a queue; it is flushed at the end of the run.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from hil.core.resolver import Samples
from hil.protocol import wire
from hil.scenario.faults import Event, Faults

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
