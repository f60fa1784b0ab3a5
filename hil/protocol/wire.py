"""The wire: protocols/hil.dbc read with cantools (the only module that imports cantools).

Everything that turns values into frame payloads or back goes through the DBC here: no byte is
packed by hand anywhere in the project. Also here: the angle/velocity quantisation the DBC implies
(so tests can compare wire values with offline values exactly), the JSON schemas of the decoded
messages (for MCAP/Foxglove). The bus load the DBC's messages make is :mod:`hil.protocol.busload`.

Frame payloads are ``bytes``; frame ids are 11-bit standard ids. Times are integer nanoseconds.
"""

from __future__ import annotations

import functools
import struct
from pathlib import Path
from typing import NamedTuple

import cantools
import cantools.autosar.end_to_end
import numpy as np

from hil import resources
from hil.errors import UsageError

DBC_PATH = resources.dbc_path()

#: node ids (HEARTBEAT_NODE = 0x700 + id, STATUS_NODE = 0x720 + id; CtlTarget values)
NODE_IDS = {"SIM": 1, "BOARD": 2, "DEMOD": 3, "LOGGER": 4, "BENCH": 5}
STATES = {"BOOT": 0, "READY": 1, "RUNNING": 2, "STOPPED": 3, "FAULT": 4}
STATE_NAMES = {v: k for k, v in STATES.items()}
COMMANDS = {"NOP": 0, "START": 1, "STOP": 2, "CONFIGURE": 3, "RESET": 4}
FAULTS = {"PACING_OVERRUN": 1, "RX_LOSS": 2, "BUS_ERROR": 4, "CONFIG_ERROR": 8, "TX_OVERFLOW": 16, "RX_OVERFLOW": 32}
EST_FLAGS = {"VALID": 1, "GAP": 2, "OUT_OF_ORDER": 4, "ADC_CLIP": 8, "REINIT": 16, "COAST": 32}
#: EstFaults bits: the fault detector's per-sample flags (hil.core.faults.FLAGS) carried on the wire,
#: OR of the frame's two samples. COAST is not here: it is EstStatus bit COAST.
EST_FAULTS = {"LOS": 1, "DOS_OVERRANGE": 2, "DOS_MISMATCH": 4, "LOT": 8, "CLIP": 16, "OVERSPEED": 32,
              "FALSE_LOCK": 64, "REACQUIRED": 128}
STATUS_PAGES = {"TX": 0, "RX": 1, "LOSS": 2, "LATENCY": 3, "PACING": 4}  # every node's STATUS
STATUS_PAGE_FAULTS = 5  # STATUS_DEMOD only: fault detector counts
STATUS_PAGE_RXQ = 6  # bench nodes (SIM, DEMOD, LOGGER): receive-buffer drops
STATUS_PAGE_INTEGRITY = 7  # STATUS_DEMOD only: ENVELOPE frames corrupt, unconfirmed, reordered
CTL_FLAG_TRUTH = 1

SAMPLES_PER_ENVELOPE = 2
#: the board sends ESTIMATE_BOARD after every this-many ENVELOPE frames (firmware_stub/include/board.h)
BOARD_ESTIMATE_EVERY = 50
ENVELOPE = "ENVELOPE"
TRUTH = "TRUTH"
CONTROL = "CONTROL"
MAX_ESTIMATE_SLOTS = 8


@functools.cache
def database(path: str | None = None):
    """The loaded DBC (cached). ``path`` defaults to protocols/hil.dbc."""
    p = Path(path) if path else DBC_PATH
    try:
        return cantools.database.load_file(str(p), strict=True)
    except (OSError, cantools.database.Error) as e:
        raise UsageError(f"dbc: expected a loadable DBC file, but got {str(p)!r} ({e})") from None


@functools.cache
def dbc_text() -> str:
    return DBC_PATH.read_text()


_own_dbc_text = dbc_text  # for the functions below whose argument has that name


def message(name: str):
    return database().get_message_by_name(name)


@functools.cache
def covered_bytes(name: str, leave_out: tuple = ()) -> int:
    """How many payload bytes from the first the signals of message ``name`` cover, but for
    those named in ``leave_out``: its length, or less where it ends in bytes no signal uses (the
    ESTIMATE frames' FD padding)."""
    msg = message(name)
    ends = [(s.start + s.length - 1) // 8 + 1 if s.byte_order == "little_endian" else msg.length for s in msg.signals
            if s.name not in leave_out]
    return min(msg.length, max(ends, default=msg.length))


