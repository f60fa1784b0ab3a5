"""Property-based tests: whatever the input, the only failure is a one-line UsageError.

Scenario parsing takes arbitrary tables (known and unknown keys, any TOML value type); frame
decoding takes arbitrary ids and payloads. Then the four surfaces the fuzz targets cover (the
command line, scenario text, every log format, MCAP recordings) with the targets' own invariants
(tests/fuzz_*.py: check()): here Hypothesis builds the inputs (and shrinks a failure to a small
one), and the checked-in corpus is replayed without atheris, so a regression shows in any run.
"""

import tomllib
import tracemalloc
from pathlib import Path

import fuzz_cli  # tests/ is on sys.path under pytest
import fuzz_common
import fuzz_logs
import fuzz_mcap
import fuzz_mutate_recording
import fuzz_scenario
import fuzz_toml
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil import scenario
from hil.cli.common import output_dir
from hil.errors import UsageError
from hil.protocol import wire
from hil.scenario import loader

toml_scalars = st.one_of(
    st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.lists(st.floats(-10, 10), max_size=4),
)
KEYS = {
    "scenario": ["name", "duration_s", "sample_rate_hz", "description", "bogus"],
    "trajectory": ["kind", "omega_rad_s", "alpha_rad_s2", "theta0_rad", "t_s", "theta_rad", "step_rad", "ramp_s", "bogus"],
    "resolver": ["amplitude_v", "noise_std_v", "seed", "amplitude_imbalance", "phase_shift_rad", "adc", "bogus"],
    "metrics": ["start_s", "end_s", "settle_pos_rad", "bogus"],
    "detection": ["los_set_v", "los_clear_v", "lot_set_rad", "false_lock_samples", "bogus"],
}
KINDS = st.sampled_from(["constant_speed", "constant_acceleration", "sinusoidal_speed", "speed_reversal", "position_step", "table", "nope"])


@st.composite
def scenario_tables(draw):
    data = {}
    for section, keys in KEYS.items():
        if draw(st.booleans()):
            table = {k: draw(toml_scalars) for k in draw(st.lists(st.sampled_from(keys), max_size=4, unique=True))}
            if section == "trajectory" and draw(st.booleans()):
                table["kind"] = draw(KINDS)
            data[section] = table
    if draw(st.booleans()):
        data["demodulators"] = {
            draw(st.sampled_from(["type2", "type3", "atan", "x"])): {
                k: draw(toml_scalars)
                for k in draw(st.lists(st.sampled_from(["kind", "ripple_db", "omega0_rad_s", "order", "ka_per_s2", "cutoff_hz",
                                                        "normalization", "bogus"]), max_size=3, unique=True))
            }
        }
    if draw(st.booleans()):
        data[draw(st.sampled_from(["unknown", "bench", "faults"]))] = {}
    return data


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario_tables())
def test_scenario_parsing_never_fails_other_than_usage_error(data):
    try:
        s = scenario.from_dict(data)
    except UsageError as e:
        msg = str(e)
        assert msg and "\n" not in msg
    else:
        assert s.duration_s > 0 and s.sample_rate_hz > 0 and s.demodulators


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=64))
def test_frame_decoding_never_raises(frame_id, payload):
    out = wire.decode(frame_id, payload)
    assert out is None or (isinstance(out[0], str) and isinstance(out[1], dict))
    if out is not None:
        assert all(np.isfinite(float(v)) for v in out[1].values())


# --- the fuzz targets' surfaces --------------------------------------------------------------

TARGETS = {"cli": fuzz_cli, "scenario": fuzz_scenario, "logs": fuzz_logs, "mcap": fuzz_mcap}
CORPUS_FILES = sorted((t, p.name) for t in TARGETS for p in (fuzz_common.CORPUS / t).iterdir() if p.is_file())


def _seeds(target: str) -> list[bytes]:
    return [p.read_bytes() for p in sorted((fuzz_common.CORPUS / target).glob("seed-*"))]


@pytest.mark.parametrize("target, name", CORPUS_FILES, ids=[f"{t}/{n}" for t, n in CORPUS_FILES])
def test_the_checked_in_corpus_passes_its_target(target, name):
    # regression-* are inputs that once broke a target; until the code they point at is fixed
    # (docs/fuzzing.md lists each), their test fails here
    TARGETS[target].check((fuzz_common.CORPUS / target / name).read_bytes())


def _arg_value(draw, action):
    if action.type not in (None, Path) and not action.choices:
        return draw(st.one_of(st.sampled_from(fuzz_cli.NUMBERS), st.floats().map(repr), st.integers().map(str)))
    if draw(st.integers(0, 9)) == 0:
        return fuzz_cli._safe(draw(st.text(max_size=12)))
    return fuzz_cli._value(fuzz_common.Data(draw(st.binary(min_size=4, max_size=16))), action)


