"""Demodulators: one interface for the arctangent method, the type II loop and the type III PLL.

Each demodulator is a small object with explicit state. ``process(y_s, y_c)`` consumes a block of
envelope samples (any length, state carried across calls) and returns one estimate per sample:
the estimate for sample k uses samples < k for the loops (a causal prediction, see
:mod:`hil.core.loops`) and samples <= k for the arctangent method. Feeding a signal in blocks gives
bit-identical results to feeding it whole. ``demodulate(config, ...)`` is the batch form.

Positions are wrapped to (-pi, pi] rad; velocities are rad/s; accelerations rad/s^2 (the type
III loop's third state; the type II loop's velocity differenced and low-passed; the arctangent
method's low-passed velocity differenced, which is its low-passed second difference).

A demodulator built with a :class:`hil.core.correction.Correction` that changes anything runs the
envelope through its own :class:`~hil.core.correction.Corrector` first (shared by all three kinds,
like the fault detector); one built without (the default) runs exactly as it always did.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from hil.core import ad2s1210, faults, kernels
from hil.core import correction as correction_mod
from hil.core.loops import (
    DiscreteLoop,
    TrackingLoop,
    discretize,
    type2_loop,
    type3_loop,
)
from hil.errors import expect

# scipy's modules are imported where they are used: every command imports the core, and
# scipy.signal (with the scipy.stats it brings) and scipy.interpolate took 1.3 s of each start-up

NORMALIZATIONS = ("none", "nominal", "instantaneous")
INITS = ("atan2", "zero")


#: the low-pass of the type II loop's differenced velocity (its acceleration estimate): the
#: velocity bandwidth of the paper's loops, as the arctangent method's default cut-off
ALPHA_CUTOFF_HZ = 601.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class Estimates:
    """Per-sample estimates: ``theta_rad`` wrapped to (-pi, pi], ``omega_rad_s``, the fault
    ``flags`` of each sample (bits of :data:`hil.core.faults.FLAGS`) and, where the demodulator
    gives one, the acceleration ``alpha_rad_s2``."""

    theta_rad: np.ndarray
    omega_rad_s: np.ndarray
    flags: np.ndarray | None = None
    alpha_rad_s2: np.ndarray | None = None

    def __len__(self) -> int:
        return self.theta_rad.size


@dataclass(frozen=True)
class LoopOptions:
    """Options shared by every tracking loop.

    normalization: how the envelope amplitude A enters the loop gain.
      ``none``: the detector output is A sin(theta~), so A multiplies the open-loop gain (the paper);
      ``nominal``: divide by ``nominal_amplitude_v`` (the designed bandwidth holds when A is nominal);
      ``instantaneous``: divide by hypot(y_s, y_c) each sample (bandwidth independent of A).
    init: ``atan2`` starts theta_hat at atan2 of the first sample (no 180-degree false lock);
      ``zero`` starts at 0 rad like a cold RDC (for comparison and tests).
    """

    normalization: str = "none"
    nominal_amplitude_v: float = 2.5
    init: str = "atan2"

    def __post_init__(self):
        expect(self.normalization in NORMALIZATIONS, "normalization", self.normalization, f"one of {NORMALIZATIONS}")
        expect(self.init in INITS, "init", self.init, f"one of {INITS}")
        a = self.nominal_amplitude_v
        expect(isinstance(a, (int, float)) and math.isfinite(a) and a > 0, "nominal_amplitude_v", a, "an amplitude > 0 V")

    def detector_gain(self, amplitude_v: float) -> float:
        """Linearised detector gain for an envelope of amplitude ``amplitude_v`` (used for analysis)."""
        if self.normalization == "none":
            return float(amplitude_v)
        if self.normalization == "nominal":
            return float(amplitude_v) / self.nominal_amplitude_v
        return 1.0

    @property
    def mode(self) -> int:
        return {"none": kernels.GAIN_NONE, "nominal": kernels.GAIN_NOMINAL, "instantaneous": kernels.GAIN_INSTANTANEOUS}[
            self.normalization
        ]

    @property
    def scale(self) -> float:
        return 1.0 / self.nominal_amplitude_v if self.normalization == "nominal" else 1.0


@dataclass(frozen=True)
class Type2Config:
    """The conventional type II tracking loop, AD2S1210 model (eq. 5-7), paper defaults.

    ``resolution_bits`` (10, 12, 14 or 16; 0 = off): the AD2S1210's loop at that resolution
    (:mod:`hil.core.ad2s1210`: its Ka, t1, t2 in place of the three fields, Ka divided by the
    detector gain at the nominal amplitude so the loop at that amplitude has the datasheet's
    response), with the chip's output: position quantised to its LSB with 1 LSB of hysteresis,
    velocity to its LSB and saturated at the mode's tracking rate."""

    ka_per_s2: float = 46.3e3
    t1_s: float = 8e-3
    t2_s: float = 728e-6
    loop: LoopOptions = field(default_factory=LoopOptions)
    kind: str = "type2"
    resolution_bits: int = 0

    def __post_init__(self):
        b = self.resolution_bits
        expect(isinstance(b, int) and not isinstance(b, bool) and (b == 0 or b in ad2s1210.PRESETS), "resolution_bits", b,
               f"0 (off) or an AD2S1210 resolution, one of {sorted(ad2s1210.PRESETS)}")

    @property
    def preset(self) -> ad2s1210.Preset | None:
        return ad2s1210.PRESETS.get(self.resolution_bits)

    def tracking_loop(self) -> TrackingLoop:
        p = self.preset
        if p is not None:
            gain = self.loop.detector_gain(self.loop.nominal_amplitude_v)
            return type2_loop(p.ka_per_s2 / gain, p.t1_s, p.t2_s)
        return type2_loop(self.ka_per_s2, self.t1_s, self.t2_s)


