"""Layering: the core imports numpy/scipy only, and no package imports in a cycle."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "swarm_cover_env" / "core"
FORBIDDEN = ("gymnasium", "pettingzoo", "torch", "matplotlib", "stable_baselines3")
PACKAGES = ("swarm_cover_env", "baselines", "agents")


def _imports(path: Path) -> list[str]:
    """Every module a file imports, at module level or inside functions.

    ``from package import name`` yields ``package.name`` (a submodule, if it is one) and
    ``package``; the graph below keeps the longest prefix that is a module.
    """
    tree = ast.parse(path.read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names += [f"{node.module}.{alias.name}" for alias in node.names]
    return names


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_core_import_loads_no_framework_in_a_fresh_interpreter():
    code = (
        "import sys, json, importlib, pkgutil\n"
        "import swarm_cover_env.core as core\n"
        "for info in pkgutil.iter_modules(core.__path__):\n"
        "    importlib.import_module('swarm_cover_env.core.' + info.name)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert json.loads(out.stdout) == []


def test_importing_the_package_registers_without_loading_frameworks_until_used():
    code = (
        "import sys\n"
        "import swarm_cover_env\n"
        "assert 'gymnasium' not in sys.modules and 'pettingzoo' not in sys.modules\n"
        "import gymnasium, pettingzoo\n"
        "assert 'SwarmCoverPaperS2-v0' in gymnasium.registry\n"
        "assert 'SwarmCoverPaperS2-v0' in pettingzoo.parallel_registry\n"
        "print('ok')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize("path", sorted(CORE.glob("*.py")), ids=lambda p: p.stem)
def test_core_module_imports_only_core_numpy_scipy_and_stdlib(path):
    allowed_third_party = {"numpy", "scipy", "tomli"}
    if path.name == "kernels.py":
        # numba compiles numpy code there, each kernel beside its numpy twin (tests/test_kernels.py)
        allowed_third_party.add("numba")
    for name in _imports(path):
        top = name.split(".")[0]
        assert top not in FORBIDDEN, f"{path.name} imports {name}"
        if top == "swarm_cover_env":
            assert name.startswith("swarm_cover_env.core"), f"{path.name} imports {name}"
        elif top not in sys.stdlib_module_names:
            assert top in allowed_third_party, f"{path.name} imports {name}"


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for imported in _imports(path):
            cand = imported
            while cand and cand not in modules:
                cand = cand.rpartition(".")[0]
            # a package's own __init__ runs before its modules: not an edge of the cycle check
            if cand and cand != name and not name.startswith(cand + "."):
                deps.add(cand)
        graph[name] = deps
    return graph


def test_no_import_cycle_between_modules():
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                cycle = stack[stack.index(dep) :] + [dep]
                raise AssertionError(f"import cycle: {' -> '.join(cycle)}")
            if dep not in state:
                visit(dep)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_baselines_never_import_agents_and_core_never_imports_the_env_layer():
    graph = _graph()
    for name, deps in graph.items():
        if name.startswith("baselines"):
            assert not any(d.startswith("agents") for d in deps), (name, deps)
        if name.startswith("swarm_cover_env.core"):
            assert all(d.startswith("swarm_cover_env.core") for d in deps), (name, deps)
