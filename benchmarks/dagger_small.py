"""DAgger of a teacher into the shared policy, scored on held-out formations against the DNN.

Usage: ``python benchmarks/dagger_small.py [--teacher dnn-lloyd] [--scenario small]
[--mode residual] [--seeds 100-109] [--out results/dagger]``

Trains with :func:`agents.dagger.dagger` (3 rounds x 4 episodes on formations 0-11), saves the
model with its EnvConfig to ``--out``, and evaluates the DNN, the teacher and the learned policy
on the same held-out formations with the harness (mean over formations).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from agents.dagger import DaggerArgs, dagger
from agents.train import SB3Policy, embed_env_config
from baselines.harness import evaluate, summarize
from swarm_cover_env.cli import parse_seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teacher", default="dnn-lloyd")
    parser.add_argument("--scenario", default="small")
    parser.add_argument("--mode", default="residual", choices=("residual", "offset", "absolute"))
    parser.add_argument("--seeds", type=parse_seeds, default=list(range(100, 110)))
    parser.add_argument("--out", type=Path, default=Path("results/dagger"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    spec = DaggerArgs(scenario=args.scenario, teacher=args.teacher, action_mode=args.mode)
    started = time.perf_counter()
    model, history = dagger(spec)
    seconds = time.perf_counter() - started
    path = args.out / f"dagger_{args.teacher}_{args.scenario}_{args.mode}.zip"
    model.save(path)
    embed_env_config(path, spec.env_config())
    policy = SB3Policy(path)
    names = ["dnn", args.teacher] if args.teacher != "dnn" else ["dnn"]
    rows = evaluate(args.scenario, [*names, policy], args.seeds, env_kwargs=policy.env_overrides)
    print(f"DAgger({args.teacher}) on {args.scenario}: {seconds:.0f} s, rounds {history}")
    print("| policy | rate | H_T/H_0 | pairs < 1 m |\n|---|---|---|---|")
    for name, stats in summarize(rows).items():
        print(
            f"| {name} | {stats['rate']['mean']:.3f} | {stats['coverage']['mean']:.3f} | "
            f"{stats['collisions']['mean']:.1f} |"
        )


if __name__ == "__main__":
    main()
