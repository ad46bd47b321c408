"""Beyond the paper: flying leaders, spread final positions and the safety filter, measured.

Usage::

    python benchmarks/beyond_paper.py [--seeds 100-119] [--out results/beyond_paper]
                                      [--scenarios paper-s1,paper-s2,irregular,irregular-3d]
                                      [--workers 2]

Every policy flies the same formations (seeds, which the tests do not use) of each scenario
through the evaluation harness (PettingZoo env, 0.1 s control period): ``dnn`` (the paper),
``dnn-zone`` (leaders fly into the zone), ``dnn-safe`` (final positions spread to 1 m and the
predictive safety filter), ``dnn-zone-safe`` (both) and ``assignment`` (k-means goals,
Hungarian assignment: centralized). One resumable results file per scenario in ``--out``
(a killed run continues with ``--resume`` semantics: finished episodes are kept); the table
(mean and 95 % interval over formations) is printed and written to ``--out/table.md``.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tqdm import tqdm

from baselines.harness import evaluate, summarize
from swarm_cover_env.cli import parse_seeds

POLICIES = ("dnn", "dnn-zone", "dnn-safe", "dnn-zone-safe", "assignment")
COLUMNS = (
    ("rate", "rate", "{:.4f}"),
    ("min_separation", "min sep [m]", "{:.2f}"),
    ("collisions", "pairs < 1 m", "{:.1f}"),
    ("coverage", "H_T/H_0", "{:.3f}"),
    ("w2", "W2 [m]", "{:.2f}"),
    ("path_length", "mean path [m]", "{:.1f}"),
)


def run_scenario(scenario: str, seeds: list[int], out: Path, position: int) -> list[dict]:
    """Every policy on every seed of one scenario, resumable, with a progress bar."""
    total = len(POLICIES) * len(seeds)
    with tqdm(total=total, desc=scenario, position=position, leave=True) as bar:
        return evaluate(
            scenario,
            POLICIES,
            seeds,
            csv_path=out / f"{scenario}.csv",
            resume=True,
            on_result=lambda _row: bar.update(1),
        )


def table(results: dict[str, list[dict]]) -> str:
    """Markdown table: one row per scenario and policy, mean ± 95 % half-width."""
    head = "| scenario | policy | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for scenario, rows in results.items():
        stats = summarize(rows)
        for policy in POLICIES:
            cells = []
            for key, _, fmt in COLUMNS:
                s = stats[policy][key]
                cells.append(f"{fmt.format(s['mean'])} ± {fmt.format(s['high'] - s['mean'])}")
            lines.append(f"| {scenario} | {policy} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=parse_seeds, default=list(range(100, 120)))
    parser.add_argument(
        "--scenarios", default="paper-s1,paper-s2,irregular,irregular-3d", help="comma list"
    )
    parser.add_argument("--out", type=Path, default=Path("results/beyond_paper"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    scenarios = [s for s in args.scenarios.split(",") if s]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = {
            s: pool.submit(run_scenario, s, args.seeds, args.out, k)
            for k, s in enumerate(scenarios)
        }
        results = {s: f.result() for s, f in futures.items()}
    text = table(results)
    seeds = f"{args.seeds[0]}-{args.seeds[-1]}" if len(args.seeds) > 1 else str(args.seeds[0])
    report = f"Formations (seeds) {seeds}, {len(args.seeds)} per scenario.\n\n{text}\n"
    (args.out / "table.md").write_text(report)
    print(report)


if __name__ == "__main__":
    main()
