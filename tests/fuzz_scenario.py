"""Coverage-guided fuzz target: scenario TOML text, loaded as `hil offline FILE` loads it.

    python tests/fuzz_scenario.py [-atheris_runs=N] [-max_total_time=S] [CORPUS_DIR ...]

The input is the file's bytes. hil.scenario.loader.loads(bytes) either returns a Scenario or
raises UsageError with a one-line message; anything else is a crash. A Scenario it returns is
within the budget the loader promises (a duration, a rate and a sample count it accepts, at least
one demodulator), and loading never simulates: under the fuzz process's address-space cap
(fuzz_common.MEMORY_LIMIT_BYTES) a scenario of hours at 1 MHz loads in the memory its text takes.
A relative ``trajectory.file`` is looked up in a scratch directory holding one small CSV, traj.csv.

Half the mutations are libFuzzer's own (bytes, with tests/fuzz_corpus/scenario.dict when given
-dict=), half structural (tests/fuzz_toml.py: a value, a type or a key of the parsed scenario
changed and the TOML written again), so most inputs get past the TOML parser to the checks.
"""

from __future__ import annotations

import math
import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import fuzz_common  # noqa: E402
import fuzz_toml  # noqa: E402

with fuzz_common.instrumented(__name__ == "__main__"):
    from hil.errors import UsageError
    from hil.scenario import loader

SCRATCH = fuzz_common.scratch_dir("hil-fuzz-scenario-")
(SCRATCH / "traj.csv").write_text("# t_s,theta_rad\n0,0\n0.5,1\n1,3\n")


def check(data: bytes) -> None:
    try:
        s = loader.loads(data, base_dir=SCRATCH, origin="fuzz.toml")
    except UsageError as e:
        fuzz_common.one_line(str(e), "UsageError")
        return
    assert isinstance(s, loader.Scenario)
    assert math.isfinite(s.duration_s) and s.duration_s > 0, s.duration_s
    assert loader.MIN_SAMPLE_RATE_HZ <= s.sample_rate_hz <= loader.MAX_SAMPLE_RATE_HZ, s.sample_rate_hz
    assert 0 <= s.n_samples <= loader.max_samples(), (s.duration_s, s.sample_rate_hz)
    assert s.demodulators and all(isinstance(n, str) for n in s.demodulators), s.demodulators
    assert s.window.start_s < s.duration_s, (s.window, s.duration_s)
    assert loader.NAME_PATTERN.fullmatch(s.name), s.name


def one_input(data: bytes) -> None:
    with fuzz_common.findings_let_through():  # none unless HIL_FUZZ_ALLOW names some
        check(data)


def mutator(data: bytes, max_size: int, seed: int) -> bytes:
    import atheris

    rng = random.Random(seed)
    if rng.random() < 0.5:
        return atheris.Mutate(data, max_size)
    return fuzz_toml.mutate_scenario_bytes(data, rng)[:max_size]


if __name__ == "__main__":
    fuzz_common.fuzz(one_input, mutator)
