"""The learned-vs-analytic table: learned policies against the analytic controllers.

Step 1 trains the stable-baselines3 rows (:data:`SB3_ROWS`, on ``paper-s1``, about 10 min on
2 cores) into ``results/learned-vs-analytic/models/``: residual PPO from the DNN-preserving
start, DAgger of the DNN, DAgger of the local teacher ``dnn-lloyd``, and that DAgger policy
fine-tuned by PPO. Each model is written with a ``NAME.json`` of its settings; a re-run skips
the models whose settings match and refuses those whose settings changed (delete them to
retrain). Step 2 runs (or resumes) the fault grid ``baselines/grids/learned-vs-analytic.toml`` into
``results/learned-vs-analytic/``, one row per episode as it ends: the same held-out formations
and faults for every policy. It then writes and prints the tables: ``table.md`` (every policy's
rate, H_T/H_0 and pairs closer than 1 m per fault case) and ``table-full.md`` (also W2 and
the minimum separation), means with 95 % intervals, and draws ``cases-SCENARIO.png`` (bars
per fault case and policy) and ``resilience-SCENARIO.png`` (the fault benchmark's curves).

Run from the repository root: ``python benchmarks/learned_vs_analytic.py [--workers 2]``
(about 40 min on 2 cores: 20-25 for the SB3 rows, 16 for the 825 episodes; a kill loses
only the model or the episodes in flight, and a re-run
continues).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "baselines" / "grids" / "learned-vs-analytic.toml"
OUT = ROOT / "results" / "learned-vs-analytic"
MODELS = OUT / "models"
SB3_SCENARIO = "paper-s1"  # the SB3 rows train here and fly paper-s2 zero-shot
SB3_ENV = {"reward": {"coverage_credit": 5.0, "collision": 5.0}}  # the MAPPO models' reward
PPO_TIMESTEPS = 240_000  # about ten paper-s1 episodes of agent transitions
# name -> how it is trained: PPO from the DNN-preserving start, DAgger of a teacher, or both
SB3_ROWS: dict[str, dict[str, Any]] = {
    "sb3-ppo": {"teacher": None, "ppo_timesteps": PPO_TIMESTEPS},
    "sb3-dagger-dnn": {"teacher": "dnn", "ppo_timesteps": 0},
    "sb3-dagger-lloyd": {"teacher": "dnn-lloyd", "ppo_timesteps": 0},
    "sb3-dagger-lloyd-ppo": {"teacher": "dnn-lloyd", "ppo_timesteps": PPO_TIMESTEPS},
}
# (mode, faulty, awareness) of the table's columns, in the order of the protocol
CASES = (
    ("none", 0.0, None, "no fault"),
    ("static", 0.05, "known", "5 % static, known"),
    ("static", 0.05, "unknown", "5 % static, unknown"),
    ("drift", 0.05, "unknown", "5 % drift at 7.5 s, unknown"),
    ("crash", 0.05, "unknown", "5 % crash at 7.5 s, unknown"),
)


def _sb3_spec(name: str) -> dict[str, Any]:
    """Everything one SB3 row is trained with (what its ``NAME.json`` must match)."""
    return {
        "name": name,
        "scenario": SB3_SCENARIO,
        "env": SB3_ENV,
        "action_mode": "residual",
        "seed": 0,
        "dagger_rounds": 3,
        "dagger_episodes": 4,
        **SB3_ROWS[name],
        # what agents.train does beyond these settings; a model trained before it changed
        # (observation statistics in the policy, formations clear of the evaluation seeds)
        # is another experiment
        "trainer": "normalized observations, training formations from 5000"
        if SB3_ROWS[name]["ppo_timesteps"]
        else "dagger",
    }


def train_sb3_row(name: str, models: Path = MODELS) -> Path:
    """Train (or find) one SB3 row's model: ``models/NAME.zip`` with its EnvConfig inside.

    Raises
    ------
    ValueError
        If ``models/NAME.json`` exists with other settings (the model would mix experiments).
    """
    from agents.common import write_atomic
    from agents.dagger import DaggerArgs, dagger
    from agents.train import TrainArgs, embed_env_config, train

    spec = _sb3_spec(name)
    target, record = models / f"{name}.zip", models / f"{name}.json"
    if record.exists():
        saved = json.loads(record.read_text())
        if saved["spec"] != spec:
            raise ValueError(f"{record}: trained with other settings; delete it to retrain")
        if target.exists():
            return target
    models.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    history: Any = None
    if spec["ppo_timesteps"]:
        run_dir = models / "runs" / name
        args = TrainArgs(
            scenario=spec["scenario"],
            algo="ppo",
            timesteps=spec["ppo_timesteps"],
            n_envs=2,
            seed=spec["seed"],
            out=str(run_dir),
            checkpoint_every=spec["ppo_timesteps"] // 4,
            resume=any(run_dir.glob("*/model_*_steps.zip")),
            eval_seeds=(100,),
            action_mode=spec["action_mode"],
            env=spec["env"],
            teacher=spec["teacher"],
            dagger_rounds=spec["dagger_rounds"],
            dagger_episodes=spec["dagger_episodes"],
        )
        summary = train(args)
        tmp = target.with_suffix(".zip.tmp")
        shutil.copyfile(summary["model"], tmp)
        tmp.replace(target)
    else:
        dargs = DaggerArgs(
            scenario=spec["scenario"],
            teacher=spec["teacher"],
            rounds=spec["dagger_rounds"],
            episodes_per_round=spec["dagger_episodes"],
            seed=spec["seed"],
            action_mode=spec["action_mode"],
            env=spec["env"],
        )
        model, history = dagger(dargs)
        tmp = models / f"{name}.tmp.zip"  # SB3 appends .zip to a name without it
        model.save(tmp)
        embed_env_config(tmp, dargs.env_config())
        tmp.replace(target)
    seconds = time.perf_counter() - started
    payload = {"spec": spec, "wall_s": round(seconds, 1), "dagger": history}
    write_atomic(record, json.dumps(payload, indent=2))
    return target


# (summary key, column title, digits) of the full table; the compact one keeps COMPACT
METRICS = (
    ("rate", "rate", 2),
    ("coverage", "H_T/H_0", 2),
    ("w2", "W2 [m]", 1),
    ("collisions", "pairs < 1 m", 0),
    ("min_separation", "min sep [m]", 2),
)
COMPACT = ("rate", "coverage", "collisions")


def _fmt(row: dict[str, Any], key: str, digits: int) -> str:
    mean, half = row[key], row[f"{key}_ci"]
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f} ± {half:.{digits}f}" if math.isfinite(half) else f"{mean:.2f}"


def _short(policy: str) -> str:
    """``torchrl:agents/models/mappo-small.pt`` -> ``mappo-small`` (and so for sb3 paths)."""
    if ":" not in policy:
        return policy
    return Path(policy.split(":", 1)[1]).stem


def _case_row(rows: list[dict[str, Any]], policy: str, case: tuple[Any, ...]) -> dict | None:
    mode, faulty, awareness, _ = case
    for r in rows:
        if (
            r["policy"] == policy
            and r["mode"] == mode
            and math.isclose(float(r["faulty"]), faulty)
            and (awareness is None or r["awareness"] == awareness)
            # paper-s2's own uncooperative agents are known in the paper's scenario
            and (awareness is not None or r["awareness"] in ("none", "known"))
        ):
            return r
    return None


def table(summary: list[dict[str, Any]]) -> str:
    """Markdown: one table per scenario, policies as rows, fault cases as columns.

    Each cell is rate / H_T/H_0 / pairs < 1 m, mean ± 95 % interval over the seeds.
    """
    digits = {key: d for key, _, d in METRICS}
    blocks = []
    for scenario in dict.fromkeys(r["scenario"] for r in summary):
        rows = [r for r in summary if r["scenario"] == scenario]
        header = "| " + scenario + " | " + " | ".join(c[3] for c in CASES) + " |"
        lines = [header, "|---" * (len(CASES) + 1) + "|"]
        for policy in dict.fromkeys(r["policy"] for r in rows):
            cells = []
            for case in CASES:
                row = _case_row(rows, policy, case)
                cells.append(
                    "–"
                    if row is None
                    else " / ".join(_fmt(row, key, digits[key]) for key in COMPACT)
                )
            lines.append(f"| {_short(policy)} | " + " | ".join(cells) + " |")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks) + "\n\nEach cell: rate / H_T/H_0 / pairs < 1 m (mean ± 95 % CI).\n"


def full_table(summary: list[dict[str, Any]]) -> str:
    """Markdown: per scenario and fault case, every policy's five metrics with intervals."""
    blocks = []
    for scenario in dict.fromkeys(r["scenario"] for r in summary):
        rows = [r for r in summary if r["scenario"] == scenario]
        for case in CASES:
            lines = [
                f"| {scenario}, {case[3]} | " + " | ".join(t for _, t, _ in METRICS) + " |",
                "|---" * (len(METRICS) + 1) + "|",
            ]
            for policy in dict.fromkeys(r["policy"] for r in rows):
                row = _case_row(rows, policy, case)
                if row is not None:
                    cells = [_fmt(row, key, d) for key, _, d in METRICS]
                    lines.append(f"| {_short(policy)} | " + " | ".join(cells) + " |")
            blocks.append("\n".join(lines))
    return "\n\n".join(blocks) + "\n\nMean ± 95 % t-interval over the held-out formations.\n"


