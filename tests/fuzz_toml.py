"""TOML for fuzzing scenarios: a small writer (the standard library only reads TOML) and mutations
of a scenario's structure and of its text.

Used by tests/fuzz_scenario.py (libFuzzer's custom mutator: a coverage-guided fuzzer mutating
bytes rarely keeps TOML valid, so most of its inputs would die in the TOML parser) and by
benchmarks/mutation_run.py. A mutation is a function of a ``random.Random``: the same seed gives
the same case.
"""

from __future__ import annotations

import copy
import datetime
import json
import math
import random
import re
import tomllib

#: values that have broken parsers and number checks: non-finite, huge, negative, empty, wrong type
INTERESTING = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -1.0, 0.0, -0.0, 0, -1, 1, 2**31, 2**63 - 1, -2**63, 10**6,
               "", "x", "a\nb", "x/../../victim", "nan", "1e308", "\u00e9" * 3, "a" * 1000, True, False, [], [1, 2], [math.nan],
               [[]], ["x"], {}, {"a": 1}, {"kind": "drop"}, datetime.date(1979, 5, 27),
               datetime.datetime(1979, 5, 27, 7, 32, tzinfo=datetime.UTC)]
ODD_KEYS = ["", " ", "a\nb", "bogus", "kind", "Kind", "duration_s ", "x.y", "\u00e9", "a" * 200, "0"]
_BARE = re.compile(r"[A-Za-z0-9_-]+")


# --- writing -------------------------------------------------------------------------------------

def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON's string escapes (\n, \", \uXXXX) are TOML's basic-string escapes
    if isinstance(v, (datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML for {type(v).__name__}")


def dumps(data: dict) -> str:
    """TOML text of ``data`` (tables as [a.b], lists of tables as [[a.b]], the rest inline)."""
    out: list[str] = []

    def table(node: dict, path: list[str]) -> None:
        subs = []
        for k, v in node.items():
            if isinstance(v, dict) and v is not node:
                subs.append((k, v))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                subs.append((k, v))
            else:
                out.append(f"{_key(k)} = {_value(v)}")
        for k, v in subs:
            name = ".".join(_key(p) for p in (*path, k))
            if isinstance(v, dict):
                out.append(f"\n[{name}]")
                table(v, [*path, k])
            else:
                for item in v:
                    out.append(f"\n[[{name}]]")
                    table(item, [*path, k])

    table(data, [])
    return "\n".join(out).lstrip("\n") + "\n"


# --- structural mutations ------------------------------------------------------------------------

def _slots(node, path=()):
    """(container, key, path) of every value in the tree, tables and arrays included."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in list(items):
        yield node, k, (*path, k)
        yield from _slots(v, (*path, k))


def _number_like(v, rng: random.Random):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return rng.choice(INTERESTING)
    return rng.choice([-v, v * 10 ** rng.randint(1, 300) if isinstance(v, float) else v * 10**6, v + 1, v - 1, v / 3 if v else 1e-9,
                       float(v), str(v), [v]])


def mutate(data: dict, rng: random.Random) -> tuple[dict, str]:
    """A copy of ``data`` with one structural change, and what the change was."""
    data = copy.deepcopy(data)
    slots = list(_slots(data))
    if not slots:
        data["scenario"] = {"name": rng.choice(INTERESTING)}
        return data, "add scenario"
    node, key, path = rng.choice(slots)
    where = ".".join(map(str, path))
    op = rng.choice(["value", "value", "number", "type", "delete", "rename", "add", "swap", "copy-section"])
    if op == "value":
        node[key] = copy.deepcopy(rng.choice(INTERESTING))
    elif op == "number":
        node[key] = _number_like(node[key], rng)
    elif op == "type":
        v = node[key]
        node[key] = rng.choice([str(v), [v], {"v": v}, 1 if isinstance(v, str) else "1", True])
    elif op == "delete":
        del node[key]
    elif op == "rename" and isinstance(node, dict):
        v = node.pop(key)
        new = rng.choice([key[:-1], key + "s", key.upper(), rng.choice(ODD_KEYS)]) or "k"
        node[new] = v
        where += f" -> {new!r}"
    elif op == "add" and isinstance(node, dict):
        donor = rng.choice(slots)
        new = str(donor[1]) if rng.random() < 0.7 else rng.choice(ODD_KEYS)
        node[new] = copy.deepcopy(rng.choice([donor[0][donor[1]], *INTERESTING[:8]]))
        where += f" + {new!r}"
    elif op == "swap":
        other_node, other_key, other_path = rng.choice(slots)
        try:
            node[key], other_node[other_key] = copy.deepcopy(other_node[other_key]), copy.deepcopy(node[key])
        except (KeyError, IndexError):  # one was inside the other
            pass
        where += f" <-> {'.'.join(map(str, other_path))}"
    elif op == "copy-section":
        sect = rng.choice([k for k, v in data.items() if isinstance(v, dict)] or ["scenario"])
        data[rng.choice(["trajectory", "resolver", "metrics", "detection", "faults", "demodulators", "bogus"])] = copy.deepcopy(data.get(sect, {}))
        where = sect
    else:
        node[key] = copy.deepcopy(rng.choice(INTERESTING))
        op = "value"
    return data, f"{op} {where}"


def mutate_text(text: bytes, rng: random.Random) -> tuple[bytes, str]:
    """One byte-level change of the file: a bit flip, a truncation, a zeroed, deleted, duplicated
    or inserted range."""
    b = bytearray(text)
    if not b:
        return bytes([rng.randrange(256)]), "insert into empty"
    i = rng.randrange(len(b))
    n = rng.randint(1, 16)
    op = rng.choice(["flip", "flip", "truncate", "zero", "delete", "duplicate", "insert", "line"])
    if op == "flip":
        b[i] ^= 1 << rng.randrange(8)
    elif op == "truncate":
        del b[i:]
    elif op == "zero":
        b[i:i + n] = bytes(len(b[i:i + n]))
    elif op == "delete":
        del b[i:i + n]
    elif op == "duplicate":
        b[i:i] = b[i:i + n]
    elif op == "insert":
        b[i:i] = rng.choice([b'"', b"[", b"]", b"=", b"\n", b"\\", b"nan", b"\xff", b"\x00", b"'''", b"#", b"1e308"])
    else:  # a whole line repeated: a duplicate key or table
        lines = bytes(b).split(b"\n")
        k = rng.randrange(len(lines))
        lines.insert(k, lines[k])
        b = bytearray(b"\n".join(lines))
    return bytes(b), f"{op} at {i}"


def mutate_scenario_bytes(data: bytes, rng: random.Random) -> bytes:
    """A structural mutation when ``data`` is a TOML scenario (three times in four), else a
    byte-level one."""
    if rng.random() < 0.75:
        try:
            parsed = tomllib.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            parsed = None
        if parsed is not None:
            for _ in range(rng.choice([1, 1, 1, 2, 3])):
                parsed, _what = mutate(parsed, rng)
            return dumps(parsed).encode()
    return mutate_text(data, rng)[0]
