"""Coverage-guided fuzz target: the command line, parsed and checked the way `hil` does it, up to
the first piece of a command's real work.

    python tests/fuzz_cli.py [-atheris_runs=N] [-max_total_time=S] [CORPUS_DIR ...]

An input is one argv, built two ways (the first byte's low bit chooses):
  - from the parser hil.cli.main.build_parser() builds: a command path, its positionals and some
    of its flags (a new command or flag is fuzzed as soon as it is added), with values drawn from
    pools that fit each flag's kind (numbers such as nan, inf, 1e308, -1 and 2**63 for number
    flags, the parser's own choices, KEY=VALUE overrides from a shipped scenario's keys, grid axes,
    constraints, ids, interfaces) or from the input's bytes;
  - as raw NUL-separated tokens (readable seeds: tests/test_bad_input.py's command lines), where
    @REC, @LOG, @TOML, @DIR, @FILE and @NEW name files in the scratch directory.
Paths are only ever inside a scratch directory: every '/' of a fuzzed token becomes '_' and the
target works in that directory.

There is no seam between a command's checks and its work (each run() checks, then works), so the
target runs the command's own run() with the work cut off: the functions that simulate, open a
bus, build firmware, write a file or start a process raise ReachedWork (a BaseException, so no
`except Exception` in a command swallows it). Creating an output file or directory is where work
starts too, but a creation the system would refuse (a name too long, a missing directory) raises
the OSError it would have raised: a command must check its outputs or say so in one line. What must hold:
  - parsing exits 2 with one line "error: ..." on stderr, or gives a namespace in which every
    single-valued option holds one value;
  - the command then ends in ReachedWork (its checks passed), a HilError with a one-line message
    (a UsageError for bad input), or returns an exit code (commands with no work to cut off, such
    as `hil protocol` and `hil info`); any other exception is a crash;
  - a command whose checks passed holds no NaN or infinite number among its options (every number
    flag is checked before the work it feeds).
"""

from __future__ import annotations

import argparse
import builtins
import contextlib
import errno
import io
import math
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import fuzz_common  # noqa: E402

with fuzz_common.instrumented(__name__ == "__main__"):
    import importlib

    from hil import scenario
    from hil.bus import pycan
    from hil.cli import main as cli_main
    from hil.cli.common import flag_errors
    from hil.errors import HilError, UsageError
    from hil.protocol import wire

PARSER = cli_main.build_parser()
SCRATCH = fuzz_common.scratch_dir("hil-fuzz-cli-")


class ReachedWork(BaseException):  # noqa: N818 - not an error: the command's checks passed
    """A command got past its checks to its real work (which the target does not run)."""


# --- the scratch directory: the only files a fuzzed argv can name ---------------------------------

def _seed(kind: str, name: str) -> bytes:
    path = fuzz_common.CORPUS / kind / f"seed-{name}"
    return path.read_bytes() if path.is_file() else b""


def _files() -> dict[str, str]:
    (SCRATCH / "dir").mkdir(exist_ok=True)
    (SCRATCH / "FILE").write_text("not a directory")
    shutil.copy(scenario.resolve_path("paper-case1"), SCRATCH / "good.toml")
    (SCRATCH / "bad.toml").write_text("[scenario]\nduration_s = nan\n")
    (SCRATCH / "rec.mcap").write_bytes(_seed("mcap", "scenario"))
    (SCRATCH / "rec.log").write_bytes(_seed("logs", "log")[1:])  # a logs seed is a suffix byte, then the file
    return {"@REC": str(SCRATCH / "rec.mcap"), "@LOG": str(SCRATCH / "rec.log"), "@TOML": str(SCRATCH / "good.toml"),
            "@BAD": str(SCRATCH / "bad.toml"), "@DIR": str(SCRATCH / "dir"), "@FILE": str(SCRATCH / "FILE"),
            "@NEW": str(SCRATCH / "new"), "@NEWLOG": str(SCRATCH / "new.log"), "@NEWMCAP": str(SCRATCH / "new.mcap")}


FILES = _files()
PATHS = [*FILES.values(), str(SCRATCH / "missing.mcap"), str(SCRATCH / "new.asc"), str(SCRATCH / "new.blf"), str(SCRATCH / "dir" / "x"),
         *(str(SCRATCH / ("n" * 300 + suffix)) for suffix in ("", ".log", ".mcap", ".toml")),  # names too long
         str(SCRATCH / "FILE" / "x.log"), str(SCRATCH / "missing" / "x.mcap"), *scenario.shipped()]  # no such directory


