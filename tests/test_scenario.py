import math

import pytest

from hil import scenario
from hil.analysis import paper
from hil.errors import UsageError
from hil.scenario import loader


def test_shipped_paper_scenarios_are_the_paper_cases():
    c1, c2 = scenario.load("paper-case1"), scenario.load("paper-case2")
    assert c1.trajectory.kind == "constant_speed" and c1.trajectory.omega_rad_s == pytest.approx(2 * math.pi)
    assert c2.trajectory.kind == "constant_acceleration" and c2.trajectory.alpha_rad_s2 == pytest.approx(10 * math.pi)
    for s in (c1, c2):
        assert s.sample_rate_hz == 10e3
        assert list(s.demodulators) == ["type2", "type3", "atan"]
        t3 = s.demodulators["type3"]
        assert (t3.ripple_db, t3.omega0_rad_s, t3.order, t3.prototype) == (1.0, 378.0, 3, "chebyshev")
        assert s.demodulators["type2"].ka_per_s2 == 46.3e3


def test_scenario_amplitude_and_noise_are_the_inferred_values():
    # The shipped numbers must be what `hil paper` infers from Table 2 (to the 3 digits written).
    c1, c2 = scenario.load("paper-case1"), scenario.load("paper-case2")
    inf = paper.infer(c1, c2)
    assert c1.resolver.amplitude_v == pytest.approx(inf["amplitude_v"], rel=1e-3)
    assert c1.resolver.noise_std_v == pytest.approx(inf["noise_std_v"], rel=1e-3)


def test_overrides_are_parsed_as_toml():
    s = scenario.load("paper-case1", ["demodulators.type3.ripple_db=0.5", "resolver.adc.enabled=true", "scenario.name=\"x y\""])
    assert s.demodulators["type3"].ripple_db == 0.5 and s.resolver.adc.enabled is True and s.name == "x y"


