"""Closed-loop simulator throughput: end-to-end paper run, agent-RK4-steps/s against N and B.

Usage: ``python benchmarks/bench_sim.py [--repeats 5] [--crazyflow-python PY]
[--json results/bench_sim.json]``

* End to end: paper-s1, build + 25 s of flight at dt = 0.01 s in "exact" mode (scenario
  generation excluded), median of repeats.
* Single env: N = 100, 300, 1,000, 3,000, 10,000 (uniform 16-gon formations), agent-RK4-steps/s.
* Batched: B x N = 64 x 100 = 6,400 and 16 x 400.
* Side by side (``--crazyflow-python``): Crazyflow 0.4 on CPU at B x N = 64 x 100 and 1 x 100
  (its defaults: first-principles model, attitude controller, explicit Euler at 2 ms; jitted,
  compiled before timing). Two ways of stepping it: ``sim.step(1)`` called once per physics
  step, as an env steps, and ``sim.step(100)``, one ``lax.scan`` of 100 steps per call. It is a
  benchmark-only dependency in its own venv (it pulls jax and mujoco)::

      python -m venv venv-cf && venv-cf/bin/pip install crazyflow==0.4.0

  Ours counts one RK4 step (four evaluations of the closed loop) where Crazyflow counts one
  Euler step (one evaluation).
* Accuracy next to speed: the max deviation from the linear chain is covered by the tests
  (< 1e-6 m over 20 s at dt = 0.01 in exact mode).
Peak RSS of the process is printed at the end (``resource.getrusage``).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm_cover_env import build_network, make_scenario
from swarm_cover_env.core.formations import polygon_formation
from swarm_cover_env.core.sim import SimConfig, Simulator
from swarm_cover_env.core.zones import Disc

# Run by the Crazyflow venv's interpreter: argv = worlds, drones, calls, steps per call; prints
# drone-steps/s of the timed calls (three untimed calls compile and warm it up first).
CRAZYFLOW_CASE = r"""
import sys, time
import jax
from crazyflow.sim import Sim

worlds, drones, calls, per_call = (int(v) for v in sys.argv[1:5])
sim = Sim(n_worlds=worlds, n_drones=drones, device="cpu")
sim.reset()
for _ in range(3):
    sim.step(per_call)
jax.block_until_ready(sim.data)
start = time.perf_counter()
for _ in range(calls):
    sim.step(per_call)
