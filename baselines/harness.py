"""Evaluation harness: every policy on the same seeds, formations and faults.

For each seed the env is reset with ``seed`` and ``formation_seed = seed`` and the same fault
specs, so every policy meets the identical formation and the identical faulty agents (fault
draws happen in ``reset``, before any policy acts). Results are appended to a CSV as they come
(``resume=True`` skips the (policy, seed) pairs already there).
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from baselines.policies import Policy, make_policy
from swarm_cover_env import metrics
from swarm_cover_env.env import SwarmCoverEnv

__all__ = ["METRICS", "evaluate", "run_episode", "summarize"]

# name -> (column header, better when higher?)
METRICS: dict[str, tuple[str, bool]] = {
    "rate": ("convergence rate", True),
    "time_to_90": ("time to 90 % [s]", False),
    "coverage": ("coverage cost H_T/H_0", False),
    "w2": ("W2 to targets [m]", False),
    "min_separation": ("min separation [m]", True),
    "collisions": ("colliding pairs", False),
    "path_length": ("mean path [m]", False),
    "policy_ms": ("policy time / step [ms]", False),
}


def run_episode(
    env: SwarmCoverEnv, policy: Policy, seed: int, faults: Sequence[Any] = ()
) -> dict[str, Any]:
    """One episode of ``policy``; returns its metrics and its convergence curve.

    Returns
    -------
    dict
        ``policy``, ``seed``, every key of :data:`METRICS`, plus ``times`` and ``rates``
        (per step) and ``faulty`` (the faulty agents).
    """
    obs, infos = env.reset(seed=seed, options={"formation_seed": seed, "faults": list(faults)})
    policy.reset(env, seed)
    controlled = np.flatnonzero(env.controlled)
    frames = [env.agent_positions()]
    times, rates = [env.time], [env.team_metrics()["convergence_rate"]]
    coverage0 = env.team_metrics()["coverage_cost"]
    spent = 0.0
    steps = 0
    while env.agents:
        start = time.perf_counter()
        actions = policy.act(obs, infos)
        spent += time.perf_counter() - start
        obs, _, _, _, infos = env.step(actions)
        steps += 1
        frames.append(env.agent_positions())
        team = env.team_metrics()
        times.append(env.time)
        rates.append(team["convergence_rate"])
    traj = np.stack(frames)
    final = traj[-1]
    alive_coop = controlled[env.alive[controlled]]
    w2 = (
        metrics.wasserstein2(final[alive_coop], env.scenario.targets, np.random.default_rng(seed))
        if len(alive_coop)
        else float("nan")
    )
    return {
        "policy": policy.name,
        "seed": seed,
        "rate": rates[-1],
        "time_to_90": float(metrics.time_to_rate(np.array(times), np.array(rates), 0.9)),
        "coverage": metrics.coverage_cost(final[env.alive], env.scenario.targets) / coverage0,
        "w2": w2,
        "min_separation": float(metrics.min_separation(traj).min()),
        "collisions": metrics.collision_pairs(traj, env.config.reward.safety_distance),
        "path_length": float(metrics.path_length(traj)[controlled].mean())
        if len(controlled)
        else 0.0,
        "policy_ms": 1e3 * spent / max(steps, 1),
        "times": times,
        "rates": rates,
        "faulty": env.faults.agents.tolist(),
    }


def _done_pairs(csv_path: Path) -> set[tuple[str, int]]:
    if not csv_path.exists():
        return set()
    with csv_path.open() as handle:
        return {(row["policy"], int(row["seed"])) for row in csv.DictReader(handle)}


def evaluate(
    scenario: str,
    policies: Sequence[str],
    seeds: Sequence[int],
    *,
    faults: Sequence[Any] = (),
    env_kwargs: dict[str, Any] | None = None,
    csv_path: str | Path | None = None,
    resume: bool = False,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every policy on every seed of ``scenario`` with the same faults.

    Parameters
    ----------
    scenario
        Scenario name or ``.toml`` path.
    policies
        Policy names (see :data:`baselines.policies.POLICIES`).
    seeds
        Seeds (formation and faults).
    faults
        Fault specs applied in every episode.
    env_kwargs
        Extra :class:`~swarm_cover_env.env.EnvConfig` fields.
    csv_path
        Append one row per finished episode (written as results come).
    resume
        Skip (policy, seed) pairs already in ``csv_path`` (their rows are not returned).
    on_result
        Called after each episode (progress bars).

    Returns
    -------
    list of dict
        The episodes run now, in (policy, seed) order.

    Raises
    ------
    ValueError
        On an unknown policy or empty seeds.
    """
    if not seeds:
        raise ValueError("seeds must not be empty")
    chosen = [make_policy(name) for name in policies]
    env = SwarmCoverEnv(scenario=scenario, **(env_kwargs or {}))
    path = Path(csv_path) if csv_path else None
    done = _done_pairs(path) if (path and resume) else set()
    if path and not resume and path.exists():
        path.unlink()
    results = []
    for policy in chosen:
        for seed in seeds:
            if (policy.name, int(seed)) in done:
                if on_result:
                    on_result({"policy": policy.name, "seed": seed, "skipped": True})
                continue
            row = run_episode(env, policy, int(seed), faults)
            results.append(row)
            if path:
                _append_csv(path, row)
            if on_result:
                on_result(row)
    return results


def _append_csv(path: Path, row: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fields = ["policy", "seed", *METRICS]
    new = not path.exists()
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow(row)


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per policy and metric: mean and a 95 % t-interval over seeds (NaNs dropped).

    Returns
    -------
    dict
        ``{policy: {metric: {"mean", "low", "high", "n"}}}``.
    """
    out: dict[str, dict[str, dict[str, float]]] = {}
    for policy in dict.fromkeys(r["policy"] for r in rows):
        sub = [r for r in rows if r["policy"] == policy]
        out[policy] = {}
        for name in METRICS:
            values = np.array([float(r[name]) for r in sub], dtype=np.float64)
            values = values[np.isfinite(values)]
            if len(values) == 0:
                out[policy][name] = {
                    "mean": float("nan"),
                    "low": float("nan"),
                    "high": float("nan"),
                    "n": 0,
                }
                continue
            mean = float(values.mean())
            half = (
                float(
                    stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
                )
                if len(values) > 1
                else 0.0
            )
            out[policy][name] = {
                "mean": mean,
                "low": mean - half,
                "high": mean + half,
                "n": len(values),
            }
    return out