def first_byte(name: str, leave_out: tuple = ()) -> int:
    """The first payload byte the signals of message ``name`` touch, but for those named in
    ``leave_out`` (where rows that hold only those signals can start)."""
    msg = message(name)
    starts = [s.start // 8 if s.byte_order == "little_endian" else 0 for s in msg.signals if s.name not in leave_out]
    return min(starts, default=0)


def frame_id(name: str) -> int:
    return message(name).frame_id


def estimate_name(slot: int) -> str:
    return f"ESTIMATE_{slot}"


def heartbeat_name(node: str) -> str:
    return f"HEARTBEAT_{node}"


def status_name(node: str) -> str:
    return f"STATUS_{node}"


def is_fd(name: str) -> bool:
    return bool(message(name).is_fd)


def encode(name: str, values: dict, scaling: bool = True, strict: bool = True) -> bytes:
    """Payload of message ``name`` (physical values; raw integers when ``scaling`` is False).
    ``strict=False`` skips cantools' range checks: only for the hot paths below, whose raw values
    are in range by construction (masked counters, codes 0..4095, wrapped or saturated int32)."""
    return bytes(message(name).encode(values, scaling=scaling, strict=strict))


@functools.cache
def _by_id():
    return {m.frame_id: m for m in database().messages}


def lookup(frame_id_: int):
    """The cantools message for a frame id, or None when the DBC does not define it."""
    return _by_id().get(frame_id_)


def unknown_id(frame_id_: int, extended: bool = False) -> bool:
    """True for a frame that is no message of the DBC: an id it does not define, or any 29-bit id
    (the DBC's are all 11-bit). What every receiver counts as "unknown", live and in a recording."""
    return bool(extended) or frame_id_ not in _by_id()


def decode(frame_id_: int, data: bytes, scaling: bool = True) -> tuple[str, dict] | None:
    """(message name, signal values) of a frame, or None when the id is not in the DBC or the
    payload does not decode (e.g. a STATUS page number the DBC does not define). Values are
    physical floats (raw integers when ``scaling`` is False); choices are not decoded; a short
    payload gives the signals it holds."""
    m = _by_id().get(frame_id_)
    if m is None:
        return None
    try:
        return m.name, m.decode(bytes(data), decode_choices=False, scaling=scaling, allow_truncated=True)
    except (cantools.database.DecodeError, ValueError, KeyError, IndexError):
        return None


#: the PC-side nodes whose HEARTBEAT and STATUS need not share the board's bus (SIM stays on it:
#: it plays the board, and what tests a board tests it too)
PC_NODES = ("DEMOD", "LOGGER", "BENCH")


def bench_internal_ids() -> frozenset:
    """Ids that stay off the board's bus when a separate internal bus is configured: the CAN FD
    streams (TRUTH, ESTIMATE_k) and the PC nodes' HEARTBEAT and STATUS (on the board's 1 Mbit/s
    bus they would push it past its 70 % budget: ``hil protocol``)."""
    return frozenset([frame_id(TRUTH)] + [frame_id(estimate_name(k)) for k in range(MAX_ESTIMATE_SLOTS)]
                     + [frame_id(f(n)) for n in PC_NODES for f in (heartbeat_name, status_name)])


# --- quantisation the DBC implies -------------------------------------------------------------

def _scale(name: str, signal: str) -> float:
    return message(name).get_signal_by_name(signal).scale


@functools.cache
def angle_lsb_rad() -> float:
    """LSB of every angle signal (2 pi / 2^32)."""
    return _scale(estimate_name(0), "EstPosition0")


@functools.cache
def velocity_lsb_rad_s() -> float:
    """LSB of TRUTH's and ESTIMATE_k's velocity signals (1e-5 rad/s: +-21 474 rad/s in 32 bits)."""
    return _scale(estimate_name(0), "EstVelocity0")


@functools.cache
def acceleration_lsb_rad_s2() -> float:
    """LSB of ESTIMATE_k's acceleration signals (0.005 rad/s^2: +-1.07e7 rad/s^2 in 32 bits)."""
    return _scale(estimate_name(0), "EstAcceleration0")


@functools.cache
def velocity_range_rad_s(name: str, signal: str) -> tuple[float, float]:
    """(lowest, highest) velocity a signal carries without saturating: its raw range times its LSB."""
    s = message(name).get_signal_by_name(signal)
    lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
    return lo * s.scale + s.offset, hi * s.scale + s.offset


@functools.cache
def envelope_lsb_v() -> tuple[float, float]:
    """(scale, offset) of the envelope code signals."""
    s = message(ENVELOPE).get_signal_by_name("Sin0")
    return s.scale, s.offset


@functools.cache
def envelope_adc() -> tuple[int, float]:
    """(bits, full scale V) of the ADC codes ENVELOPE carries: the code signals' length, and the
    volts of code 0 (their offset, -full scale)."""
    s = message(ENVELOPE).get_signal_by_name("Sin0")
    return int(s.length), float(-s.offset)


def check_envelope_adc(adc, must_be_enabled: bool = True) -> None:
    """Raise :class:`UsageError` unless the scenario's ADC model (``resolver.adc``) converts as the
    ENVELOPE contract says (12-bit codes over +-3 V, raw 2048 = 0 V): the simulator and the
    stand-in board both put its codes on the wire. The board always converts, so it passes
    ``must_be_enabled=False``."""
    if must_be_enabled and not adc.enabled:
        raise UsageError("resolver.adc.enabled: expected true for the live bench (ENVELOPE carries 12-bit ADC codes), but got false")
    bits, full_scale_v = envelope_adc()
    if adc.bits != bits or adc.full_scale_v != full_scale_v:
        raise UsageError(f"resolver.adc: expected bits = {bits}, full_scale_v = {full_scale_v:g} (the ENVELOPE contract), "
                         f"but got bits = {adc.bits}, full_scale_v = {adc.full_scale_v}")


def angle_raw(theta_rad) -> np.ndarray:
    """Raw int32 angle values as carried on the wire: round(theta / LSB), wrapped modulo 2^32
    (so +pi and -pi both become -2^31)."""
    r = np.rint(np.asarray(theta_rad, dtype=np.float64) / angle_lsb_rad()).astype(np.int64)
    return ((r + (1 << 31)) % (1 << 32)) - (1 << 31)


def velocity_raw(omega_rad_s) -> np.ndarray:
    """Raw int32 velocity values: round(omega / LSB), saturated at the int32 range."""
    r = np.rint(np.asarray(omega_rad_s, dtype=np.float64) / velocity_lsb_rad_s())
    return np.clip(r, -(1 << 31), (1 << 31) - 1).astype(np.int64)


def acceleration_raw(alpha_rad_s2) -> np.ndarray:
    """Raw int32 acceleration values: round(alpha / LSB), saturated at the int32 range (0 where
    ``alpha_rad_s2`` is None: a demodulator that gives no acceleration)."""
    if alpha_rad_s2 is None:
        return np.zeros(0, np.int64)
    r = np.rint(np.asarray(alpha_rad_s2, dtype=np.float64) / acceleration_lsb_rad_s2())
    return np.clip(r, -(1 << 31), (1 << 31) - 1).astype(np.int64)


def estimate_raw(theta_rad: np.ndarray, omega_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`angle_raw` and :func:`velocity_raw` of a 2-D block of estimates (P, N) in one compiled
    call (:func:`hil.core.kernels.fixed_point`, the same integers; tested): what the live
    demodulator quantises for a tick's ESTIMATE frames."""
    from hil.core import kernels

    theta = np.ascontiguousarray(theta_rad, dtype=np.float64)
    omega = np.ascontiguousarray(omega_rad_s, dtype=np.float64)
    if theta.ndim != 2 or omega.shape != theta.shape:
        raise ValueError(f"estimates: expected two (P, N) arrays of one shape, but got {theta.shape} and {omega.shape}")
    angle, rate = np.empty(theta.shape, np.int64), np.empty(theta.shape, np.int64)
    kernels.fixed_point(theta, omega, angle_lsb_rad(), velocity_lsb_rad_s(), angle, rate)
    return angle, rate


class SignalLayout(NamedTuple):
    """Where one signal sits in its message's payload, and how raw turns into physical."""

    name: str
    start: int  # first bit (little-endian numbering)
    length: int  # bits
    signed: bool
    scale: float
    offset: float
    is_float: bool

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


@functools.cache
def layout(name: str) -> tuple[tuple[SignalLayout, ...], int]:
    """(the signals, payload bytes) of a plain little-endian message (no multiplexing), read from
    the DBC: the one description the fast codecs here and the column decoder
    (:mod:`hil.protocol.columns`) work from. ValueError for any other message."""
    msg = message(name)
    out = []
    for sig in msg.signals:
        if sig.byte_order != "little_endian" or sig.multiplexer_ids or sig.is_multiplexer:
            raise ValueError(f"{name}.{sig.name}: not a plain little-endian signal")
        out.append(SignalLayout(sig.name, sig.start, sig.length, bool(sig.is_signed), sig.scale, sig.offset, bool(sig.is_float)))
    return tuple(out), msg.length


def pack_fast(name: str, raw: dict) -> bytes:
    """Raw signal values into a payload, by the DBC's layout: integer shifts instead of cantools'
    general encoder (~1 us against ~14 us a frame; the hot paths send 20 000 frames/s). The layout
    comes from the DBC, never from this code, and a test holds it byte-identical to cantools."""
    signals, length = layout(name)
    v = 0
    for s in signals:
        v |= (int(raw[s.name]) & s.mask) << s.start
    return v.to_bytes(length, "little")


_STRUCT_CODES = {8: "B", 16: "H", 32: "I", 64: "Q"}


@functools.cache
def packer(name: str, fields: tuple):
    """A function packing raw values given positionally in the order of ``fields`` (signal names)
    into a payload of message ``name``, by the DBC's layout: the same bytes as :func:`pack_fast`
    (values masked to their width) in a third of the time when every signal is whole bytes, as
    ESTIMATE_k's are (one ``struct.Struct`` built from the DBC). The names are checked once, here."""
    signals, length = layout(name)
    by_name = {s.name: (s.start, s.mask, s.length) for s in signals}
    if sorted(fields) != sorted(by_name):
        raise ValueError(f"{name}: expected the fields {sorted(by_name)}, but got {sorted(fields)}")
    spec = sorted((by_name[f] + (i,)) for i, f in enumerate(fields))  # (start, mask, n, position), by start bit
    aligned = all(n in _STRUCT_CODES and start == sum(s[2] for s in spec[:j]) for j, (start, _m, n, _i) in enumerate(spec))
    covered = sum(s[2] for s in spec)
    if not aligned or covered > 8 * length:
        return lambda *vals: pack_fast(name, dict(zip(fields, vals)))
    pad = f"{length - covered // 8}x" if covered < 8 * length else ""  # reserved bytes after the last signal: zeros
    st = struct.Struct("<" + "".join(_STRUCT_CODES[n] for _s, _m, n, _i in spec) + pad)
    order = [(i, m) for _s, m, _n, i in spec]
    return lambda *vals: st.pack(*[int(vals[i]) & m for i, m in order])


def unpack_fast(name: str, data: bytes) -> dict:
    """Raw signal values of a payload by the DBC's layout (the inverse of :func:`pack_fast`);
    ValueError when the payload is shorter than the message."""
    signals, length = layout(name)
    if len(data) < length:
        raise ValueError(f"{name}: expected {length} bytes, but got {len(data)}")
    v = int.from_bytes(data[:length], "little")
    out = {}
    for s in signals:
        x = (v >> s.start) & s.mask
        out[s.name] = x - (1 << s.length) if s.signed and x >> (s.length - 1) else x
    return out


@functools.cache
def unpacker(name: str, fields: tuple):
    """A function from a payload to the raw values of ``fields`` (signal names of message ``name``),
    as a tuple in that order, by the DBC's layout: :func:`unpack_fast` without building a dict (the
    live demodulator reads 5 000 to 20 000 ENVELOPE frames a second). A payload shorter than the
    message raises ValueError, as :func:`unpack_fast` does."""
    signals, length = layout(name)
    by_name = {s.name: s for s in signals}
    missing = [f for f in fields if f not in by_name]
    if missing:
        raise ValueError(f"{name}: expected signals of the message, but got {missing}")
    spec = tuple((by_name[f].start, by_name[f].mask, by_name[f].length if by_name[f].signed else 0) for f in fields)

    def unpack(data: bytes) -> tuple:
        if len(data) < length:
            raise ValueError(f"{name}: expected {length} bytes, but got {len(data)}")
        v = int.from_bytes(data[:length], "little")
        out = []
        for start, mask, signed_bits in spec:
            x = (v >> start) & mask
            out.append(x - (1 << signed_bits) if signed_bits and x >> (signed_bits - 1) else x)
        return tuple(out)

    return unpack


@functools.cache
def row_struct(name: str) -> tuple[struct.Struct, tuple]:
    """(a ``struct.Struct``, the signal names in its order) packing a payload of message ``name``
    from its raw values, given positionally in the order of their start bits, by the DBC's layout:
    each signal a whole number of bytes (8, 16, 32 or 64 bits) right after the one before, signed
    where the DBC says so. The same bytes as :func:`pack_fast` for raw values in each signal's
    range (a value out of range raises ``struct.error`` instead of being masked), in a single
    call: the live demodulator packs its ESTIMATE frames with it. ValueError for a message laid out
    otherwise."""
    signals, length = layout(name)
    spec = sorted(signals, key=lambda s: s.start)
    at = 0
    for s in spec:
        if s.start != at or s.length not in _STRUCT_CODES or s.is_float:
            raise ValueError(f"{name}.{s.name}: not a whole-byte integer signal following the one before it")
        at += s.length
    if at > 8 * length:
        raise ValueError(f"{name}: its signals cover {at} of its {8 * length} bits")
    codes = "".join(_STRUCT_CODES[s.length].lower() if s.signed else _STRUCT_CODES[s.length] for s in spec)
    pad = f"{length - at // 8}x" if at < 8 * length else ""  # reserved bytes after the last signal go as zeros
    return struct.Struct("<" + codes + pad), tuple(s.name for s in spec)


def _code(c) -> int:
    c = int(c)
    if not 0 <= c <= 4095:
        raise UsageError(f"ADC code: expected 0..4095, but got {c!r}")
    return c


# --- ENVELOPE and its end-to-end protection (docs/wire-integrity.md) ----------------------------

#: the DBC attribute holding a message's E2E Data ID (AUTOSAR profile 2: one byte, CRC'd after the payload)
E2E_DATA_ID_ATTRIBUTE = "E2EDataId"


@functools.cache
def envelope_data_id() -> int:
    """ENVELOPE's E2E Data ID, from the DBC."""
    attrs = message(ENVELOPE).dbc.attributes if message(ENVELOPE).dbc is not None else {}
    if E2E_DATA_ID_ATTRIBUTE not in attrs:
        raise UsageError(f"dbc: expected ENVELOPE to carry the attribute {E2E_DATA_ID_ATTRIBUTE}, but it has none")
    return int(attrs[E2E_DATA_ID_ATTRIBUTE].value)


@functools.cache
def envelope_counter_bits() -> int:
    """Width of EnvCounter (the frame index modulo 2^bits)."""
    return int(message(ENVELOPE).get_signal_by_name("EnvCounter").length)


def envelope_crc(data: bytes) -> int:
    """The CRC byte 0 of an 8-byte ENVELOPE payload must hold: cantools' AUTOSAR E2E profile 2 CRC
    over bytes 1..7 and the Data ID (byte 0 itself is not covered)."""
    if len(data) != message(ENVELOPE).length:
        raise ValueError(f"ENVELOPE: expected {message(ENVELOPE).length} bytes, but got {len(data)}")
    return int(cantools.autosar.end_to_end.compute_profile2_crc(bytes(data), envelope_data_id()))


def envelope_valid(data: bytes) -> bool:
    """True for a whole, intact ENVELOPE payload: 8 bytes, and its CRC right."""
    return len(data) == message(ENVELOPE).length and data[0] == envelope_crc(data)


def envelope_payload(first_sample: int, code_s, code_c) -> bytes:
    """ENVELOPE payload of frame j = ``first_sample`` / 2 (samples 2j and 2j+1, ADC codes): the
    frame counter j mod 256 and the CRC, both packed by the DBC's layout."""
    first_sample = int(first_sample)
    if first_sample % SAMPLES_PER_ENVELOPE:
        raise UsageError(f"first_sample: expected an even sample index (frame j carries samples 2j, 2j+1), but got {first_sample}")
    raw = {"EnvCrc": 0, "EnvCounter": (first_sample // SAMPLES_PER_ENVELOPE) & ((1 << envelope_counter_bits()) - 1),
           "Sin0": _code(code_s[0]), "Cos0": _code(code_c[0]), "Sin1": _code(code_s[1]), "Cos1": _code(code_c[1])}
    raw["EnvCrc"] = envelope_crc(pack_fast(ENVELOPE, raw))
    return pack_fast(ENVELOPE, raw)


def envelope_payload_rows(first_frame: int, code_s, code_c) -> bytes:
    """The ENVELOPE payloads of frames ``first_frame``, ``first_frame`` + 1, ... in one go, one
    after the other (frame i's is bytes ``8 i`` to ``8 i + 8``): frame i carries codes
    ``code_s[2i], code_s[2i + 1]`` (and the same of ``code_c``), its counter and its CRC, the CRC
    by :mod:`hil.protocol.e2e`'s table (held equal to cantools' by the tests), the rest by the
    DBC's layout: the same bytes as :func:`envelope_payload` frame by frame (tested), at a fraction
    of its cost (cantools' CRC is ~10 us a frame; this, ~0.1 us)."""
    from hil.protocol import e2e

    cs = np.asarray(code_s, dtype=np.int64)
    cc = np.asarray(code_c, dtype=np.int64)
    if cs.size != cc.size or cs.size % SAMPLES_PER_ENVELOPE:
        raise UsageError(f"codes: expected two equal arrays of {SAMPLES_PER_ENVELOPE} codes a frame, but got {cs.size} and {cc.size}")
    bits, _ = envelope_adc()
    for c in (cs, cc):
        if c.size and not (0 <= int(c.min()) and int(c.max()) < 1 << bits):
            raise UsageError(f"ADC code: expected 0..{(1 << bits) - 1}, but got {int(c.min()) if int(c.min()) < 0 else int(c.max())}")
    signals, length = layout(ENVELOPE)
    if length != 8 or any(s.signed or s.is_float for s in signals):
        raise ValueError("ENVELOPE: expected 8 bytes of unsigned integer signals")
    n = cs.size // SAMPLES_PER_ENVELOPE
    raw = {"EnvCrc": np.zeros(n, np.int64), "EnvCounter": int(first_frame) + np.arange(n, dtype=np.int64),
           "Sin0": cs[0::2], "Sin1": cs[1::2], "Cos0": cc[0::2], "Cos1": cc[1::2]}
    word = np.zeros(n, np.uint64)  # the payload as one little-endian 64-bit word
    for s in signals:
        word |= (raw[s.name].astype(np.uint64) & np.uint64(s.mask)) << np.uint64(s.start)
    crc = e2e.crc_rows(word.astype("<u8").view(np.uint8).reshape(n, 8), envelope_data_id())
    crc_signal = next(s for s in signals if s.name == "EnvCrc")
    word |= (crc.astype(np.uint64) & np.uint64(crc_signal.mask)) << np.uint64(crc_signal.start)
    return word.astype("<u8").tobytes()


@functools.cache
def envelope_decoder(fields: tuple):
    """``decode(payload, valid_out, fields_out)``: M ENVELOPE payloads of 8 bytes each, one after
    the other in ``payload`` (uint8), in one compiled call (:func:`hil.core.kernels.crc8_fields`):
    ``valid_out[i]`` whether frame i's E2E CRC is right (as :func:`envelope_valid` says of a
    payload of 8 bytes), ``fields_out[i]`` the raw values of ``fields`` (unsigned ENVELOPE signals)
    as :func:`unpack_fast` reads them; the CRC table, the Data ID and the layout from
    :mod:`hil.protocol.e2e` and the DBC. Tested equal to both."""
    from hil.core import kernels
    from hil.protocol import e2e

    signals, length = layout(ENVELOPE)
    by_name = {s.name: s for s in signals}
    if length != e2e.PAYLOAD_BYTES or any(by_name[f].signed for f in fields):
        raise ValueError(f"ENVELOPE: expected {e2e.PAYLOAD_BYTES} bytes and unsigned fields, but got {length} bytes, fields {fields}")
    crc_byte = by_name["EnvCrc"].start // 8
    table = e2e.table()
    cspec = e2e.compiled_spec(envelope_data_id(), crc_byte)
    starts = np.array([by_name[f].start for f in fields], dtype=np.int64)
    masks = np.array([by_name[f].mask for f in fields], dtype=np.int64)

    def decode(payload: np.ndarray, valid_out: np.ndarray, fields_out: np.ndarray) -> None:
        kernels.crc8_fields(payload, length, table, cspec, starts, masks, valid_out, fields_out)

    return decode


def envelope_codes(data: bytes) -> tuple[int, tuple[int, int], tuple[int, int]]:
    """(EnvCounter, (sin0, sin1), (cos0, cos1)) raw values of an ENVELOPE payload (the CRC is not
    checked here: :func:`envelope_valid`); raises cantools' DecodeError when the payload is
    shorter than 8 bytes."""
    try:
        v = unpack_fast(ENVELOPE, bytes(data))
    except ValueError as e:
        raise cantools.database.DecodeError(str(e)) from None
    return v["EnvCounter"], (v["Sin0"], v["Sin1"]), (v["Cos0"], v["Cos1"])


def envelope_layout_matches(dbc_text: str) -> bool:
    """Whether a DBC (e.g. the one a recording carries) lays ENVELOPE out as this one does: same
    signals at the same bits, same Data ID. False for the old layout (a 16-bit sample counter, no
    CRC) and for any text that does not load as a DBC."""
    if dbc_text == _own_dbc_text():  # this very DBC (what this version records): nothing to parse
        return True
    try:
        other = cantools.database.load_string(dbc_text, database_format="dbc", strict=False).get_message_by_frame_id(
            message(ENVELOPE).frame_id)
    except (cantools.errors.Error, KeyError, ValueError, IndexError, TypeError):  # not a DBC, or no ENVELOPE in it
        return False

    def sig(m):
        return sorted((s.name, s.start, s.length, s.is_signed, s.scale, s.offset) for s in m.signals)

    attrs = other.dbc.attributes if other.dbc is not None else {}
    did = attrs[E2E_DATA_ID_ATTRIBUTE].value if E2E_DATA_ID_ATTRIBUTE in attrs else None
    return other.length == message(ENVELOPE).length and sig(other) == sig(message(ENVELOPE)) and did == envelope_data_id()


@functools.cache
def dbc_version() -> str:
    """The DBC's VERSION string (hil-3: the speed range of issue 15)."""
    return str(database().version or "")


#: the messages a recording is decoded by: a recording whose DBC lays any of them out otherwise
#: is of another wire version
DECODED_MESSAGES = (ENVELOPE, TRUTH, "ESTIMATE_BOARD") + tuple(f"ESTIMATE_{k}" for k in range(MAX_ESTIMATE_SLOTS))


def other_layout(dbc_text: str) -> str | None:
    """None when a DBC (e.g. the one a recording carries) lays every decoded message
    (:data:`DECODED_MESSAGES`) out as this one does; else its VERSION and the first difference,
    one line ("hil-2: TRUTH.TruthOmega0 scale 1e-06, here 1e-05"). A text that does not load is
    "not a DBC"."""
    if dbc_text == _own_dbc_text():  # this very DBC: nothing to parse
        return None
    try:
        other = cantools.database.load_string(dbc_text, database_format="dbc", strict=False)
    except (cantools.errors.Error, KeyError, ValueError, IndexError, TypeError):
        return "not a DBC"
    version = other.version or "no VERSION"
    for name in DECODED_MESSAGES:
        mine = message(name)
        try:
            theirs = other.get_message_by_frame_id(mine.frame_id)
        except KeyError:
            return f"{version}: no {name}"
        if theirs.length != mine.length:
            return f"{version}: {name} of {theirs.length} bytes, here {mine.length}"
        by_name = {s.name: s for s in theirs.signals}
        for s in mine.signals:
            t = by_name.get(s.name)
            if t is None:
                return f"{version}: no {name}.{s.name}"
            for attr in ("start", "length", "is_signed", "scale", "offset"):
                if getattr(t, attr) != getattr(s, attr):
                    return f"{version}: {name}.{s.name} {attr} {getattr(t, attr)}, here {getattr(s, attr)}"
    return None


def _angle1(theta: float) -> int:
    """:func:`angle_raw` of one value, without numpy (hot path; same rounding: half to even)."""
    r = round(float(theta) / angle_lsb_rad())
    return ((r + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def _vel1(omega: float) -> int:
    r = round(float(omega) / velocity_lsb_rad_s())
    return min(max(r, -(1 << 31)), (1 << 31) - 1)


def _acc1(alpha: float) -> int:
    r = round(float(alpha) / acceleration_lsb_rad_s2())
    return min(max(r, -(1 << 31)), (1 << 31) - 1)


@functools.cache
def _fault_bit_map() -> tuple:
    from hil.core.faults import FLAGS
    return tuple((FLAGS[n], bit) for n, bit in EST_FAULTS.items())


def est_faults(flags) -> int:
    """The EstFaults byte for the detector flags of a frame's samples (OR over them)."""
    f = 0
    for v in flags:
        f |= int(v)
    return sum(bit for core, bit in _fault_bit_map() if f & core)


@functools.cache
def _fault_codes() -> tuple:
    """EstFaults for every value of a frame's OR of detector flags."""
    from hil.core.faults import FLAGS
    return tuple(est_faults([core]) for core in range(1 << max(FLAGS.values()).bit_length()))


def est_faults_table() -> np.ndarray:
    """:func:`est_faults_of` as an array indexed by the OR of a frame's detector flags (many
    frames at once)."""
    return np.asarray(_fault_codes(), dtype=np.int64)


def est_faults_of(flags: int) -> int:
    """The EstFaults byte for the OR of a frame's detector flags (one table lookup: hot path)."""
    return _fault_codes()[flags]


#: ESTIMATE_k's signals in the order of their bits (what :func:`row_struct` packs positionally)
ESTIMATE_FIELDS = ("EstCounter", "EstStatus", "EstFaults", "EstPosition0", "EstVelocity0", "EstPosition1", "EstVelocity1",
                   "EstAcceleration0", "EstAcceleration1")


def estimate_payload(counter: int, status: int, theta_rad, omega_rad_s, faults: int = 0, alpha_rad_s2=None) -> bytes:
    """ESTIMATE_k payload for two samples (any slot: all ESTIMATE_k share one layout); ``faults``
    is the EstFaults byte (:func:`est_faults`); ``alpha_rad_s2`` the two samples' accelerations
    (None: 0, a demodulator that gives none)."""
    a0, a1 = (0, 0) if alpha_rad_s2 is None else (_acc1(alpha_rad_s2[0]), _acc1(alpha_rad_s2[1]))
    return packer(estimate_name(0), ESTIMATE_FIELDS)(counter, status, faults, _angle1(theta_rad[0]), _vel1(omega_rad_s[0]),
                                                     _angle1(theta_rad[1]), _vel1(omega_rad_s[1]), a0, a1)


def truth_payload(index: int, theta_rad, omega_rad_s) -> bytes:
    return pack_fast(TRUTH, {"TruthCounter": int(index) & 0xFFFFFFFF, "TruthTheta0": _angle1(theta_rad[0]),
                             "TruthOmega0": _vel1(omega_rad_s[0]), "TruthTheta1": _angle1(theta_rad[1]),
                             "TruthOmega1": _vel1(omega_rad_s[1])})


def control_payload(command: str, target: str = "ALL", seq: int = 0, sample_rate_hz: float = 0.0,
                    duration_s: float = 0.0, flags: int = 0) -> bytes:
    if command not in COMMANDS:
        raise UsageError(f"command: expected one of {', '.join(COMMANDS)}, but got {command!r}")
    tgt = 0 if target == "ALL" else NODE_IDS[target]
    return encode(CONTROL, {"CtlCommand": COMMANDS[command], "CtlTarget": tgt, "CtlSeq": seq & 0xFF,
                            "CtlSampleRateHz": int(round(sample_rate_hz)), "CtlFlags": flags,
                            "CtlDuration": round(duration_s, 1)})


def _sat(value: float, signal) -> float:
    hi = signal.maximum if signal.maximum is not None else value
    return min(max(value, 0.0), hi)


def heartbeat_payload(node: str, state: str, faults: int, ctl_seq: int, counter: int, uptime_s: float) -> bytes:
    """Packed by the DBC's layout (:func:`pack_fast`), the uptime's raw value by cantools' own
    conversion: cantools' checked encode was half of a simulator's STATUS time, made in the time of
    the frame due next (the same bytes, by test)."""
    m = message(heartbeat_name(node))
    up = m.get_signal_by_name("HbUptime")
    return pack_fast(m.name, {"HbState": STATES[state], "HbFaults": faults & 0xFF, "HbCtlSeq": ctl_seq & 0xFF,
                              "HbCounter": counter & 0xFF,
                              "HbUptime": up.conversion.numeric_scaled_to_raw(round(_sat(uptime_s, up), 3))})


def status_pages(node: str) -> list[int]:
    """The StPage values the DBC defines for ``node``'s STATUS message."""
    return sorted({i for s in message(status_name(node)).signals for i in (s.multiplexer_ids or ())})


@functools.cache
def _status_pages_layout(node: str) -> tuple:
    """(message name, payload bytes, the multiplexer's (start, mask), ((page, ((signal, start,
    mask), ...)), ...), whether every signal packs by shifts: plain little-endian integers)."""
    m = message(status_name(node))
    mux = next(s for s in m.signals if s.is_multiplexer)
    pages = tuple((page, tuple((s, s.start, (1 << s.length) - 1) for s in m.signals if s.multiplexer_ids and page in s.multiplexer_ids))
                  for page in status_pages(node))
    shifts = all(s.byte_order == "little_endian" and not s.is_float and s.multiplexer_signal in (None, mux.name) for s in m.signals)
    return m.name, m.length, (mux.start, (1 << mux.length) - 1), pages, shifts


def status_payloads(node: str, values: dict) -> list[bytes]:
    """One payload per STATUS page; ``values`` maps signal names to physical values (missing = 0);
    every value saturates at its signal's range. Packed by the DBC's layout with cantools' own
    physical-to-raw conversion of each signal, as :func:`pack_fast` packs (the same bytes as
    cantools' encoder, by test): cantools' multiplexed encode of a node's pages took ~0.2 ms after
    a sleep, every 100 ms in the time of the frames due next (docs/live-bench.md)."""
    name, length, (mux_start, mux_mask), pages, shifts = _status_pages_layout(node)
    out = []
    for page, sigs in pages:
        d = {}
        for s, _, _ in sigs:
            v = _sat(float(values.get(s.name, 0.0)), s)
            d[s.name] = int(v) if s.scale == 1 else round(v / s.scale) * s.scale
        if not shifts:  # a DBC whose pages do not pack by shifts: cantools' encoder
            out.append(encode(name, {"StPage": page, **d}))
            continue
        w = (page & mux_mask) << mux_start
        for s, start, mask in sigs:
            w |= (int(s.conversion.numeric_scaled_to_raw(d[s.name])) & mask) << start
        out.append(w.to_bytes(length, "little"))
    return out


# --- JSON schemas for the decoded channels (MCAP / Foxglove) ---------------------------------

def json_schema(name: str) -> dict:
    """A JSON Schema for the decoded values of message ``name``: one number per signal."""
    m = message(name)
    props = {}
    for s in m.signals:
        p = {"type": "number" if (s.scale != 1 or s.offset != 0) else "integer"}
        desc = [s.comment] if s.comment else []
        if s.unit:
            desc.append(f"unit: {s.unit}")
        if s.multiplexer_ids:
            desc.append(f"only on page {', '.join(map(str, s.multiplexer_ids))}")
        if desc:
            p["description"] = "; ".join(desc)
        if s.minimum is not None:
            p["minimum"] = s.minimum
        if s.maximum is not None:
            p["maximum"] = s.maximum
        props[s.name] = p
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"hil.dbc.{name}",
            "description": m.comment or name, "type": "object", "properties": props}


DecodeError = cantools.database.DecodeError


def cantools_version() -> str:
    return cantools.__version__
