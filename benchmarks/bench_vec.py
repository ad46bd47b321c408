"""Agent-steps/s of the batched vector env against the sequential one, the simulator and VMAS.

Usage: ``python benchmarks/bench_vec.py [--rounds 3] [--envs 64] [--json F]``
(``pip install vmas`` adds VMAS's simple_spread and dispersion at the same N and B; it is a
benchmark-only dependency).

Every case is stepped with random actions in the same run, interleaved round by round, and the
median over rounds is reported (the share of the simulator also round by round, each round's
batched figure over its simulator figure):

* ``batched``: :class:`~swarm_cover_env.batch.SwarmCoverBatchEnv` with B swarms (observations,
  rewards, coverage, infos as arrays);
* ``sequential``: what ``SwarmCoverVecEnv`` was before the batched engine, B' = 8 PettingZoo
  envs stepped one after the other through their dicts (reproduced below);
* ``simulator``: the engine alone, :meth:`Episode.step` of B swarms on the DNN reference with
  the env's physics (RK4 at dt = 0.05 s, 0.1 s control period): the speed of light of the env;
* ``vmas/<scenario>``: VMAS on CPU, B envs of N point-mass agents.

"agent-steps/s" counts every agent of every swarm per control step.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_cover_env.batch import SwarmCoverBatchEnv
from swarm_cover_env.config import EnvConfig
from swarm_cover_env.core.episode import Episode
from swarm_cover_env.core.registry import make_scenario
from swarm_cover_env.env import SwarmCoverEnv

SCENARIOS = ("small", "paper-s1")
STEPS = 30


def batched(scenario: str, n_envs: int, seed: int) -> float:
    env = SwarmCoverBatchEnv(n_envs, scenario=scenario)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (STEPS, *env.action_space.shape))
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return STEPS * n_envs * env.batch.n_agents / (time.perf_counter() - start)


def sequential(scenario: str, n_envs: int, seed: int) -> float:
    """The former SwarmCoverVecEnv's step: each env in turn, actions and results as dicts."""
    envs = [SwarmCoverEnv(scenario=scenario) for _ in range(n_envs)]
    for k, env in enumerate(envs):
        env.reset(seed=seed + k)
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(STEPS):
        for env in envs:
            ctrl = env.controlled
            actions = {
                a: rng.uniform(-1, 1, env.dim).astype(np.float32)
                for a in env.agents
                if ctrl[env.agent_index[a]]
            }
            obs, rewards, _, _, infos = env.step(actions)
            _ = [(obs[a], rewards[a], dict(infos[a])) for a in actions]
    return STEPS * n_envs * envs[0].n_agents / (time.perf_counter() - start)


def simulator(scenario: str, n_envs: int, seed: int) -> float:
    config = EnvConfig(scenario=scenario)
    scens = [make_scenario(scenario, seed=seed + k) for k in range(n_envs)]
    episode = Episode(scens, config.episode_config())
    start = time.perf_counter()
    for _ in range(STEPS):
        episode.step(episode.sim.desired_positions())
    return STEPS * n_envs * scens[0].n_agents / (time.perf_counter() - start)


def vmas_case(name: str, n_agents: int, n_envs: int, seed: int) -> float | None:
    try:
        import torch
        import vmas
    except ImportError:
        return None
    torch.manual_seed(seed)
    env = vmas.make_env(
        name, num_envs=n_envs, device="cpu", continuous_actions=True, n_agents=n_agents
    )
    env.reset()
    steps = 2 if n_agents > 50 else 10  # VMAS's pairwise collision loops are slow at large N
    actions = [env.get_random_action(a) for a in env.agents]
    start = time.perf_counter()
    for _ in range(steps):
        env.step(actions)
    return steps * n_envs * n_agents / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--envs", type=int, default=64, help="B of the batched cases")
    parser.add_argument("--sequential-envs", type=int, default=8)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    results: dict[str, Any] = {"B": args.envs, "rounds": args.rounds, "cases": {}}
    for scenario in SCENARIOS:
        n_agents = make_scenario(scenario, seed=0).n_agents
        cases = {
            "batched": lambda s, sc=scenario: batched(sc, args.envs, s),
            "sequential": lambda s, sc=scenario: sequential(sc, args.sequential_envs, s),
            "simulator": lambda s, sc=scenario: simulator(sc, args.envs, s),
            "vmas/simple_spread": lambda s, n=n_agents: vmas_case("simple_spread", n, args.envs, s),
            "vmas/dispersion": lambda s, n=n_agents: vmas_case("dispersion", n, args.envs, s),
        }
        figures: dict[str, list[float]] = {k: [] for k in cases}
        for r in range(args.rounds):
            for name, run in cases.items():
                value = run(r)
                if value is not None:
                    figures[name].append(value)
        medians = {k: float(np.median(v)) for k, v in figures.items() if v}
        # each round's own share: the two cases ran seconds apart, so a change of the machine's
        # speed between rounds, which the medians of each case mix, cancels in it
        shares = np.array(figures["batched"]) / np.array(figures["simulator"])
        results["cases"][scenario] = {
            "N": n_agents,
            "agent_steps_per_s": medians,
            "share_of_simulator_per_round": shares.tolist(),
        }
        print(f"{scenario} (N = {n_agents}):")
        for k, v in medians.items():
            print(f"  {k:20s} {v / 1e3:9.1f}k agent-steps/s")
        base = medians["batched"]
        print(f"  batched / sequential  {base / medians['sequential']:.1f}x")
        print(f"  batched / simulator   {base / medians['simulator']:.0%}")
        print(
            f"  batched / simulator, round by round: median {np.median(shares):.0%} "
            f"({shares.min():.0%}-{shares.max():.0%})"
        )
        for k in ("vmas/simple_spread", "vmas/dispersion"):
            if k in medians:
                print(f"  batched / {k:14s} {base / medians[k]:.1f}x")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
