"""ENVELOPE's end-to-end check for many frames at once: AUTOSAR E2E profile 2's CRC-8 over numpy rows.

The CRC is CRC-8H2F (polynomial 0x2F, initial value 0xFF, final XOR 0xFF, no reflection: what
AUTOSAR E2E profile 2 and cantools' ``compute_profile2_crc`` use), computed over payload bytes
1..7 and then the message's Data ID (the DBC attribute ``E2EDataId``, read by
:func:`hil.protocol.wire.envelope_data_id`). One frame at a time the CRC is cantools' own
(:func:`hil.protocol.wire.envelope_crc`); no library computes it over an array of frames, so a
recording (tens of millions of frames) and the demodulator's batches use the table here, which the
tests hold equal to cantools and to the board's C on random payloads.
"""

from __future__ import annotations

import functools

import numpy as np

POLY = 0x2F
INIT = 0xFF
XOR_OUT = 0xFF
PAYLOAD_BYTES = 8  # ENVELOPE's DLC: the CRC covers bytes 1..7 and sits in byte 0


@functools.cache
def table() -> np.ndarray:
    """crc_next = table[crc ^ byte], for the MSB-first CRC-8 with polynomial POLY (256 uint8)."""
    out = np.empty(256, np.uint8)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        out[i] = c
    return out


def crc_rows(payloads: np.ndarray, data_id: int) -> np.ndarray:
    """The CRC (uint8) of each row of an (N, >= 8) uint8 array: bytes 1..7, then ``data_id``."""
    p = np.asarray(payloads, dtype=np.uint8)
    if p.ndim != 2 or p.shape[1] < PAYLOAD_BYTES:
        raise ValueError(f"payloads: expected an (N, {PAYLOAD_BYTES}) uint8 array, but got shape {p.shape}")
    t = table()
    crc = np.full(p.shape[0], INIT, np.uint8)
    for b in range(1, PAYLOAD_BYTES):
        crc = t[crc ^ p[:, b]]
    crc = t[crc ^ np.uint8(data_id)]
    return crc ^ np.uint8(XOR_OUT)


@functools.cache
def _table_list() -> tuple:
    return tuple(int(v) for v in table())


def crc_payload(data: bytes, data_id: int) -> int:
    """The CRC of one payload (bytes 1..7, then ``data_id``) by the same table, in plain Python:
    for a few frames at a time, where a numpy call costs more than the frames (~1 us a frame,
    cantools' ~10 us)."""
    t = _table_list()
    crc = INIT
    for b in data[1:PAYLOAD_BYTES]:
        crc = t[crc ^ b]
    return t[crc ^ (data_id & 0xFF)] ^ XOR_OUT


def valid_payload(data: bytes, data_id: int) -> bool:
    """:func:`valid_rows` of one payload: DLC 8 and byte 0 equal to the CRC of the rest."""
    return len(data) == PAYLOAD_BYTES and data[0] == crc_payload(data, data_id)


@functools.cache
def _compiled_table() -> np.ndarray:
    return table()


def compiled_spec(data_id: int, crc_byte: int = 0) -> np.ndarray:
    """:func:`hil.core.kernels.crc8_fields`' ``cspec`` for this CRC: initial value, final XOR,
    the Data ID appended, the CRC's byte, and the bytes covered (1..7)."""
    return np.array([INIT, XOR_OUT, data_id & 0xFF, crc_byte, 1, PAYLOAD_BYTES], np.int64)


_NO_FIELDS = np.zeros(0, np.int64)


def valid_rows(payloads: np.ndarray, lengths: np.ndarray, data_id: int) -> np.ndarray:
    """True where a frame is a whole, intact ENVELOPE: DLC 8 and byte 0 equal to the CRC of the
    rest. One compiled pass (:func:`hil.core.kernels.crc8_fields`, the live path's; tested equal
    to :func:`crc_rows`): an hour's 18 M rows in 0.1 s, not 0.45."""
    from hil.core import kernels

    p = np.asarray(payloads, dtype=np.uint8)
    n = np.asarray(lengths)
    if p.shape[0] == 0:
        return np.zeros(0, bool)
    if p.shape[1] < PAYLOAD_BYTES:  # every frame shorter than 8 bytes: none can be whole
        return np.zeros(p.shape[0], bool)
    rows = np.ascontiguousarray(p[:, :PAYLOAD_BYTES])
    ok = np.empty(rows.shape[0], bool)
    kernels.crc8_fields(rows.reshape(-1), PAYLOAD_BYTES, _compiled_table(), compiled_spec(data_id), _NO_FIELDS, _NO_FIELDS, ok,
                        np.empty((rows.shape[0], 0), np.int64))
    return (n == PAYLOAD_BYTES) & ok