jax.block_until_ready(sim.data)
print(worlds * drones * calls * per_call / (time.perf_counter() - start))
"""
CRAZYFLOW_CASES = {  # name: (worlds, drones, calls, steps per call)
    "64x100 step(1)": (64, 100, 200, 1),
    "64x100 step(100)": (64, 100, 4, 100),
    "1x100 step(1)": (1, 100, 1000, 1),
    "1x100 step(100)": (1, 100, 20, 100),
}


def crazyflow_rate(python: str, worlds: int, drones: int, calls: int, per_call: int) -> float:
    """Drone-steps/s of Crazyflow in its venv (``python``), one subprocess per measurement."""
    done = subprocess.run(
        [python, "-c", CRAZYFLOW_CASE, str(worlds), str(drones), str(calls), str(per_call)],
        capture_output=True,
        text=True,
        check=False,
        env={"JAX_PLATFORMS": "cpu", "SCIPY_ARRAY_API": "1", "PATH": "/usr/bin:/bin"},
        cwd=tempfile.gettempdir(),  # MuJoCo writes its log file into the working directory
    )
    if done.returncode != 0:
        raise RuntimeError(f"Crazyflow case failed:\n{done.stderr[-3000:]}")
    return float(done.stdout.strip().splitlines()[-1])


def network(n_agents: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    positions = polygon_formation(n_agents, 16, 50.0, rng, min_separation=0.0, edge_margin=0.5)
    return build_network(positions, Disc([8.0, 5.0], 20.0).grid_samples(1.0))


def rate(sim: Simulator, steps: int) -> float:
    start = time.perf_counter()
    for _ in range(steps):
        sim.step()
    elapsed = time.perf_counter() - start
    return steps * sim.n_envs * sim.n_agents / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--crazyflow-python", default=None, help="python of a venv with crazyflow 0.4 installed"
    )
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    out: dict = {}

    scenario = make_scenario("paper-s1", seed=0)
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        net = build_network(scenario.positions, scenario.targets)
        sim = Simulator(net, SimConfig(dt=0.01))
        for _ in range(2500):
            sim.step()
        times.append(time.perf_counter() - start)
    out["paper_s1_end_to_end_s"] = float(np.median(times))
    print(
        f"paper-s1 end to end (build + 25 s at dt=0.01, exact): median "
        f"{np.median(times):.3f} s (min {min(times):.3f})",
        flush=True,
    )

    single = {}
    for n in (100, 300, 1_000, 3_000, 10_000):
        sim = Simulator(network(n))
        steps = max(20, int(2e5 / n))
        rate(sim, 5)
        single[n] = float(np.median([rate(sim, steps) for _ in range(3)]))
        print(
            f"single env N={n:>6,d}: {single[n]:>12,.0f} agent-RK4-steps/s "
            f"({1e3 * n / single[n]:.3f} ms per RK4 step)",
            flush=True,
        )
    out["single"] = single
    ratio = (10_000 / single[10_000]) / (1_000 / single[1_000])
    out["step_cost_ratio_10k_over_1k"] = ratio
    print(f"step cost at N=10,000 / at N=1,000: {ratio:.1f}x (linear: 10x)")

    batched = {}
    for b, n in ((64, 100), (16, 400)):
        sim = Simulator([network(n, seed=k) for k in range(b)])
        rate(sim, 5)
        batched[f"{b}x{n}"] = float(np.median([rate(sim, 100) for _ in range(3)]))
        print(
            f"batched B={b} x N={n} = {b * n:,d}: {batched[f'{b}x{n}']:>12,.0f} agent-RK4-steps/s",
            flush=True,
        )
    out["batched"] = batched
    if args.crazyflow_python:
        # interleaved with ours, round by round, medians of the repeats
        ours_cases = {"64x100": 64, "1x100": 1}
        figures: dict[str, list[float]] = {k: [] for k in (*ours_cases, *CRAZYFLOW_CASES)}
        sims = {
            key: Simulator([network(100, seed=j) for j in range(b)])
            for key, b in ours_cases.items()
        }
        for sim in sims.values():
            rate(sim, 5)
        for _ in range(args.repeats):
            for key, sim in sims.items():
                figures[key].append(rate(sim, 100 if sim.n_envs > 1 else 2000))
            for key, case in CRAZYFLOW_CASES.items():
                figures[key].append(crazyflow_rate(args.crazyflow_python, *case))
        side = {k: float(np.median(v)) for k, v in figures.items()}
        out["crazyflow_side_by_side"] = side
        # each round's ours over its Crazyflow: a change of the machine's speed between rounds
        # biases the ratio of the medians, not these
        paired = {
            cf: [o / c for o, c in zip(figures[key], figures[cf], strict=True)]
            for key in ours_cases
            for cf in CRAZYFLOW_CASES
            if cf.startswith(key + " ")
        }
        out["crazyflow_round_by_round"] = paired
        print("side by side with Crazyflow 0.4 (medians of interleaved repeats):")
        for key in ours_cases:
            print(f"  ours {key:18s} {side[key]:>12,.0f} agent-RK4-steps/s")
            for cf in (c for c in CRAZYFLOW_CASES if c.startswith(key + " ")):
                print(
                    f"  crazyflow {cf:13s} {side[cf]:>12,.0f} drone-Euler-steps/s"
                    f"  (ours / crazyflow {side[key] / side[cf]:.2f}x; round by round median "
                    f"{np.median(paired[cf]):.2f}x, {min(paired[cf]):.2f}-{max(paired[cf]):.2f}x)"
                )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["peak_rss_mib"] = rss
    print(f"peak RSS {rss:.0f} MiB")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