@pytest.mark.parametrize("override, message", [
    ("demodulators.type3.ripple=1", r"demodulators\.type3\.ripple: unknown key"),
    ("resolver.noise=1", r"resolver\.noise: unknown key"),
    ("bogus.x=1", r"bogus: unknown section"),
    ("resolver.noise_std_v=\"loud\"", r"resolver\.noise_std_v: expected a number, but got 'loud'"),
    ("resolver.adc.bits=12.5", r"resolver\.adc\.bits: expected an integer, but got 12\.5"),
    ("demodulators.type3.ripple_db=0", r"demodulators\.type3\.ripple_db: expected a pass-band ripple in \(0, 20\] dB, but got 0"),
    ("demodulators.type3.omega0_rad_s=-5", r"demodulators\.type3\.omega0_rad_s: .* but got -5"),
    ("demodulators.type2.t1_s=1e-4", r"demodulators\.type2\.t1_s: expected t1_s > t2_s"),
    ("scenario.sample_rate_hz=150", r"demodulators\.type2: sample_rate_hz: .* stable .* but got 150"),
    ("demodulators.type3.kind=\"type9\"", r"demodulators\.type3\.kind: expected one of"),
    ("trajectory.kind=\"spiral\"", r"trajectory\.kind: expected one of"),
    ("metrics.start_s=5", r"metrics\.start_s: expected a start before the end"),
    ("scenario.duration_s=0", r"scenario\.duration_s: expected a duration > 0"),
])
def test_bad_scenarios_name_the_key_and_the_value(override, message):
    with pytest.raises(UsageError, match=message):
        scenario.load("paper-case1", [override])


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(UsageError, match="expected a TOML file"):
        scenario.load(str(tmp_path / "none.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname=1")
    with pytest.raises(UsageError, match="expected valid TOML"):
        scenario.load(str(bad))


def test_table_trajectory_from_csv(tmp_path):
    (tmp_path / "traj.csv").write_text("# t_s,theta_rad\n0,0\n1,2\n2,3\n")
    f = tmp_path / "s.toml"
    f.write_text('[scenario]\nduration_s = 2.0\n[trajectory]\nkind = "table"\nfile = "traj.csv"\n[demodulators.type3]\n')
    s = scenario.load(str(f))
    assert s.trajectory.t_s == (0.0, 1.0, 2.0) and s.trajectory.theta_rad == (0.0, 2.0, 3.0)


def test_loads_takes_text_or_bytes_and_names_its_origin(tmp_path):
    text = scenario.resolve_path("paper-case1").read_text()
    s = loader.loads(text.encode(), ["scenario.duration_s=2.5"])
    assert s.duration_s == 2.5 and s.name == "paper-case1" and s.source_text == text
    # the first non-UTF-8 byte is the e acute (0xe9) at offset 22 of '[scenario]\nname = "caf\xe9"'
    with pytest.raises(UsageError, match=r"^x\.toml: expected a UTF-8 TOML file, but byte 22 is not UTF-8$"):
        loader.loads('[scenario]\nname = "caf\xe9"\n'.encode("latin-1"), origin="x.toml")
    with pytest.raises(UsageError, match=r"^x\.toml: expected valid TOML"):
        loader.loads("[scenario", origin="x.toml")


def test_a_name_the_system_refuses_is_no_file():
    # found by tests/fuzz_cli.py (tests/fuzz_corpus/cli/regression-1): a 300-character scenario
    # name made os.stat raise ENAMETOOLONG, a traceback instead of the one-line error
    with pytest.raises(UsageError, match=r"^scenario: expected a TOML file or one of .*, but got 'aaaa"):
        scenario.load("a" * 300)
    with pytest.raises(UsageError, match=r"^trajectory\.file: expected a regular CSV file"):
        scenario.load("paper-case1", ['trajectory.kind="table"', f'trajectory.file="{"b" * 300}"'])


def test_a_scenario_file_is_bounded_before_it_is_read(tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:  # sparse: no disk taken, but its size is what the check reads
        f.truncate(loader.MAX_SCENARIO_FILE_BYTES + 1)
    with pytest.raises(UsageError, match=rf"expected a scenario TOML file of at most 16 MiB, but it has {loader.MAX_SCENARIO_FILE_BYTES + 1} bytes"):
        scenario.load(str(big))


@pytest.mark.parametrize("override", ["demodulators.type2.t1_s=1e308", "demodulators.type2.ka_per_s2=1e308"])
def test_loop_parameters_that_overflow_are_named(override):
    # found by tests/fuzz_cli.py (tests/fuzz_corpus/cli/regression-3): each value passes its own
    # range check, but the discretised loop is NaN and numpy raised LinAlgError (a traceback)
    with pytest.raises(UsageError, match=r"^demodulators\.type2: expected parameters that give a finite loop"):
        scenario.load("paper-case1", [override])


@pytest.mark.parametrize("text, message", [
    # found by tests/fuzz_scenario.py (tests/fuzz_corpus/scenario/regression-4): Path(5e-324), a TypeError
    ('[trajectory]\nkind = "table"\nfile = 5e-324\n', r"^trajectory\.file: expected the name of a CSV file \(a string\), but got 5e-324$"),
    # regression-5: finite points whose spline overflows; scipy warned, then raised ValueError
    ('[trajectory]\nkind = "table"\nt_s = [0.0, 0.5, 1]\ntheta_rad = [0, 1, -1e308]\n',
     r"^trajectory: expected values it can be built from, but got t_s=\(0\.0, 0\.5, 1\.0\), theta_rad=\(0\.0, 1\.0, -1e\+308\) \(FloatingPointError: overflow"),
    # keys are shown on the message's one line: a TOML key may hold a newline
    ('"a\\nb" = 1\n', r"^'a\\nb': expected a key of printable characters, but got 'a\\nb'$"),
    ('[trajectory]\nkind = "constant_speed"\n[[faults.events]]\nkind = "drop"\nstart_s = 0\nduration_s = 1\n"k\\tk" = 1\n',
     r"^faults\.events\[0\]\.'k\\tk': expected a key of printable characters"),
])
def test_fuzzed_scenarios_are_one_line_errors(text, message):
    with pytest.raises(UsageError, match=message) as e:
        loader.loads(text)
    assert "\n" not in str(e.value)
