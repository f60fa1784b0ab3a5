"""Scenario files: one TOML format drives offline runs, the paper reproduction and the live bench.

    [scenario]      name, description, duration_s, sample_rate_hz
    [trajectory]    kind = constant_speed | constant_acceleration | sinusoidal_speed |
                    speed_reversal | position_step | table, plus that kind's parameters
    [resolver]      amplitude_v, noise_std_v, amplitude_imbalance, offsets, phase_shift_rad,
                    interference_v/_hz, seed; [resolver.adc] enabled, bits, full_scale_v
    [demodulators.NAME]  kind = type2 | type3 | atan, plus its parameters; loops also take
                    normalization, nominal_amplitude_v, init
    [metrics]       start_s, end_s, settle_pos_rad, settle_vel_rad_s
    [detection]     fault thresholds shared by every demodulator (hil.core.faults.Detection)
    [correction]    the envelope correction ahead of every demodulator (hil.core.correction:
                    online offset/gain/quadrature, excitation phase, harmonic table), all off by default
    [faults]        the fault timeline (hil.scenario.faults), applied live and offline

Every key is checked: an unknown key, a wrong type or an out-of-range value is a
:class:`~hil.errors.UsageError` naming the dotted key and the value. ``--set a.b=value`` overrides
(value parsed as TOML, else taken as a string) are applied before checking.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import re
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil import resources
from hil.core import trajectories
from hil.core.correction import Correction
from hil.core.demodulators import AtanConfig, LoopOptions, Type2Config, Type3Config
from hil.core.faults import Detection
from hil.core.metrics import Window
from hil.core.resolver import Adc, Resolver
from hil.errors import UsageError
from hil.scenario import faults

SCENARIO_DIR = Path(__file__).parent / "shipped"
DEMODULATOR_KINDS = {"type2": Type2Config, "type3": Type3Config, "atan": AtanConfig}
LOOP_OPTION_KEYS = tuple(f.name for f in dataclasses.fields(LoopOptions))

#: extra top-level tables, each validated into an object kept in ``Scenario.sections``
SECTION_VALIDATORS = {"faults": faults.validate}


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    sample_rate_hz: float
    trajectory: object
    resolver: Resolver
    demodulators: dict  # name -> Type2Config | Type3Config | AtanConfig, in file order
    window: Window
    description: str = ""
    sections: dict = field(default_factory=dict)  # validated extra sections (e.g. "bench")
    data: dict = field(default_factory=dict)  # the merged TOML data, for recordings and reports
    source_text: str = ""
    detection: Detection = field(default_factory=Detection)
    correction: Correction = field(default_factory=Correction)

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s * self.sample_rate_hz))


def _type_name(default) -> str:
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, float) or default is None:
        return "a number"
    if isinstance(default, str):
        return "a string"
    if isinstance(default, tuple):
        return "an array of numbers"
    return type(default).__name__


def _coerce(key: str, value, default):
    """Check ``value`` against the type of the field's default (ints are accepted for floats)."""
    ok = True
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float) or default is None:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok:
            value = float(value)
            ok = math.isfinite(value)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    elif isinstance(default, tuple):
        ok = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        value = tuple(float(v) for v in value) if ok else value
    if not ok:
        raise UsageError(f"{key}: expected {_type_name(default)}, but got {value!r}")
    return value


@contextlib.contextmanager
def _arithmetic_raises():
    """Overflow and invalid arithmetic while a configuration is built are errors (numpy's
    FloatingPointError, scipy's RuntimeWarning), not warnings printed beside the one-line message."""
    with np.errstate(over="raise", invalid="raise", divide="raise"), warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


def _build(cls, table: dict, prefix: str, skip: tuple = ("kind",), extra: dict | None = None):
    """Instantiate dataclass ``cls`` from a TOML table, checking every key."""
    if not isinstance(table, dict):
        raise UsageError(f"{prefix}: expected a table, but got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")}
    allowed = [n for n in fields if n not in skip] + list(extra or {})
    kwargs = {}
    for key, value in table.items():
        if key in skip and key in fields:
            continue
        if extra and key in extra:
            continue
        if key not in fields or key in skip:
            raise UsageError(f"{prefix}.{key}: unknown key; expected one of {', '.join(sorted(allowed))}")
        f = fields[key]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kwargs[key] = _coerce(f"{prefix}.{key}", value, default)
    try:
        with _arithmetic_raises():
            return cls(**kwargs)
    except UsageError as e:
        msg = str(e)
        raise UsageError(msg if msg.startswith(prefix) else f"{prefix}.{msg}") from None
    except (ArithmeticError, ValueError, RuntimeWarning) as e:
        # values each of the right type that the object cannot be built from (a table trajectory
        # of +-1e308 overflows its spline): the library says why in its own words
        given = ", ".join(f"{k}={v!r}" for k, v in kwargs.items())
        raise UsageError(f"{prefix}: expected values it can be built from, but got {given} ({type(e).__name__}: {e})") from None


