"""The SDK's import graph: packages import only from the layers below them, and no module
imports itself back through others (read statically from the source, nothing is imported)."""

from __future__ import annotations

import ast
from pathlib import Path

SDK = Path(__file__).resolve().parents[2] / "sdk" / "aceslam"

# each package imports from the layers before it (siblings in a layer do not import each other)
LAYERS = [
    {"errors", "config", "presets", "device", "timing", "fileio", "geometry"},
    {"io"},
    {"features"},
    {"reloc"},
    {"slam", "artifact"},
    {"eval"},
    {"viz"},
    {"cli"},
]
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _modules() -> dict[str, Path]:
    out = {}
    for path in SDK.rglob("*.py"):
        parts = path.relative_to(SDK.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(path: Path, top_level_only: bool) -> set[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    names: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n.startswith("aceslam.")}


def _package(module: str) -> str:
    return module.split(".")[1] if "." in module else ""


def test_every_package_is_in_a_layer():
    packages = {_package(m) for m in _modules() if m != "aceslam"}
    assert packages == set(RANK), packages ^ set(RANK)


def test_packages_import_only_downward():
    """A package imports from lower layers only (the core modules of layer 0 from each other too)."""
    upward = []
    for module, path in _modules().items():
        here = _package(module)
        for target in _imports(path, top_level_only=False):
            there = _package(target)
            if here not in RANK or there not in RANK or there == here or RANK[here] == RANK[there] == 0:
                continue
            if RANK[there] >= RANK[here]:
                upward.append(f"{module} -> {target}")
    assert not upward, upward


def test_no_import_cycle_between_modules():
    modules = _modules()
    graph = {m: {t for t in _imports(p, top_level_only=True) if t in modules and t != m} for m, p in modules.items()}
    # a package's __init__ importing its own modules is how packages re-export: not a cycle
    for m in graph:
        graph[m] = {t for t in graph[m] if not t.startswith(m + ".")}
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done

    def visit(m: str, path: list[str]) -> list[str] | None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                return [*path, m, t]
            if t not in state and (cycle := visit(t, [*path, m])):
                return cycle
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            assert (cycle := visit(m, [])) is None, " -> ".join(cycle)