def _safe(token: str) -> str:
    """A fuzzed token that cannot name anything outside the scratch directory (argv holds no NUL);
    @-names (longest first) become the scratch files'."""
    token = token.replace("/", "_").replace("\0", "")
    for name in sorted(FILES, key=len, reverse=True):
        token = token.replace(name, FILES[name])
    return token


# --- value pools, by what a flag takes -----------------------------------------------------------

NUMBERS = ["nan", "NaN", "-nan", "inf", "-inf", "+Infinity", "1e308", "-1e308", "1e309", "-1", "0", "-0", "1", "2", "0.5", "1e-300",
           "5e-324", "0x10", "0b11", "0o7", "1_000", " 7 ", "", "3.2e7", "3.3e7", "3600", "3601", "60", "99", "100", "1e6", "1000001",
           "100000", "100001", "6553.5", "86400", "86401", str(2**31), str(2**63), str(-2**63 - 1), "9" * 30, "1e", "--1", "\u0663",
           "0.000001", "72", "16", "8", "9", "-99"]
TOML_VALUES = ["1e308", "nan", "inf", "-inf", "-1", "0", "1", "0.5", "2e9", "true", '"x"', '""', '"x/../../victim"', "[]", "[1, 2]",
               "[[1]]", "{}", "{a = 1}", "[nan]", "1979-05-27", "18446744073709551616", '"' + "a" * 100 + '"', "[1,", "={"]
GRID_NAMES = ["ripple_db", "omega0_rad_s", "ka_per_s2", "order", "t1_s", "cutoff_hz", "lowpass_order", "bogus", ""]
METRICS = ["pos_avg", "pos_std", "vel_avg", "vel_std", "pos_peak", "vel_peak", "bogus"]
STRINGS = ["", " ", "-", "--", "x", "\u00e9", "a" * 300, "a\nb", "%s", "{}", "..", ".", "=", "0x", "ALL", "vcan0", "can0", "hil"]
INTERFACES = sorted(pycan.VALID_INTERFACES)[:8] + ["socketcan", "virtual", "udp_multicast", "nope", ""]


def _scenario_keys() -> list[str]:
    keys = []

    def walk(prefix, table):
        for k, v in table.items():
            key = f"{prefix}.{k}" if prefix else k
            keys.append(key)
            if isinstance(v, dict):
                walk(key, v)

    walk("", scenario.load("paper-case1").data)
    return keys + ["faults.events", "faults.seed", "trajectory.file", "bogus.key", "scenario", "a..b", ".", ""]


SCENARIO_KEYS = _scenario_keys()


def _rare(d: fuzz_common.Data, n: int) -> bool:
    return d.int_in(0, n) == n


def _number(d: fuzz_common.Data) -> str:
    way = d.int_in(0, 3)
    if way == 2:
        return str(d.int_in(-2**40, 2**40))
    if way == 3:
        return repr(math.ldexp(d.int_in(-2**20, 2**20), d.int_in(-1100, 1000)))  # |x| < 2**1021: finite
    return d.pick(NUMBERS)


def _free(d: fuzz_common.Data) -> str:
    return d.pick(STRINGS) if d.bool() else _safe(d.text(24))


def _value(d: fuzz_common.Data, action: argparse.Action) -> str:
    """A value for one flag or positional, of the kind it takes (or, now and then, any string).
    Rare choices are a range's top value: past the input's end (zeros) the common ones are made."""
    if _rare(d, 15):
        return _free(d)
    dest = action.dest
    if action.choices:
        return _free(d) if _rare(d, 3) else str(d.pick(list(action.choices)))
    if action.type is not None and action.type is not Path:
        return _number(d)
    if dest == "overrides":
        return f"{d.pick(SCENARIO_KEYS)}={d.pick(TOML_VALUES) if d.bool() else _number(d)}"
    if dest == "grid":
        if d.bool():
            return f"{d.pick(GRID_NAMES)}={_number(d)}:{_number(d)}:{_number(d)}"
        return f"{d.pick(GRID_NAMES)}=" + ",".join(_number(d) for _ in range(d.int_in(0, 3)))
    if dest == "subject_to":
        return f"{d.pick(METRICS)}{d.pick(['<=', '>=', '<', '>', '=', ''])}{_number(d)}"
    if dest == "ids":
        return ",".join(d.pick([_number(d), "0x100", "0x721", "0x1FFFFFFF", "0x20000000", ""]) for _ in range(d.int_in(1, 3)))
    if dest in ("messages", "demod", "demodulator"):
        names = [m.name for m in wire.database().messages] + ["type2", "type3", "atan"]
        return ",".join(d.pick(names + ["", "nope"]) for _ in range(d.int_in(1, 2)))
    if dest == "interface":
        return d.pick(INTERFACES)
    if dest in ("channel", "internal_channel", "log_channel", "names", "case"):
        return _free(d)
    return _safe(d.text(16)) if _rare(d, 3) else d.pick(PATHS)