def paired_rate_gain(rows: list[dict[str, Any]]) -> str:
    """Markdown: each learned policy's rate minus the DNN's under unknown faults, paired.

    The pairs are the same (scenario, formation, fault case) episodes, pooled over the unknown
    static, drift and crash cells: the mean difference, its 95 % t-interval, and how many
    episodes went up or down.
    """
    from baselines.harness import mean_interval

    unknown = [r for r in rows if r["awareness"] == "unknown" and float(r["faulty"]) > 0]

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r["scenario"], r["mode"], r["seed"])

    dnn = {key(r): float(r["rate"]) for r in unknown if r["policy"] == "dnn"}
    lines = [
        "| policy | scenario | rate − DNN's (unknown faults, paired) | up / down / equal |",
        "|---|---|---|---|",
    ]
    learned = [p for p in dict.fromkeys(r["policy"] for r in unknown) if ":" in p]
    for policy in learned:
        for scenario in dict.fromkeys(r["scenario"] for r in unknown):
            diffs = [
                float(r["rate"]) - dnn[key(r)]
                for r in unknown
                if r["policy"] == policy and r["scenario"] == scenario and key(r) in dnn
            ]
            if not diffs:
                continue
            mean, half, n = mean_interval(diffs)
            up, down = sum(d > 0 for d in diffs), sum(d < 0 for d in diffs)
            lines.append(
                f"| {_short(policy)} | {scenario} | {mean:+.4f} ± {half:.4f} (n = {n}) | "
                f"{up} / {down} / {n - up - down} |"
            )
    return "\n".join(lines) + "\n"


