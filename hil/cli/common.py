"""Argument helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path

import numpy as np

from hil import scenario
from hil.bus import config as bus_config
from hil.errors import TooLarge, UsageError
from hil.protocol import wire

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


def number(what: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False, integer: bool = False):
    """An argparse ``type``: a finite number (an integer with ``integer``) in [lo, hi] ((lo, hi] with
    ``lo_open``); anything else is one line naming the flag, the value and the bound (exit 2)."""
    def parse(text: str):
        try:
            v = int(text, 0) if integer else float(text)
        except ValueError:
            v = None
        ok = v is not None and math.isfinite(v) and (lo is None or (v > lo if lo_open else v >= lo)) and (hi is None or v <= hi)
        if not ok:
            raise argparse.ArgumentTypeError(f"expected {what}, but got {text!r}")
        return v
    return parse


#: decimation of the TRUTH and ESTIMATE streams: every Nth envelope frame (TRUTH: 0 = none)
TRUTH_EVERY = number("an integer from 0 (no TRUTH) to 1000000", 0, 1_000_000, integer=True)
ESTIMATE_EVERY = number("an integer from 1 to 1000000", 1, 1_000_000, integer=True)

#: a duration in seconds an option may name: a year is more than any bench run
SECONDS = number("a number of seconds from 0 to 3.2e7", 0.0, 3.2e7)
POSITIVE_SECONDS = number("a number of seconds > 0 and at most 3.2e7", 0.0, 3.2e7, lo_open=True)


def add_truth_arguments(p) -> None:
    """Where a recording's truth comes from: never assumed (hil.recording.reader.decode)."""
    g = p.add_argument_group("truth (a result that needs truth is only computed against the truth named here)")
    g.add_argument("--truth", choices=("frames", "scenario", "none"), default="frames",
                   help="frames: the recorded TRUTH frames, none without them (default); scenario: the trajectory of the "
                        "scenario attached to the recording; none: no truth")
    g.add_argument("--truth-model", metavar="SCENARIO", help="take this scenario's trajectory (file or shipped name) as truth")
    g.add_argument("--commanded-speed", type=number("a speed in rad/s with |speed| <= 1e5", -1e5, 1e5), metavar="RAD_S",
                   help="the speed the motor was commanded to: velocity estimates are also given against it (Table 4)")


def truth_from_args(args):
    """The ``truth`` argument of :func:`hil.recording.reader.decode` the flags name."""
    if args.truth_model:
        if args.truth != "frames":
            raise UsageError(f"--truth-model: expected it alone, but --truth {args.truth} names another truth as well")
        return scenario.load(args.truth_model)
    return args.truth


def held_or_streamed(held, streamed, can_stream: bool = True) -> tuple:
    """(what ``held(foresee)`` read, None), or (None, what ``streamed()`` made) where the held
    read is too large (foreseen from the file's first part where it ``can_stream``): the
    recording read whole where it fits, else as it is read. A foreseen stop where the stream
    cannot take the run (``streamed()`` None) is no verdict: the whole read decides."""
    try:
        return held(can_stream), None
    except TooLarge as e:
        if not can_stream:
            raise
        too_large = e.with_traceback(None)  # the read's arrays, which its traceback holds, let go before the stream
    got = streamed()
    if got is not None:
        return None, got
    if too_large.foreseen:
        return held(False), None
    raise too_large


def output_dir(flag: str, path) -> Path:
    """A directory to write into, checked before any work: a file there is an error, not a crash
    at the end of the run."""
    p = Path(path)
    try:
        is_file = p.exists() and not p.is_dir()
    except OSError as e:  # a name the system refuses (too long, say) can be no directory either
        raise UsageError(f"{flag}: expected a directory to write into, but {str(p)!r} cannot be one ({e.strerror})") from None
    if is_file:
        raise UsageError(f"{flag}: expected a directory to write into, but {str(p)!r} is a file")
    return p


def input_file(flag: str, path, what: str = "a file") -> Path:
    """An input file checked before any path is derived from it (an empty name is the directory
    '.', whose name has no suffix to replace)."""
    p = Path(path)
    try:
        ok = str(path) != "" and p.is_file()
    except OSError as e:
        raise UsageError(f"{flag}: expected {what}, but {str(path)!r} cannot be one ({e.strerror})") from None
    if not ok:
        why = "is empty" if str(path) == "" else "is a directory" if p.is_dir() else "does not exist"
        raise UsageError(f"{flag}: expected {what}, but {str(path)!r} {why}")
    return p


