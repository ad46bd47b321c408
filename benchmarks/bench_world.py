"""What the imperfect world costs per env step at N = 95 (paper-s1), side by side with the ideal.

Usage: ``python benchmarks/bench_world.py [--rounds 5] [--steps 100]``

Cases, interleaved round by round (median over rounds), random actions:

* ``single``: the PettingZoo env (``SwarmCoverEnv``), one swarm;
* ``batched``: ``SwarmCoverBatchEnv`` with B = 16 swarms;

each in the ideal world and with every model on (5 m/s wind with 1 m/s gusts, 0.1 m GPS
noise with a 0.02 m/√s bias walk and 0.05 m/s velocity noise, 20 % bursty packet loss with
0.2 s latency). The figure is the step time with the models over the step time without.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from swarm_cover_env.batch import SwarmCoverBatchEnv
from swarm_cover_env.core.world import CommsConfig, SensingConfig, WindConfig, WorldConfig
from swarm_cover_env.env import SwarmCoverEnv

EVERYTHING = WorldConfig(
    wind=WindConfig(speed=5.0, gust=1.0),
    sensing=SensingConfig(position_noise=0.1, velocity_noise=0.05, bias_walk=0.02),
    comms=CommsConfig(latency=0.2, loss=0.2, burst=3.0),
)


def _single(world: WorldConfig | None, steps: int) -> float:
    env = SwarmCoverEnv(scenario="paper-s1", world=world or WorldConfig())
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    for _ in range(steps):
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        env.step(actions)
    return (time.perf_counter() - started) / steps


def _batched(world: WorldConfig | None, steps: int) -> float:
    envs = SwarmCoverBatchEnv(16, scenario="paper-s1", world=world or WorldConfig())
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    for _ in range(steps):
        envs.step(rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32))
    return (time.perf_counter() - started) / steps


def main() -> None:
    """Time both cases in both worlds and print the ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    times: dict[tuple[str, str], list[float]] = {}
    for _ in range(args.rounds):
        for case, run in (("single", _single), ("batched", _batched)):
            for name, world in (("ideal", None), ("every model", EVERYTHING)):
                times.setdefault((case, name), []).append(run(world, args.steps))
    print("| case | ideal [ms/step] | every model on [ms/step] | ratio |")
    print("|---|---|---|---|")
    for case in ("single", "batched"):
        ideal = statistics.median(times[(case, "ideal")])
        worse = statistics.median(times[(case, "every model")])
        print(f"| {case} | {1e3 * ideal:.2f} | {1e3 * worse:.2f} | {worse / ideal:.2f}× |")


if __name__ == "__main__":
    main()
