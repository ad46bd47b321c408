"""Env-steps/s of SwarmCoverEnv against mpe2's simple_spread (v4, or v3 on older mpe2), same N.

Usage: ``pip install mpe2 && python benchmarks/bench_env.py [--rounds 3] [--json F]``
(mpe2 is a benchmark-only dependency.)

Both envs are stepped with random actions; measurements interleave the two (A B A B …) and
report medians. Our env runs full 14-state quadcopter dynamics with feedback-linearizing
control (default config: dt = 0.05 s RK4, control period 0.1 s, hold reference), observations,
rewards and infos for every agent. The same script checks the accuracy of that default: the
closed loop against the exact linear chain under the same held desired positions.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import expm

from swarm_cover_env.config import ActionConfig
from swarm_cover_env.env import SwarmCoverEnv


def our_env(n: int) -> SwarmCoverEnv:
    # paper-like geometry with N agents: a 16-gon of radius 50 m when N is large enough
    if n >= 60:
        return SwarmCoverEnv(scenario="paper-s1", scenario_overrides={"n_agents": n})
    return SwarmCoverEnv(
        scenario="small", scenario_overrides={"n_agents": n, "min_separation": 1.5}
    )


def steps_per_second(env, steps: int, seed: int) -> float:
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    done = 0
    while done < steps:
        if not env.agents:
            env.reset(seed=seed + done)
        actions = {
            a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
            if "uas" in a
            else env.action_space(a).sample()
            for a in env.agents
        }
        env.step(actions)
        done += 1
    return steps / (time.perf_counter() - start)


def chain_accuracy() -> float:
    """Max |r − r_chain| (m) of the default env config over a 25 s DNN episode."""
    env = SwarmCoverEnv(scenario="small", action=ActionConfig(mode="residual"))
    env.reset(seed=0)
    lam = env.config.lam
    k1, k2, k3, k4 = 4 * lam, 6 * lam**2, 4 * lam**3, lam**4
    a = np.zeros((5, 5))
    a[0, 1] = a[1, 2] = a[2, 3] = 1
    a[3, :4] = [-k4, -k3, -k2, -k1]
    a[3, 4] = k4  # augmented with the held desired position
    step = expm(a * env.config.control_period)
    z = np.zeros((4, env.n_agents, 3))
    z[0] = env.sim.positions[0]
    worst = 0.0
    while env.agents:
        desired = env.sim.desired_positions()[0]  # residual mode, zero action: the DNN reference
        aug = np.concatenate([z, desired[None]], axis=0)  # (5, N, 3)
        z = np.einsum("ij,jnd->ind", step, aug)[:4]
        env.step({n: np.zeros(2, np.float32) for n in env.agents})
        worst = max(worst, float(np.abs(env.sim.positions[0] - z[0]).max()))
    return worst


def _simple_spread() -> Any:
    """mpe2's simple_spread module: ``simple_spread_v4`` since mpe2 1.2, ``_v3`` before."""
    import importlib

    for name in ("simple_spread_v4", "simple_spread_v3"):
        try:
            return importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    raise SystemExit("mpe2 has no simple_spread_v4 or _v3: pip install 'swarm-cover-env[bench]'")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    simple_spread = _simple_spread()

    rows = []
    for n, steps_ours, steps_mpe in ((10, 400, 400), (30, 300, 100), (100, 150, 20)):
        ours_env = our_env(n)
        mpe_env = simple_spread.parallel_env(N=n, continuous_actions=True, max_cycles=10**6)
        ours, mpe = [], []
        for r in range(args.rounds):  # interleave A B A B
            ours.append(steps_per_second(ours_env, steps_ours, r))
            mpe.append(steps_per_second(mpe_env, steps_mpe, r))
        row = {
            "n_agents": n,
            "ours_env_steps_s": float(np.median(ours)),
            "mpe2_env_steps_s": float(np.median(mpe)),
        }
        row["ratio"] = row["ours_env_steps_s"] / row["mpe2_env_steps_s"]
        rows.append(row)
        print(
            f"N={n:>3d}: ours {row['ours_env_steps_s']:8.1f} env-steps/s "
            f"({row['ours_env_steps_s'] * n:9.0f} agent-steps/s), mpe2 simple_spread "
            f"{row['mpe2_env_steps_s']:7.1f} env-steps/s; ratio {row['ratio']:.1f}x",
            flush=True,
        )
    accuracy = chain_accuracy()
    print(f"default config (dt=0.05, period 0.1, hold): max |r - r_chain| = {accuracy:.2e} m")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"rows": rows, "chain_error_m": accuracy}, indent=2))


if __name__ == "__main__":
    main()
