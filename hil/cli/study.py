"""``hil study [--json] [--out DIR] [--no-figures]``: the resolver-error study beside Table 2."""

from __future__ import annotations


def add_subparser(sub) -> None:
    p = sub.add_parser("study", help="each resolver error swept: position and velocity error with and without correction")
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.errors import UsageError

    raise UsageError("study: expected a finished study, but got one not built yet")
