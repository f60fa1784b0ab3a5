"""Coverage-guided fuzz target (atheris / libFuzzer) for the frame decoders.

    python tests/fuzz_decoders.py [-atheris_runs=N] [-max_total_time=S] [CORPUS_DIR ...]

Targets, chosen by the first input byte:
  - hil.protocol.wire.decode(frame_id, payload[, scaling=False]) never raises: it returns None or
    (message name, {signal: number});
  - hil.protocol.columns.raw_columns(name, (N, L) payloads) returns one int64 column of N values per
    signal, or raises ValueError (documented: payloads too short, a signal it does not handle);
  - hil.recording.framebatch.unpack(buffer) returns consistent columns or raises BatchError (documented),
    fed both raw bytes and buffers that start with a valid header so the fuzzer gets past the magic.
Any other exception, or a result that breaks these shapes, is a crash (libFuzzer writes the input
to crash-* in the working directory and exits non-zero).
"""

import sys
from pathlib import Path

import atheris

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

with atheris.instrument_imports(include=["hil"]):
    import numpy as np

    from hil.protocol import columns, wire
    from hil.recording import framebatch

_NAMES = sorted(m.name for m in wire.database().messages)
_IDS = sorted(m.frame_id for m in wire.database().messages)


def _decode(fdp):
    fid = _IDS[fdp.ConsumeIntInRange(0, len(_IDS) - 1)] if fdp.ConsumeBool() else fdp.ConsumeIntInRange(0, 0x7FF)
    payload = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 64))
    for scaling in (True, False):
        r = wire.decode(fid, payload, scaling=scaling)
        if r is not None:
            name, values = r
            assert isinstance(name, str) and isinstance(values, dict), r
            assert all(isinstance(v, (int, float)) for v in values.values()), r


def _columns(fdp):
    name = _NAMES[fdp.ConsumeIntInRange(0, len(_NAMES) - 1)]
    n = fdp.ConsumeIntInRange(0, 16)
    width = fdp.ConsumeIntInRange(0, 64)
    raw = fdp.ConsumeBytes(n * width).ljust(n * width, b"\0")
    arr = np.frombuffer(raw, np.uint8).reshape(n, width) if width else np.zeros((n, 0), np.uint8)
    try:
        out = columns.raw_columns(name, arr)
    except ValueError:
        return
    for sig, v in out.items():
        assert v.dtype == np.int64 and v.shape == (n,), (name, sig, v)


def _unpack(fdp):
    if fdp.ConsumeBool():
        n = fdp.ConsumeIntInRange(0, 40)
        buf = framebatch.MAGIC + bytes([framebatch.VERSION, 0, 0, 0]) + np.uint32(n).tobytes() + fdp.ConsumeBytes(fdp.remaining_bytes())
    else:
        buf = fdp.ConsumeBytes(fdp.remaining_bytes())
    try:
        f = framebatch.unpack(buf)
    except framebatch.BatchError:
        return
    n = len(f)
    assert f.t_ns.shape == f.id.shape == f.flags.shape == f.length.shape == (n,)
    assert f.data.shape[0] == n and (f.length <= f.data.shape[1]).all()


TARGETS = (_decode, _columns, _unpack)


def test_one_input(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    TARGETS[fdp.ConsumeIntInRange(0, len(TARGETS) - 1)](fdp)


def main() -> None:
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