def output_file(flag: str, path, what: str = "a file name") -> Path:
    """An output file checked before any work: not a directory, in a directory that exists and is
    writable, a name the system accepts (a name that is taken is not an error here: recorders
    write NAME-1 beside it)."""
    p = Path(path)
    try:
        if p.is_dir():
            raise UsageError(f"{flag}: expected {what}, but {str(p)!r} is a directory")
        parent = p.parent
        if not parent.is_dir():
            why = "is not a directory" if parent.exists() else "does not exist"
            raise UsageError(f"{flag}: expected a file in an existing directory, but {str(parent)!r} {why}")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise UsageError(f"{flag}: expected a file in a writable directory, but {str(parent)!r} is not writable")
        if len(p.name.encode(errors="surrogateescape")) > os.pathconf(parent, "PC_NAME_MAX"):
            raise UsageError(f"{flag}: expected a file name this file system accepts, but {p.name[:40]!r}... is too long")
    except OSError as e:
        raise UsageError(f"{flag}: expected {what}, but {str(p)!r} cannot be one ({e.strerror})") from None
    return p


def velocity_table(velocity: dict, commanded_rad_s: float | None) -> str:
    """The paper's Table 4 as fixed-width text: {name: VelocityStats.as_dict()}."""
    head = f"{'demodulator':14}{'vel AVG (rad/s)':>18}{'vel STD (rad/s)':>18}"
    if commanded_rad_s is not None:
        head += f"{f'AVG - {commanded_rad_s:g}':>18}{f'RMS about {commanded_rad_s:g}':>18}"
    lines = [head]
    for name, v in velocity.items():
        row = f"{name:14}{v['vel_avg']:18.4g}{v['vel_std']:18.4g}"
        if commanded_rad_s is not None:
            row += f"{v['vel_avg_minus_commanded']:18.4g}{v['vel_rms_about_commanded']:18.4g}"
        lines.append(row)
    return "\n".join(lines)


def metrics_table(rows: dict, columns=TABLE2_COLUMNS) -> str:
    """A fixed-width table of {name: metrics dict}."""
    head = f"{'demodulator':14}" + "".join(f"{label:>16}" for _, label in columns)
    lines = [head]
    for name, m in rows.items():
        lines.append(f"{name:14}" + "".join(f"{m[key]:16.4g}" for key, _ in columns))
    return "\n".join(lines)


#: values of one tuning axis at most (a grid of several axes multiplies them; hil.core.sweep runs them at once)
MAX_AXIS_VALUES = 10_000