def _trajectory(table: dict, base_dir: Path | None):
    if not isinstance(table, dict):
        raise UsageError(f"trajectory: expected a table, but got {table!r}")
    kind = table.get("kind")
    if not isinstance(kind, str) or kind not in trajectories.TRAJECTORIES:
        raise UsageError(f"trajectory.kind: expected one of {', '.join(trajectories.TRAJECTORIES)}, but got {kind!r}")
    table = dict(table)
    if kind == "table" and "file" in table:
        name = table.pop("file")
        if not isinstance(name, str) or not name:
            raise UsageError(f"trajectory.file: expected the name of a CSV file (a string), but got {name!r}")
        path = Path(name)
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        # a regular file of bounded size: a device such as /dev/zero would be read until memory runs out
        if not _is_file(path) or path.stat().st_size > MAX_TRAJECTORY_FILE_BYTES:
            raise UsageError(f"trajectory.file: expected a regular CSV file of at most {MAX_TRAJECTORY_FILE_BYTES >> 20} MiB, "
                             f"but got {str(path)!r}")
        try:
            arr = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
        except (OSError, ValueError) as e:
            raise UsageError(f"trajectory.file: expected a CSV of t_s,theta_rad rows, but got {str(path)!r} ({e})") from None
        if arr.shape[1] != 2:
            raise UsageError(f"trajectory.file: expected 2 columns (t_s,theta_rad), but got {arr.shape[1]} in {str(path)!r}")
        table["t_s"], table["theta_rad"] = arr[:, 0].tolist(), arr[:, 1].tolist()
    return _build(trajectories.TRAJECTORIES[kind], table, "trajectory")


def _resolver(table: dict) -> Resolver:
    table = dict(table)
    adc_table = table.pop("adc", {})
    r = _build(Resolver, table, "resolver", skip=("adc",))
    return dataclasses.replace(r, adc=_build(Adc, adc_table, "resolver.adc"))


def _demodulator(name: str, table: dict):
    prefix = f"demodulators.{name}"
    if not isinstance(table, dict):
        raise UsageError(f"{prefix}: expected a table, but got {table!r}")
    kind = table.get("kind", name if name in DEMODULATOR_KINDS else None)
    if not isinstance(kind, str) or kind not in DEMODULATOR_KINDS:
        raise UsageError(f"{prefix}.kind: expected one of {', '.join(DEMODULATOR_KINDS)}, but got {kind!r}")
    cls = DEMODULATOR_KINDS[kind]
    if cls is AtanConfig:
        return _build(cls, table, prefix)
    opts = {k: table[k] for k in LOOP_OPTION_KEYS if k in table}
    rest = {k: v for k, v in table.items() if k not in LOOP_OPTION_KEYS}
    loop = _build(LoopOptions, opts, prefix)
    cfg = _build(cls, rest, prefix, skip=("kind", "loop"), extra=dict.fromkeys(LOOP_OPTION_KEYS))
    try:
        with _arithmetic_raises():
            cfg.tracking_loop()  # validate the loop parameters now, with the key names
    except UsageError as e:
        raise UsageError(f"{prefix}.{e}") from None
    except (ArithmeticError, ValueError, RuntimeWarning) as e:
        raise UsageError(f"{prefix}: expected parameters that give a finite loop, but got {_parameters(cfg)} ({type(e).__name__}: {e})") from None
    return dataclasses.replace(cfg, loop=loop)


def _check_runnable(name: str, config, sample_rate_hz: float) -> None:
    """Build the demodulator once, so an unstable rate or a bad cut-off is reported with its key."""
    from hil.core.demodulators import build_demodulator

    try:
        with _arithmetic_raises():
            build_demodulator(config, sample_rate_hz)
    except UsageError as e:
        raise UsageError(f"demodulators.{name}: {e}") from None
    except (ArithmeticError, ValueError, RuntimeWarning) as e:
        # parameters each in range whose loop is not a number at this rate (t1_s = 1e308 overflows
        # the discretisation into NaN): numpy says so with an error of its own (LinAlgError)
        raise UsageError(f"demodulators.{name}: expected parameters that give a finite loop at {sample_rate_hz:g} Hz, but got "
                         f"{_parameters(config)} ({type(e).__name__}: {e})") from None


