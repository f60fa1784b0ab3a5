"""``hil``: entry point. Errors a user can cause print one line (``error: ...``) and exit 2 for
usage errors; ``--debug`` shows the traceback instead."""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import logging
import signal
import sys

from hil import __version__
from hil.errors import HilError

#: subcommand modules under hil.cli, in help order; each defines add_subparser(subparsers)
SUBCOMMANDS = ["paper", "offline", "tune", "protocol", "vcan", "sim", "demod", "log", "bench", "firmware", "board", "conformance",
               "replay", "report", "info", "export", "import_log", "faults", "regress", "control", "calibrate", "study"]
#: the command a module of SUBCOMMANDS adds, where it is not the module's name
_COMMAND_OF = {"import_log": "import"}
#: the options before the command (none takes a value)
_GLOBAL_OPTIONS = frozenset({"--debug", "-v", "-vv", "-vvv", "--verbose", "-h", "--help", "--version"})


#: errors of a path the user gave, as opposed to faults of the machine
_PATH_ERRNOS = frozenset({errno.ENAMETOOLONG, errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EACCES, errno.EPERM,
                          errno.EEXIST, errno.EROFS, errno.ELOOP, errno.EINVAL})
#: a fault of the machine met while writing (no path to name): one line, exit 1
_MACHINE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG})


def _printable(text: str) -> str:
    """``text`` with control characters escaped (a newline in an argument would split the line)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's usage errors: one line, exit 2, "error: --flag: expected ..." as ours
        self.exit(2, f"error: {_printable(message.removeprefix('argument '))}\n")

    def _get_values(self, action, arg_strings):
        # Python 3.11's argparse drops a "--" given as an option's value (--flag=--) and then
        # stores [] for a single-valued option whatever its type: refuse it here instead
        if action.option_strings and action.nargs is None and arg_strings == ["--"]:
            self.error(f"{'/'.join(action.option_strings)}: expected a value, but got '--'")
        return super()._get_values(action, arg_strings)


def _command(argv: list[str]) -> str | None:
    """The module of the command ``argv`` names (its first word after the global options), or
    None where it names none of them (help, a typo: every command is then listed)."""
    by_command = {_COMMAND_OF.get(m, m): m for m in SUBCOMMANDS}
    for word in argv:
        if word not in _GLOBAL_OPTIONS:
            return by_command.get(word)
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or, given the ``argv`` it will parse, of the one command it
    names: each command's module imports what that command runs, and importing all of them took
    0.5-0.8 s more of every start (a bench starts three)."""
    parser = _Parser(prog="hil", description="Resolver-to-digital HIL bench over CAN (Liu & Wu 2018).")
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    only = None if argv is None else _command(argv)
    for name in SUBCOMMANDS if only is None else [only]:
        try:
            importlib.import_module(f"hil.cli.{name}").add_subparser(sub)
        except Exception as e:  # one broken subcommand must not break the others
            logging.getLogger(__name__).warning("subcommand %s unavailable: %s", name, e)
    return parser


@contextlib.contextmanager
def _without(*names: str):
    """Inside it, ``import name`` raises ImportError (a library's optional import then takes the
    module as not installed); after it, the module imports as usual."""
    blocked = [n for n in names if n not in sys.modules]
    for n in blocked:
        sys.modules[n] = None  # the import system's "not found" marker
    try:
        yield
    finally:
        for n in blocked:
            if sys.modules.get(n, 0) is None:
                del sys.modules[n]


def entry() -> None:
    """The ``hil`` command (its console script, ``python -m hil``): :func:`main` in a process of
    its own. There python-can is imported without asammdf: cantools imports python-can, which
    imports asammdf and, through it, pandas for MF4 classes of python-can's own, 0.85 s and 45-63
    MiB of every start where the ``mdf`` extra is installed. hil's MDF4 logging is
    :mod:`hil.bus.mdf`, which imports asammdf itself when asked. A program that imports hil as a
    library keeps python-can as it is."""
    with _without("asammdf"):
        import hil.bus.pycan  # noqa: F401 - python-can, and through the DBC cantools
        import hil.protocol.wire  # noqa: F401
    sys.exit(main())


def main(argv: list[str] | None = None) -> int:
    # SIGTERM and SIGHUP end the process like Ctrl-C: every command's KeyboardInterrupt path cleans
    # up (the live loops take them as a stop request instead: hil.live.runner.stop_on_signals)
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    from hil.cli.common import flag_errors  # here, not at the top: entry() imports python-can first

    if argv is None:
        argv = sys.argv[1:]
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)], format="%(levelname)s %(name)s: %(message)s")
    try:
        with flag_errors():
            return int(args.func(args) or 0)
    except HilError as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 141
    except OSError as e:
        # a path the system refuses (too long, missing, not allowed) that no command check named
        # first: still one line naming the path; a fault of the machine (disk full, I/O) exits 1
        if not args.debug and e.filename is None and e.errno in _MACHINE_ERRNOS:  # a full disk while writing: no traceback to read
            print(f"error: the system refused a write: {e.strerror} (errno {e.errno})", file=sys.stderr)
            return 1
        if args.debug or e.filename is None:
            raise
        print(f"error: {_printable(str(e.filename))}: expected a path this system accepts, but got: {e.strerror}", file=sys.stderr)
        return 2 if e.errno in _PATH_ERRNOS else 1


if __name__ == "__main__":
    entry()
