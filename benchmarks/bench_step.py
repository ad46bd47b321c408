"""Where a step of the batched env goes, against the simulator alone, and the share's ceiling.

Usage: ``python benchmarks/bench_step.py [--scenarios small paper-s1] [--envs 64]
[--rounds 5] [--json F]``

Each round times, interleaved, the median step (ms) of:

* ``simulator``: :meth:`Episode.step` of B swarms on the DNN reference (what
  ``bench_vec.py`` calls the speed of light of the env);
* ``env``: :class:`~swarm_cover_env.batch.SwarmCoverBatchEnv.step` with random actions,
  with the helper thread (``env``) and in one thread (``env_one_thread``);
* the env's three largest compiled pieces after the physics, alone in one thread, on the
  env's current positions: the exact Lloyd search with the cost (``lloyd``), the neighbour
  and close-count pass (``neighbours``), and the observation of a frame whose neighbours are
  known (``observe``: the sensing-field read, the observation kernel and their glue).

It reports the env's share of the simulator (the simulator's step over the env's) and a
ceiling on that share: the simulator's step over itself plus half of the three pieces, that
is a step with no Python at all and those pieces split evenly over two cores, all the rest of
the env's work (reference actions for the infos, frame, checks, rewards, infos) left out. The
env and the simulator share the physics, so a faster physics lowers the share.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from swarm_cover_env.batch import SwarmCoverBatchEnv
from swarm_cover_env.config import EnvConfig
from swarm_cover_env.core.episode import Episode
from swarm_cover_env.core.registry import make_scenario
from swarm_cover_env.core.workers import use_threads

PIECES = ("simulator", "env", "env_one_thread", "lloyd", "neighbours", "observe")


def median_ms(work: Callable[[], Any], repeats: int) -> float:
    """Median wall time of ``work()`` over ``repeats`` calls (ms)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e3


def scenario_budget(scenario: str, n_envs: int, rounds: int, steps: int) -> dict[str, Any]:
    """The pieces' medians per round (ms), their medians over rounds, the share and ceiling."""
    env = SwarmCoverBatchEnv(n_envs, scenario=scenario)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (64, *env.action_space.shape))
    count = [0]

    def env_step() -> None:
        env.step(actions[count[0] % len(actions)])
        count[0] += 1

    for _ in range(5):
        env_step()
    config = EnvConfig(scenario=scenario)
    episode = Episode(
        [make_scenario(scenario, seed=k) for k in range(n_envs)], config.episode_config()
    )

    def sim_step() -> None:
        episode.step(episode.sim.desired_positions())

    sim_step()
    k = config.observation.k_neighbors
    distance = config.reward.safety_distance

    def lloyd() -> None:
        _ = env.batch.new_frame().coverage_cost

    def neighbours() -> None:
        frame = env.batch.new_frame()
        frame.neighbours_k(k)
        frame.close_counts(distance)

    def observe() -> None:
        batch = env.batch
        frame = batch.frame
        frame.neighbours_k(k)  # known already after a step: the observation is timed alone
        batch.observe()

    per_round: dict[str, list[float]] = {name: [] for name in PIECES}
    for _ in range(rounds):
        per_round["simulator"].append(median_ms(sim_step, steps))
        per_round["env"].append(median_ms(env_step, steps))
        with use_threads(1):
            per_round["env_one_thread"].append(median_ms(env_step, steps))
            for name, work in (("lloyd", lloyd), ("neighbours", neighbours), ("observe", observe)):
                work()  # compile, and fill what the piece reuses
                per_round[name].append(median_ms(work, steps))
    medians = {name: float(np.median(values)) for name, values in per_round.items()}
    pieces = medians["lloyd"] + medians["neighbours"] + medians["observe"]
    return {
        "B": n_envs,
        "N": env.batch.n_agents,
        "ms_per_round": per_round,
        "ms": medians,
        "share": medians["simulator"] / medians["env"],
        "share_one_thread": medians["simulator"] / medians["env_one_thread"],
        "ceiling": medians["simulator"] / (medians["simulator"] + pieces / 2),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the budget for each scenario, print it, and write ``--json`` if given."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["small", "paper-s1"])
    parser.add_argument("--envs", type=int, default=64, help="B")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20, help="timed calls of each piece a round")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    results: dict[str, Any] = {"cases": {}}
    for scenario in args.scenarios:
        case = scenario_budget(scenario, args.envs, args.rounds, args.steps)
        results["cases"][scenario] = case
        print(f"{scenario} (B = {case['B']}, N = {case['N']}), median step in ms:")
        for name in PIECES:
            print(f"  {name:16s} {case['ms'][name]:7.3f}")
        print(
            f"  share of the simulator {case['share']:.0%} (one thread "
            f"{case['share_one_thread']:.0%}); ceiling {case['ceiling']:.0%}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
