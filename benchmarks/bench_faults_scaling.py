"""Wall time of a fault grid with 1 and 2 local workers, alternated over several rounds.

    python benchmarks/bench_faults_scaling.py [--grid faults-quick] [--seeds 200]
        [--rounds 2] [--json results/faults_scaling.json]

Runs :func:`baselines.faultbench.run_grid` into fresh temporary directories, alternating the
worker counts so that both see the same machine load, and reports the median wall times, their
ratio, and the median of the per-round speed-ups. This machine is shared: single runs vary by ±15 %.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from baselines import faultbench
from swarm_cover_env.cli import parse_seeds


def main() -> None:
    """Time the grid; print and save the medians and the speed-up."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", default="faults-quick")
    parser.add_argument("--seeds", type=parse_seeds, default=None, help="override the grid's")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json", default="results/faults_scaling.json")
    args = parser.parse_args()
    grid = faultbench.load_grid(args.grid)
    if args.seeds:
        grid = dataclasses.replace(grid, seeds=tuple(args.seeds))
    episodes = len(faultbench.expand(grid))
    walls: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(args.rounds):
        for workers in (1, 2):
            with tempfile.TemporaryDirectory() as out:
                start = time.perf_counter()
                faultbench.run_grid(grid, Path(out), workers=workers)
                walls[workers].append(time.perf_counter() - start)
                print(f"{workers} worker(s): {walls[workers][-1]:.1f} s for {episodes} episodes")
    one, two = float(np.median(walls[1])), float(np.median(walls[2]))
    # Rounds alternate the worker counts, so a round's ratio cancels slow drifts of the load.
    paired = [a / b for a, b in zip(walls[1], walls[2], strict=True)]
    print(f"median: 1 worker {one:.1f} s, 2 workers {two:.1f} s, ratio {one / two:.2f}x")
    print(
        f"speed-up per round: {', '.join(f'{r:.2f}' for r in paired)}; "
        f"median {float(np.median(paired)):.2f}x"
    )
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(
        json.dumps(
            {
                "grid": grid.name,
                "episodes": episodes,
                "walls": walls,
                "ratio_of_medians": one / two,
                "median_paired_speedup": float(np.median(paired)),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