def _leaves(parser, path=()) -> list[tuple[tuple, argparse.ArgumentParser]]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [(path, parser)]
    return [leaf for s in subs for name, p in s.choices.items() for leaf in _leaves(p, (*path, name))]


def _flags(parser) -> list[argparse.Action]:
    return [a for a in parser._actions if a.option_strings and not isinstance(a, (argparse._HelpAction, argparse._VersionAction))]


COMMANDS = _leaves(PARSER)
ALL_FLAGS = [a for _, p in COMMANDS for a in _flags(p)]


def _structured(d: fuzz_common.Data) -> list[str]:
    path, p = d.pick(COMMANDS)
    argv = [d.pick(["--debug", "-v", "-vv"])] if _rare(d, 7) else []
    argv += list(path)
    for a in p._actions:
        if not a.option_strings and not isinstance(a, argparse._SubParsersAction) and not _rare(d, 7):
            argv += [_value(d, a) for _ in range(1 if a.nargs in (None, "?") else d.int_in(0, 2))]
    for _ in range(d.int_in(0, 6)):
        a = d.pick(ALL_FLAGS) if _rare(d, 15) else d.pick(_flags(p) or ALL_FLAGS)
        flag = d.pick(a.option_strings)
        if a.nargs == 0:
            argv.append(flag)
        elif _rare(d, 7):
            argv.append(f"{flag}={_value(d, a)}" if flag.startswith("--") else flag + _value(d, a))
        elif _rare(d, 31):
            argv.append(flag)  # its value missing
        else:
            argv += [flag, _value(d, a)]
    if _rare(d, 15):
        argv.insert(d.int_in(0, len(argv)), d.pick(["--", "-", _free(d)]))
    return argv


def argv_of(data: bytes) -> list[str]:
    d = fuzz_common.Data(data)
    if d.int_in(0, 255) & 1:
        return [_safe(t.decode("utf-8", "replace")) for t in d.rest().split(b"\0")]
    return _structured(d)


# --- the work, cut off ---------------------------------------------------------------------------

def _stop(name: str):
    def stub(*args, **kwargs):
        raise ReachedWork(name)
    return stub


#: module attribute -> what it starts: simulating, decoding into figures, a bus, a firmware build,
#: files written, processes (the command modules reach them as module.attribute)
WORK = ["hil.offline.run", "hil.analysis.paper.reproduce", "hil.analysis.tune.tune", "hil.analysis.tune.tune_many", "hil.analysis.report.write",
        "hil.analysis.report.summary", "hil.analysis.replay.offline", "hil.analysis.replay.to_bus", "hil.analysis.faultmatrix.matrix",
        "hil.analysis.regress.check", "hil.analysis.regress.update", "hil.live.bench.run", "hil.bus.pair.open_bus",
        "hil.board.conformance.run", "hil.board.firmware.generate", "hil.board.firmware.build", "hil.board.firmware.stale_files",
        "hil.board.float32.agreement", "hil.board.float32.coefficients_header", "hil.bus.vcan.up", "hil.bus.vcan.down",
        "hil.cli.bench._reexec_in_netns"]
#: names the command modules import directly (from x import Name): replaced in each hil.cli module
WORK_NAMES = ["SimulatorNode", "DemodulatorNode", "LoggerNode", "StandInBoard", "run_node", "Controller"]


def _writes(mode) -> bool:
    return any(c in str(mode) for c in "wax+")


def _refused(path, mode: str = "w") -> OSError | None:
    """The error creating ``path`` would raise (a name too long, a directory missing or a file on
    the way, a directory there, an existing file for mode x), found without creating anything."""
    try:
        os.stat(path)
    except FileNotFoundError:
        parent = os.path.dirname(os.path.abspath(path))
        return None if os.path.isdir(parent) else FileNotFoundError(errno.ENOENT, "No such file or directory", str(path))
    except OSError as e:
        return e
    if os.path.isdir(path):
        return IsADirectoryError(errno.EISDIR, "Is a directory", str(path))
    return FileExistsError(errno.EEXIST, "File exists", str(path)) if "x" in mode else None


def _compile_cache(file) -> bool:
    """Whether ``file`` is in a compile cache outside the scratch directory: numba probes and
    writes its cache (``__pycache__`` beside hil.core.kernels) the first time a command runs a
    kernel that is not cached yet. That is no command's work, and no fuzzed path can name it."""
    if isinstance(file, int):
        return False
    path = Path(os.fspath(file)).resolve()
    return "__pycache__" in path.parts and not path.is_relative_to(SCRATCH.resolve())


