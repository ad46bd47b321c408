"""The learned-vs-analytic table: shipped MAPPO policies against the analytic controllers.

Runs (or resumes) the fault grid ``benchmarks/learned-vs-analytic.toml`` into
``results/learned-vs-analytic/``, one row per episode as it ends. It then prints the README's
table: for each scenario and fault case, every policy's convergence rate, H_T/H_0 and pairs
closer than 1 m, with 95 % intervals. The episodes are the same held-out formations and
faults for every policy.

Run: ``python benchmarks/learned_vs_analytic.py [--workers 2]`` (about 20 min on 2 cores;
a kill loses only the episodes in flight, and a re-run continues).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "benchmarks" / "learned-vs-analytic.toml"
OUT = ROOT / "results" / "learned-vs-analytic"
# (mode, faulty, awareness) of the table's columns, in the order of the protocol
CASES = (
    ("none", 0.0, None, "no fault"),
    ("static", 0.05, "known", "5 % static, known"),
    ("static", 0.05, "unknown", "5 % static, unknown"),
    ("drift", 0.05, "unknown", "5 % drift at 7.5 s, unknown"),
    ("crash", 0.05, "unknown", "5 % crash at 7.5 s, unknown"),
)


def _cell(row: dict[str, Any]) -> str:
    def fmt(mean: float, half: float, digits: int) -> str:
        if not math.isfinite(mean):
            return "–"
        return f"{mean:.{digits}f} ± {half:.{digits}f}" if math.isfinite(half) else f"{mean:.2f}"

    return " / ".join(
        (
            fmt(row["rate"], row["rate_ci"], 2),
            fmt(row["coverage"], row["coverage_ci"], 2),
            fmt(row["collisions"], row["collisions_ci"], 0),
        )
    )


def table(summary: list[dict[str, Any]]) -> str:
    """Markdown: one table per scenario, policies as rows, fault cases as columns."""
    blocks = []
    for scenario in dict.fromkeys(r["scenario"] for r in summary):
        rows = [r for r in summary if r["scenario"] == scenario]
        policies = list(dict.fromkeys(r["policy"] for r in rows))
        header = "| " + scenario + " | " + " | ".join(c[3] for c in CASES) + " |"
        lines = [header, "|---" * (len(CASES) + 1) + "|"]
        for policy in policies:
            cells = []
            for mode, faulty, awareness, _ in CASES:
                match = [
                    r
                    for r in rows
                    if r["policy"] == policy
                    and r["mode"] == mode
                    and math.isclose(float(r["faulty"]), faulty)
                    and (awareness is None or r["awareness"] == awareness)
                    # paper-s2's own uncooperative agents are known in the paper's scenario
                    and (awareness is not None or r["awareness"] in ("none", "known"))
                ]
                cells.append(_cell(match[0]) if match else "–")
            name = policy.replace("torchrl:agents/models/", "").replace(".pt", "")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks) + "\n\nEach cell: rate / H_T/H_0 / pairs < 1 m (mean ± 95 % CI).\n"


def main(argv: list[str] | None = None) -> int:
    """Run the grid (resuming), write its summary files, print the table."""
    from tqdm import tqdm

    from agents.train import load_policy
    from baselines import faultbench

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=OUT)
    ns = parser.parse_args(argv)
    grid = faultbench.load_grid(GRID)
    with tqdm(total=len(faultbench.expand(grid)), desc="episodes") as bar:
        rows = faultbench.run_grid(
            grid,
            ns.out,
            workers=ns.workers,
            resume=(ns.out / "rows.csv").exists(),
            policy_factory=load_policy,
            on_row=lambda row: bar.update(1),
        )
    summary = faultbench.summarize_grid(rows)
    faultbench.write_summary(rows, ns.out)
    text = table(summary)
    (ns.out / "table.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
