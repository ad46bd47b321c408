"""Closed-loop simulator throughput: end-to-end paper run, agent-RK4-steps/s against N and B.

Usage: ``python benchmarks/bench_sim.py [--repeats 5] [--json results/bench_sim.json]``

* End to end: paper-s1, build + 25 s of flight at dt = 0.01 s in "exact" mode (scenario
  generation excluded), median of repeats.
* Single env: N = 100, 300, 1,000, 3,000, 10,000 (uniform 16-gon formations), agent-RK4-steps/s.
* Batched: B x N = 64 x 100 = 6,400 and 16 x 400.
* Accuracy next to speed: the max deviation from the linear chain is covered by the tests
  (< 1e-6 m over 20 s at dt = 0.01 in exact mode).
Peak RSS of the process is printed at the end (``resource.getrusage``).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np

from swarm_cover_env import build_network, make_scenario
from swarm_cover_env.core.formations import polygon_formation
from swarm_cover_env.core.sim import SimConfig, Simulator
from swarm_cover_env.core.zones import Disc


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
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["peak_rss_mib"] = rss
    print(f"peak RSS {rss:.0f} MiB")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
