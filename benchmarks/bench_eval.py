"""Wall time of evaluation and of the quick fault grid, side by side with a baseline commit.

Usage: ``python benchmarks/bench_eval.py [--baseline REF] [--rounds 1] [--json F]``

Both cases run as a user runs them, each in a fresh interpreter (start-up included):

* ``eval``: ``swarm-cover eval paper-s2 --seeds 0-19 --policies dnn,lloyd,assignment,
  torchrl:agents/models/mappo-paper-s2.pt`` (4 policies x 20 formations);
* ``faults-quick``: ``swarm-cover bench faults --grid benchmarks/faults-quick.toml
  --workers 2`` into a fresh directory.

The baseline is a ``git worktree`` of ``--baseline`` (default: the commit before the array
front and the compiled kernels), run with its own tree first on ``PYTHONPATH``; the current
tree is this checkout. Rounds interleave the two, and the median per case is reported with
the ratio baseline / current. Time it on a quiet machine: nothing else running.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "cfce9a3"  # the last commit before the array front and the compiled kernels
CASES: dict[str, list[str]] = {
    "eval": [
        "eval",
        "paper-s2",
        "--seeds",
        "0-19",
        "--policies",
        "dnn,lloyd,assignment,torchrl:agents/models/mappo-paper-s2.pt",
    ],
    "faults-quick": ["bench", "faults", "--grid", "benchmarks/faults-quick.toml", "--workers", "2"],
}


def _worktree(ref: str, where: Path) -> Path:
    """A detached worktree of ``ref`` under ``where`` (removed by the caller)."""
    path = where / "baseline"
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), ref],
        check=True,
        capture_output=True,
        text=True,
    )
    return path


def _run(tree: Path, case: str, scratch: Path) -> float:
    """Seconds one run of ``case`` takes in ``tree`` (its package first on the path)."""
    args = list(CASES[case])
    out = scratch / f"{case}-{time.monotonic_ns()}"
    args += ["--out", str(out)] if case == "faults-quick" else ["--json", str(out) + ".json"]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "swarm_cover_env.cli", *args],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{case} in {tree} failed:\n{proc.stderr[-2000:]}")
    return elapsed


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the cases on both trees; print and return the medians and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default=BASELINE, help="git ref of the baseline")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated cases")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        parser.error(f"unknown cases {unknown}; known: {sorted(CASES)}")
    scratch = Path(tempfile.mkdtemp(prefix="bench-eval-"))
    baseline = _worktree(args.baseline, scratch)
    trees = {"baseline": baseline, "current": ROOT}
    times: dict[str, dict[str, list[float]]] = {c: {t: [] for t in trees} for c in cases}
    try:
        for _ in range(args.rounds):
            for case in cases:
                for label, tree in trees.items():
                    seconds = _run(tree, case, scratch)
                    times[case][label].append(seconds)
                    print(f"{case:13s} {label:9s} {seconds:8.1f} s", flush=True)
    finally:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(baseline)],
            check=False,
            capture_output=True,
        )
        shutil.rmtree(scratch, ignore_errors=True)
    result: dict[str, Any] = {"baseline": args.baseline, "rounds": args.rounds, "cases": {}}
    print(f"\nmedian wall time (s), baseline {args.baseline} vs this tree:")
    for case in cases:
        base = statistics.median(times[case]["baseline"])
        now = statistics.median(times[case]["current"])
        result["cases"][case] = {"baseline_s": base, "current_s": now, "speedup": base / now}
        print(f"  {case:13s} {base:8.1f} {now:8.1f}   {base / now:5.1f}x")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
