"""Agent-steps/s of the batched env against JaxMARL's MPE simple_spread_v3 on CPU, side by side.

Usage: ``python benchmarks/bench_jaxmarl.py --jax-python /path/to/venv/bin/python
[--rounds 3] [--envs 64] [--json F]``

JaxMARL is a benchmark-only dependency in its own virtual environment (it pulls CPU jax and
leaves torch alone)::

    python -m venv venv-jax && venv-jax/bin/pip install jaxmarl==0.2.0 "jax[cpu]"

Cases, interleaved round by round, median over rounds (and the ratio round by round, each
round's figure for ours over its JaxMARL figure):

* ``ours``: :class:`~swarm_cover_env.batch.SwarmCoverBatchEnv`, B swarms of ``small``
  (N = 20) and ``paper-s1`` (N = 95) stepped with random actions: 14-state quadrotors under
  the feedback-linearizing controller (RK4), observations, rewards with the exact Lloyd cost,
  infos;
* ``jaxmarl``: ``MPE_simple_spread_v3`` with N agents and N landmarks (continuous actions,
  point masses), B envs ``vmap``-ed, the steps ``lax.scan``-ned and the whole rollout
  ``jit``-ed, random actions drawn inside; the compilation is run once before timing and
  excluded, and ``block_until_ready`` ends each timed rollout.

"agent-steps/s" counts every agent of every env per step.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_cover_env.batch import SwarmCoverBatchEnv
from swarm_cover_env.core.registry import make_scenario

SCENARIOS = ("small", "paper-s1")
STEPS = 30

# Run by the JaxMARL venv's interpreter: argv = N, B, steps, seed; prints agent-steps/s.
JAX_CASE = r"""
import sys, time
import jax, jax.numpy as jnp
import jaxmarl
from jaxmarl.environments.mpe.default_params import CONTINUOUS_ACT

n, b, steps, seed = (int(v) for v in sys.argv[1:5])
env = jaxmarl.make("MPE_simple_spread_v3", num_agents=n, num_landmarks=n,
                   action_type=CONTINUOUS_ACT)

def rollout(key):
    key, reset_key = jax.random.split(key)
    _, state = jax.vmap(env.reset)(jax.random.split(reset_key, b))

    def one(carry, key):
        state = carry
        act_key, step_key = jax.random.split(key)
        keys = jax.random.split(act_key, n)
        actions = {
            a: jax.random.uniform(keys[i], (b, *env.action_space(a).shape))
            for i, a in enumerate(env.agents)
        }
        _, state, rewards, dones, _ = jax.vmap(env.step)(
            jax.random.split(step_key, b), state, actions
        )
        return state, rewards[env.agents[0]].sum()

    _, out = jax.lax.scan(one, state, jax.random.split(key, steps))
    return out

run = jax.jit(rollout)
run(jax.random.PRNGKey(seed + 1)).block_until_ready()  # compile once, untimed
start = time.perf_counter()
run(jax.random.PRNGKey(seed)).block_until_ready()
print(steps * b * n / (time.perf_counter() - start))
"""


def ours(scenario: str, n_envs: int, seed: int) -> float:
    env = SwarmCoverBatchEnv(n_envs, scenario=scenario)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (STEPS, *env.action_space.shape))
    env.step(actions[0])  # first-call costs (kernel loading) out of the timing
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return STEPS * n_envs * env.batch.n_agents / (time.perf_counter() - start)


def jaxmarl_case(python: str, n_agents: int, n_envs: int, seed: int) -> float:
    done = subprocess.run(
        [python, "-c", JAX_CASE, str(n_agents), str(n_envs), str(STEPS * 4), str(seed)],
        capture_output=True,
        text=True,
        check=False,
        env={"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"},
    )
    if done.returncode != 0:
        raise RuntimeError(f"JaxMARL case failed:\n{done.stderr[-3000:]}")
    return float(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jax-python", required=True, help="python of the JaxMARL venv")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--envs", type=int, default=64, help="B of every case")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    results: dict[str, Any] = {"B": args.envs, "rounds": args.rounds, "cases": {}}
    for scenario in SCENARIOS:
        n_agents = make_scenario(scenario, seed=0).n_agents
        figures: dict[str, list[float]] = {"ours": [], "jaxmarl": []}
        for r in range(args.rounds):
            figures["ours"].append(ours(scenario, args.envs, r))
            figures["jaxmarl"].append(jaxmarl_case(args.jax_python, n_agents, args.envs, r))
        medians = {k: float(np.median(v)) for k, v in figures.items()}
        # each round's own ratio: the two cases ran seconds apart, so a change of the machine's
        # speed between rounds, which the medians of each case mix, cancels in it
        ratios = np.array(figures["ours"]) / np.array(figures["jaxmarl"])
        results["cases"][scenario] = {
            "N": n_agents,
            "agent_steps_per_s": medians,
            "ratio_per_round": ratios.tolist(),
        }
        print(f"{scenario} (N = {n_agents}, B = {args.envs}):")
        for k, v in medians.items():
            print(f"  {k:10s} {v / 1e3:9.1f}k agent-steps/s")
        print(f"  ours / jaxmarl  {medians['ours'] / medians['jaxmarl']:.2f}x")
        print(
            f"  ours / jaxmarl, round by round: median {np.median(ratios):.2f}x "
            f"({ratios.min():.2f}-{ratios.max():.2f}x)"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