@contextlib.contextmanager
def work_cut_off():
    """Every piece of real work raises ReachedWork; whatever else would touch the world (a file
    written, a directory made, a process, a socket) does too, so a new command that works
    before these names can do nothing but stop."""
    saved = []

    def patch(obj, name, value):
        saved.append((obj, name, getattr(obj, name)))
        setattr(obj, name, value)

    real_open, real_mkdir = builtins.open, os.mkdir

    def guarded_open(file, mode="r", *args, **kwargs):
        if _writes(mode) and not _compile_cache(file):
            # the work starts with the file's creation; a creation that would fail fails as it would
            refused = _refused(file, str(mode)) if not isinstance(file, int) else None
            if refused is not None:
                raise refused
            raise ReachedWork(f"open({file!r}, {mode!r})")
        return real_open(file, mode, *args, **kwargs)

    def guarded_mkdir(path, *args, **kwargs):
        if os.path.exists(path):
            return real_mkdir(path, *args, **kwargs)  # raises FileExistsError: what the command does with that is its own
        refused = _refused(path)
        if refused is not None:
            raise refused
        raise ReachedWork(f"mkdir({path!r})")

    try:
        for dotted in WORK:
            mod, name = dotted.rsplit(".", 1)
            patch(importlib.import_module(mod), name, _stop(dotted))
        for mod in [m for n, m in list(sys.modules.items()) if n.startswith("hil.cli.") and m is not None]:
            for name in WORK_NAMES:
                if hasattr(mod, name):
                    patch(mod, name, _stop(f"{mod.__name__}.{name}"))
        patch(builtins, "open", guarded_open)
        patch(io, "open", guarded_open)
        patch(os, "mkdir", guarded_mkdir)
        patch(subprocess.Popen, "__init__", _stop("subprocess.Popen"))
        patch(socket, "socket", _stop("socket.socket"))
        yield
    finally:
        for obj, name, value in reversed(saved):
            setattr(obj, name, value)


# --- the target ----------------------------------------------------------------------------------

def _actions(argv: list[str]) -> list[argparse.Action]:
    """The actions of the command path that ``argv`` names (the top level's and each subparser's)."""
    out, parser = list(PARSER._actions), PARSER
    for token in argv:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if subs and token in subs[0].choices:
            parser = subs[0].choices[token]
            out += parser._actions
    return out


def _numbers(args: argparse.Namespace):
    for k, v in vars(args).items():
        for x in v if isinstance(v, list) else [v]:
            if isinstance(x, float):
                yield k, x


def check(data: bytes) -> None:
    check_argv(argv_of(data))


def check_argv(argv: list[str]) -> None:
    """The invariants above for one argv (tests/test_fuzz_properties.py builds its own)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            args = PARSER.parse_args(argv)
        except SystemExit as e:
            args, code = None, e.code
    if args is None:
        if code == 0:  # a --help or --version among the tokens
            assert out.getvalue().strip(), (argv, "exit 0 and nothing printed")
            return
        assert code == 2, (argv, code, err.getvalue())
        msg = err.getvalue()
        assert msg.startswith("error: "), (argv, msg)
        if not fuzz_common.known("argparse-newline"):  # argparse prints unrecognized arguments as they are
            fuzz_common.one_line(msg, f"argparse error for {argv!r}")
        return
    # Python 3.11's argparse gives --flag=-- as [] (it drops the '--' and keeps a list of no values)
    # whatever the flag's type: a number flag holding a list
    wrong = [a.dest for a in _actions(argv) if a.nargs is None and isinstance(a, argparse._StoreAction)
             and isinstance(getattr(args, a.dest, None), list)]
    if wrong and fuzz_common.known("argparse-dashdash"):
        return
    assert not wrong, f"{argv!r}: single-valued options holding lists: {wrong} = {[getattr(args, w) for w in wrong]}"
    here = os.getcwd()
    os.chdir(SCRATCH)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()), work_cut_off(), flag_errors():
            code = args.func(args)
    except ReachedWork:
        bad = [(k, x) for k, x in _numbers(args) if not math.isfinite(x)]
        if bad and fuzz_common.known("unchecked-float"):
            return
        assert not bad, f"{argv!r}: reached the work with non-finite option values {bad}"
        return
    except HilError as e:
        fuzz_common.one_line(str(e), f"{type(e).__name__} for {argv!r}")
        assert isinstance(e, UsageError) or e.exit_code == 1, (argv, e)
        return
    finally:
        os.chdir(here)
    assert code in (0, 1, None), (argv, code)


def one_input(data: bytes) -> None:
    with fuzz_common.findings_let_through():  # none unless HIL_FUZZ_ALLOW names some
        check(data)


if __name__ == "__main__":
    fuzz_common.fuzz(one_input)
