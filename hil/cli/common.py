"""Argument helpers shared by the subcommands."""

from __future__ import annotations

import numpy as np

from hil import scenario
from hil.errors import UsageError

TABLE2_COLUMNS = (("pos_avg", "pos AVG (rad)"), ("pos_std", "pos STD (rad)"), ("vel_avg", "vel AVG (rad/s)"),
                  ("vel_std", "vel STD (rad/s)"), ("pos_peak", "pos peak"), ("vel_peak", "vel peak"))


def add_scenario_argument(p, default: str | None = None) -> None:
    """The SCENARIO positional (required, or ``default`` when given) and its ``--set`` overrides."""
    kw = {"nargs": "?", "default": default} if default else {}
    shipped = ", ".join(scenario.shipped())
    p.add_argument("scenario", help=f"scenario TOML file or shipped name ({f'default {default}; ' if default else ''}shipped: {shipped})", **kw)
    add_set_argument(p)


def add_set_argument(p) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set demodulators.type3.ripple_db=0.5 (repeatable)")


def metrics_table(rows: dict, columns=TABLE2_COLUMNS) -> str:
    """A fixed-width table of {name: metrics dict}."""
    head = f"{'demodulator':14}" + "".join(f"{label:>16}" for _, label in columns)
    lines = [head]
    for name, m in rows.items():
        lines.append(f"{name:14}" + "".join(f"{m[key]:16.4g}" for key, _ in columns))
    return "\n".join(lines)


def parse_axis(text: str) -> tuple[str, list]:
    """``name=v1,v2,v3`` or ``name=start:stop:count`` (inclusive linspace) -> (name, values)."""
    if "=" not in text:
        raise UsageError(f"--grid: expected NAME=v1,v2 or NAME=start:stop:count, but got {text!r}")
    name, spec = text.split("=", 1)
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            n = int(n)
            if n < 1:
                raise ValueError
            values = np.linspace(float(a), float(b), n).tolist()
        else:
            values = [float(v) for v in spec.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--grid {name}: expected numbers like 0.5,1,2 or 200:600:41, but got {spec!r}") from None
    if not values:
        raise UsageError(f"--grid {name}: expected at least one value, but got {spec!r}")
    return name.strip(), values
