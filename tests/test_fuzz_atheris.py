"""The coverage-guided fuzz target for the frame decoders (tests/fuzz_decoders.py) runs for a
bounded budget (100 000 inputs or 20 s, whichever comes first; ~3 s here) in a subprocess, from
an empty corpus in a temporary directory; any exception other than the documented ones (None
from wire.decode, ValueError from columns.raw_columns, BatchError from framebatch.unpack) makes
libFuzzer write crash-* and exit non-zero."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

TARGET = Path(__file__).resolve().parent / "fuzz_decoders.py"


@pytest.mark.skipif(importlib.util.find_spec("atheris") is None,
                    reason="atheris is not installed (pip install atheris: the 'test' extra)")
def test_decoders_survive_coverage_guided_fuzzing(tmp_path):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    done = subprocess.run([sys.executable, str(TARGET), "-atheris_runs=100000", "-max_total_time=20", str(corpus)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    crashes = sorted(p.name for p in tmp_path.glob("crash-*"))
    assert done.returncode == 0 and not crashes, (crashes, done.stderr[-3000:])
    assert "Done" in done.stderr  # libFuzzer finished its budget (not an early exit)
    assert any(corpus.iterdir())  # it found inputs that cover new code