@dataclass(frozen=True)
class Type3Config:
    """The prototype-placed type III PLL (eq. 8-14). ``prototype``: chebyshev, butterworth or bessel."""

    omega0_rad_s: float = 378.0
    ripple_db: float = 1.0
    order: int = 3
    prototype: str = "chebyshev"
    loop: LoopOptions = field(default_factory=LoopOptions)
    kind: str = "type3"

    def tracking_loop(self) -> TrackingLoop:
        return type3_loop(self.omega0_rad_s, self.ripple_db, self.order, self.prototype)


@dataclass(frozen=True)
class AtanConfig:
    """The arctangent ("trigonometric") method: atan2, unwrap, differentiate, Butterworth low-pass.

    The default cut-off, 95.7 Hz = 601 rad/s, equals the velocity bandwidth of the paper's loops.
    """

    cutoff_hz: float = 601.0 / (2.0 * math.pi)
    lowpass_order: int = 2
    kind: str = "atan"

    def __post_init__(self):
        c = self.cutoff_hz
        expect(isinstance(c, (int, float)) and math.isfinite(c) and c > 0, "cutoff_hz", c, "a cut-off > 0 Hz")
        o = self.lowpass_order
        expect(isinstance(o, int) and 1 <= o <= 8, "lowpass_order", o, "an integer from 1 to 8")


DemodulatorConfig = Type2Config | Type3Config | AtanConfig


