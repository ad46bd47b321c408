"""paper-s2's own 5 uncooperative agents, not told to the network: unknown vs detected vs known.

The paper needs the 5 uncooperative agents known in advance (Scenario 2, 91.25 %). Here they are
static from t = 0 and the network is told (known), not told (unknown), or finds them with the
mentees' online test (detected). Missions in the paper's settings (dt = 0.01 s, "exact"
reference, T = 25 s), 20 formations the tests never use.

    python benchmarks/detection_paper_s2.py [--seeds 700-719] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from baselines.harness import mean_interval
from swarm_cover_env.cli import parse_seeds
from swarm_cover_env.core.mission import run_missions


def main() -> None:
    """Fly the three awarenesses on the same formations; print a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=parse_seeds, default=list(range(700, 720)))
    parser.add_argument("--json", default="results/detection_paper_s2.json")
    args = parser.parse_args()
    table = {}
    print(
        "| paper-s2, 5 uncooperative agents | mean rate | 95 % CI | min "
        "| flags (true/false) | delay [s] | wall [s] |"
    )
    print("|---|---|---|---|---|---|---|")
    for aware in ("known", "unknown", "detected"):
        start = time.perf_counter()
        results = run_missions("paper-s2", args.seeds, uncooperative_awareness=aware)
        wall = time.perf_counter() - start
        rates = np.array([r.rate for r in results])
        _, half, _ = mean_interval(rates)
        true = sum(e.agent in set(r.faulty.tolist()) for r in results for e in r.detections)
        false = sum(len(r.detections) for r in results) - true
        delays = [e.time for r in results for e in r.detections]
        table[aware] = {
            "rates": rates.tolist(),
            "mean": float(rates.mean()),
            "ci_half": float(half),
            "true_flags": int(true),
            "false_flags": int(false),
            "faulty": int(sum(len(r.faulty) for r in results)),
            "mean_delay_s": float(np.mean(delays)) if delays else None,
        }
        delay = f"{np.mean(delays):.2f}" if delays else "–"
        flags = f"{true}/{false} of {table[aware]['faulty']}" if aware == "detected" else "–"
        print(
            f"| {aware} | {rates.mean():.2%} | ± {half:.2%} | {rates.min():.2%} | {flags} | "
            f"{delay} | {wall:.0f} |"
        )
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"seeds": args.seeds, "awareness": table}, indent=2))


if __name__ == "__main__":
    main()
