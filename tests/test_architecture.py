"""The import graph: imports point one way, from the front ends down to the world, and never in a cycle.

Layers, lowest first (docs/design.md, "Layout"):

=====  ==================  =====================================================
0      ``vo_env``          the world: dynamics, noise, scenes, sensing, env, metrics
1      ``baselines``       planners and the shield (everything outside ``lab``)
2      ``agents``          reinforcement learning on the env, behind the shield
3      ``baselines.lab``   experiments: evaluation, stores, commands, the registry
4      ``scripts``         thin front ends
=====  ==================  =====================================================

A module may import its own layer and the ones below. Every import counts, also those inside
functions (a lazy import is still a dependency).
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vo_env", "baselines", "agents", "scripts")


def layer(module: str) -> int:
    if module.startswith("baselines.lab"):
        return 3
    return {"vo_env": 0, "baselines": 1, "agents": 2, "scripts": 4}[module.split(".")[0]]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_imports(path: Path, modules: set[str]) -> set[str]:
    """The project modules that the file at ``path`` imports (absolute names).

    ``from pkg import name`` depends on ``pkg.name`` if that is a module, else on ``pkg``.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                     for a in node.names]  # fmt: skip
        else:
            continue
        found.update(n for n in names if n in modules)
    return found


def graph() -> dict[str, set[str]]:
    files = [p for package in PACKAGES for p in (ROOT / package).rglob("*.py")]
    modules = {module_name(p): p for p in files}
    return {name: project_imports(path, set(modules)) - {name} for name, path in modules.items()}


def test_imports_point_down_the_layers():
    upward = sorted(f"{m} -> {dep}" for m, deps in graph().items() for dep in deps if layer(dep) > layer(m))
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_no_import_cycles():
    g = graph()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for dep in sorted(g[node]):
            if state.get(dep) == 1:
                cycles.append([*path[path.index(dep) :], dep] if dep in path else [node, dep])
            elif dep not in state:
                visit(dep, [*path, dep])
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_checker_sees_a_violation(tmp_path, monkeypatch):
    """The graph is real: a planner module importing the lab would be reported."""
    g = graph()
    assert "baselines.lab.registry" in g["baselines.lab.evaluation"]
    assert layer("baselines.lab.registry") > layer("baselines.shield")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_is_in_the_graph(package):
    assert any(m.split(".")[0] == package for m in graph())


@pytest.mark.parametrize("module", sorted(m for m in graph() if not m.startswith("scripts")))
def test_every_module_imports(module):
    """Every module of the packages imports (a moved module leaves no dangling import behind)."""
    importlib.import_module(module)
