"""Bad input at the command line: one line naming the value, exit code 2, no traceback."""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


def hil(*args):
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, needle", [
    (["offline", "paper-case1", "--set", "demodulators.type3.ripple_db=0"], "ripple_db"),
    (["offline", "paper-case1", "--set", "demodulators.type3.ripple_db=-1"], "but got -1"),
    (["offline", "paper-case1", "--set", "demodulators.type3.omega0_rad_s=0"], "omega0_rad_s"),
    (["offline", "paper-case1", "--set", "scenario.sample_rate_hz=100"], "but got 100"),
    (["offline", "paper-case1", "--set", "resolver.colour=1"], "resolver.colour: unknown key"),
    (["offline", "no-such-scenario"], "no-such-scenario"),
    (["tune", "paper-case1", "--grid", "omega0_rad_s=a:b:c"], "omega0_rad_s"),
    (["tune", "paper-case1", "--demod", "atan", "--grid", "cutoff_hz=1,2"], "atan"),
    (["tune", "paper-case1", "--grid", "omega0_rad_s=300,400", "--subject-to", "pos_peak=1"], "--subject-to"),
    (["tune", "paper-case1"], "--grid"),
    (["offline"], "scenario"),
    (["demod", "--fd", "--poll-period-us", "-3"], "but got -3.0"),
    (["sim", "--rt-priority", "100"], "--rt-priority"),
    (["sim", "--spin-us", "nan"], "--spin-us"),
    (["sim", "--spin-us", "250"], "but got '250'"),
    (["bench", "--demod-rt-priority", "-1"], "--demod-rt-priority"),
    (["bench", "--sim-rt-priority", "100"], "--sim-rt-priority"),
    (["bench", "--demod-poll-us", "-1"], "--demod-poll-us"),
    (["log", "--poll-period-us", "nan", "-o", "/nonexistent/x.mcap"], "--poll-period-us"),
])
def test_usage_errors(args, needle):
    r = hil(*args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0]


def test_library_errors_name_the_parameter_and_the_cli_names_the_flag():
    from hil import scenario
    from hil.bus import config
    from hil.errors import UsageError

    with pytest.raises(UsageError, match="^override: expected key=value, but got 'foo'$"):
        scenario.apply_overrides({}, ["foo"])
    with pytest.raises(UsageError, match="^interface: expected one of .*, but got 'nonesuch'$"):
        config.resolve("nonesuch")
    r = hil("offline", "paper-case1", "--set", "foo")
    assert r.returncode == 2 and r.stderr.strip() == "error: --set: expected key=value, but got 'foo'"
    r = hil("bench", "-i", "nonesuch")
    assert r.returncode == 2 and r.stderr.startswith("error: --interface: expected one of") and "'nonesuch'" in r.stderr


def test_offline_json_twin():
    human = hil("offline", "paper-case1")
    machine = hil("offline", "paper-case1", "--json")
    assert human.returncode == 0 and machine.returncode == 0
    data = json.loads(machine.stdout)
    assert set(data["metrics"]) == {"type2", "type3", "atan"}
    # the table printed for people carries the same numbers
    assert f"{data['metrics']['type2']['vel_std']:.4g}" in human.stdout


def test_tune_ranks_feasible_settings_and_json(tmp_path):
    r = hil("tune", "paper-case2", "--grid", "ripple_db=0.5,1,2", "--grid", "omega0_rad_s=300:450:3",
            "--subject-to", "pos_peak<=4.2e-4", "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    rows = res["rows"]
    assert len(rows) == 9 and res["configurations"] == 9
    feasible = [x for x in rows if x["feasible"]]
    assert all(abs(x["pos_peak"]) <= 4.2e-4 for x in feasible) and all(abs(x["pos_peak"]) > 4.2e-4 for x in rows if not x["feasible"])
    assert 0 < len(feasible) < 9  # the bound really cuts
    assert res["best"] == min(feasible, key=lambda x: abs(x["vel_std"]))
    assert (tmp_path / "tradeoff.png").stat().st_size > 10_000


@pytest.mark.parametrize("err, code", [(errno.ENAMETOOLONG, 2), (errno.EACCES, 2), (errno.ENOSPC, 1)])
def test_an_os_error_on_a_path_is_one_line_naming_it(monkeypatch, capsys, err, code):
    """What no command's own check caught: a path error is the user's (exit 2), a full disk the machine's (exit 1)."""
    from hil.cli import main as main_mod

    def boom(args):
        raise OSError(err, os.strerror(err), "/some/where\nelse")

    parser = main_mod.build_parser
    monkeypatch.setattr(main_mod, "build_parser", lambda argv=None: _with_func(parser(argv), "protocol", boom))
    assert main_mod.main(["protocol"]) == code
    err_text = capsys.readouterr().err
    assert err_text.count("\n") == 1 and "/some/where\\nelse" in err_text and os.strerror(err) in err_text


def _with_func(parser, command, func):
    for action in parser._subparsers._group_actions:
        action.choices[command].set_defaults(func=func)
    return parser


def test_a_command_s_parser_is_built_alone_and_help_or_a_typo_lists_every_command():
    """hil CMD imports CMD's module, none of the other commands' (their imports were 0.5-0.8 s of
    every start); with no command, or one that does not exist, every command is there to list."""
    from hil.cli import main as main_mod

    root = Path(__file__).resolve().parent.parent
    code = ("import sys; from hil.cli import main; main.build_parser(sys.argv[1:]); "
            "print(' '.join(m for m in main.SUBCOMMANDS if 'hil.cli.' + m in sys.modules))")
    for argv, want in ((["protocol", "--json"], "protocol"), (["-v", "--debug", "import", "x.log"], "import_log"),
                       (["replay", "--offline"], "replay")):
        out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120, cwd=root)
        assert out.returncode == 0 and out.stdout.split() == [want], (argv, out.stdout, out.stderr[-500:])

    def commands(argv):
        return set(main_mod.build_parser(argv)._subparsers._group_actions[0].choices)

    every = commands(None)
    assert len(every) == len(main_mod.SUBCOMMANDS) and "import" in every
    assert commands(["--help"]) == commands(["bogus"]) == commands([]) == commands(["-v", "--frobnicate", "report"]) == every
    assert commands(["-vv", "import"]) == {"import"}