def parse_axis(text: str) -> tuple[str, list]:
    """``name=v1,v2,v3`` or ``name=start:stop:count`` (inclusive linspace) -> (name, values)."""
    if "=" not in text:
        raise UsageError(f"--grid: expected NAME=v1,v2 or NAME=start:stop:count, but got {text!r}")
    name, spec = text.split("=", 1)
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            n = int(n)
            if not 1 <= n <= MAX_AXIS_VALUES:
                raise UsageError(f"--grid {name}: expected a count from 1 to {MAX_AXIS_VALUES}, but got {n!r}")
            values = np.linspace(float(a), float(b), n).tolist()
        else:
            values = [float(v) for v in spec.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--grid {name}: expected numbers like 0.5,1,2 or 200:600:41, but got {spec!r}") from None
    if not values or len(values) > MAX_AXIS_VALUES or not all(math.isfinite(v) for v in values):
        raise UsageError(f"--grid {name}: expected 1 to {MAX_AXIS_VALUES} finite values, but got {spec!r}")
    return name.strip(), values


# --- the bus flags, shared by every command that opens a bus (python-can's add_bus_arguments) ------

def add_bus_arguments(parser, fd_default: bool = False) -> None:
    """The shared bus flags (python-can style) for every node command."""
    g = parser.add_argument_group("bus (python-can: arguments > CAN_INTERFACE/CAN_CHANNEL > can.conf > socketcan vcan0)")
    g.add_argument("-i", "--interface", help="python-can interface: socketcan, virtual, udp_multicast, ... (default socketcan)")
    g.add_argument("-c", "--channel", help="channel: vcan0, can0, a virtual bus name, a multicast group (default per interface)")
    g.add_argument("-b", "--bitrate", type=int, help="nominal bit rate, bit/s (hardware interfaces)")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bit rate, bit/s (hardware interfaces)")
    g.add_argument("--fd", action=argparse.BooleanOptionalAction, default=fd_default,
                   help=f"CAN FD (needed for TRUTH/ESTIMATE at full rate; default {'on' if fd_default else 'off'})")
    g.add_argument("--internal-channel", metavar="CH",
                   help="second channel of the same interface for the bench-internal CAN FD streams (TRUTH, ESTIMATE), "
                        "keeping them off the board's classic bus (default: the same bus)")
    g.add_argument("--reconnect", action="store_true",
                   help="survive the interface going down: reopen it with exponential backoff (0.05 s doubling to 2 s) "
                        "instead of failing; the report says how often and for how long it was down")


#: library parameter -> the flag that sets it, for error messages: the library says what was wrong
#: in its own terms ("override: expected key=value"), the command line in its flags ("--set: ...")
FLAGS = {"interface": "--interface", "channel": "--channel", "bitrate": "--bitrate", "data_bitrate": "--data-bitrate",
         "override": "--set", "constraint": "--subject-to", "netns": "--netns"}


def config_from_args(args) -> bus_config.BusConfig:
    """The bus from parsed arguments (then the environment, python-can's config file, the default)."""
    with flag_errors(FLAGS):
        return bus_config.resolve(getattr(args, "interface", None), getattr(args, "channel", None), getattr(args, "bitrate", None),
                                  bool(getattr(args, "fd", False)), getattr(args, "data_bitrate", None),
                                  getattr(args, "internal_channel", None), bool(getattr(args, "reconnect", False)))


class flag_errors:
    """Say a library's :class:`UsageError` in the command line's terms: an error that starts with a
    parameter name in ``flags`` (``"interface: expected ..."``, ``"override KEY: ..."``) starts with
    its flag instead. :func:`hil.cli.main.main` runs every command inside one with :data:`FLAGS`."""

    def __init__(self, flags: dict = FLAGS):
        self.flags = flags

    def __enter__(self):
        return self

    def __exit__(self, kind, e, tb):
        if kind is not None and issubclass(kind, UsageError):
            m = re.match(r"(\w+)(?=[: ])", str(e))
            if m and m.group(1) in self.flags:
                raise UsageError(self.flags[m.group(1)] + str(e)[m.end():]) from None
        return False


DEFAULT_BITRATE, DEFAULT_DATA_BITRATE = 1_000_000.0, 5_000_000.0  # the board's bus, and the bench's CAN FD data phase


def add_measured_bus_arguments(p) -> None:
    """The bit rates the bus measured from a recording is loaded against (hil info, hil report)."""
    p.add_argument("--bitrate", type=number("a bit rate from 10 kbit/s to 1 Mbit/s", 1e4, 1e6), default=DEFAULT_BITRATE,
                   help="the bus's nominal bit rate for the measured load (default 1 Mbit/s, the board's)")
    p.add_argument("--data-bitrate", type=number("a bit rate from 10 kbit/s to 12 Mbit/s", 1e4, 1.2e7), default=DEFAULT_DATA_BITRATE,
                   help="the CAN FD data-phase bit rate (default 5 Mbit/s)")


def bus_text(b: dict) -> str:
    """The measured bus beside the DBC's budget (hil protocol's worst-case bits per frame)."""
    lines = [f"bus, measured over {b['span_s']:.3f} s (worst-case bits with stuffing, as hil protocol counts them):"]
    for name, c in b["channels"].items():
        lines.append(f"  {name:15} {c['frames']:>10} frames, load {100 * (c['load'] or 0):.2f} %"
                     + (f" (budget {100 * c['budget_load']:.2f} %)" if "budget_load" in c else "")
                     + f" at {c['bitrate'] / 1e6:g} Mbit/s"
                     + (f" ({c['data_bitrate'] / 1e6:g} Mbit/s data phase)" if name == "bench-internal" else ""))
    if any("budget_load" in c for c in b["channels"].values()):
        lines.append("  (budget: the DBC's streams at the recording's sample rate, TRUTH and ESTIMATE at the bench's default decimation)")
    lines.append(f"  {'message':15} {'frames':>10} {'rate Hz':>10} {'budget Hz':>10} {'load %':>8} {'period':>10} {'jitter p99':>11} "
                 f"{'jitter max':>11}")
    for fid, r in b["by_id"].items():
        m = wire.lookup(int(fid, 16))
        name = m.name if m else fid
        per = f"{1e3 * r['period_median_s']:.3f} ms" if "period_median_s" in r else "-"
        jp = f"{1e6 * r['jitter_p99_s']:.0f} us" if "jitter_p99_s" in r else "-"
        jm = f"{1e6 * r['jitter_max_s']:.0f} us" if "jitter_max_s" in r else "-"
        rate = f"{r['rate_hz']:.1f}" if r["rate_hz"] else "-"
        budget = f"{r['budget_rate_hz']:.1f}" if "budget_rate_hz" in r else "-"
        lines.append(f"  {name:15} {r['frames']:>10} {rate:>10} {budget:>10} {100 * (r['load'] or 0):>8.3f} {per:>10} {jp:>11} {jm:>11}")
    lines.append(f"  error frames {b['error_frames']}, controller state changes {b['state_changes']}, bus-off {b['bus_off']}")
    return "\n".join(lines)
