"""The board's C firmware (firmware_stub/src/board.c) on the host HAL, driven from Python by ctypes.

:class:`BoardFirmware` is the firmware as a black box with the board's hardware on the outside:
CAN frames in and out, ADC codes in at each sample interrupt, a microsecond clock, and the sample
timer the firmware starts and stops. Everything on the wire is packed and unpacked by the
cantools-generated C; this module moves bytes, it never packs them.

The host HAL is global (as a board's hardware is), so one :class:`BoardFirmware` exists per process
and build at a time; a second one is refused until the first is closed. ``c28x_model=True`` runs
the C28x-model build (:mod:`hil.board.firmware`: 8-bit types 16 bits wide), a separate library
with its own HAL, so one of each may run side by side; its frames reach Python as real bytes.
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np

from hil.board import firmware
from hil.board.float32 import FaultThresholds, LoopCoeffs
from hil.errors import HilError

MAX_DLC = 8
_TX_BATCH = 1024
_U16P = np.ctypeslib.ndpointer(dtype=np.uint16, flags="C_CONTIGUOUS")
_U8P = np.ctypeslib.ndpointer(dtype=np.uint8, flags="C_CONTIGUOUS")
_F32P = np.ctypeslib.ndpointer(dtype=np.float32, flags="C_CONTIGUOUS")
_lock = threading.Lock()
_open: set[bool] = set()  # the builds (c28x_model) with a BoardFirmware open


def _typed(lib: ctypes.CDLL) -> ctypes.CDLL:
    if getattr(lib, "_hil_board_typed", False):
        return lib
    P = ctypes.c_void_p
    sig = {
        "hil_board_sizeof": ([], ctypes.c_uint32),
        "hil_board_init": ([P], None),
        "hil_board_set_loop": ([P, ctypes.POINTER(LoopCoeffs)], None),
        "hil_board_set_detection": ([P, ctypes.POINTER(FaultThresholds)], None),
        "hil_board_poll": ([P], None),
        "host_hal_reset": ([], None),
        "host_set_time_us": ([ctypes.c_uint32], None),
        "host_can_set_connected": ([ctypes.c_int32], None),
        "host_can_rx_push": ([ctypes.c_uint16, _U8P, ctypes.c_uint32], ctypes.c_int32),
        "host_can_tx_pop": ([_U16P, _U8P, _U8P, ctypes.c_uint32], ctypes.c_uint32),
        "host_can_tx_wide_bytes": ([], ctypes.c_uint32),
        "host_sizeof_uint8": ([], ctypes.c_uint32),
        "host_timer_rate_hz": ([], ctypes.c_uint32),
        "host_timer_running": ([], ctypes.c_int32),
        "host_envelope_crc": ([_U8P], ctypes.c_uint32),
        "host_board_run": ([P, _U16P, _U16P, ctypes.c_uint32, ctypes.c_int32, _F32P, _F32P], ctypes.c_uint32),
    }
    for name, (args, res) in sig.items():
        f = getattr(lib, name)
        f.argtypes, f.restype = args, res
    lib._hil_board_typed = True
    return lib


class BoardFirmware:
    """One instance of the board firmware with its host HAL. Use as a context manager (or close())."""

    def __init__(self, c28x_model: bool = False):
        self.c28x_model = bool(c28x_model)
        with _lock:
            if self.c28x_model in _open:
                raise HilError("board firmware: expected one board per process (the HAL is global), but one is already open")
            _open.add(self.c28x_model)
        try:
            self._lib = _typed(firmware.load(c28x_model=self.c28x_model))
        except BaseException:
            with _lock:
                _open.discard(self.c28x_model)
            raise
        self._lib.host_hal_reset()
        self._state = ctypes.create_string_buffer(self._lib.hil_board_sizeof())
        self._ptr = ctypes.cast(self._state, ctypes.c_void_p)
        self._lib.hil_board_init(self._ptr)
        self._ids = np.empty(_TX_BATCH, dtype=np.uint16)
        self._dlcs = np.empty(_TX_BATCH, dtype=np.uint8)
        self._data = np.empty(_TX_BATCH * MAX_DLC, dtype=np.uint8)
        self._closed = False

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            with _lock:
                _open.discard(self.c28x_model)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- the board's inputs ---------------------------------------------------------------------
    def set_time_us(self, now_us: int) -> None:
        """What hal_time_us returns from now on (wraps at 2^32)."""
        self._lib.host_set_time_us(int(now_us) & 0xFFFFFFFF)

    def receive(self, frame_id: int, data: bytes) -> bool:
        """Queue a frame for the board (it reads it at the next poll); False if its queue is full
        or the frame is longer than classic CAN allows."""
        if len(data) > MAX_DLC:
            return False
        buf = np.zeros(MAX_DLC, dtype=np.uint8)
        buf[:len(data)] = np.frombuffer(bytes(data), dtype=np.uint8)
        return self._lib.host_can_rx_push(frame_id, buf, len(data)) == 0

    def set_connected(self, connected: bool) -> None:
        """False: every send fails, as on a bus where nobody acknowledges."""
        self._lib.host_can_set_connected(1 if connected else 0)

    def set_detection(self, thresholds: FaultThresholds | None) -> None:
        """The fault supervisor's thresholds for the loop set by :meth:`set_loop` (None: the bare loop)."""
        self._lib.hil_board_set_detection(self._ptr, None if thresholds is None else ctypes.byref(thresholds))

    def set_loop(self, coeffs: LoopCoeffs | None) -> None:
        """Run the float32 tracking loop on board (None: stop running it)."""
        self._lib.hil_board_set_loop(self._ptr, None if coeffs is None else ctypes.byref(coeffs))

    # --- running it -----------------------------------------------------------------------------
    def poll(self) -> None:
        """The firmware's main loop once: control frames, heartbeat and status when due."""
        self._lib.hil_board_poll(self._ptr)

    @property
    def sampling(self) -> bool:
        """True while the firmware has the sample timer running."""
        return bool(self._lib.host_timer_running())

    @property
    def wide_bytes(self) -> int:
        """Payload bytes the firmware handed to hal_can_send with bits above bit 7 set (only
        possible in the C28x-model build, and a bug there: the eCAN's data field is 8 bits)."""
        return int(self._lib.host_can_tx_wide_bytes())

    @property
    def uint8_size(self) -> int:
        """sizeof(uint8_t) in the firmware as built: 1, or 2 in the C28x-model build."""
        return int(self._lib.host_sizeof_uint8())

    @property
    def sample_rate_hz(self) -> int:
        """The rate the firmware last started the sample timer at (0 before the first start)."""
        return int(self._lib.host_timer_rate_hz())

    def run_samples(self, code_sin, code_cos, main_loop: bool = True) -> tuple[int, np.ndarray, np.ndarray]:
        """Sample interrupts with these ADC codes while the timer runs: (samples taken, on-board
        theta_hat, omega_hat of each taken sample, float32 as computed on board).

        Between two interrupts the main loop sends what the interrupt queued (``hil_board_drain``),
        as on a board whose main loop spins between samples; ``main_loop=False`` starves it, so
        the interrupt's ring fills (and the run's end waits for the next poll)."""
        s = np.ascontiguousarray(code_sin, dtype=np.uint16)
        c = np.ascontiguousarray(code_cos, dtype=np.uint16)
        th = np.zeros(s.size, dtype=np.float32)
        om = np.zeros(s.size, dtype=np.float32)
        n = int(self._lib.host_board_run(self._ptr, s, c, s.size, 1 if main_loop else 0, th, om))
        return n, th[:n], om[:n]

    def envelope_crc(self, data: bytes) -> int:
        """The firmware's ENVELOPE CRC (hil_envelope_crc) of an 8-byte payload: what it puts in byte 0."""
        if len(data) != MAX_DLC:
            raise ValueError(f"ENVELOPE payload: expected {MAX_DLC} bytes, but got {len(data)}")
        return int(self._lib.host_envelope_crc(np.frombuffer(bytes(data), dtype=np.uint8).copy()))

    def sent(self) -> list[tuple[int, bytes]]:
        """The frames the firmware has sent since the last call, as (id, payload of dlc bytes)."""
        out = []
        while True:
            n = int(self._lib.host_can_tx_pop(self._ids, self._dlcs, self._data, _TX_BATCH))
            for i in range(n):
                d = int(self._dlcs[i])
                out.append((int(self._ids[i]), self._data[i * MAX_DLC:i * MAX_DLC + d].tobytes()))
            if n < _TX_BATCH:
                return out
