"""Train a shared decentralized policy with stable-baselines3 on the swarm VecEnv.

Readable top to bottom (CleanRL style): arguments in a dataclass, one run directory per
``{scenario}__{algo}__s{seed}``, checkpoints every ``checkpoint_every`` steps, SB3's CSV log
written as training goes (episode return, length, convergence rate and coverage per rollout),
a progress bar, a learning-curve plot, and ``resume=True`` to continue from the newest
checkpoint after an interruption. At the end the policy is evaluated against the DNN transport
on the same seeds, in the same world.

Everything the environment is built with (its :class:`~swarm_cover_env.config.EnvConfig`: the
action mode, rewards, observation settings, DNN options) is an argument, written into every
saved model archive (``swarm_cover_env_config.json`` inside the zip) and used again when the
model is evaluated (:class:`SB3Policy`) or resumed. The default action mode is ``residual``
with a DNN-preserving start: the policy's mean action is zero and its exploration small
(log σ = −2), so the untrained policy *is* the DNN transport and learning starts from it.

Usage: ``swarm-cover train small --algo ppo --timesteps 50000`` (see
:func:`swarm_cover_env.cli.main`; without ``--algo ppo|sac`` it trains MAPPO).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.common import (
    DAGGER_SEED_BASE,
    RunArgs,
    check_args_file,
    check_fault_mix,
    check_teacher,
    dnn_preserving_start,
    fault_case,
    model_env_overrides,
    write_atomic,
)
from agents.loading import CONFIG_MEMBER, SB3Policy, load_policy, saved_env_config
from agents.model_pickles import sb3_custom_objects
from agents.tblog import TensorBoardLog, check_logger

__all__ = [
    "SB3Policy",
    "TrainArgs",
    "embed_env_config",
    "evaluate_model",
    "load_policy",
    "model_env_overrides",
    "plot_learning_curve",
    "saved_env_config",
    "train",
]


@dataclass(frozen=True)
class TrainArgs(RunArgs):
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
    action_mode
        The env's action mode (``"residual"``, ``"offset"`` or ``"absolute"``); residual
        starts from the DNN (see the module docstring).
    env
        Further :class:`~swarm_cover_env.config.EnvConfig` fields (JSON data; the ``action``,
        ``observation`` and ``reward`` sub-configurations as dicts of their fields), e.g.
        ``{"reward": {"coverage": 5.0}, "leaders": "zone"}``.
    log_std_init
        Initial log σ of the policy in residual mode (DNN-preserving start).
    teacher
        When set (a scripted policy's name, e.g. ``"dnn-lloyd"``), a fresh run first distils
        it by DAgger (:mod:`agents.dagger`) and PPO then fine-tunes for ``timesteps``.
    dagger_rounds
        DAgger rounds (round 0 flies the teacher, later ones the model).
    dagger_episodes
        DAgger episodes per round.
    init_from
        A model ``.zip`` of this trainer (read through the allow-list, like ``sb3:``) whose
        policy starts a fresh run: weights, σ, observation statistics and value function,
        e.g. to fine-tune a shipped model in another world. The sizes of its observations,
        actions and layers must be this run's; no DAgger, DNN-preserving start or refit.
    coverage_credit
        Weight of the per-agent coverage credit in the reward (``env``'s reward may repeat it,
        not contradict it).
    observation_norm
        Normalize observations inside the policy (:class:`agents.sb3_features.NormalizedFeatures`)
        with statistics fitted once and frozen, as MAPPO does: on the teacher's first DAgger
        round, else on the DNN's episodes (what the DNN-preserving start flies); saved with
        the weights, so ``sb3:`` loading restores them.
    fault_mix
        Fault cases cycled over the training swarms, as in MAPPO: swarm b of the VecEnv flies
        ``fault_mix[b % len(fault_mix)]`` in every episode (a fault spec such as
        ``"static:0.1:unknown"``, or ``"none"``), and DAgger episode e flies case
        ``e % len(fault_mix)``. Empty: the env's configured faults.
    hidden
        Hidden layer widths of the policy and of the value function (SB3's ``net_arch``).
    learning_rate
        Adam's step for PPO or SAC.
    n_steps
        PPO: steps per slot in a rollout; 0 gives about 2048 transitions per rollout (the
        earlier default).
    n_epochs
        PPO passes over each rollout.
    batch_size
        PPO's minibatch; 0 gives eight minibatches per rollout.
    logger
        ``"csv"`` (``progress.csv`` only) or ``"tensorboard"`` (also TensorBoard scalars in
        ``RUN_DIR/tensorboard``; needs the tensorboard package).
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
    action_mode: str = "residual"
    env: dict[str, Any] = field(default_factory=dict)
    log_std_init: float = -2.0
    teacher: str | None = None
    dagger_rounds: int = 3
    dagger_episodes: int = 4
    init_from: str | None = None
    coverage_credit: float = 0.0
    observation_norm: bool = True
    fault_mix: tuple[str, ...] = ()
    hidden: tuple[int, ...] = (64, 64)
    learning_rate: float = 3e-4
    n_steps: int = 0
    n_epochs: int = 10
    batch_size: int = 0
    logger: str = "csv"

    def __post_init__(self) -> None:
        check_logger(self.logger)
        if self.teacher is not None:
            check_teacher(self.teacher)
            if self.init_from is not None:
                raise ValueError("give teacher or init_from, not both: each sets the start")
        if self.algo not in ("ppo", "sac"):
            raise ValueError(f"algo must be 'ppo' or 'sac', got {self.algo!r}")
        for name in ("timesteps", "n_envs", "checkpoint_every", "n_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("n_steps", "batch_size"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 (0: automatic), got {getattr(self, name)}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be positive layer widths, got {self.hidden}")
        if not self.learning_rate > 0:  # "not >" also refuses NaN
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        check_fault_mix(self.fault_mix)
        self.env_config()  # bad env settings fail here, naming the field

    def formation_seed(self) -> int:
        """The VecEnv's base seed: swarm b's first episode flies formation ``base + b``."""
        return VECENV_SEED_BASE + 1_000_003 * self.seed

    def swarm_options(self) -> list[dict[str, Any]] | None:
        """Per-swarm reset options of the VecEnv: ``fault_mix`` cycled; None without a mix."""
        if not self.fault_mix:
            return None
        return [{"faults": fault_case(self.fault_mix, b)} for b in range(self.n_envs)]

    @property
    def method(self) -> str:
        """The run directory's method part: ``algo``."""
        return self.algo


