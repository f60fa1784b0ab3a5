"""The coverage-guided fuzz targets, each run as a subprocess for a bounded budget.

Each target starts from its checked-in corpus (tests/fuzz_corpus/<target>/: seeds, and the
regression-* inputs that once broke it, which are run first) and writes what it finds into a
temporary directory, so the checked-in corpus never changes here. libFuzzer stops at the first
crash (an exception other than the documented ones, a broken invariant, an input slower than
-timeout, an allocation past the target's 2 GB address-space cap) and writes crash-*, timeout-*
or oom-*: the test fails naming it, with the traceback. A target that outlives its budget by a
wide margin is killed with its whole process group.

Budgets (wall time on a 2-core machine, shared): the frame decoders 100 000 inputs or 20 s
(~3 s), the other four 12 s of fuzzing each after their corpus (13-15 s each): about 65 s for
the file.

A target fails here on a regression-* input (docs/fuzzing.md lists each) until the code that
input once broke is fixed: that is what those inputs are for.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
CORPUS = HERE / "fuzz_corpus"
SECONDS = 12

pytestmark = pytest.mark.skipif(importlib.util.find_spec("atheris") is None,
                                reason="atheris is not installed (pip install atheris: the 'test' extra)")


def _fuzz(target: str, tmp_path: Path, *flags: str, corpus: Path | None = None, budget_s: float = 120):
    """Run tests/fuzz_<target>.py in tmp_path; returns (CompletedProcess-like, crash files)."""
    new = tmp_path / "new"
    new.mkdir()
    dirs = [str(new)] + ([str(corpus)] if corpus is not None else [])
    # own session: on a timeout the target and anything it started go together. libFuzzer's
    # -timeout arms a periodic SIGALRM (every timeout / 2 + 1 s); one that lands while the target
    # exits after "Done" kills it (rc -14: seen in a CI run, and 1 in 4 runs at -timeout=2). At 60
    # the first comes at 31 s, after every run's -max_total_time; a hung input is still caught
    # (a timeout-* file) by the alarm at 93 s at the latest, inside budget_s.
    p = subprocess.Popen([sys.executable, str(HERE / f"fuzz_{target}.py"), "-timeout=60", "-rss_limit_mb=2048", *flags, *dirs],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=budget_s)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        pytest.fail(f"fuzz_{target}.py ran past {budget_s} s and was killed: {err[-3000:]}")
    found = sorted(f.name for f in tmp_path.iterdir() if f.name.startswith(("crash-", "timeout-", "oom-", "leak-", "slow-unit-")))
    # libFuzzer's log is long: atheris's report of the uncaught exception says what broke
    log = out + err
    tail = log[log.find("=== Uncaught"):][:4000] if "=== Uncaught" in log else err[-3000:]
    return p.returncode, found, err, tail, new


def test_decoders_survive_coverage_guided_fuzzing(tmp_path):
    # from an empty corpus: the frame decoders need no seed to get going
    rc, found, err, tail, new = _fuzz("decoders", tmp_path, "-atheris_runs=100000", "-max_total_time=20")
    assert rc == 0 and not found, (found, tail)
    assert "Done" in err  # libFuzzer finished its budget (not an early exit)
    assert any(new.iterdir())  # it found inputs that cover new code


@pytest.mark.parametrize("target, flags", [
    ("scenario", [f"-dict={CORPUS / 'scenario.dict'}"]),
    ("logs", [f"-dict={CORPUS / 'logs.dict'}"]),
    ("mcap", ["-max_len=65536"]),  # content mutations write a recording again, a little longer than its seed
    ("cli", []),
])
def test_target_survives_its_corpus_and_bounded_fuzzing(tmp_path, target, flags):
    rc, found, err, tail, new = _fuzz(target, tmp_path, f"-max_total_time={SECONDS}", *flags, corpus=CORPUS / target)
    assert rc == 0 and not found, (target, found, tail)
    assert "INITED" in err and "Done" in err, err[-2000:]  # the whole corpus ran, then the budget
