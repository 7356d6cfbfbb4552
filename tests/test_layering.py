"""Issue 21, "Layering kept by a test": the import graph between the package's top-level
modules and subpackages (imports inside functions included) follows the layers written in
docs/architecture.md. An import of a higher layer fails unless it is one of the known upward
imports listed there, and a listed one that no longer exists fails too (the list only
shrinks). Apart from those, the graph has no cycle."""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "hydraulic_ftc"
DOC = ROOT / "docs" / "architecture.md"


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _units() -> set[str]:
    out = {"__init__"}
    for p in PKG.iterdir():
        if p.is_dir() and (p / "__init__.py").exists():
            out.add(p.name)
        elif p.suffix == ".py" and p.name != "__init__.py":
            out.add(p.stem)
    return out


def _edges() -> dict[tuple[str, str], list[str]]:
    """(from unit, to unit) -> where ("file:line")."""
    units = _units()
    out: dict[tuple[str, str], list[str]] = defaultdict(list)
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(PKG.parent).with_suffix("")
        mod = ".".join(rel.parts).removesuffix(".__init__")
        src = _unit(mod)
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + (
                    [f"{node.module}.{a.name}" for a in node.names]
                    if node.module == "hydraulic_ftc" else [])
            for name in names:
                if name.startswith("hydraulic_ftc."):
                    dst = _unit(name)
                    if dst in units and dst != src:
                        out[(src, dst)].append(f"{f.relative_to(ROOT)}:{node.lineno}")
    return out


def _doc_tables() -> tuple[dict[str, int], set[tuple[str, str]]]:
    text = DOC.read_text(encoding="utf-8")
    layers: dict[str, int] = {}
    layer_part = text.split("## Layers", 1)[1].split("## ", 1)[0]
    for m in re.finditer(r"^\| (\d+) \| ([^|]+) \|", layer_part, re.M):
        for name in m.group(2).replace("\\_", "_").split(","):
            layers[name.strip()] = int(m.group(1))
    known = set()
    up_part = text.split("## Known upward imports", 1)[1].split("## ", 1)[0]
    for m in re.finditer(r"^\| ([a-z_]+) \| ([a-z_]+) \|", up_part, re.M):
        if m.group(1) != "from":  # the header row
            known.add((m.group(1), m.group(2)))
    return layers, known


def test_every_module_has_a_layer():
    layers, _ = _doc_tables()
    missing = sorted(_units() - set(layers))
    assert not missing, f"add these to the layer table of docs/architecture.md: {missing}"


def test_no_upward_import_beyond_the_known_ones():
    layers, known = _doc_tables()
    bad = {e: w for e, w in _edges().items()
           if layers.get(e[1], 0) > layers.get(e[0], 0) and e not in known}
    assert not bad, "upward imports (docs/architecture.md layers): " + "; ".join(
        f"{a} -> {b} at {', '.join(w)}" for (a, b), w in sorted(bad.items()))


def test_known_upward_imports_still_exist():
    """A debt paid off is struck from the list (it only shrinks)."""
    _, known = _doc_tables()
    gone = sorted(known - set(_edges()))
    assert not gone, f"no longer imported, remove from docs/architecture.md: {gone}"


def test_no_cycle_apart_from_the_known_imports():
    _, known = _doc_tables()
    graph = defaultdict(set)
    for a, b in _edges():
        if (a, b) not in known:
            graph[a].add(b)
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(n, path):
        state[n] = 1
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycle.extend(path[path.index(m):] + [m] if m in path else [n, m])
                return True
            if state.get(m) is None and visit(m, path + [m]):
                return True
        state[n] = 2
        return False

    for n in sorted(graph):
        if state.get(n) is None and visit(n, [n]):
            break
    assert not cycle, " -> ".join(cycle)