def embed_env_config(path: str | Path, config: Any) -> None:
    """Write ``config`` (an EnvConfig) into the model archive at ``path``.

    SB3 reads only its own members of the zip, so the model stays loadable anywhere.
    """
    import zipfile

    from swarm_cover_env.config import env_config_to_dict

    text = json.dumps(env_config_to_dict(config), indent=2)
    with zipfile.ZipFile(path, "a") as archive:
        if CONFIG_MEMBER not in archive.namelist():
            archive.writestr(CONFIG_MEMBER, text)


def _episode_callback() -> Any:
    """Logs the mean final convergence rate and coverage of the episodes of each rollout."""
    from collections import deque

    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeStats(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rates: deque[float] = deque(maxlen=100)
            self.coverage: deque[float] = deque(maxlen=100)

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                episode = info.get("episode")
                if episode is not None:
                    self.rates.append(episode["rate"])
                    self.coverage.append(episode["coverage"])
            if self.rates:
                self.logger.record("rollout/ep_rate_mean", float(np.mean(self.rates)))
                self.logger.record("rollout/ep_coverage_mean", float(np.mean(self.coverage)))
            return True

    return EpisodeStats()


def _checkpoint_callback(save_freq: int, run_dir: Path, config: Any) -> Any:
    """SB3's checkpoints, each with the EnvConfig written into it."""
    from stable_baselines3.common.callbacks import CheckpointCallback

    class ConfiguredCheckpoint(CheckpointCallback):
        def _on_step(self) -> bool:
            keep = super()._on_step()
            if self.n_calls % self.save_freq == 0:
                embed_env_config(self._checkpoint_path(extension="zip"), config)
            return keep

    return ConfiguredCheckpoint(save_freq=save_freq, save_path=str(run_dir), name_prefix="model")


def plot_learning_curve(run_dir: Path) -> Path | None:
    """``learning_curve.png`` from ``progress.csv``: return, rate and coverage against steps."""
    import csv

    path = run_dir / "progress.csv"
    if not path.exists():
        return None
    rows = list(csv.DictReader(path.read_text().splitlines()))
    series = {
        "rollout/ep_rew_mean": "episode return",
        "rollout/ep_rate_mean": "convergence rate",
        "rollout/ep_coverage_mean": "coverage H_T/H_0",
    }
    present = {k: v for k, v in series.items() if any(r.get(k) for r in rows)}
    if not present:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(present), figsize=(4.5 * len(present), 3.4), squeeze=False)
    for ax, (key, label) in zip(axes[0], present.items(), strict=True):
        points = [
            (float(r["time/total_timesteps"]), float(r[key]))
            for r in rows
            if r.get(key) and r.get("time/total_timesteps")
        ]
        ax.plot(*zip(*points, strict=True), marker=".")
        ax.set_xlabel("agent transitions")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = run_dir / "learning_curve.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _latest_checkpoint(run_dir: Path) -> Path | None:
    """The newest checkpoint archive that is whole; damaged newer ones are skipped, and said."""
    import sys
    import zipfile

    found = []
    for path in run_dir.glob("model_*_steps.zip"):
        match = re.search(r"model_(\d+)_steps", path.name)
        if match:
            found.append((int(match.group(1)), path))
    for _, path in sorted(found, reverse=True):
        try:
            with zipfile.ZipFile(path) as archive:
                whole = archive.testzip() is None and "data" in archive.namelist()
        except (OSError, zipfile.BadZipFile, ValueError):
            whole = False
        if whole:
            return path
        print(f"resume: skipped the damaged checkpoint {path.name}", file=sys.stderr)
    return None