@st.composite
def command_lines(draw):
    path, parser = draw(st.sampled_from(fuzz_cli.COMMANDS))
    argv = list(path)
    for a in parser._actions:  # its positionals, now and then one missing
        if not a.option_strings and draw(st.integers(0, 7)):
            argv.append(_arg_value(draw, a))
    flags = fuzz_cli._flags(parser) or fuzz_cli.ALL_FLAGS
    for a in draw(st.lists(st.sampled_from(flags), max_size=5)):
        flag = draw(st.sampled_from(a.option_strings))
        argv += [flag] if a.nargs == 0 else [flag, _arg_value(draw, a)]
    return argv


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(command_lines())
def test_a_command_line_parses_and_is_checked_or_is_one_usage_error(argv):
    fuzz_cli.check_argv(argv)


SHIPPED_DATA = [tomllib.loads(scenario.resolve_path(n).read_text()) for n in scenario.shipped()]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(scenario_tables(), st.sampled_from(SHIPPED_DATA)), st.randoms(use_true_random=False), st.integers(0, 3))
def test_scenario_text_loads_or_is_one_usage_error(data, rng, n_mutations):
    for _ in range(n_mutations):
        data, _what = fuzz_toml.mutate(data, rng)
    text = fuzz_toml.dumps(data).encode()
    if rng.random() < 0.3:
        text = fuzz_toml.mutate_text(text, rng)[0]
    fuzz_scenario.check(text)


@settings(max_examples=25, deadline=None)
@given(st.floats(1.0, 1e6), st.floats(0.5, 1.0))
def test_loading_a_scenario_at_its_budget_allocates_nothing_per_sample(rate_hz, fraction):
    # a run of at least half the budget (max_samples(), ~40 M samples or more) would need >= 320 MB
    # for one float64 per sample; loading builds the configuration only, so its peak is the
    # text's and the loops' (a few kB), far under the 16 MB allowed here
    duration_s = fraction * loader.max_samples() / rate_hz
    text = (f"[scenario]\nduration_s = {duration_s!r}\nsample_rate_hz = {rate_hz!r}\n"
            f'[trajectory]\nkind = "constant_speed"\nomega_rad_s = 0.1\n[demodulators.atan]\ncutoff_hz = {rate_hz / 10!r}\n')
    loader.loads(text)  # numpy's and scipy's first-call caches are not the scenario's
    tracemalloc.start()
    try:
        s = loader.loads(text)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert s.n_samples >= loader.max_samples() // 2 - 1
    assert peak < 16 << 20, peak


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(_seeds("logs")), st.randoms(use_true_random=False), st.integers(1, 4), st.booleans())
def test_a_damaged_log_file_reads_or_is_one_usage_error(seed, rng, n_mutations, other_suffix):
    head, body = seed[:1], seed[1:]
    for _ in range(n_mutations):
        body = fuzz_toml.mutate_text(body, rng)[0]
    if other_suffix:  # one format's bytes under another's name
        head = bytes([rng.randrange(len(fuzz_logs.pycan.LOG_SUFFIXES))])
    fuzz_logs.check(head + body)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(_seeds("mcap")), st.randoms(use_true_random=False), st.sampled_from(["bytes", "content", "content"]))
def test_a_damaged_recording_reads_and_decodes_or_is_one_error(seed, rng, depth):
    if depth == "bytes":
        data = fuzz_mutate_recording.mutate_bytes(seed, rng)[0]
    else:
        out = fuzz_mutate_recording.mutate_content(seed, rng, fuzz_mcap.SCRATCH)
        data = out[0] if out else seed
    fuzz_mcap.check(data)


@pytest.mark.parametrize("flag, argv", [("--out", ["report", "REC", "--no-figures", "--out"]), ("--out-dir", ["bench", "--out-dir"])])
def test_an_output_directory_the_system_refuses_is_one_line(flag, argv):
    # tests/fuzz_corpus/cli/regression-10 and -11: a 300-character directory name made
    # Path.exists raise ENAMETOOLONG in hil.cli.common.output_dir, a traceback before any work
    with pytest.raises(UsageError, match=rf"^{flag}: expected a directory to write into, but 'a{{300}}' cannot be one \(File name too long\)$"):
        output_dir(flag, "a" * 300)
    rec = str(fuzz_common.CORPUS / "mcap" / "seed-scenario")
    fuzz_cli.check_argv([rec if a == "REC" else a for a in argv] + ["a" * 300])  # one line through the command itself
