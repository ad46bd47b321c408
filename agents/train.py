"""Train a shared decentralized policy with stable-baselines3 on the swarm VecEnv.

Readable top to bottom (CleanRL style): arguments in a dataclass, one run directory per
``{scenario}__{algo}__s{seed}``, checkpoints every ``checkpoint_every`` steps, SB3's CSV log
written as training goes, a progress bar, and ``resume=True`` to continue from the newest
checkpoint after an interruption. At the end the policy is evaluated with the env's
convergence rule against the DNN transport on the same seeds.

Usage: ``swarm-cover train small --timesteps 50000`` (see :func:`swarm_cover_env.cli.main`).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SB3Policy", "TrainArgs", "evaluate_model", "train"]


@dataclass(frozen=True)
class TrainArgs:
    """Training settings.

    Attributes
    ----------
    scenario
        Scenario name or ``.toml`` path.
    algo
        ``"ppo"`` or ``"sac"``.
    timesteps
        Total agent-transitions to train for (summed over slots).
    n_envs
        Environments in the VecEnv (each contributes one slot per controlled agent).
    seed
        Seed of the VecEnv and the algorithm.
    out
        Parent directory of the run directory.
    checkpoint_every
        Save the model every this many timesteps.
    resume
        Continue from the newest checkpoint in the run directory.
    eval_seeds
        Seeds of the final evaluation.
    """

    scenario: str = "small"
    algo: str = "ppo"
    timesteps: int = 50_000
    n_envs: int = 4
    seed: int = 0
    out: str = "runs"
    checkpoint_every: int = 10_000
    resume: bool = False
    eval_seeds: tuple[int, ...] = (100, 101, 102)

    def __post_init__(self) -> None:
        if self.algo not in ("ppo", "sac"):
            raise ValueError(f"algo must be 'ppo' or 'sac', got {self.algo!r}")
        for name in ("timesteps", "n_envs", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @property
    def run_dir(self) -> Path:
        """``out/{scenario}__{algo}__s{seed}``."""
        stem = Path(self.scenario).stem if self.scenario.endswith(".toml") else self.scenario
        return Path(self.out) / f"{stem}__{self.algo}__s{self.seed}"


def _latest_checkpoint(run_dir: Path) -> Path | None:
    found = []
    for path in run_dir.glob("model_*_steps.zip"):
        match = re.search(r"model_(\d+)_steps", path.name)
        if match:
            found.append((int(match.group(1)), path))
    return max(found)[1] if found else None


def train(args: TrainArgs) -> dict[str, Any]:
    """Train (or resume) and evaluate; returns the summary also written to ``summary.json``.

    Raises
    ------
    ValueError
        If ``resume`` is set and no checkpoint exists.
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.logger import configure

    from swarm_cover_env.vector import SwarmCoverVecEnv

    run_dir = args.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "args.json").write_text(json.dumps(asdict(args), indent=2))
    vec = SwarmCoverVecEnv(n_envs=args.n_envs, seed=args.seed, scenario=args.scenario)
    algo = {"ppo": PPO, "sac": SAC}[args.algo]
    if args.resume:
        checkpoint = _latest_checkpoint(run_dir)
        if checkpoint is None:
            raise ValueError(f"resume: no checkpoint in {run_dir}")
        model = algo.load(checkpoint, env=vec)
    else:
        kwargs: dict[str, Any] = {"seed": args.seed, "verbose": 0}
        if args.algo == "ppo":
            n_steps = max(8, (2048 // vec.num_envs) // 8 * 8)
            # eight whole minibatches per rollout (SB3 warns about a truncated last one)
            kwargs.update(n_steps=n_steps, batch_size=n_steps * vec.num_envs // 8)
        model = algo("MlpPolicy", vec, **kwargs)
    model.set_logger(configure(str(run_dir), ["csv"]))
    remaining = max(0, args.timesteps - model.num_timesteps)
    saver = CheckpointCallback(
        save_freq=max(1, args.checkpoint_every // vec.num_envs),
        save_path=str(run_dir),
        name_prefix="model",
    )
    if remaining:
        model.learn(
            remaining, callback=saver, progress_bar=True, reset_num_timesteps=not args.resume
        )
    final = run_dir / f"model_{model.num_timesteps}_steps.zip"
    model.save(final)
    learned = evaluate_model(final, args.scenario, args.eval_seeds)
    from baselines.harness import evaluate

    dnn = [r["rate"] for r in evaluate(args.scenario, ["dnn"], list(args.eval_seeds))]
    summary = {
        "run_dir": str(run_dir),
        "timesteps": model.num_timesteps,
        "model": str(final),
        "eval_seeds": list(args.eval_seeds),
        "learned_rate": learned,
        "dnn_rate": float(np.mean(dnn)),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    vec.close()
    return summary


class SB3Policy:
    """A saved SB3 model as a :class:`baselines.policies.Policy` (shared per-agent policy)."""

    name = "sb3"
    description = "a stable-baselines3 policy shared by every controlled agent"

    def __init__(self, path: str | Path) -> None:
        from stable_baselines3.common.base_class import BaseAlgorithm
        from stable_baselines3.common.save_util import load_from_zip_file

        data, _, _ = load_from_zip_file(str(path))
        algo_name = str(data.get("policy_class", "")) if data else ""
        from stable_baselines3 import PPO, SAC

        loader: type[BaseAlgorithm] = SAC if "SAC" in algo_name else PPO
        self.model = loader.load(str(path), device="cpu")
        self.name = f"sb3:{Path(path).name}"

    def reset(self, env: Any, seed: int) -> None:
        """Remember the env."""
        self.env = env

    def act(
        self, observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]
    ) -> dict[str, np.ndarray]:
        """Deterministic actions of the controlled agents; others get zeros (ignored)."""
        names = list(self.env.agents)
        batch = np.stack([observations[n] for n in names])
        actions, _ = self.model.predict(batch, deterministic=True)
        return {n: np.asarray(a, dtype=np.float32) for n, a in zip(names, actions, strict=True)}


def evaluate_model(path: str | Path, scenario: str, seeds: tuple[int, ...] | list[int]) -> float:
    """Mean final convergence rate of a saved model over ``seeds`` (the harness's episodes)."""
    from baselines.harness import run_episode
    from swarm_cover_env.env import SwarmCoverEnv

    env = SwarmCoverEnv(scenario=scenario)
    policy = SB3Policy(path)
    return float(np.mean([run_episode(env, policy, int(s))["rate"] for s in seeds]))
