"""Layering: the numerical core imports numpy/scipy only (architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

CORE = [
    "scenarios",
    "network",
    "transport",
    "dynamics",
    "control",
    "sim",
    "metrics",
    "mission",
    "faults",
    "_validation",
]
FORBIDDEN = ("gymnasium", "pettingzoo", "torch", "matplotlib", "stable_baselines3")
PACKAGE = Path(__file__).resolve().parents[1] / "swarm_cover_env"


@pytest.mark.parametrize("module", CORE)
def test_core_module_imports_no_framework(module):
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    bad = [n for n in names if n.split(".")[0] in FORBIDDEN]
    assert not bad, f"{module} imports {bad}"
    internal = [n for n in names if n.startswith("swarm_cover_env.")]
    assert all(n.split(".")[1] in CORE for n in internal), internal