def plot_cases(summary: list[dict[str, Any]], path: Path, scenario: str) -> Path:
    """Grouped bars of one scenario: rate, H_T/H_0 and pairs < 1 m per fault case and policy.

    One panel per metric, the fault cases of :data:`CASES` along x, one bar per policy with its
    95 % interval; written to ``path``.
    """
    import numpy as np

    from swarm_cover_env.render import _pyplot

    plt = _pyplot()
    rows = [r for r in summary if r["scenario"] == scenario]
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    panels = (
        ("rate", "convergence rate"),
        ("coverage", "H_T / H_0"),
        ("collisions", "pairs < 1 m"),
    )
    fig, axes = plt.subplots(len(panels), 1, figsize=(12, 9), sharex=True)
    colors = plt.get_cmap("tab10" if len(policies) <= 10 else "tab20")
    width = 0.8 / max(1, len(policies))
    centres = np.arange(len(CASES))
    for index, policy in enumerate(policies):
        cells = [_case_row(rows, policy, case) for case in CASES]
        x = centres - 0.4 + (index + 0.5) * width
        for ax, (key, _) in zip(axes, panels, strict=True):
            y = np.array([c[key] if c else np.nan for c in cells], dtype=float)
            ci = np.array([c[f"{key}_ci"] if c else np.nan for c in cells], dtype=float)
            ax.bar(x, y, width, yerr=np.nan_to_num(ci), capsize=1.5, color=colors(index),
                   label=_short(policy))  # fmt: skip
    for ax, (_, label) in zip(axes, panels, strict=True):
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    low = min((r["rate"] - r["rate_ci"] for r in rows if math.isfinite(r["rate_ci"])), default=0)
    axes[0].set_ylim(max(0.0, min(0.8, low - 0.02)), 1.01)
    axes[-1].set_xticks(centres, [c[3] for c in CASES])
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8)
    fig.suptitle(f"{scenario}: learned vs analytic (mean, 95 % CI over held-out formations)")
    fig.tight_layout(rect=(0, 0.03 + 0.022 * math.ceil(len(labels) / 5), 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the grid (resuming), write its summary files, print the table."""
    from tqdm import tqdm

    from agents.loading import load_policy
    from baselines import faultbench

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument(
        "--models-only", action="store_true", help="train the SB3 rows, skip the grid"
    )
    ns = parser.parse_args(argv)
    for name in tqdm(SB3_ROWS, desc="SB3 rows"):
        train_sb3_row(name, ns.out / "models")
    if ns.models_only:
        return 0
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
    (ns.out / "table-full.md").write_text(full_table(summary))
    gain = paired_rate_gain(rows)
    (ns.out / "rate-gain.md").write_text(gain)
    for scenario in grid.scenarios:
        stem = Path(scenario).stem
        plot_cases(summary, ns.out / f"cases-{stem}.png", scenario)
        faultbench.plot_resilience(rows, ns.out / f"resilience-{stem}.png", scenario)
    print(text)
    print(gain)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