# May change between a run and its resumption: the budget, and where the run directory lives.
_RESUMABLE_FIELDS = ("timesteps", "resume", "out", "logger")


def _csv_logger(run_dir: Path, resume_at: int | None, tensorboard: bool = False) -> Any:
    """SB3's CSV logger on ``progress.csv``, continuing the file when resuming.

    SB3 opens the file in write mode; on resume this keeps the rows logged up to the
    checkpoint being resumed (``time/total_timesteps <= resume_at``), drops later ones (they
    will be logged again) and any partial last line, and appends from there. With
    ``tensorboard`` the same rows also go to ``run_dir/tensorboard`` (:mod:`agents.tblog`,
    replayed from the kept rows on resume).
    """
    from stable_baselines3.common.logger import CSVOutputFormat, Logger

    path = run_dir / "progress.csv"

    class AppendingCSV(CSVOutputFormat):
        def __init__(self, filename: str, keep_until: int | None) -> None:
            import csv

            self.separator, self.quotechar = ",", '"'
            self.keys = []
            rows: list[list[str]] = []
            if keep_until is not None and Path(filename).exists():
                text = Path(filename).read_text()
                text = text[: text.rfind("\n") + 1]  # a partial last line is not a row
                table = list(csv.reader(text.splitlines()))
                if table:
                    self.keys = table[0]
                    col = (
                        self.keys.index("time/total_timesteps")
                        if ("time/total_timesteps" in self.keys)
                        else None
                    )
                    for row in table[1:]:
                        if len(row) != len(self.keys):
                            continue
                        if col is None or (row[col] and float(row[col]) <= keep_until):
                            rows.append(row)
            self.file = open(filename, "w+")  # noqa: SIM115 - SB3 keeps it open until close()
            self.kept = [dict(zip(self.keys, row, strict=True)) for row in rows]
            if self.keys:
                writer = csv.writer(self.file, lineterminator="\n")
                writer.writerow(self.keys)
                writer.writerows(rows)
                self.file.flush()

    csv_format = AppendingCSV(str(path), resume_at)
    formats: list[Any] = [csv_format]
    if tensorboard:
        from stable_baselines3.common.logger import KVWriter

        class Board(KVWriter):
            """The CSV's rows as TensorBoard scalars at ``time/total_timesteps``."""

            def __init__(self) -> None:
                kept = [r for r in csv_format.kept if r.get(STEP_KEY)]
                self.log = TensorBoardLog(run_dir, kept, step_key=STEP_KEY)

            def write(self, key_values: dict[str, Any], *_: Any, **__: Any) -> None:
                if STEP_KEY in key_values:
                    self.log.add(key_values)

            def close(self) -> None:
                self.log.close()

        formats.append(Board())
    return Logger(str(run_dir), formats)


