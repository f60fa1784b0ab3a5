"""Vectorised decoding gives exactly what cantools gives, frame by frame."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.protocol import columns, wire

HOT = ["ENVELOPE", "TRUTH", "ESTIMATE_0"]


@pytest.mark.parametrize("name", HOT)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_columns_equal_cantools_on_random_payloads(name, seed):
    msg = wire.message(name)
    rng = np.random.default_rng(seed)
    payloads = rng.integers(0, 256, size=(50, msg.length), dtype=np.uint8)
    cols = columns.columns(name, payloads)
    raw = columns.raw_columns(name, payloads)
    for i in range(payloads.shape[0]):
        _, phys = wire.decode(msg.frame_id, payloads[i].tobytes())
        _, rawd = wire.decode(msg.frame_id, payloads[i].tobytes(), scaling=False)
        for sig in phys:
            assert cols[sig][i] == phys[sig], (sig, i)
            assert raw[sig][i] == rawd[sig], (sig, i)


def test_multiplexed_messages_are_refused():
    with pytest.raises(ValueError):
        columns.columns(wire.status_name("SIM"), np.zeros((1, 8), np.uint8))


@pytest.mark.parametrize("name", HOT)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_pack_raw_equals_cantools_encode(name, seed):
    msg = wire.message(name)
    rng = np.random.default_rng(seed)
    raw = {}
    for s in msg.signals:
        lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
        raw[s.name] = rng.integers(lo, hi, size=20, endpoint=True)
    packed = columns.pack_raw(name, raw)
    for i in range(20):
        expected = wire.encode(name, {k: int(v[i]) for k, v in raw.items()}, scaling=False, strict=False)
        assert packed[i].tobytes() == expected
    back = columns.raw_columns(name, packed)
    for k in raw:
        assert np.array_equal(back[k], raw[k])


@pytest.mark.parametrize("name", HOT)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_scalar_fast_codec_equals_cantools(name, seed):
    msg = wire.message(name)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        raw = {}
        for s in msg.signals:
            lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
            raw[s.name] = int(rng.integers(lo, hi, endpoint=True))
        data = wire.pack_fast(name, raw)
        assert data == wire.encode(name, raw, scaling=False, strict=False)
        assert wire.unpack_fast(name, data) == wire.decode(msg.frame_id, data, scaling=False)[1]


@pytest.mark.parametrize("name", HOT)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_positional_packer_equals_the_dict_codec(name, seed):
    """wire.packer (a struct where every signal is whole bytes, ESTIMATE_k; the dict codec
    otherwise) gives the same bytes, for fields named in any order, values masked to width."""
    msg = wire.message(name)
    rng = np.random.default_rng(seed)
    fields = [s.name for s in msg.signals]
    rng.shuffle(fields)
    pack = wire.packer(name, tuple(fields))
    for _ in range(20):
        raw = {s.name: int(rng.integers(-(1 << s.length), 1 << s.length)) for s in msg.signals}  # beyond width too
        assert pack(*[raw[f] for f in fields]) == wire.pack_fast(name, raw)


def test_packer_refuses_fields_the_dbc_does_not_have():
    with pytest.raises(ValueError, match="EstCounter"):
        wire.packer("ESTIMATE_0", ("EstCounter",))
