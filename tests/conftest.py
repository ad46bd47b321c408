"""Shared fixtures and hypothesis strategies."""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import numpy as np
from hypothesis import HealthCheck, settings
from scipy.spatial import ConvexHull

settings.register_profile(
    "default", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "ci", max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def random_problem(seed: int, n_agents: int, dim: int, n_uncooperative: int):
    """A random formation, targets inside its hull, and uncooperative interior agents."""
    rng = np.random.default_rng(seed)
    outer = rng.uniform(-30, 30, size=(n_agents - 3, dim))
    # three strictly interior agents, so that a core always exists
    inner = rng.dirichlet(np.ones(len(outer)), size=3) @ outer
    positions = np.vstack([outer, inner])
    hull = ConvexHull(positions)
    interior = np.setdiff1d(np.arange(n_agents), hull.vertices)
    centroid = positions[hull.vertices].mean(axis=0)
    # Targets: a cloud shrunk toward a point inside the hull, so Assumption 1 holds.
    anchor = centroid + 0.3 * (positions[rng.integers(n_agents)] - centroid)
    weights = rng.dirichlet(np.ones(len(hull.vertices)), size=200)
    cloud = weights @ positions[hull.vertices]
    targets = anchor + 0.4 * (cloud - anchor)
    k = min(n_uncooperative, len(interior) - 1)
    unc = tuple(sorted(rng.choice(interior, size=k, replace=False).tolist())) if k else ()
    return positions, targets, unc


def run_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """Run ``swarm-cover ARGS`` as a user would (a fresh interpreter), capturing its output."""
    return subprocess.run(
        [sys.executable, "-m", "swarm_cover_env.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def irregular_problem(seed: int, dim: int, n_agents: int, n_uncooperative: int, kind: str):
    """An irregular hull with agents on its facets, an off-centre zone of ``kind`` inside it.

    Returns ``(positions, targets, zone, uncooperative)``; the uncooperative agents are interior
    agents (never vertices or facet agents).
    """
    from swarm_cover_env.core.formations import irregular_formation
    from swarm_cover_env.core.registry import irregular_zone

    rng = np.random.default_rng(seed)
    positions = irregular_formation(
        n_agents, dim, rng, radius=40.0, min_separation=0.0, edge_agents=2
    )
    zone, targets = irregular_zone(positions, kind, rng, n_samples=300)
    n_fixed = len(ConvexHull(positions).vertices) + 2
    interior = np.arange(n_fixed, n_agents)
    k = min(n_uncooperative, len(interior) - 1)
    unc = tuple(sorted(rng.choice(interior, size=k, replace=False).tolist())) if k else ()
    return positions, targets, zone, unc


def small_train_args(out: Any, **fields: Any) -> Any:
    """``TrainArgs`` of a tiny run on ``small``: one env, held-out seed 100, under ``out``."""
    from agents.train import TrainArgs

    return TrainArgs(
        **{"scenario": "small", "n_envs": 1, "out": str(out), "eval_seeds": (100,), **fields}
    )
