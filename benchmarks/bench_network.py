"""Build time of the DNN transport against N, and set-point/reference cost.

Usage: ``python benchmarks/bench_network.py [--repeats 3] [--json results/bench_network.json]``

Formations: uniform interior agents in a 16-gon (2D) or an icosahedron (3D) of radius 50 m;
target samples on a grid inside a disc/ball whose sample count grows with N (about N/2, at
least the paper's 1257), so that the per-agent target work stays comparable. Reports the median
over repeats and the fitted exponent of time against N.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from swarm_cover_env import build_network
from swarm_cover_env.core.formations import polygon_formation, polytope_formation
from swarm_cover_env.core.zones import Ball, Disc


def problem(n_agents: int, dim: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    if dim == 2:
        positions = polygon_formation(n_agents, 16, 50.0, rng, min_separation=0.0, edge_margin=0.5)
        zone = Disc([8.0, 5.0], 20.0)
        spacing = min(1.0, np.sqrt(np.pi * 400 / max(1257, n_agents // 2)))
    else:
        positions = polytope_formation(n_agents, 50.0, rng, min_separation=0.0, edge_margin=0.5)
        zone = Ball([5.0, 3.0, 2.0], 15.0)
        spacing = min(2.0, (4 / 3 * np.pi * 15**3 / max(1791, n_agents // 2)) ** (1 / 3))
    return positions, zone.grid_samples(spacing)


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    rows = []
    for dim, sizes in ((2, (100, 1_000, 10_000, 100_000)), (3, (1_000, 10_000))):
        for n in sizes:
            positions, targets = problem(n, dim)
            reps = 1 if n >= 100_000 else args.repeats
            seconds = median_time(lambda p=positions, t=targets: build_network(p, t), reps)
            net = build_network(positions, targets)
            rows.append(
                {
                    "dim": dim,
                    "n_agents": n,
                    "n_targets": len(targets),
                    "build_s": seconds,
                    "depth": net.depth,
                    "empty": len(net.empty_target_agents),
                }
            )
            print(
                f"{dim}D N={n:>7,d} |D|={len(targets):>7,d} build {seconds:8.3f} s "
                f"depth {net.depth:2d} empty D_i {len(net.empty_target_agents)}",
                flush=True,
            )
    for dim in (2, 3):
        sub = [r for r in rows if r["dim"] == dim]
        slope = np.polyfit(
            np.log([r["n_agents"] for r in sub]), np.log([r["build_s"] for r in sub]), 1
        )[0]
        print(f"{dim}D fitted exponent of build time against N: {slope:.2f}")
    positions, targets = problem(10_000, 2)
    net = build_network(positions, targets)
    state = net.setpoints(5.0)
    sp = median_time(lambda: [net.setpoints(5.0) for _ in range(100)], 5) / 100
    ref = median_time(lambda: [net.reference(state, 5.0) for _ in range(100)], 5) / 100
    print(f"N=10,000: setpoints(t) {sp * 1e3:.2f} ms, reference() {ref * 1e3:.2f} ms")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(
            json.dumps({"build": rows, "setpoints_s": sp, "reference_s": ref}, indent=2)
        )


if __name__ == "__main__":
    main()
