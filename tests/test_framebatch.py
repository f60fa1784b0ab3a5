import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.recording import framebatch as fb

frames = st.lists(st.tuples(st.integers(0, 2**62), st.integers(0, 2**29 - 1), st.integers(0, 15), st.binary(max_size=64)), max_size=60)


@settings(max_examples=100, deadline=None)
@given(frames)
def test_pack_unpack_round_trip(items):
    t = [i[0] for i in items]
    ids = [i[1] for i in items]
    flags = [i[2] for i in items]
    payloads = [i[3] for i in items]
    got = fb.unpack(fb.pack(t, ids, flags, payloads))
    assert len(got) == len(items)
    assert got.t_ns.tolist() == t and got.id.tolist() == ids and got.flags.tolist() == flags
    for k, p in enumerate(payloads):
        assert bytes(got.data[k, : got.length[k]]) == p
        assert not got.data[k, got.length[k]:].any()  # zero padded


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_is_a_batch_error(buf):
    try:
        fb.unpack(buf)
    except fb.BatchError:
        pass


def test_truncated_and_wrong_version():
    good = fb.pack([1, 2], [0x100, 0x101], [0, 0], [b"\x01" * 8, b"\x02" * 8])
    with pytest.raises(fb.BatchError, match="truncated|do not match"):
        fb.unpack(good[:-3])
    with pytest.raises(fb.BatchError, match="version"):
        fb.unpack(good[:4] + b"\x09" + good[5:])
    assert len(fb.unpack(good)) == 2


def test_pack_arrays_equals_pack():
    rng = np.random.default_rng(3)
    n = 200
    length = rng.integers(0, 21, n).astype(np.uint8)
    data = rng.integers(0, 256, (n, 20)).astype(np.uint8)
    t = rng.integers(0, 2**40, n)
    ids = rng.integers(0, 0x7FF, n)
    flags = rng.integers(0, 4, n)
    payloads = [bytes(data[k, :length[k]]) for k in range(n)]
    assert fb.pack_arrays(t, ids, flags, length, data) == fb.pack(t, ids, flags, payloads)


def test_a_kept_width_cuts_longer_payloads_and_pads_shorter_ones():
    """A channel with ``keep`` holds rows of exactly that many bytes: a longer payload's first
    ``keep`` (what the signals cover), a shorter one zero padded; a frame of the message's whole
    length is still its first whole one (all its bytes). The reader keeps the ESTIMATE streams
    so, without the 4 bytes of FD padding no signal covers."""
    from hil.protocol import wire
    from hil.recording import reader

    payloads = [bytes(range(1, 33)), bytes(range(40, 60)), bytes(range(100, 164))]  # 32, 20 and 64 bytes
    buf = fb.pack([1, 2, 3], [0x200, 0x200, 0x200], [fb.FLAG_FD] * 3, payloads)
    sel = fb.Selection((fb.Channel("E", (0x200,), 32, times=False, meta=False, keep=28),))
    piece = fb.gather(*fb.batch_spans(buf), sel)
    col = fb.Collector(sel)
    col.add(piece)
    rows = col.result()["E"].data
    assert rows.shape == (3, 28)
    assert bytes(rows[0]) == payloads[0][:28] and bytes(rows[2]) == payloads[2][:28]
    assert bytes(rows[1]) == payloads[1] + bytes(8)
    assert piece.counts.first_whole["E"] == (0, payloads[0])
    est = {c.name: c for c in reader.selection().channels}[wire.estimate_name(0)]
    assert est.keep == wire.covered_bytes(wire.estimate_name(0)) == 28 and est.width == 32
    assert wire.covered_bytes(wire.ENVELOPE) == wire.message(wire.ENVELOPE).length
