"""Vectorised decoding: many payloads of one DBC message into one array per signal.

Decoding a long recording frame by frame through cantools costs ~10 us a frame (an hour at 10 kHz
is tens of millions of frames). Here the signal layout (start bit, length, byte order, sign,
scale, offset) is read from the DBC's cantools objects (through :mod:`hil.wire`) and applied to a
whole (N, L) byte array with numpy, giving the same numbers cantools gives (tested). Only
little-endian, non-multiplexed signals of up to 57 bits are handled; anything else raises and the
caller decodes those frames one by one.
"""

from __future__ import annotations

import numpy as np

from hil.protocol import wire


def _layout(name: str):
    msg = wire.message(name)
    out = []
    for s in msg.signals:
        if s.byte_order != "little_endian" or s.multiplexer_ids or s.is_multiplexer or s.length > 57 or s.is_float:
            raise ValueError(f"{name}.{s.name}: not a plain little-endian integer signal")
        out.append((s.name, s.start, s.length, s.is_signed, s.scale, s.offset))
    return out


ROWS_PER_PASS = 1 << 16  # rows decoded per pass: the temporaries stay in the CPU caches


def raw_columns(name: str, payloads: np.ndarray) -> dict[str, np.ndarray]:
    """Raw integer values (int64) of every signal of ``name`` from an (N, L) uint8 payload array."""
    p = np.asarray(payloads, dtype=np.uint8)
    if p.ndim != 2:
        raise ValueError("payloads must be an (N, L) array")
    if p.shape[0] > ROWS_PER_PASS:
        parts = [_raw_columns(name, p[i:i + ROWS_PER_PASS]) for i in range(0, p.shape[0], ROWS_PER_PASS)]
        return {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
    return _raw_columns(name, p)


def _raw_columns(name: str, p: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for sig, start, length, signed, _scale, _offset in _layout(name):
        b0, b1 = start // 8, (start + length - 1) // 8
        if b1 >= p.shape[1]:
            raise ValueError(f"{name}.{sig}: payloads of {p.shape[1]} bytes are too short")
        acc = np.zeros(p.shape[0], dtype=np.uint64)
        for b in range(b0, b1 + 1):
            acc |= p[:, b].astype(np.uint64) << np.uint64(8 * (b - b0))
        v = (acc >> np.uint64(start - 8 * b0)) & np.uint64((1 << length) - 1)
        v = v.astype(np.int64)
        if signed:
            v = np.where(v >= (1 << (length - 1)), v - (1 << length), v)
        out[sig] = v
    return out


def columns(name: str, payloads: np.ndarray) -> dict[str, np.ndarray]:
    """Physical values (raw * scale + offset, float64) of every signal, as cantools computes them."""
    layout = {sig: (scale, offset) for sig, _s, _l, _sg, scale, offset in _layout(name)}
    return {sig: v * layout[sig][0] + layout[sig][1] for sig, v in raw_columns(name, payloads).items()}


def raw_and_physical(name: str, payloads: np.ndarray) -> tuple[dict, dict]:
    """Both :func:`raw_columns` and :func:`columns` from one decoding pass."""
    layout = {sig: (scale, offset) for sig, _s, _l, _sg, scale, offset in _layout(name)}
    raw = raw_columns(name, payloads)
    return raw, {sig: v * layout[sig][0] + layout[sig][1] for sig, v in raw.items()}


def pack_raw(name: str, raw: dict[str, np.ndarray]) -> np.ndarray:
    """Payloads (N, L) uint8 of message ``name`` from raw integer values per signal (every signal
    of the message must be given; values are masked to the signal's width, as on the wire)."""
    msg = wire.message(name)
    layout = _layout(name)
    n = len(next(iter(raw.values())))
    acc = np.zeros((n, msg.length), dtype=np.uint8)
    for sig, start, length, _signed, _scale, _offset in layout:
        if sig not in raw:
            raise ValueError(f"{name}: no values for signal {sig}")
        v = np.asarray(raw[sig], dtype=np.int64).astype(np.uint64) & np.uint64((1 << length) - 1)
        v = v << np.uint64(start % 8)
        b0, b1 = start // 8, (start + length - 1) // 8
        for b in range(b0, b1 + 1):
            acc[:, b] |= ((v >> np.uint64(8 * (b - b0))) & np.uint64(0xFF)).astype(np.uint8)
    return acc
