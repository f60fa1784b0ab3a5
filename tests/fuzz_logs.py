"""Coverage-guided fuzz target: every log format `hil import` reads (.log .asc .blf .csv .trc).

    python tests/fuzz_logs.py [-atheris_runs=N] [-max_total_time=S] [CORPUS_DIR ...]

The first input byte chooses the suffix (hil.bus.pycan.LOG_SUFFIXES, modulo their number); the
rest is the file, written to a scratch directory and read to the end with
hil.bus.pycan.read_log, as `hil import` reads it. What must hold: the reader yields Frames (ids
and payload lengths a CAN bus can carry, integer ns times an MCAP recording can hold, a bit-rate
switch only on CAN FD) and one-line warnings, or raises UsageError with a one-line message;
any other exception, a hang (libFuzzer's -timeout) or an allocation past the address-space cap
(fuzz_common.MEMORY_LIMIT_BYTES) is a crash.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import fuzz_common  # noqa: E402

with fuzz_common.instrumented(__name__ == "__main__"):
    from hil.bus import pycan
    from hil.bus.interface import Frame
    from hil.errors import UsageError

SCRATCH = fuzz_common.scratch_dir("hil-fuzz-logs-")
CLASSIC_LENGTHS = frozenset(range(9))
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))


def check(data: bytes) -> None:
    suffix = pycan.LOG_SUFFIXES[data[0] % len(pycan.LOG_SUFFIXES)] if data else ".log"
    path = SCRATCH / f"input{suffix}"
    path.write_bytes(data[1:])
    try:
        log = pycan.read_log(path)
        frames = list(log)
    except UsageError as e:
        fuzz_common.one_line(str(e), "UsageError")
        return
    for f in frames:
        assert isinstance(f, Frame), f
        assert 0 <= f.frame_id <= (0x1FFFFFFF if f.extended else 0x7FF), f
        assert isinstance(f.data, bytes) and len(f.data) in (FD_LENGTHS if f.fd else CLASSIC_LENGTHS), f
        assert isinstance(f.t_ns, int) and 0 <= f.t_ns < 2**63, f  # what an MCAP recording's int64 times hold
        assert f.fd or not f.brs, f
    for w in getattr(log, "warnings", []):
        fuzz_common.one_line(w, "warning")


def one_input(data: bytes) -> None:
    with fuzz_common.findings_let_through():  # none unless HIL_FUZZ_ALLOW names some
        check(data)


if __name__ == "__main__":
    fuzz_common.fuzz(one_input)
