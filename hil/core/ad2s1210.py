"""AD2S1210 resolution presets: the chip's type II loop and output stage per resolution mode.

From the AD2S1210 data sheet (Analog Devices, Rev. A):

- Table 29, "Loop Transfer Function Parameters vs. Resolution (fCLKIN = 8.192 MHz)", p. 33:
  t1 = 0.4, 1, 2, 8 ms; t2 = 42, 91, 160, 728 us; Ka = 39.6e6, 6.5e6, 1.6e6, 92.7e3 s^-2 for 10,
  12, 14 and 16 bits, in the open loop of eq. 5 of the paper, Ka/s^2 (1 + s t1)/(1 + s t2).
- The maximum tracking rate per resolution at fCLKIN = 8.192 MHz: 2500, 1000, 250 and 62.5 rps.
- The position LSB is one turn over 2^bits; the velocity output is two's complement over +-the
  tracking rate, so its LSB is 2 x rate / 2^bits (12 bits: 2000 rps / 4096 = 0.488 rps, the
  figure of the data sheet's Table 9 as Analog Devices' EngineerZone answer "Velocity LSB
  computation - AD2S1210" works it out).
- The control register's hysteresis bit (D4): with it set, the position output holds until the
  loop's angle has moved by one LSB (the datasheet's 1 LSB of output hysteresis).

The closed-loop bandwidths these parameters give (:func:`closed_loop_bandwidth_hz`, from eq. 6 by
:mod:`hil.core.analysis`) are what docs/correction.md tabulates beside the tracking rates; the
data sheet's typical-characteristics figures (18, 19: magnitude and phase per resolution) were
not in the sources available here as numbers, so the bandwidths are computed, not quoted.

The chip runs its loop at a rate of MHz; here the loop runs at the envelope rate, discretised as
every loop is (:mod:`hil.core.loops`). Every preset is stable at 10 kHz (closed-loop spectral
radius 0.83 for 10 bits, 0.98 for 16), but the sampling delay raises the wider loops' bandwidth
(12 bits: 1692 Hz at 10 kHz against 1541 Hz continuous; docs/correction.md has the table); a rate
at which a loop would be unstable is a UsageError naming the rate, as for any loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.core import kernels

#: the crystal frequency the data sheet's Table 29 and tracking rates are given at
FCLKIN_HZ = 8.192e6


@dataclass(frozen=True)
class Preset:
    bits: int
    t1_s: float
    t2_s: float
    ka_per_s2: float
    tracking_rate_rps: float

    @property
    def position_lsb_rad(self) -> float:
        return 2.0 * math.pi / (1 << self.bits)

    @property
    def velocity_lsb_rad_s(self) -> float:
        return 2.0 * self.tracking_rate_rps * 2.0 * math.pi / (1 << self.bits)

    @property
    def tracking_rate_rad_s(self) -> float:
        return self.tracking_rate_rps * 2.0 * math.pi


PRESETS = {
    10: Preset(10, 0.4e-3, 42e-6, 39.6e6, 2500.0),
    12: Preset(12, 1e-3, 91e-6, 6.5e6, 1000.0),
    14: Preset(14, 2e-3, 160e-6, 1.6e6, 250.0),
    16: Preset(16, 8e-3, 728e-6, 92.7e3, 62.5),
}


def closed_loop_bandwidth_hz(bits: int) -> float:
    """The -3 dB bandwidth of the preset's continuous closed loop theta_hat/theta (eq. 6), unit detector gain."""
    from hil.core import analysis
    from hil.core.loops import type2_loop

    p = PRESETS[bits]
    cl = analysis.closed_loop(type2_loop(p.ka_per_s2, p.t1_s, p.t2_s), 1.0)
    return analysis.bandwidth_rad_s(cl.position) / (2.0 * math.pi)


class Output:
    """The chip's output stage over a loop's estimates: position to its LSB with 1 LSB of
    hysteresis, velocity to its LSB and saturated at the tracking rate. State carried."""

    def __init__(self, preset: Preset, loop_params: dict | None = None):
        self.preset = preset
        self.reset()

    def reset(self) -> None:
        self.state = np.zeros(2)

    def apply(self, theta: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.preset
        q = np.empty(theta.size)
        kernels.quantise_hysteresis(np.ascontiguousarray(theta, dtype=np.float64), p.position_lsb_rad, float(1 << p.bits), self.state, q)
        lsb = p.velocity_lsb_rad_s
        top = (1 << (p.bits - 1))
        w = np.clip(np.rint(np.asarray(omega) / lsb), -top, top - 1) * lsb
        return q, w