def _parameters(config) -> str:
    return ", ".join(f"{f.name}={getattr(config, f.name)!r}" for f in dataclasses.fields(config) if f.name not in ("loop", "kind"))


def parse_value(text: str):
    """A ``--set`` value: TOML syntax (1e-3, true, "x", [1, 2]) or else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply dotted ``key=value`` overrides to a copy of ``data``."""
    data = copy.deepcopy(data)
    for item in overrides or []:
        if "=" not in item:
            raise UsageError(f"override: expected key=value, but got {item!r}")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise UsageError(f"override: expected a dotted key such as demodulators.type3.ripple_db, but got {key!r}")
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise UsageError(f"override {_shown(key)}: {p!r} is not a table")
        node[parts[-1]] = parse_value(text.strip())
    return data


TOP_LEVEL = ("scenario", "trajectory", "resolver", "demodulators", "metrics", "detection", "correction")

#: a scenario's name becomes part of file names (recordings, summaries): letters, digits, space,
#: '.', '_' and '-', starting with a letter or digit, so it can never name another directory
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9 ._-]{0,63}")
MAX_SAMPLE_RATE_HZ = 1e6  # the envelope is sampled once per excitation period: MHz is far beyond any resolver
MIN_SAMPLE_RATE_HZ = 1.0
#: what one envelope sample of an offline run costs in memory, at most: the resolver's samples (index,
#: time, truth, volts, codes: 8 x 8 B) and each demodulator's estimates and flags (3 x 18 B), with
#: room for temporaries; a scenario that needs more than the memory budget is refused
BYTES_PER_SAMPLE = 160
MAX_TRAJECTORY_FILE_BYTES = 64 << 20
MAX_SCENARIO_FILE_BYTES = 16 << 20  # the shipped ones are 2 kB; a table trajectory of 10^5 points is ~4 MB


def max_samples() -> int:
    """The longest run (in samples) the memory budget allows (hil.resources.memory_budget_bytes:
    half this machine's memory, or of a cgroup's or ulimit's limit where that is lower), the one
    budget reading a recording keeps to as well."""
    return int(resources.memory_budget_bytes() / BYTES_PER_SAMPLE)


def _shown(text: str) -> str:
    """``text`` as an error message can show it on its one line: as it is when printable, else
    quoted with its control characters escaped (a TOML key or a file name may hold a newline)."""
    return text if text.isprintable() else repr(text)


