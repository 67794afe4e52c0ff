"""The architecture as the import graph: rooms import only what docs/architecture.md allows, and no module cycles."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOPS = ("controller", "drivers", "sim", "softarm")


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for top in TOPS:
        for f in (ROOT / top).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def _graph() -> dict[str, set[str]]:
    """Module -> project modules it imports (anywhere in the file, function-level imports included)."""
    mods = _modules()
    g: dict[str, set[str]] = defaultdict(set)
    for m, f in mods.items():
        for n in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            names: list[str] = []
            if isinstance(n, ast.Import):
                names = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom) and n.module and not n.level:
                names = [n.module] + [f"{n.module}.{a.name}" for a in n.names]
            for x in names:
                while x and x not in mods:
                    x = x.rpartition(".")[0]
                if x and x != m:
                    g[m].add(x)
    return g


def _room(mod: str) -> str:
    p = mod.split(".")
    return ".".join(p[:2]) if len(p) > 1 and (ROOT / p[0] / p[1]).is_dir() else p[0]


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(_modules()):
        if v not in index:
            visit(v)
    return out


def test_no_module_import_cycles() -> None:
    assert _cycles(_graph()) == []


# room -> rooms (or top-level packages) it must never import
FORBIDDEN = {
    "drivers": ("controller", "sim", "softarm"),
    "controller": ("sim", "softarm"),
    "sim": ("softarm",),
    "controller.control": ("controller.service", "controller.safety", "controller.cforce", "controller.perception"),
    "controller.perception": ("controller.service", "controller.safety", "controller.cforce"),
    "controller.cforce": ("controller.service", "controller.safety"),
    "controller.safety": ("controller.service",),
    "sim.plant": ("sim.boards", "sim.scene", "sim.runners", "sim.demo", "sim.experiments", "sim.faults"),
    "sim.scene": ("sim.runners", "sim.demo", "sim.experiments", "sim.faults"),
    "sim.runners": ("sim.demo", "sim.experiments"),
    "sim.experiments": ("sim.demo",),
    "sim.procs": ("sim.plant", "sim.boards", "sim.scene", "sim.runners", "sim.demo", "sim.experiments", "sim.faults"),
}


@pytest.mark.parametrize("room", sorted(FORBIDDEN))
def test_room_imports_only_what_the_map_allows(room: str) -> None:
    bad = sorted(f"{m} -> {d}" for m, deps in _graph().items() if m == room or m.startswith(room + ".")
                 for d in deps if any(d == f or d.startswith(f + ".") for f in FORBIDDEN[room]))
    assert bad == []


def test_every_room_says_what_lives_there() -> None:
    for init in sorted(p for top in TOPS for p in (ROOT / top).rglob("__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8")))
        assert doc, f"{init.relative_to(ROOT)} has no docstring"
