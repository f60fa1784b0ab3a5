"""The board's single-precision tracking loops (firmware_stub/src/tracking_loop.c), driven from Python.

:class:`Float32Loop` has the interface of :class:`hil.core.demodulators.LoopDemodulator`
(``process(y_s, y_c) -> Estimates``, ``reset()``, ``state``) but runs the C float32 code the board
runs. Its coefficients are the host's: :func:`coefficients` takes phi and gamma from
:func:`hil.core.loops.discretize` (float64) and rounds them to float32, exactly what
:func:`coefficients_header` writes into a header for a board build.

The board runs the host's fault supervisor too (firmware_stub/src/fault_supervisor.c, the logic of
:mod:`hil.core.faults` in float32): :class:`Float32Loop` runs it with the :class:`Detection` it is
given, as :class:`hil.core.demodulators.LoopDemodulator` does, and returns the C's flags;
:func:`thresholds` is that table in float32 and :func:`coefficients_header` writes it into the
header as ``HIL_DETECTION``. ``detection=BARE`` runs the bare loop, which :func:`reference_loop`
(the host's float64 loop with the same switch) compares against.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

from hil.board import firmware
from hil.core import faults
from hil.core.demodulators import (
    Estimates,
    LoopDemodulator,
    Type2Config,
    Type3Config,
)
from hil.core.faults import Detection
from hil.errors import expect

INIT_ZERO, INIT_ATAN2 = 0, 1

#: no fault supervisor: the loop's recursion alone
BARE = Detection(enabled=False)


class LoopCoeffs(ctypes.Structure):
    """``hil_loop_coeffs_t``."""

    _fields_ = [
        ("phi", (ctypes.c_float * 3) * 3),
        ("gamma", ctypes.c_float * 3),
        ("mode", ctypes.c_int32),
        ("scale", ctypes.c_float),
        ("init", ctypes.c_int32),
    ]


class FaultThresholds(ctypes.Structure):
    """``hil_fault_thresholds_t``."""

    _fields_ = [
        ("enabled", ctypes.c_int32),
        ("los_set_v", ctypes.c_float),
        ("los_clear_v", ctypes.c_float),
        ("dos_overrange_v", ctypes.c_float),
        ("dos_mismatch_v", ctypes.c_float),
        ("cos_lot_set", ctypes.c_float),
        ("cos_lot_clear", ctypes.c_float),
        ("overspeed_rad_s", ctypes.c_float),
        ("clip_v", ctypes.c_float),
        ("cos_false_lock", ctypes.c_float),
        ("false_lock_samples", ctypes.c_uint32),
    ]


class SupervisorState(ctypes.Structure):
    """``hil_supervisor_t``."""

    _fields_ = [
        ("los", ctypes.c_int32),
        ("lot", ctypes.c_int32),
        ("false_lock_n", ctypes.c_uint32),
        ("peak_s", ctypes.c_float),
        ("peak_c", ctypes.c_float),
        ("turned", ctypes.c_float),
        ("mismatch", ctypes.c_int32),
        ("last_step", ctypes.c_float),
    ]


class LoopState(ctypes.Structure):
    """``hil_loop_t``."""

    _fields_ = [("c", LoopCoeffs), ("x", ctypes.c_float * 3), ("started", ctypes.c_int32), ("det", FaultThresholds),
                ("sup", SupervisorState)]


_F32P = np.ctypeslib.ndpointer(dtype=np.float32, flags="C_CONTIGUOUS")
_U16P = np.ctypeslib.ndpointer(dtype=np.uint16, flags="C_CONTIGUOUS")


def board_runs(config) -> bool:
    """Whether the board's C runs this demodulator: the three-state loops (type II, and type III of
    order 3); the arctangent method and longer prototypes run on the host only."""
    return isinstance(config, Type2Config) or (isinstance(config, Type3Config) and config.order == 3)


def reference_loop(config: Type2Config | Type3Config, sample_rate_hz: float, detection: Detection = BARE) -> LoopDemodulator:
    """The host's float64 loop doing exactly the board's recursion: by default the bare loop; with
    ``detection``, the fault supervisor as well (then it is :class:`Float32Loop` with the same
    ``detection`` in float64)."""
    return LoopDemodulator(config, sample_rate_hz, detection=detection)


def _lib(c28x_model: bool = False) -> ctypes.CDLL:
    lib = firmware.load(c28x_model=c28x_model)
    if not getattr(lib, "_hil_loop_typed", False):
        lib.hil_loop_init.argtypes = [ctypes.POINTER(LoopState), ctypes.POINTER(LoopCoeffs)]
        lib.hil_loop_init.restype = None
        lib.hil_loop_reset.argtypes = [ctypes.POINTER(LoopState)]
        lib.hil_loop_reset.restype = None
        lib.hil_loop_set_detection.argtypes = [ctypes.POINTER(LoopState), ctypes.POINTER(FaultThresholds)]
        lib.hil_loop_set_detection.restype = None
        lib.hil_loop_process.argtypes = [ctypes.POINTER(LoopState), _F32P, _F32P, ctypes.c_uint32, _F32P, _F32P, _U16P]
        lib.hil_loop_process.restype = None
        lib.hil_loop_sizeof.argtypes = []
        lib.hil_loop_sizeof.restype = ctypes.c_uint32
        size = lib.hil_loop_sizeof()
        if size != ctypes.sizeof(LoopState):
            raise firmware.FirmwareBuildError(f"hil_loop_t: expected {ctypes.sizeof(LoopState)} bytes (LoopState), but the "
                                              f"firmware's is {size}: the ctypes mirror is out of step with tracking_loop.h")
        lib._hil_loop_typed = True
    return lib


def coefficients(config: Type2Config | Type3Config, sample_rate_hz: float) -> LoopCoeffs:
    """The float32 coefficients of a three-state loop, discretised on the host in float64."""
    ref = reference_loop(config, sample_rate_hz)  # the host's own discretisation and checks
    order = ref.discrete.loop.order
    expect(order == 3, "order", order, "a three-state loop (type II or type III, order 3) for the board")
    c = LoopCoeffs()
    for i in range(3):
        c.gamma[i] = float(ref.discrete.gamma[i])
        for j in range(3):
            c.phi[i][j] = float(ref.discrete.phi[i, j])
    opts = config.loop
    c.mode = opts.mode
    c.scale = opts.scale
    c.init = INIT_ATAN2 if opts.init == "atan2" else INIT_ZERO
    return c


def thresholds(detection: Detection) -> FaultThresholds:
    """The board's float32 fault thresholds for ``detection`` (a scenario's ``[detection]``): the
    values of :meth:`Detection.params`, the angles as their cosines computed in float64, each
    rounded once to float32."""
    p = detection.params(1.0)  # the rate only sets P_PERIOD, which the loops' supervisor does not read
    t = FaultThresholds()
    t.enabled = 1 if detection.enabled else 0
    t.los_set_v, t.los_clear_v = p[faults.P_LOS_SET], p[faults.P_LOS_CLEAR]
    t.dos_overrange_v, t.dos_mismatch_v = p[faults.P_OVERRANGE], p[faults.P_MISMATCH]
    t.cos_lot_set, t.cos_lot_clear = p[faults.P_COS_LOT_SET], p[faults.P_COS_LOT_CLEAR]
    t.overspeed_rad_s, t.clip_v = p[faults.P_OVERSPEED], p[faults.P_CLIP]
    t.cos_false_lock = p[faults.P_COS_FALSE_LOCK]
    t.false_lock_samples = int(p[faults.P_FALSE_LOCK_N])
    return t


class Float32Loop:
    """The C float32 loop as a streaming demodulator (state carried across calls), with the board's
    fault supervisor configured by ``detection`` as :class:`LoopDemodulator` is (``BARE``: none);
    ``c28x_model`` runs it from the C28x-model build (:mod:`hil.board.firmware`)."""

    def __init__(self, config: Type2Config | Type3Config, sample_rate_hz: float, name: str | None = None,
                 c28x_model: bool = False, detection: Detection = Detection()):
        self.config = config
        self.name = name or f"{config.kind}_f32"
        self.sample_rate_hz = float(sample_rate_hz)
        self.detection = detection
        self.coeffs = coefficients(config, sample_rate_hz)
        self.thresholds = thresholds(detection)
        self._lib = _lib(c28x_model)
        self._loop = LoopState()
        self._lib.hil_loop_init(ctypes.byref(self._loop), ctypes.byref(self.coeffs))
        self._lib.hil_loop_set_detection(ctypes.byref(self._loop), ctypes.byref(self.thresholds))

    def reset(self) -> None:
        self._lib.hil_loop_reset(ctypes.byref(self._loop))

    @property
    def state(self) -> dict:
        x = [float(v) for v in self._loop.x]
        sup = {name: getattr(self._loop.sup, name) for name, _ in SupervisorState._fields_}
        return {"theta_hat_rad": x[0], "omega_hat_rad_s": x[1], "x": x, "started": bool(self._loop.started), "fault_state": sup}

    def process(self, y_s, y_c) -> Estimates:
        """Estimates and fault flags for a block of envelope samples (volts, rounded to float32 as
        the board holds them)."""
        ys = np.ascontiguousarray(y_s, dtype=np.float32)
        yc = np.ascontiguousarray(y_c, dtype=np.float32)
        expect(ys.shape == yc.shape and ys.ndim == 1, "y_s, y_c", (ys.shape, yc.shape), "two 1-D arrays of one length")
        th = np.empty(ys.size, dtype=np.float32)
        om = np.empty(ys.size, dtype=np.float32)
        flags = np.empty(ys.size, dtype=np.uint16)
        self._lib.hil_loop_process(ctypes.byref(self._loop), ys, yc, ys.size, th, om, flags)
        return Estimates(th.astype(np.float64), om.astype(np.float64), flags)


def _c_float(v: float) -> str:
    """A float32 value as a C literal that reads back to the same float32 (9 significant digits)."""
    f = float(np.float32(v))
    expect(math.isfinite(f), "coefficient", v, "a finite float32")
    return f"{f:.9g}f" if ("e" in f"{f:.9g}" or "." in f"{f:.9g}") else f"{f:.9g}.0f"


def coefficients_header(configs: dict, sample_rate_hz: float, source: str = "", detection: Detection = Detection()) -> str:
    """C header text defining one ``const hil_loop_coeffs_t HIL_LOOP_<NAME>`` per loop in ``configs``
    and ``const hil_fault_thresholds_t HIL_DETECTION``, the supervisor's thresholds for
    ``detection`` (the scenario's ``[detection]``), for ``hil_loop_set_detection``."""
    lines = [
        "/* Generated by `hil firmware coefficients`: do not edit. */",
        f"/* {source} at {sample_rate_hz:g} Hz: phi, gamma = hil.core.loops.discretize (float64), rounded to float32. */",
        "#ifndef HIL_LOOP_COEFFS_H",
        "#define HIL_LOOP_COEFFS_H",
        "",
        '#include "tracking_loop.h"',
        "",
        f"#define HIL_LOOP_SAMPLE_RATE_HZ {_c_float(sample_rate_hz)}",
        "",
    ]
    for name, cfg in configs.items():
        c = coefficients(cfg, sample_rate_hz)
        ident = "".join(ch if ch.isalnum() else "_" for ch in name).upper()
        phi = ", ".join("{" + ", ".join(_c_float(c.phi[i][j]) for j in range(3)) + "}" for i in range(3))
        gamma = ", ".join(_c_float(c.gamma[i]) for i in range(3))
        lines += [
            f"/* {name}: {cfg.kind}, normalization {cfg.loop.normalization}, init {cfg.loop.init} */",
            f"static const hil_loop_coeffs_t HIL_LOOP_{ident} = {{",
            f"    {{{phi}}},",
            f"    {{{gamma}}},",
            f"    {c.mode}, {_c_float(c.scale)}, {c.init}",
            "};",
            "",
        ]
    t = thresholds(detection)
    lines += [
        "/* fault supervisor: the [detection] thresholds (hil.core.faults.Detection), angles as cosines (float64), rounded to float32 */",
        "static const hil_fault_thresholds_t HIL_DETECTION = {",
        *(f"    .{name} = {_c_float(getattr(t, name)) if kind is ctypes.c_float else str(getattr(t, name)) + ('u' if kind is ctypes.c_uint32 else '')},"
          for name, kind in FaultThresholds._fields_),
        "};",
        "",
        "#endif /* HIL_LOOP_COEFFS_H */",
        "",
    ]
    return "\n".join(lines)


#: float32 unit roundoff: every float32 operation's relative error is at most this
UNIT_ROUNDOFF_F32 = 2.0**-24


def float32_deviation_bound(config: Type2Config | Type3Config, sample_rate_hz: float, amplitude_v: float,
                            x_abs_max, y_abs_max_v: float) -> tuple[float, float]:
    """Worst-case |float32 - float64| of (theta_hat rad, omega_hat rad/s) for a loop in lock.

    Model (linearised about the float64 trajectory, valid while the two differ by far less than a
    radian): each sample the float32 recursion adds a rounding error r_k to the state and the
    deviation d obeys d_(k+1) = A d_k + r_k with A = phi - g gamma e0^T the closed-loop matrix
    (g the detector gain at amplitude_v), so |d| <= sum_k |C A^k| |r|, an l1 bound:
      - state update x_i <- gamma_i e + sum_j phi_ij x_j: three additions rounded at |x_i|
        (3 u max|x_i|) plus the float32 rounding of the coefficients (u sum_j |phi_ij| max|x_j|
        + u |gamma_i| max|e|);
      - phase detector e = y_s cos x0 - y_c sin x0: inputs, sin/cos (1 ulp), two products and a
        difference, at most 5 u (|y_s| + |y_c|), entering through gamma.
    ``x_abs_max`` = max |x_i| over the run (float64 reference), ``y_abs_max_v`` = max |y_s| + |y_c|.
    The dominant term is theta's rounding (|x0| up to pi), which the loop sees as a velocity bias of
    up to ~u pi fs; it is why omega differs by ~1e-3 rad/s while theta differs by ~1e-6 rad.
    """
    u = UNIT_ROUNDOFF_F32
    ref = reference_loop(config, sample_rate_hz)
    phi, gamma = ref.discrete.phi, ref.discrete.gamma
    g = config.loop.detector_gain(amplitude_v)
    a_cl = phi - g * np.outer(gamma, np.eye(3)[0])
    xm = np.abs(np.asarray(x_abs_max, dtype=float))
    e_max = float(y_abs_max_v)
    if config.loop.mode == 1:
        e_max *= config.loop.scale
    elif config.loop.mode == 2:
        e_max = 1.0

    def l1(b):
        # sum_k |(A^k b)[0:2]| until the impulse response has died out (the loop is stable)
        v, s = np.array(b, dtype=float), np.zeros(2)
        for _ in range(1_000_000):
            s += np.abs(v[:2])
            v = a_cl @ v
            if not np.any(np.abs(v) > 1e-15 * np.max(np.abs(b))):
                break
        return s

    total = np.zeros(2)
    for i in range(3):
        r_i = 3 * u * xm[i] + u * float(np.abs(phi[i]) @ xm) + u * abs(gamma[i]) * e_max
        total += l1(np.eye(3)[i]) * r_i
    if config.loop.mode == 2:  # normalised detector: |e| <= 1, a few more roundings (sqrt, divide)
        det = 8 * u
    else:
        det = 5 * u * y_abs_max_v * (config.loop.scale if config.loop.mode == 1 else 1.0)
    total += l1(gamma) * det
    return float(total[0]), float(total[1])


def agreement(scn, names=None) -> dict:
    """Float32 (board C) against float64 (host) over a scenario, both bare loops (no supervisor): per
    loop, the largest deviations of theta_hat and omega_hat and the rounding bound they must stay within."""
    from hil import offline
    from hil.core.metrics import wrap_pi

    s = offline.simulate(scn)
    out = {}
    for name, cfg in scn.demodulators.items():
        if (names and name not in names) or not board_runs(cfg):
            continue
        d = reference_loop(cfg, scn.sample_rate_hz)
        ref = d.process(s.y_s, s.y_c)
        d.reset()
        xmax = np.zeros(3)
        for k in range(s.y_s.size):  # sample by sample, for the state magnitudes of the bound
            d.process(s.y_s[k:k + 1], s.y_c[k:k + 1])
            xmax = np.maximum(xmax, np.abs(d.x))
        xmax[0] = math.pi
        f32 = Float32Loop(cfg, scn.sample_rate_hz, detection=BARE).process(s.y_s, s.y_c)
        y_max = float(np.max(np.abs(s.y_s)) + np.max(np.abs(s.y_c)))
        b_th, b_om = float32_deviation_bound(cfg, scn.sample_rate_hz, scn.resolver.amplitude_v, xmax, y_max)
        d_th = float(np.max(np.abs(wrap_pi(ref.theta_rad - f32.theta_rad))))
        d_om = float(np.max(np.abs(ref.omega_rad_s - f32.omega_rad_s)))
        out[name] = {"kind": cfg.kind, "max_theta_dev_rad": d_th, "max_omega_dev_rad_s": d_om,
                     "bound_theta_rad": b_th, "bound_omega_rad_s": b_om, "within_bound": d_th <= b_th and d_om <= b_om}
    return out
