"""Fault detection shared by every demodulator, modelled on the AD2S1210's fault register.

The detector runs inside each demodulator's per-sample recursion (it changes what the loop does:
hold during loss of signal, re-acquire from atan2, break a false lock), but its logic is written
once (``hil.core.kernels._supervise``) and configured by one :class:`Detection` table.

Per sample, with amplitude a = hypot(y_s, y_c) and the tracking error te = theta - theta_hat read
from the detector's own sin/cos (sin te = eps / a, cos te = (y_s sin th + y_c cos th) / a):

- LOS   loss of signal: a < los_set_v; clears when a > los_clear_v (hysteresis). While set, the
        estimates are held (the loop is not fed); when it clears, theta_hat restarts from atan2.
- DOS_OVERRANGE  a > dos_overrange_v.
- DOS_MISMATCH   |peak |y_s| - peak |y_c|| > dos_mismatch_v, the peaks taken over each full
        revolution of the estimate (signed: a rotor at rest never completes one), judged when the
        revolution completes and latched until the next.
- LOT   loss of tracking: |te| > lot_set_rad; clears when |te| < lot_clear_rad.
- CLIP  |y_s| or |y_c| >= clip_v (the ADC's rails).
- OVERSPEED  |omega_hat| > overspeed_rad_s.
- FALSE_LOCK |te| > false_lock_rad for false_lock_samples samples in a row (the loop sits near its
        unstable 180-degree point): theta_hat restarts from atan2 and the flag marks that sample.
- COAST  the estimate was propagated through a gap in the samples (no input).
- REACQUIRED  theta_hat was re-initialised from atan2 at this sample.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from hil.errors import expect

FLAGS = {
    "LOS": 1 << 0,
    "DOS_OVERRANGE": 1 << 1,
    "DOS_MISMATCH": 1 << 2,
    "LOT": 1 << 3,
    "CLIP": 1 << 4,
    "OVERSPEED": 1 << 5,
    "FALSE_LOCK": 1 << 6,
    "COAST": 1 << 7,
    "REACQUIRED": 1 << 8,
}

#: indices into the detector's parameter and state vectors (shared with the kernels)
P_LOS_SET, P_LOS_CLEAR, P_OVERRANGE, P_MISMATCH, P_COS_LOT_SET, P_COS_LOT_CLEAR, P_OVERSPEED, P_CLIP, P_COS_FALSE_LOCK, \
    P_FALSE_LOCK_N, P_UNUSED, P_ENABLED, P_PERIOD = range(13)
S_LOS, S_LOT, S_FALSE_LOCK_N, S_PEAK_S, S_PEAK_C, S_TURNED, S_REACQUIRE, S_MISMATCH, S_LAST_STEP = range(9)
N_PARAMS, N_STATE = 13, 9


@dataclass(frozen=True)
class Detection:
    """Fault thresholds (volts at the envelope, radians, rad/s). Defaults suit a 2.5 V envelope
    on the +-3 V, 12-bit ADC of the bench."""

    enabled: bool = True
    los_set_v: float = 0.75
    los_clear_v: float = 0.85
    dos_overrange_v: float = 2.95
    dos_mismatch_v: float = 0.25
    lot_set_rad: float = 0.1
    lot_clear_rad: float = 0.05
    overspeed_rad_s: float = 1000.0
    clip_v: float = 2.998
    false_lock_rad: float = math.radians(150.0)
    false_lock_samples: int = 20
    coast_max_samples: int = 50

    def __post_init__(self):
        for name in ("los_set_v", "los_clear_v", "dos_overrange_v", "dos_mismatch_v", "lot_set_rad",
                     "lot_clear_rad", "overspeed_rad_s", "clip_v", "false_lock_rad"):
            v = getattr(self, name)
            expect(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0, f"detection.{name}", v, "a number > 0")
        expect(self.los_clear_v >= self.los_set_v, "detection.los_clear_v", self.los_clear_v, f">= los_set_v = {self.los_set_v} (hysteresis)")
        expect(self.lot_clear_rad <= self.lot_set_rad, "detection.lot_clear_rad", self.lot_clear_rad, f"<= lot_set_rad = {self.lot_set_rad} (hysteresis)")
        expect(self.lot_set_rad < math.pi, "detection.lot_set_rad", self.lot_set_rad, "< pi")
        expect(self.false_lock_rad < math.pi, "detection.false_lock_rad", self.false_lock_rad, "< pi")
        expect(isinstance(self.false_lock_samples, int) and self.false_lock_samples >= 1, "detection.false_lock_samples",
               self.false_lock_samples, "an integer >= 1")
        expect(isinstance(self.coast_max_samples, int) and self.coast_max_samples >= 0, "detection.coast_max_samples",
               self.coast_max_samples, "an integer >= 0")

    def params(self, sample_rate_hz: float) -> np.ndarray:
        """The parameter vector the kernels read."""
        p = np.zeros(N_PARAMS)
        p[P_LOS_SET], p[P_LOS_CLEAR] = self.los_set_v, self.los_clear_v
        p[P_OVERRANGE], p[P_MISMATCH] = self.dos_overrange_v, self.dos_mismatch_v
        p[P_COS_LOT_SET], p[P_COS_LOT_CLEAR] = math.cos(self.lot_set_rad), math.cos(self.lot_clear_rad)
        p[P_OVERSPEED], p[P_CLIP] = self.overspeed_rad_s, self.clip_v
        p[P_COS_FALSE_LOCK], p[P_FALSE_LOCK_N] = math.cos(self.false_lock_rad), self.false_lock_samples
        p[P_ENABLED] = 1.0 if self.enabled else 0.0
        p[P_PERIOD] = 1.0 / sample_rate_hz
        return p

    def as_dict(self) -> dict:
        return asdict(self)


def new_state() -> np.ndarray:
    return np.zeros(N_STATE)


def names(flags: int) -> list[str]:
    """The names of the flags set in ``flags``."""
    return [n for n, bit in FLAGS.items() if int(flags) & bit]


def counts(flags: np.ndarray) -> dict:
    """How many samples carry each flag."""
    f = np.asarray(flags, dtype=np.int64)
    return {n: int(np.count_nonzero(f & bit)) for n, bit in FLAGS.items()}