STEP_KEY = "time/total_timesteps"


# Training formations, clear of every evaluation seed the project publishes (all below 10^4):
# DAgger's round k, episode e flies 5000 + 1_000_003·seed + k·E + e (MAPPO's DAgger formations);
# the VecEnv's swarm b starts on 10000 + 1_000_003·seed + b (MAPPO's first iteration), later
# episodes draw seeds from [MIN_TRAINING_SEED, 2^31); without a teacher the observation
# statistics are fitted on DNN episodes 20000 + 1_000_003·seed + e.
VECENV_SEED_BASE = 10_000
FIT_SEED_BASE = 20_000
MIN_TRAINING_SEED = 1_000_000


def _algo_kwargs(args: TrainArgs, n_slots: int) -> dict[str, Any]:
    """SB3's constructor arguments for ``args`` on a VecEnv of ``n_slots`` slots."""
    kwargs: dict[str, Any] = {"seed": args.seed, "verbose": 0, "learning_rate": args.learning_rate}
    widths = [int(h) for h in args.hidden]
    # PPO's net_arch names the policy and value networks; SAC's the actor and the critics
    net_arch = {"pi": widths, "vf": widths} if args.algo == "ppo" else {"pi": widths, "qf": widths}
    policy_kwargs: dict[str, Any] = {"net_arch": net_arch}
    if args.observation_norm:
        from agents.sb3_features import NormalizedFeatures

        policy_kwargs["features_extractor_class"] = NormalizedFeatures
    kwargs["policy_kwargs"] = policy_kwargs
    if args.algo == "ppo":
        n_steps = args.n_steps or max(8, (2048 // n_slots) // 8 * 8)
        # eight whole minibatches per rollout (SB3 warns about a truncated last one)
        batch = args.batch_size or n_steps * n_slots // 8
        kwargs.update(n_steps=n_steps, batch_size=batch, n_epochs=args.n_epochs)
    return kwargs


def _fit_on_dnn_episodes(model: Any, args: TrainArgs) -> None:
    """Fit the policy's observation statistics on ``n_envs`` DNN episodes, one batch.

    The untrained residual policy flies the DNN, so these are the states of its first
    rollout, as MAPPO fits on its first rollout.
    """
    from agents.dagger import teacher_batch
    from agents.sb3_features import fit_observation_statistics
    from baselines.policies import make_policy

    first = FIT_SEED_BASE + 1_000_003 * args.seed
    seeds = [first + e for e in range(args.n_envs)]
    faults = [fault_case(args.fault_mix, e) for e in range(args.n_envs)]  # None: no mix
    obs, _ = teacher_batch(args.env_config(), make_policy("dnn"), None, seeds, faults)
    fit_observation_statistics(model, obs)


def _start_from(model: Any, path: str) -> None:
    """Copy the policy of the SB3 model at ``path`` into ``model`` (``TrainArgs.init_from``).

    Raises
    ------
    ValueError
        If the file is not an SB3 model of the same algorithm, or its observation or action
        space or its layers differ from ``model``'s (named).
    """
    from agents.model_pickles import load_sb3_model

    source = load_sb3_model(path)
    if type(source) is not type(model):
        raise ValueError(
            f"init_from: {path!r} is a {type(source).__name__} model, this run trains "
            f"{type(model).__name__}"
        )
    for space in ("observation_space", "action_space"):
        got, want = getattr(source, space).shape, getattr(model, space).shape
        if got != want:
            raise ValueError(f"init_from: {path!r} has {space} {got}, this run has {want}")
    ours, theirs = model.policy.state_dict(), source.policy.state_dict()
    if set(ours) != set(theirs) or any(ours[k].shape != theirs[k].shape for k in ours):
        shapes = {k: tuple(v.shape) for k, v in theirs.items() if k.endswith("weight")}
        raise ValueError(
            f"init_from: {path!r} has other layers than this run's --hidden ({shapes}); "
            "give the hidden widths it was trained with"
        )
    model.policy.load_state_dict(theirs)


def train(args: TrainArgs) -> dict[str, Any]:
    """Train (or resume) and evaluate; returns the summary also written to ``summary.json``.

    Raises
    ------
    ValueError
        If ``resume`` is set and no checkpoint exists, or the arguments differ from the
        first run's (other than ``timesteps``).
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList

    from swarm_cover_env.vector import SwarmCoverVecEnv

    run_dir = args.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoint = _latest_checkpoint(run_dir) if args.resume else None
    if args.resume and checkpoint is None:
        raise ValueError(f"resume: no checkpoint in {run_dir}")
    check_args_file(args, run_dir, _RESUMABLE_FIELDS)
    config = args.env_config()
    vec = SwarmCoverVecEnv(
        n_envs=args.n_envs,
        seed=args.formation_seed(),
        swarm_options=args.swarm_options(),
        min_seed=MIN_TRAINING_SEED,
        config=config,
    )
    algo = {"ppo": PPO, "sac": SAC}[args.algo]
    logger = None
    try:
        if checkpoint is not None:
            # Own checkpoints, still read through the allow-list: nothing in them is run.
            model = algo.load(checkpoint, env=vec, custom_objects=sb3_custom_objects(checkpoint))
        else:
            model = algo("MlpPolicy", vec, **_algo_kwargs(args, vec.num_envs))
            vec.drop_pending_seeds()  # the first episodes fly formation_seed() + b, not SB3's
            if args.init_from is not None:
                _start_from(model, args.init_from)
            elif config.action.mode == "residual":
                dnn_preserving_start(model, args.log_std_init)
            if args.teacher is not None:
                from agents.dagger import DaggerArgs, dagger

                model, history = dagger(
                    DaggerArgs(
                        scenario=args.scenario,
                        teacher=args.teacher,
                        rounds=args.dagger_rounds,
                        episodes_per_round=args.dagger_episodes,
                        seed=args.seed,
                        # DaggerArgs adds the seed once: 5000 + 1_000_003·seed, as in MAPPO
                        seed_base=DAGGER_SEED_BASE + 1_000_002 * args.seed,
                        action_mode=args.action_mode,
                        env=args.env,
                        fault_mix=args.fault_mix,
                    ),
                    model=model,
                )
                write_atomic(run_dir / "dagger.json", json.dumps(history, indent=2))
            elif args.observation_norm and args.init_from is None:
                _fit_on_dnn_episodes(model, args)
        logger = _csv_logger(
            run_dir,
            model.num_timesteps if checkpoint is not None else None,
            tensorboard=args.logger == "tensorboard",
        )
        model.set_logger(logger)
        remaining = max(0, args.timesteps - model.num_timesteps)
        saver = _checkpoint_callback(max(1, args.checkpoint_every // vec.num_envs), run_dir, config)
        if remaining:
            model.learn(
                remaining,
                callback=CallbackList([saver, _episode_callback()]),
                progress_bar=True,
                reset_num_timesteps=checkpoint is None,
            )
        final = run_dir / f"model_{model.num_timesteps}_steps.zip"
        model.save(final)
        embed_env_config(final, config)
    finally:
        if logger is not None:
            logger.close()
        vec.close()
    curve = plot_learning_curve(run_dir)
    learned = evaluate_model(final, args.scenario, args.eval_seeds)
    from baselines.harness import evaluate

    world = model_env_overrides(config)
    dnn = [
        r["rate"] for r in evaluate(args.scenario, ["dnn"], list(args.eval_seeds), env_kwargs=world)
    ]
    summary = {
        "learning_curve": None if curve is None else str(curve),
        "action_mode": config.action.mode,
        "run_dir": str(run_dir),
        "timesteps": model.num_timesteps,
        "model": str(final),
        "eval_seeds": list(args.eval_seeds),
        "learned_rate": learned,
        "dnn_rate": float(np.mean(dnn)),
    }
    write_atomic(run_dir / "summary.json", json.dumps(summary, indent=2))
    return summary


def evaluate_model(path: str | Path, scenario: str, seeds: tuple[int, ...] | list[int]) -> float:
    """Mean final convergence rate of a saved model over ``seeds`` (the harness's episodes)."""
    from baselines.harness import run_episode
    from swarm_cover_env.env import SwarmCoverEnv

    policy = SB3Policy(path)
    env = SwarmCoverEnv(scenario=scenario, **policy.env_overrides)
    return float(np.mean([run_episode(env, policy, int(s))["rate"] for s in seeds]))
