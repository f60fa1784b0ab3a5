"""The map in docs/architecture.md, held against the source: imports read with ``ast`` (every
``import`` and ``from ... import``, inside functions too), never by importing the code."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HIL = ROOT / "hil"

#: docs/architecture.md's layers: a package imports only lower layers (or itself)
LAYERS = {"errors": 1, "resources": 1, "core": 2, "protocol": 3, "bus": 3, "scenario": 4, "offline": 5, "recording": 6,
          "live": 7, "board": 8, "analysis": 8, "cli": 9, "__main__": 10, "__init__": 0}
#: each outside library that touches the world, and the one module allowed to import it
SOLE_IMPORTERS = {"can": "hil.bus.pycan", "cantools": "hil.protocol.wire", "mcap": "hil.recording.mcap_io",
                  "numba": "hil.core.kernels", "tqdm": "hil.cli.progress", "distributed": "hil.analysis.cluster",
                  "foxglove": "hil.live.view", "asammdf": "hil.bus.mdf"}


def _modules() -> dict[str, Path]:
    out = {}
    for p in HIL.rglob("*.py"):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(path: Path, module: str, modules=()) -> set[str]:
    """Dotted names a module imports (relative imports resolved). ``from pkg import name`` counts as
    importing ``pkg.name`` where that is a module of ours, else ``pkg``. Imports only for type
    checkers (under ``if TYPE_CHECKING:``) do not run, so they do not count."""
    tree = ast.parse(path.read_text())
    pkg = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
                   for n in ast.walk(node)}
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
            for a in node.names:
                found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: {i for i in _imports(p, m, mods) if i in mods and i != m} for m, p in mods.items()}


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_no_import_cycles():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_imports_point_down_the_layers():
    wrong = []
    for m, deps in _graph().items():
        for d in deps:
            a, b = _room(m), _room(d)
            if a != b and b != "__init__" and LAYERS[b] >= LAYERS[a]:
                wrong.append(f"{m} -> {d}")
    assert wrong == []


def test_only_the_cli_imports_the_cli_and_the_core_imports_only_itself():
    graph = _graph()
    assert [f"{m} -> {d}" for m, deps in graph.items() for d in deps if _room(d) == "cli" and _room(m) not in ("cli", "__main__")] == []
    assert [f"{m} -> {d}" for m, deps in graph.items() if _room(m) == "core" for d in deps
            if _room(d) not in ("core", "errors")] == []


def test_at_most_six_plain_modules_in_hil():
    plain = sorted(p.name for p in HIL.glob("*.py"))
    assert len(plain) <= 6, plain
    assert all(_room(m) in LAYERS for m in _modules()), sorted(_room(m) for m in _modules())


def test_each_outside_library_is_imported_in_one_place():
    mods = _modules()
    for lib, owner in SOLE_IMPORTERS.items():
        users = sorted(m for m, p in mods.items() if any(i == lib or i.startswith(lib + ".") for i in _imports(p, m, mods)))
        assert users == [owner], (lib, users)
