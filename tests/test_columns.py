"""Vectorised decoding gives exactly what cantools gives, frame by frame."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import columns, wire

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