class _Differentiator:
    """alpha_k = f_s (omega_k - omega_(k-1)), optionally through a second-order Butterworth
    low-pass (``cutoff_hz``), state carried (:func:`hil.core.kernels.difference`): the
    acceleration of a demodulator whose velocity is its last state. The first sample (nothing to
    difference) gives 0."""

    def __init__(self, sample_rate_hz: float, cutoff_hz: float | None):
        import scipy.signal
        self.rate = float(sample_rate_hz)
        self.filtered = cutoff_hz is not None and cutoff_hz < sample_rate_hz / 2.0
        self.b, self.a = scipy.signal.butter(2, cutoff_hz, fs=sample_rate_hz) if self.filtered else (np.zeros(3), np.zeros(3))
        self.reset()

    def reset(self) -> None:
        self.state = np.zeros(4)

    def run(self, omega: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        omega = np.ascontiguousarray(omega, dtype=np.float64)
        if out is None:
            out = np.empty(omega.size)
        kernels.difference(omega, self.rate, self.filtered, self.b, self.a, self.state, out)
        return out


def _delay_method(self, theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """The position estimates with the late sample instant's lead taken out (as they are without
    a corrector that compensates it)."""
    c = self.corrector
    if c is None or not c.delay_s:
        return theta
    return correction_mod.shift_back(theta, omega, c.delay_s)


class LoopDemodulator:
    """A tracking loop (type II or type III) run at ``sample_rate_hz``."""

    _delay = _delay_method

    def __init__(self, config: Type2Config | Type3Config, sample_rate_hz: float, name: str | None = None,
                 detection: faults.Detection = faults.Detection(), correction: correction_mod.Correction | None = None):
        self.config = config
        self.name = name or config.kind
        self.sample_rate_hz = float(sample_rate_hz)
        self.detection = detection
        self.fault_params = detection.params(sample_rate_hz)
        # Stability is checked at the nominal detector gain (unity after normalisation).
        gain = config.loop.detector_gain(config.loop.nominal_amplitude_v)
        self.discrete: DiscreteLoop = discretize(config.tracking_loop(), sample_rate_hz, gain)
        self.corrector = correction_mod.corrector(correction, sample_rate_hz)
        # a type III (or higher) loop's third state is its acceleration; a type II loop's is its
        # compensator's, so its velocity is differenced instead
        self.alpha_state = config.kind != "type2" and self.discrete.loop.order >= 3
        self._diff = None if self.alpha_state else _Differentiator(sample_rate_hz, ALPHA_CUTOFF_HZ)
        preset = getattr(config, "preset", None)
        self.output = ad2s1210.Output(preset, self.discrete.loop.params) if preset is not None else None
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros(self.discrete.loop.order)
        self.fault_state = faults.new_state()
        self.started = False
        if self.corrector is not None:
            self.corrector.reset()
        if self._diff is not None:
            self._diff.reset()
        if self.output is not None:
            self.output.reset()

    @property
    def state(self) -> dict:
        return {"theta_hat_rad": float(self.x[0]), "omega_hat_rad_s": float(self.x[1]), "x": self.x.tolist(),
                "started": self.started, "fault_state": self.fault_state.tolist()}

    def coast(self, n: int) -> Estimates:
        """Estimates for ``n`` missing samples: the loop model propagated with no detector input,
        flagged COAST. Beyond ``detection.coast_max_samples`` the estimates are held instead and the
        next real sample re-acquires from atan2."""
        n = int(n)
        if self.corrector is not None and n:
            self.corrector.gap()
        theta, omega = np.empty(n), np.empty(n)
        m = min(n, self.detection.coast_max_samples) if self.started else 0
        alpha = np.full(n, self.x[2]) if self.alpha_state else None
        kernels.coast(self.discrete.phi, self.x, m, theta, omega)
        theta[m:], omega[m:] = self.x[0], self.x[1]
        if n > m and self.started:
            self.fault_state[faults.S_REACQUIRE] = 1.0
        if self._diff is not None and n:
            alpha = self._diff.run(omega)
        theta = self._delay(theta, omega)
        if self.output is not None:
            theta, omega = self.output.apply(theta, omega)
        return Estimates(theta, omega, np.full(n, faults.FLAGS["COAST"], dtype=np.uint16), alpha)

    def _raw(self, y_s: np.ndarray, y_c: np.ndarray):
        """The loop over a block of (corrected) samples: theta, omega, flags (int64), its third states."""
        theta = np.empty(y_s.size)
        omega = np.empty(y_s.size)
        if y_s.size and not self.started:
            if self.config.loop.init == "atan2":
                self.x[0] = math.atan2(y_s[0], y_c[0])
            self.started = True
        opts = self.config.loop
        flags = np.empty(y_s.size, dtype=np.int64)
        third = np.empty(y_s.size) if self.alpha_state else None
        kernels.track(y_s, y_c, self.discrete.phi, self.discrete.gamma, opts.mode, opts.scale, self.x,
                      self.fault_params, self.fault_state, theta, omega, flags, third)
        return theta, omega, flags, third

    def process(self, y_s: np.ndarray, y_c: np.ndarray) -> Estimates:
        y_s = np.ascontiguousarray(y_s, dtype=np.float64)
        y_c = np.ascontiguousarray(y_c, dtype=np.float64)
        if self.corrector is not None:
            y_s, y_c = self.corrector.process(y_s, y_c)
        theta, omega, flags, alpha = self._raw(y_s, y_c)
        if self._diff is not None:
            alpha = self._diff.run(omega)
        theta = self._delay(theta, omega)
        if self.output is not None:
            theta, omega = self.output.apply(theta, omega)
        return Estimates(theta, omega, flags.astype(np.uint16), alpha)


class AtanDemodulator:
    """atan2 of each sample (unfiltered position) and a low-passed first difference (velocity)."""

    #: no loop to acquire: a gap is always coasted at the held velocity (:meth:`coast`)
    started = True
    _delay = _delay_method

    def __init__(self, config: AtanConfig, sample_rate_hz: float, name: str | None = None,
                 detection: faults.Detection = faults.Detection(), correction: correction_mod.Correction | None = None):
        import scipy.signal
        self.config = config
        self.corrector = correction_mod.corrector(correction, sample_rate_hz)
        self._diff = _Differentiator(sample_rate_hz, None)  # the velocity is low-passed already
        self.output = None
        self.name = name or config.kind
        self.sample_rate_hz = float(sample_rate_hz)
        self.detection = detection
        p = detection.params(sample_rate_hz)
        # no loop, so no tracking error: loss of tracking and false lock cannot happen
        p[faults.P_COS_LOT_SET] = p[faults.P_COS_LOT_CLEAR] = p[faults.P_COS_FALSE_LOCK] = -2.0
        self.fault_params = p
        nyquist = sample_rate_hz / 2.0
        expect(config.cutoff_hz < nyquist, "cutoff_hz", config.cutoff_hz, f"a cut-off below Nyquist ({nyquist} Hz)")
        self.sos = scipy.signal.butter(config.lowpass_order, config.cutoff_hz, fs=sample_rate_hz, output="sos")
        self.reset()

    def reset(self) -> None:
        self.unwrap_state = np.zeros(3)
        self.fault_state = faults.new_state()
        self.zi = np.zeros((self.sos.shape[0], 2))
        self.last_omega = 0.0
        if self.corrector is not None:
            self.corrector.reset()
        self._diff.reset()

    @property
    def state(self) -> dict:
        return {"previous_theta_rad": float(self.unwrap_state[0]), "filter_zi": self.zi.tolist(),
                "fault_state": self.fault_state.tolist()}

    def _lowpass(self, x: np.ndarray, zi: np.ndarray):
        """The Butterworth low-pass, state carried. One second-order section (the default order 2)
        goes through lfilter: the same recursion, at a fifth of sosfilt's per-call cost, which
        matters live, where each call filters the two samples of one frame. Longer cascades stay
        in second-order sections (sosfilt), which keeps them well conditioned."""
        import scipy.signal
        if self.sos.shape[0] == 1:
            y, z = scipy.signal.lfilter(self.sos[0, :3], self.sos[0, 3:], x, zi=zi[0])
            return y, z[None, :]
        return scipy.signal.sosfilt(self.sos, x, zi=zi)

    def _filter(self, raw: np.ndarray) -> np.ndarray:
        """Low-pass the raw velocity; NaN marks samples whose velocity is held (not filtered)."""
        held = np.isnan(raw)
        if not held.any():
            omega, self.zi = self._lowpass(raw, self.zi)
            if omega.size:
                self.last_omega = float(omega[-1])
            return omega
        omega = np.empty(raw.size)
        edges = np.flatnonzero(np.diff(held.astype(np.int8))) + 1
        for seg in np.split(np.arange(raw.size), edges):
            if held[seg[0]]:
                omega[seg] = self.last_omega
            else:
                omega[seg], self.zi = self._lowpass(raw[seg], self.zi)
                self.last_omega = float(omega[seg[-1]])
        return omega

    def coast(self, n: int) -> Estimates:
        """Estimates for ``n`` missing samples: position extrapolated at the held velocity. The
        unwrap state moves on with it, so the first real sample after the gap differences against
        where the rotor should be, not against the last sample before the gap."""
        n = int(n)
        if self.corrector is not None and n:
            self.corrector.gap()
        k = np.arange(1, n + 1)
        theta = np.asarray(math.pi - np.mod(math.pi - (self.unwrap_state[0] + self.last_omega * k / self.sample_rate_hz), 2 * math.pi))
        if n and self.unwrap_state[1] > 0.0:
            self.unwrap_state[0] = float(theta[-1])
        omega = np.full(n, self.last_omega)
        return Estimates(self._delay(theta, omega), omega, np.full(n, faults.FLAGS["COAST"], dtype=np.uint16), self._diff.run(omega))

    def process(self, y_s: np.ndarray, y_c: np.ndarray) -> Estimates:
        y_s = np.ascontiguousarray(y_s, dtype=np.float64)
        y_c = np.ascontiguousarray(y_c, dtype=np.float64)
        if self.corrector is not None:
            y_s, y_c = self.corrector.process(y_s, y_c)
        theta = np.empty(y_s.size)
        raw = np.empty(y_s.size)
        flags = np.empty(y_s.size, dtype=np.int64)
        kernels.atan_track(y_s, y_c, self.sample_rate_hz, self.unwrap_state, self.fault_params, self.fault_state, theta, raw, flags)
        omega = self._filter(raw)
        return Estimates(self._delay(theta, omega), omega, flags.astype(np.uint16), self._diff.run(omega))


class Demodulator(Protocol):
    """What every demodulator offers the rest of the project (live node, offline path, sweeps)."""

    name: str
    detection: faults.Detection
    started: bool  # a loop coasts a gap only once it has acquired; before that it holds

    def reset(self) -> None: ...

    def process(self, y_s: np.ndarray, y_c: np.ndarray) -> Estimates: ...

    def coast(self, n: int) -> Estimates: ...


def build_demodulator(config: DemodulatorConfig, sample_rate_hz: float, name: str | None = None,
                      detection: faults.Detection = faults.Detection(),
                      correction: correction_mod.Correction | None = None) -> Demodulator:
    """Make a fresh streaming demodulator for ``config`` with the shared fault ``detection`` and
    the shared envelope ``correction`` (None or one that changes nothing: none)."""
    if isinstance(config, AtanConfig):
        return AtanDemodulator(config, sample_rate_hz, name, detection, correction)
    return LoopDemodulator(config, sample_rate_hz, name, detection, correction)


def demodulate(config: DemodulatorConfig, y_s: np.ndarray, y_c: np.ndarray, sample_rate_hz: float,
               detection: faults.Detection = faults.Detection(), correction: correction_mod.Correction | None = None) -> Estimates:
    """Batch form: run a fresh demodulator over whole arrays."""
    return build_demodulator(config, sample_rate_hz, detection=detection, correction=correction).process(y_s, y_c)


def config_dict(config: DemodulatorConfig) -> dict:
    """The configuration as plain data (for reports, recordings and ``--json``)."""
    return asdict(config)


class DemodulatorBank:
    """Several demodulators fed the same samples, run in one compiled call per block
    (:func:`hil.core.kernels.track_bank`): what the live demodulator does with a tick's frames.
    ``process`` returns the estimates of every demodulator as rows, bit-identical to each one's own
    :meth:`~LoopDemodulator.process` on the same block (the same compiled recursions; the atan
    method's low-pass as scipy's ``lfilter`` computes its one section), which the tests hold;
    ``process_codes`` does the same from ADC codes, with the estimates as fixed-point counts too.

    The bank keeps the demodulators' parameters and state in one float row and one int row each
    (the ``kernels.BANK_*`` columns), and points each demodulator's state attributes at its part
    of its row, so ``process``, ``coast`` and ``reset`` on a demodulator itself stay valid between
    bank calls (a state array a demodulator replaced, as ``reset`` does, is taken in again on the
    next call). A bank it cannot run in one call (a loop of another order than 3, a low-pass of
    more than one section, an AD2S1210 output stage) runs its demodulators one by one.

    Correction: demodulators built with the same :class:`~hil.core.correction.Correction` have
    correctors in the same state as long as they are fed the same samples; the bank corrects each
    block once (the first one's corrector) and gives the others its state, and where their states
    differ (one was fed on its own) runs them one by one. ``acceleration``: each call also leaves
    every demodulator's acceleration in :attr:`alpha` (P, N), as its own ``process`` gives it.
    """

    def __init__(self, demods, acceleration: bool = False):
        self.demods = list(demods)
        self.acceleration = bool(acceleration)
        self.one_call = all((isinstance(d, LoopDemodulator) and d.x.size == 3 and d.output is None)
                            or (isinstance(d, AtanDemodulator) and d.sos.shape[0] == 1) for d in self.demods)
        self._correctors = [d.corrector for d in self.demods]
        if all(c is None for c in self._correctors):
            self._correctors = []
        elif any(c is None or c.correction != self._correctors[0].correction for c in self._correctors):
            self.one_call = False  # different corrections: each demodulator corrects its own samples
        self._atan = [(p, d) for p, d in enumerate(self.demods) if isinstance(d, AtanDemodulator)]
        self._loops = [d for d in self.demods if isinstance(d, LoopDemodulator)]
        self._differenced = [(p, d._diff) for p, d in enumerate(self.demods) if d._diff is not None]
        #: (demodulator, attribute) of every state array the bank keeps, and the arrays it pointed them at
        self._attrs = [(d, a) for d in self.demods
                       for a in (("x", "fault_state") if isinstance(d, LoopDemodulator) else ("unwrap_state", "fault_state", "zi"))]
        self._rows: list | None = None
        self._started = False  # every loop has taken its first sample
        self._none = np.empty((len(self.demods), 0))
        self._serials: list | None = None  # the correctors' serial numbers when the bank last put them in step
        self.alpha: np.ndarray | None = None

    def _adopted(self) -> bool:
        rows = self._rows
        return rows is not None and all(getattr(d, a) is r for (d, a), r in zip(self._attrs, rows))

    def _adopt(self) -> None:
        """Take every demodulator's parameters and state into the bank's rows, and point the
        demodulator's state attributes at them."""
        K = kernels
        P = len(self.demods)
        self.f = f = np.zeros((P, K.BANK_FLOATS))
        self.i = i = np.zeros((P, 2), np.int64)
        for p, d in enumerate(self.demods):
            f[p, K.BANK_FP:K.BANK_FS] = d.fault_params
            f[p, K.BANK_FS:K.BANK_FLOATS] = d.fault_state
            d.fault_state = f[p, K.BANK_FS:K.BANK_FLOATS]
            if isinstance(d, LoopDemodulator):
                i[p] = K.BANK_LOOP3, d.config.loop.mode
                f[p, K.BANK_PHI:K.BANK_PHI + 9] = d.discrete.phi.ravel()
                f[p, K.BANK_GAMMA:K.BANK_GAMMA + 3] = d.discrete.gamma
                f[p, K.BANK_SCALE] = d.config.loop.scale
                f[p, K.BANK_X:K.BANK_X + 3] = d.x
                d.x = f[p, K.BANK_X:K.BANK_X + 3]
            else:
                i[p] = K.BANK_ATAN, 0
                f[p, K.BANK_RATE] = d.sample_rate_hz
                f[p, K.BANK_UNWRAP:K.BANK_UNWRAP + 3] = d.unwrap_state
                d.unwrap_state = f[p, K.BANK_UNWRAP:K.BANK_UNWRAP + 3]
                f[p, K.BANK_B:K.BANK_B + 3], f[p, K.BANK_A:K.BANK_A + 3] = d.sos[0, :3], d.sos[0, 3:]
                f[p, K.BANK_ZI:K.BANK_ZI + 2] = d.zi[0]
                d.zi = f[p, K.BANK_ZI:K.BANK_ZI + 2].reshape(1, 2)
        self._rows = [getattr(d, a) for d, a in self._attrs]
        self._started = all(d.started for d in self._loops)

    def _before(self, y_s0: float, y_c0: float) -> None:
        """What each demodulator's own ``process`` does before a block: a loop's first sample
        starts it (from atan2 of that sample, as configured); the atan method's last output."""
        if not self._adopted():
            self._adopt()
        if not self._started:
            for d in self._loops:
                if not d.started:
                    if d.config.loop.init == "atan2":
                        d.x[0] = math.atan2(y_s0, y_c0)
                    d.started = True
            self._started = True
        for p, d in self._atan:
            self.f[p, kernels.BANK_LAST] = d.last_omega

    def _after(self) -> None:
        for p, d in self._atan:
            d.last_omega = float(self.f[p, kernels.BANK_LAST])

    def _in_step(self) -> bool:
        """Whether one corrector can correct the block for every demodulator: none was changed
        since the bank last put them in step (their serial numbers say so), or their states are
        equal."""
        c = self._correctors
        if not c or [x.serial for x in c] == self._serials:
            return True
        if all(x is c[0] or x.same_as(c[0]) for x in c[1:]):
            self._serials = [x.serial for x in c]
            return True
        return False

    def _correct(self, y_s: np.ndarray, y_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self._correctors
        if not c:
            return y_s, y_c
        y_s, y_c = c[0].process(y_s, y_c)
        for x in c[1:]:
            x.copy_state_from(c[0])
        self._serials = [x.serial for x in c]
        return y_s, y_c

    def _state2(self, n: int) -> np.ndarray:
        if not self.acceleration:
            return self._none
        self.alpha = np.empty((len(self.demods), n))
        return self.alpha

    def _alpha_rows(self, omega: np.ndarray) -> None:
        """The accelerations the kernel does not leave: the differenced velocities."""
        if self.acceleration:
            for p, diff in self._differenced:
                diff.run(omega[p], self.alpha[p])

    def process(self, y_s: np.ndarray, y_c: np.ndarray, out: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta (P, N), omega (P, N), flags (P, N) uint16): row p is ``demods[p].process(y_s, y_c)``.
        ``out``: three such arrays to write into instead (views of larger arrays will do), returned."""
        y_s = np.ascontiguousarray(y_s, dtype=np.float64)
        y_c = np.ascontiguousarray(y_c, dtype=np.float64)
        P, n = len(self.demods), y_s.size
        if out is None:
            out = (np.empty((P, n)), np.empty((P, n)), np.empty((P, n), np.uint16))
        theta, omega, flags = out
        if not self.one_call or not self._in_step():
            if self.acceleration:
                self.alpha = np.zeros((P, n))
            for p, d in enumerate(self.demods):
                e = d.process(y_s, y_c)
                theta[p], omega[p], flags[p] = e.theta_rad, e.omega_rad_s, e.flags
                if self.acceleration and e.alpha_rad_s2 is not None:
                    self.alpha[p] = e.alpha_rad_s2
            return out
        if n:
            y_s, y_c = self._correct(y_s, y_c)
            self._before(float(y_s[0]), float(y_c[0]))
            kernels.track_bank(y_s, y_c, self.f, self.i, theta, omega, flags, self._state2(n))
            self._after()
            self._alpha_rows(omega)
            if self._correctors and self._correctors[0].delay_s:
                theta[:] = correction_mod.shift_back(theta, omega, self._correctors[0].delay_s)
        return out

    def process_codes(self, fields: np.ndarray, rows: np.ndarray, ispec: np.ndarray, fspec: np.ndarray, ints_out, est_out, flags_out,
                      fixed_out, pair_flags_out, clip_out) -> int:
        """:func:`hil.core.kernels.track_bank_codes`: the frames ``rows`` of decoded ADC codes
        ``fields`` to volts, through the bank, into the given outputs (see there; ``ispec`` and
        ``fspec`` name the code columns, the first sample, the ADC and the fixed-point LSBs).
        Returns how many samples carry a detector flag. Bit-identical to :meth:`process` on the
        same volts (tested). A bank with correction, or one run one by one, converts the codes
        here and calls :meth:`process`."""
        if not rows.size:
            return 0
        if not self.one_call or self._correctors:
            return self._process_codes_stepwise(fields, rows, ispec, fspec, ints_out, est_out, flags_out, fixed_out, pair_flags_out, clip_out)
        r0 = int(rows[0])
        mid, lsb = int(ispec[5]), float(fspec[0])
        self._before(float(int(fields[r0, ispec[0]]) - mid) * lsb, float(int(fields[r0, ispec[2]]) - mid) * lsb)
        flagged = kernels.track_bank_codes(fields, rows, ispec, fspec, self.f, self.i, ints_out, est_out, flags_out, fixed_out,
                                           pair_flags_out, clip_out, self._state2(2 * rows.size))
        self._after()
        self._alpha_rows(est_out[1])
        return int(flagged)

    def _process_codes_stepwise(self, fields, rows, ispec, fspec, ints_out, est_out, flags_out, fixed_out, pair_flags_out, clip_out) -> int:
        n = 2 * rows.size
        y_s, y_c = np.empty(n), np.empty(n)
        kernels.codes_to_volts(fields, rows, ispec, fspec, ints_out, clip_out, y_s, y_c)
        self.process(y_s, y_c, out=(est_out[0], est_out[1], flags_out))
        return int(kernels.estimates_out(est_out, flags_out, fspec, rows.size, fixed_out, pair_flags_out))