def _check_keys(node, where: str = "") -> None:
    """Every key at every depth is printable, so any message that names one stays on one line."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        here = f"{where}[{key}]" if isinstance(node, list) else f"{where}.{_shown(key)}" if where else _shown(key)
        if isinstance(key, str) and not key.isprintable():
            raise UsageError(f"{here}: expected a key of printable characters, but got {key!r}")
        _check_keys(value, here)


def from_dict(data: dict, base_dir: Path | None = None, source_text: str = "", held: bool = True) -> Scenario:
    """A scenario from its tables. ``held`` False: for a caller that never holds its whole run
    sample by sample (a recording's scenario, read to decode it): its length is then not held to
    the memory budget at BYTES_PER_SAMPLE."""
    allowed = TOP_LEVEL + tuple(SECTION_VALIDATORS)
    _check_keys(data)
    for key in data:
        if key not in allowed:
            raise UsageError(f"{key}: unknown section; expected one of {', '.join(allowed)}")
    for key in allowed:
        if key in data and not isinstance(data[key], dict):
            raise UsageError(f"{key}: expected a table ([{key}]), but got {data[key]!r}")
    head = dict(data.get("scenario", {}))
    for key in head:
        if key not in ("name", "description", "duration_s", "sample_rate_hz"):
            raise UsageError(f"scenario.{key}: unknown key; expected one of description, duration_s, name, sample_rate_hz")
    name = _coerce("scenario.name", head.get("name", "scenario"), "")
    description = _coerce("scenario.description", head.get("description", ""), "")
    duration_s = _coerce("scenario.duration_s", head.get("duration_s", 2.0), 0.0)
    rate = _coerce("scenario.sample_rate_hz", head.get("sample_rate_hz", 10e3), 0.0)
    if not NAME_PATTERN.fullmatch(name):
        raise UsageError(f"scenario.name: expected 1-64 letters, digits, spaces, '.', '_' or '-' starting with a letter or "
                         f"digit (it becomes part of file names), but got {name!r}")
    if not duration_s > 0:
        raise UsageError(f"scenario.duration_s: expected a duration > 0 s, but got {duration_s!r}")
    if not MIN_SAMPLE_RATE_HZ <= rate <= MAX_SAMPLE_RATE_HZ:
        raise UsageError(f"scenario.sample_rate_hz: expected a rate from {MIN_SAMPLE_RATE_HZ:g} to {MAX_SAMPLE_RATE_HZ:g} Hz, "
                         f"but got {rate!r}")
    limit = max_samples()
    if held and not duration_s * rate <= limit:
        raise UsageError(f"scenario.duration_s: expected at most {limit / rate:.6g} s at {rate:g} Hz ({limit} samples: the memory "
                         f"budget, half this machine's memory or limit, at {BYTES_PER_SAMPLE} bytes a sample), but got {duration_s!r}")
    if "trajectory" not in data:
        raise UsageError("trajectory: expected a [trajectory] table with a kind, but got none")
    traj = _trajectory(data["trajectory"], base_dir)
    resolver = _resolver(data.get("resolver", {}))
    demod_tables = data.get("demodulators", {"type2": {}, "type3": {}, "atan": {}})
    if not isinstance(demod_tables, dict) or not demod_tables:
        raise UsageError(f"demodulators: expected at least one [demodulators.NAME] table, but got {demod_tables!r}")
    demods = {n: _demodulator(n, t) for n, t in demod_tables.items()}
    for n, c in demods.items():
        _check_runnable(n, c, rate)
    window = _build(Window, data.get("metrics", {}), "metrics")
    if window.start_s >= duration_s:
        raise UsageError(f"metrics.start_s: expected a start before the end of the run ({duration_s} s), but got {window.start_s!r}")
    detection = _build(Detection, data.get("detection", {}), "detection")
    correction = _build(Correction, data.get("correction", {}), "correction")
    sections = {k: SECTION_VALIDATORS[k](data.get(k, {})) for k in SECTION_VALIDATORS}
    return Scenario(name, duration_s, rate, traj, resolver, demods, window, description, sections, data, source_text, detection,
                    correction)


def _is_file(path: Path) -> bool:
    """Whether ``path`` is a regular file; a name the system refuses (too long, say) is none."""
    try:
        return path.is_file()
    except OSError:
        return False


def resolve_path(name_or_path: str) -> Path:
    """A scenario file path, or the name of a shipped scenario (``paper-case1``)."""
    p = Path(name_or_path)
    if _is_file(p):
        return p
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if _is_file(shipped):
        return shipped
    names = ", ".join(sorted(q.stem for q in SCENARIO_DIR.glob("*.toml")))
    raise UsageError(f"scenario: expected a TOML file or one of {names}, but got {name_or_path!r}")


def loads(text: str | bytes, overrides: list[str] | None = None, base_dir: Path | None = None, origin: str = "scenario") -> Scenario:
    """A scenario from its TOML text (``bytes`` are decoded as UTF-8); ``origin`` names it in errors
    and ``base_dir`` is where a relative ``trajectory.file`` is found. Only checks and builds the
    configuration: nothing is simulated, so this costs what the text costs, whatever the duration."""
    origin = _shown(origin)
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise UsageError(f"{origin}: expected a UTF-8 TOML file, but byte {e.start} is not UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{origin}: expected valid TOML, but got an error: {e}") from None
    return from_dict(apply_overrides(data, overrides or []), base_dir, text)


def load(name_or_path: str, overrides: list[str] | None = None) -> Scenario:
    path = resolve_path(name_or_path)
    size = path.stat().st_size
    if size > MAX_SCENARIO_FILE_BYTES:  # a recording named by mistake is refused before it is read
        raise UsageError(f"{_shown(str(path))}: expected a scenario TOML file of at most {MAX_SCENARIO_FILE_BYTES >> 20} MiB, but it has {size} bytes")
    return loads(path.read_bytes(), overrides, path.parent, str(path))


def shipped() -> list[str]:
    return sorted(q.stem for q in SCENARIO_DIR.glob("*.toml"))
