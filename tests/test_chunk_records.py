"""A chunk's records are taken apart by compiled walks (hil.core.kernels.record_spans and
message_batches): damage inside an (uncompressed, unchecked) chunk gives the warning it names,
what came before it is read, and the frames read equal the valid batches' frames.

Each case rebuilds one chunk of a small hand-written recording with its records changed, so what
is expected is known from the records themselves, not from another reader.
"""

import io
import struct

import numpy as np
import pytest
from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer

from hil.protocol import wire
from hil.recording import framebatch, mcap_io
from hil.recording import reader as recording

ENV_ID = wire.message(wire.ENVELOPE).frame_id
BATCHES, PER_BATCH = 6, 40


def _batch(b: int, version: int = framebatch.VERSION) -> bytes:
    t = [1_000_000 + 100_000 * (b * PER_BATCH + j) for j in range(PER_BATCH)]
    env = [wire.envelope_payload(2 * (b * PER_BATCH + j), (2048 + j, 100), (4000, 7)) for j in range(PER_BATCH)]
    buf = framebatch.pack(t, [ENV_ID] * PER_BATCH, [0] * PER_BATCH, env)
    return buf[:4] + bytes([version]) + buf[5:]


def _records(body: bytes) -> list:
    """(opcode, body) of the records one after another in ``body``."""
    out, pos = [], 0
    while pos < len(body):
        op, n = struct.unpack_from("<BQ", body, pos)
        out.append((op, body[pos + 9:pos + 9 + n]))
        pos += 9 + n
    return out


def _framed(records: list) -> bytes:
    return b"".join(struct.pack("<BQ", op, len(b)) + b for op, b in records)


def _recording(path, change) -> list:
    """A recording of one uncompressed chunk of BATCHES frame batches, its records (opcode,
    body) passed through ``change`` (which gives the chunk's new records section); returns the
    records before the change."""
    f = io.BytesIO()
    w = Writer(f, chunk_size=1 << 30, compression=CompressionType.NONE, enable_crcs=False)
    w.start("hil", "test")
    cid = w.register_channel(mcap_io.FRAMES_TOPIC, mcap_io.FRAMES_ENCODING, 0)
    for b in range(BATCHES):
        w.add_message(cid, 1_000_000 + b, _batch(b), 1_000_000 + b, b)
    w.finish()
    data = bytearray(f.getvalue())
    pos = 8
    while True:
        op, n = struct.unpack_from("<BQ", data, pos)
        if op == Opcode.CHUNK:
            break
        pos += 9 + n
    body = bytes(data[pos + 9:pos + 9 + n])
    start, end, _size, _crc, clen = struct.unpack_from("<QQQII", body, 0)
    comp = body[32:32 + clen]
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    recs = _records(body[40 + clen:40 + clen + rlen])
    new = change(recs)
    chunk = struct.pack("<QQQII", start, end, len(new), 0, clen) + comp + struct.pack("<Q", len(new)) + new
    path.write_bytes(bytes(data[:pos]) + struct.pack("<BQ", Opcode.CHUNK, len(chunk)) + chunk + bytes(data[pos + 9 + n:]))
    return recs


def _read(path):
    got = mcap_io.read_channels(path, recording.selection())
    whole = mcap_io.read_recording(path)
    assert got.warnings == whole.warnings and got.frame_count == whole.frame_count == len(whole.frames)
    return got


def _message_index(recs: list, k: int) -> int:
    """Position among the records of the k-th message."""
    return [i for i, (op, _b) in enumerate(recs) if op == Opcode.MESSAGE][k]


def _damage(got) -> list:
    return [w for w in got.warnings if "is damaged" in w]


def test_an_intact_chunk_reads_every_frame(tmp_path):
    p = tmp_path / "ok.mcap"
    _recording(p, _framed)
    got = _read(p)
    assert _damage(got) == [] and got.frame_count == BATCHES * PER_BATCH == len(got.channels[wire.ENVELOPE])
    assert got.topics == {mcap_io.FRAMES_TOPIC: BATCHES}


def test_stray_bytes_after_the_last_record_keep_every_record(tmp_path):
    p = tmp_path / "stray.mcap"
    _recording(p, lambda r: _framed(r) + b"\x05\x01\x00")
    got = _read(p)
    [w] = _damage(got)
    assert w.endswith("is damaged (ValueError: 3 stray bytes at the end): skipped")
    assert got.frame_count == BATCHES * PER_BATCH


@pytest.mark.parametrize("cut", [0, 3])
def test_a_length_past_the_end_keeps_the_records_before_it(tmp_path, cut):
    p = tmp_path / "long.mcap"
    holder = {}

    def change(recs):
        k = _message_index(recs, cut)
        holder["before"] = _framed(recs[:k])
        return holder["before"] + struct.pack("<BQ", Opcode.MESSAGE, 1 << 40) + b"\x00" * 30
    _recording(p, change)
    got = _read(p)
    at = len(holder["before"])
    [w] = _damage(got)
    assert f"(ValueError: record at offset {at} declares {1 << 40} bytes, but 30 are left)" in w
    assert got.frame_count == cut * PER_BATCH == len(got.channels[wire.ENVELOPE])


def test_a_message_shorter_than_its_header_ends_the_chunk_there(tmp_path):
    p = tmp_path / "short.mcap"
    _recording(p, lambda r: _framed(r[:_message_index(r, 2)] + [(Opcode.MESSAGE, b"\x01" * 10)] + r[_message_index(r, 2):]))
    got = _read(p)
    [w] = _damage(got)
    assert "(ValueError: message record of 10 bytes, shorter than its 22-byte header)" in w
    assert got.frame_count == 2 * PER_BATCH == len(got.channels[wire.ENVELOPE])


def test_a_damaged_channel_record_ends_the_chunk_there(tmp_path):
    p = tmp_path / "channel.mcap"
    _recording(p, lambda r: _framed(r[:_message_index(r, 4)] + [(Opcode.CHANNEL, b"\x07\x00\xff")] + r[_message_index(r, 4):]))
    got = _read(p)
    [w] = _damage(got)
    assert "chunk record at byte" in w and w.endswith("): skipped")
    assert got.frame_count == 4 * PER_BATCH == len(got.channels[wire.ENVELOPE])


def test_a_batch_that_is_not_valid_is_skipped_and_the_others_kept(tmp_path):
    p = tmp_path / "version.mcap"

    def change(recs):
        k = _message_index(recs, 1)
        head = recs[k][1][:22]
        return _framed(recs[:k] + [(Opcode.MESSAGE, head + _batch(1, version=2))] + recs[k + 1:])
    _recording(p, change)
    got = _read(p)
    assert _damage(got) == []
    [w] = [w for w in got.warnings if "skipped" in w]
    assert w == f"{mcap_io.FRAMES_TOPIC} message at 1000001 ns skipped: hil.frames version 2 is not supported (expected 1)"
    env = got.channels[wire.ENVELOPE]
    assert got.frame_count == (BATCHES - 1) * PER_BATCH == len(env)
    t = np.asarray(env.t_ns)
    assert t[PER_BATCH - 1] + 100_000 * (PER_BATCH + 1) == t[PER_BATCH]  # batch 1's frames are the ones missing
