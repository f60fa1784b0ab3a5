"""What the coverage-guided fuzz targets (tests/fuzz_*.py) share.

Each target is a plain function ``one_input(data: bytes)`` that raises (an ``AssertionError`` or
whatever the code under test let through) when an invariant breaks, and returns otherwise. It
consumes its bytes through :class:`Data`, our own deterministic reader, so the same function runs
under atheris (``python tests/fuzz_X.py [libFuzzer flags] [CORPUS ...]``) and in plain pytest over
the checked-in corpus (tests/test_fuzz_properties.py), with or without atheris installed.

Run as a script, a target first caps its address space (:data:`MEMORY_LIMIT_BYTES`): an input that
makes the code allocate without a bound then fails with ``MemoryError``, a crash, instead of
taking the machine's memory.
"""

from __future__ import annotations

import contextlib
import os
import resource
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CORPUS = Path(__file__).resolve().parent / "fuzz_corpus"

#: the fuzz process's address-space cap: hil with numpy, scipy, numba and atheris imported takes
#: ~0.6 GB of address space (VmSize), so 2 GB leaves ~1.4 GB for one input: far more than any
#: small input needs, far less than an allocation sized by a fuzzed length or count
MEMORY_LIMIT_BYTES = 2 << 30

#: known findings in code the targets do not own, each let through while hunting for others:
#: HIL_FUZZ_ALLOW=name,TypeName@file.py,... (names: the ``known(...)`` calls in the targets;
#: TypeName@file.py: an exception of that type raised in that file). Empty by default: every
#: finding fails the run
ALLOWED = frozenset(filter(None, os.environ.get("HIL_FUZZ_ALLOW", "").split(",")))


def known(name: str) -> bool:
    """Whether the known finding ``name`` is to be let through in this run (see :data:`ALLOWED`)."""
    return name in ALLOWED


def tolerated(e: BaseException) -> bool:
    """Whether exception ``e`` is a known finding let through in this run: an :data:`ALLOWED` entry
    ``TypeName@file.py`` names its type and the file of the innermost frame it was raised in."""
    tb = e.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    where = Path(tb.tb_frame.f_code.co_filename).name if tb is not None else ""
    return f"{type(e).__name__}@{where}" in ALLOWED


@contextlib.contextmanager
def findings_let_through():
    """Inside: an exception :func:`tolerated` lets through ends the input as handled."""
    try:
        yield
    except Exception as e:
        if not tolerated(e):
            raise


class Data:
    """Reads choices from fuzz input bytes, front to back; past the end every read gives zeros, so
    any input, even empty, is a complete case. Small mutations of the input change few choices,
    which is what lets a coverage-guided fuzzer climb."""

    def __init__(self, data: bytes):
        self.data = bytes(data)
        self.pos = 0

    def remaining(self) -> int:
        return max(0, len(self.data) - self.pos)

    def bytes(self, n: int) -> bytes:
        out = self.data[self.pos:self.pos + max(0, n)]
        self.pos += len(out)
        return out

    def int_in(self, lo: int, hi: int) -> int:
        """An integer in [lo, hi], from as few bytes as the range needs."""
        span = hi - lo
        if span <= 0:
            return lo
        raw = self.bytes((span.bit_length() + 7) // 8)
        return lo + int.from_bytes(raw, "big") % (span + 1)

    def bool(self) -> bool:
        return bool(self.int_in(0, 1))

    def pick(self, seq):
        seq = list(seq)
        return seq[self.int_in(0, len(seq) - 1)]

    def text(self, max_len: int) -> str:
        """A short string of the input's bytes (UTF-8, anything undecodable replaced)."""
        return self.bytes(self.int_in(0, max_len)).decode("utf-8", "replace")

    def rest(self) -> bytes:
        return self.bytes(self.remaining())


def one_line(message: str, what: str = "message") -> None:
    """The project's error style: a non-empty message on one line."""
    assert message.strip(), f"{what}: empty"
    assert "\n" not in message.strip() and "\r" not in message, f"{what} is not one line: {message!r}"


def limit_memory(limit_bytes: int = MEMORY_LIMIT_BYTES) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = limit_bytes if hard == resource.RLIM_INFINITY else min(limit_bytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))


def scratch_dir(prefix: str) -> Path:
    """A private temporary directory for a fuzz process's files (removed at exit)."""
    d = tempfile.TemporaryDirectory(prefix=prefix)
    _KEEP.append(d)
    return Path(d.name)


_KEEP: list = []


def instrumented(enabled: bool):
    """atheris's import instrumentation for hil's modules when running as a fuzzer, else nothing
    (pytest imports the targets to replay the corpus without atheris). Not the compiled kernels:
    numba compiles a function from its bytecode, and atheris's coverage calls in it are no types
    numba knows (the read's frame scatter and the report's passes are compiled on the way)."""
    if not enabled:
        return contextlib.nullcontext()
    import atheris

    return atheris.instrument_imports(include=["hil"], exclude=["hil.core.kernels"])


def fuzz(one_input, custom_mutator=None) -> None:
    """Run ``one_input`` under atheris with the memory cap; libFuzzer's flags come from argv.
    ``custom_mutator(data, max_size, seed) -> bytes`` replaces libFuzzer's byte mutations."""
    import atheris

    limit_memory()
    atheris.Setup(sys.argv, one_input, **({"custom_mutator": custom_mutator} if custom_mutator else {}))
    atheris.Fuzz()
