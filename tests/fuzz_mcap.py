"""Coverage-guided fuzz target: the MCAP recording reader, and decoding what it read.

    python tests/fuzz_mcap.py [-atheris_runs=N] [-max_total_time=S] [CORPUS_DIR ...]

The input is the file. hil.recording.mcap_io.read_recording either returns a RecordingFile (what
it could read, each problem a one-line warning) or raises UsageError with a one-line message.
What it returns then goes where `hil info`, `hil report` and `hil replay` take it,
hil.recording.reader.decode, which either gives a Run or raises a HilError with a one-line
message. Any other exception, a hang (libFuzzer's -timeout) or an allocation past the
address-space cap (fuzz_common.MEMORY_LIMIT_BYTES: a sample count read from a damaged counter
must not size an array) is a crash.

Four in ten mutations are libFuzzer's own, one in ten a byte-level damage and half a change of
the content written again with valid CRCs (tests/fuzz_mutate_recording.py): byte mutations
alone mostly stop at the CRCs of the chunks, content mutations reach the decoder.
"""

from __future__ import annotations

import math
import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import fuzz_common  # noqa: E402

with fuzz_common.instrumented(__name__ == "__main__"):
    from hil.errors import HilError, UsageError
    from hil.recording import mcap_io
    from hil.recording import reader as recording

import fuzz_mutate_recording  # noqa: E402 - after hil: its imports are not to be instrumented twice

SCRATCH = fuzz_common.scratch_dir("hil-fuzz-mcap-")


def _check_frames(fr) -> None:
    n = len(fr)
    assert fr.t_ns.shape == fr.id.shape == fr.flags.shape == fr.length.shape == (n,), fr
    assert fr.data.shape[0] == n and (fr.length <= fr.data.shape[1]).all(), fr


def check(data: bytes) -> None:
    path = SCRATCH / "input.mcap"
    path.write_bytes(data)
    try:
        f = mcap_io.read_recording(path)
    except UsageError as e:
        fuzz_common.one_line(str(e), "UsageError")
        return
    assert isinstance(f, mcap_io.RecordingFile)
    for w in f.warnings:
        assert isinstance(w, str), w
        if not fuzz_common.known("mcap-warning-newline"):
            fuzz_common.one_line(w, "warning")
    _check_frames(f.frames)
    assert all(isinstance(v, int) and v > 0 for v in f.topics.values()), f.topics
    if not len(f.frames):
        return
    rec = recording.Recording(f.path, f.frames, f.metadata, f.attachments, list(f.warnings), f.complete)
    try:
        run = recording.decode(rec)
    except HilError as e:
        fuzz_common.one_line(str(e), f"{type(e).__name__} from decode")
        return
    # report, replay and tune divide by the rate and index by the samples
    if not fuzz_common.known("decode-rate"):
        assert math.isfinite(run.sample_rate_hz) and run.sample_rate_hz > 0, run.sample_rate_hz
    assert run.y_s.shape == run.y_c.shape == run.sample_index.shape, (run.y_s.shape, run.sample_index.shape)


def one_input(data: bytes) -> None:
    with fuzz_common.findings_let_through():  # none unless HIL_FUZZ_ALLOW names some
        check(data)


def mutator(data: bytes, max_size: int, seed: int) -> bytes:
    import atheris

    rng = random.Random(seed)
    way = rng.random()
    if way < 0.4:
        return atheris.Mutate(data, max_size)
    if way < 0.5:
        return fuzz_mutate_recording.mutate_bytes(data, rng)[0][:max_size]
    out = fuzz_mutate_recording.mutate_content(data, rng, SCRATCH)
    return out[0][:max_size] if out else atheris.Mutate(data, max_size)


if __name__ == "__main__":
    fuzz_common.fuzz(one_input, mutator)
