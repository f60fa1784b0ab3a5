"""Vectorised decoding: many payloads of one DBC message into one array per signal.

Decoding a long recording frame by frame through cantools costs ~10 us a frame (an hour at 10 kHz
is tens of millions of frames). Here the signal layout (start bit, length, byte order, sign,
scale, offset) is read from the DBC's cantools objects (through :mod:`hil.protocol.wire`) and applied to a
whole (N, L) byte array with numpy, giving the same numbers cantools gives (tested). Only
little-endian, non-multiplexed signals of up to 57 bits are handled; anything else raises and the
caller decodes those frames one by one.
"""

from __future__ import annotations

import numpy as np

from hil.protocol import wire


def _layout(name: str) -> tuple[wire.SignalLayout, ...]:
    """The DBC's layout of ``name`` (:func:`hil.protocol.wire.layout`), if every signal is an
    integer of up to 57 bits (what a uint64 accumulator holds after the byte shift)."""
    signals, _length = wire.layout(name)
    for s in signals:
        if s.length > 57 or s.is_float:
            raise ValueError(f"{name}.{s.name}: not a plain little-endian integer signal")
    return signals


ROWS_PER_PASS = 1 << 16  # rows decoded per pass: the temporaries stay in the CPU caches


def raw_columns(name: str, payloads: np.ndarray, signals=None) -> dict[str, np.ndarray]:
    """Raw integer values (int64) of every signal of ``name`` (or of the ones named in
    ``signals``) from an (N, L) uint8 payload array."""
    p = np.asarray(payloads, dtype=np.uint8)
    if p.ndim != 2:
        raise ValueError("payloads must be an (N, L) array")
    if p.shape[0] > ROWS_PER_PASS:
        parts = [_raw_columns(name, p[i:i + ROWS_PER_PASS], signals) for i in range(0, p.shape[0], ROWS_PER_PASS)]
        return {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
    return _raw_columns(name, p, signals)


def _signal(name: str, signal: str) -> wire.SignalLayout:
    """The layout of one signal, multiplexed ones too (the caller picks the rows of its page)."""
    found = [s for s in _layout(name) if s.name == signal] if _plain(name) else []
    if found:
        return found[0]
    sig = wire.message(name).get_signal_by_name(signal)  # KeyError for a signal the DBC does not have
    if sig.byte_order != "little_endian" or sig.length > 57 or sig.is_float:
        raise ValueError(f"{name}.{signal}: not a plain little-endian integer signal")
    return wire.SignalLayout(sig.name, sig.start, sig.length, bool(sig.is_signed), sig.scale, sig.offset, bool(sig.is_float))


def _plain(name: str) -> bool:
    try:
        _layout(name)
    except ValueError:
        return False
    return True


_VIEW_DTYPES = {8: "u1", 16: "<u2", 32: "<u4", 64: "<u8"}


def fills_bytes(name: str, signal: str, first_byte: int, n_bytes: int) -> bool:
    """Whether the raw value of ``signal`` is exactly the unsigned little-endian integer of
    payload bytes ``first_byte`` .. ``first_byte + n_bytes - 1`` (so a counter held as that
    integer, :class:`hil.recording.framebatch.Steps`, is the signal's raw value)."""
    sig = _signal(name, signal)
    return sig.start == 8 * first_byte and sig.length == 8 * n_bytes and not sig.signed


def raw_signal(name: str, payloads: np.ndarray, signal: str, first_byte: int = 0) -> np.ndarray:
    """The raw integer value of one signal in each row of an (N, L) uint8 payload array: a view
    of the rows (no copy, its own integer type) when the signal fills whole bytes of 8, 16, 32
    or 64 bits, as ENVELOPE's counter and ESTIMATE_k's and TRUTH's fields do; otherwise decoded
    (int64). Multiplexed signals too (their page's rows are the caller's to pick).
    ``first_byte``: the payload byte the rows start at (rows read without the bytes before)."""
    sig = _signal(name, signal)
    p = np.asarray(payloads)
    b0, b1 = sig.start // 8 - first_byte, (sig.start + sig.length - 1) // 8 - first_byte
    if b0 < 0:
        raise ValueError(f"{name}.{sig.name}: not in rows that start at payload byte {first_byte}")
    if b1 >= p.shape[1]:
        raise ValueError(f"{name}.{sig.name}: payloads of {p.shape[1]} bytes are too short")
    if sig.start % 8 == 0 and sig.length in _VIEW_DTYPES and p.dtype == np.uint8 and p.strides[1] == 1:
        dt = np.dtype(_VIEW_DTYPES[sig.length].replace("u", "i") if sig.signed else _VIEW_DTYPES[sig.length])
        return p[:, b0:b0 + dt.itemsize].view(dt)[:, 0]
    return _raw_columns(name, p, (sig.name,), (sig,), first_byte)[sig.name]


def _raw_columns(name: str, p: np.ndarray, signals=None, layouts=None, first_byte: int = 0) -> dict[str, np.ndarray]:
    out = {}
    for sig in (layouts or _layout(name)):
        if signals is not None and sig.name not in signals:
            continue
        start, length = sig.start - 8 * first_byte, sig.length
        b0, b1 = start // 8, (start + length - 1) // 8
        if b1 >= p.shape[1]:
            raise ValueError(f"{name}.{sig.name}: payloads of {p.shape[1]} bytes are too short")
        acc = np.zeros(p.shape[0], dtype=np.uint64)
        for b in range(b0, b1 + 1):
            acc |= p[:, b].astype(np.uint64) << np.uint64(8 * (b - b0))
        v = (acc >> np.uint64(start - 8 * b0)) & np.uint64((1 << length) - 1)
        v = v.astype(np.int64)
        if sig.signed:
            v = np.where(v >= (1 << (length - 1)), v - (1 << length), v)
        out[sig.name] = v
    return out


def columns(name: str, payloads: np.ndarray) -> dict[str, np.ndarray]:
    """Physical values (raw * scale + offset, float64) of every signal, as cantools computes them."""
    return _physical(name, raw_columns(name, payloads))


def raw_and_physical(name: str, payloads: np.ndarray) -> tuple[dict, dict]:
    """Both :func:`raw_columns` and :func:`columns` from one decoding pass."""
    raw = raw_columns(name, payloads)
    return raw, _physical(name, raw)


def _physical(name: str, raw: dict) -> dict[str, np.ndarray]:
    by_name = {s.name: s for s in _layout(name)}
    return {sig: v * by_name[sig].scale + by_name[sig].offset for sig, v in raw.items()}


def pack_raw(name: str, raw: dict[str, np.ndarray]) -> np.ndarray:
    """Payloads (N, L) uint8 of message ``name`` from raw integer values per signal (every signal
    of the message must be given; values are masked to the signal's width, as on the wire)."""
    signals = _layout(name)
    n = len(next(iter(raw.values())))
    acc = np.zeros((n, wire.layout(name)[1]), dtype=np.uint8)
    for sig in signals:
        start, length = sig.start, sig.length
        if sig.name not in raw:
            raise ValueError(f"{name}: no values for signal {sig.name}")
        v = np.asarray(raw[sig.name], dtype=np.int64).astype(np.uint64) & np.uint64((1 << length) - 1)
        v = v << np.uint64(start % 8)
        b0, b1 = start // 8, (start + length - 1) // 8
        for b in range(b0, b1 + 1):
            acc[:, b] |= ((v >> np.uint64(8 * (b - b0))) & np.uint64(0xFF)).astype(np.uint8)
    return acc
