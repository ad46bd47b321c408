"""DAgger: distil a teacher policy into SB3's shared per-agent policy (Ross et al., 2011).

Readable top to bottom. Round 0 flies the teacher; every later round flies the learner and
asks the teacher what it would have done in the states the *learner* visits, so the dataset
covers the learner's own mistakes (plain behaviour cloning of the DNN in offset mode learns
"keep doing what you do" and never starts agents at rest: this fixes it). After each round the
policy's mean action is fitted to the aggregated teacher actions (mean squared error, Adam,
mini-batches). Any harness :class:`~baselines.policies.Policy` can teach (``dnn``,
``dnn-lloyd``, ``assignment``, ...); the result is an ordinary SB3 PPO model, so PPO can
fine-tune it (``agents.train``) and ``swarm-cover eval`` can score it.

The `imitation` package would do this too but pins gymnasium 0.29 and SB3 2.2; this module is
the few lines it needs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from agents.common import (
    build_env_config,
    check_fault_mix,
    check_teacher,
    dnn_preserving_start,
    fault_case,
)

__all__ = ["DaggerArgs", "dagger", "fit_mean", "sb3_learner", "teacher_batch"]


@dataclass(frozen=True)
class DaggerArgs:
    """DAgger settings.

    Attributes
    ----------
    scenario
        Scenario name or ``.toml`` path.
    teacher
        Name of a scripted policy of :data:`baselines.policies.POLICIES`.
    rounds
        DAgger rounds (round 0 flies the teacher), >= 1.
    episodes_per_round
        Episodes (formations) per round, >= 1; round k flies seeds
        ``seed_base + seed + k * episodes_per_round + e``.
    epochs
        Passes over the aggregated dataset after each round, >= 1.
    batch_size, learning_rate
        Mini-batch size and Adam step.
    seed
        Seed of the formations, the model and the mini-batch order.
    seed_base
        Offset of the formation seeds: round k flies ``seed_base + seed + k *
        episodes_per_round + e`` (the trainer uses 5000 + 1_000_003·seed, MAPPO's DAgger
        formations, clear of every evaluation seed).
    action_mode, env
        The env the policy acts in, as in :class:`agents.train.TrainArgs`.
    fault_mix
        Fault cases cycled over each round's episodes: episode e flies
        ``fault_mix[e % len(fault_mix)]`` (a fault spec or ``"none"``), so the teacher shows
        what to do under the faults training will meet. Empty: the env's configured faults.
    """

    scenario: str = "small"
    teacher: str = "dnn-lloyd"
    rounds: int = 3
    episodes_per_round: int = 4
    epochs: int = 20
    batch_size: int = 256
    learning_rate: float = 1e-3
    seed: int = 0
    seed_base: int = 0
    action_mode: str = "residual"
    env: dict[str, Any] = field(default_factory=dict)
    fault_mix: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_teacher(self.teacher)
        check_fault_mix(self.fault_mix)
        for name in ("rounds", "episodes_per_round", "epochs", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")

    def env_config(self) -> Any:
        """The EnvConfig the policy is trained in (see :func:`agents.common.build_env_config`)."""
        return build_env_config(self.scenario, self.action_mode, self.env)


def teacher_batch(
    config: Any,
    teacher: Any,
    learner: Callable[[np.ndarray], np.ndarray] | None,
    seeds: Sequence[int],
    faults: Sequence[Sequence[Any] | None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fly one episode per seed as one batch; label every controlled agent with the teacher.

    Parameters
    ----------
    config
        The :class:`~swarm_cover_env.config.EnvConfig` of the episodes.
    teacher
        The labelling policy, an :class:`~baselines.policies.ArrayPolicy`.
    learner
        Maps one swarm's ``(N, D)`` float32 observations to ``(N, n)`` mean actions: the
        controlled agents fly those (DAgger's later rounds). None flies the teacher.
    seeds
        One reset and formation seed per episode.
    faults
        Per episode, its fault specs (reset option ``faults``), or None for the configured
        ones; None for all: the configured ones everywhere.

    Returns
    -------
    observations, actions
        ``(K, D)`` float32 and ``(K, n)`` float32 labels in [-1, 1], one row per controlled
        agent per step, episode after episode (as if flown one after the other).

    Raises
    ------
    ValueError
        If ``faults`` has another length than ``seeds``.
    """
    from swarm_cover_env.batch import SwarmBatch, batch_infos

    seeds = [int(s) for s in seeds]
    cases = [None] * len(seeds) if faults is None else list(faults)
    if len(cases) != len(seeds):
        raise ValueError(f"faults has {len(cases)} entries for {len(seeds)} seeds")
    options = [
        {"formation_seed": s, **({} if f is None else {"faults": list(f)})}
        for s, f in zip(seeds, cases, strict=True)
    ]
    batch = SwarmBatch(config, len(seeds))
    obs = batch.reset(seeds, options)
    teacher.reset_batch(batch, seeds)
    xs: list[list[np.ndarray]] = [[] for _ in seeds]
    ys: list[list[np.ndarray]] = [[] for _ in seeds]
    running = batch.alive.any(axis=1)
    while running.any():
        infos = batch_infos(batch)
        labels = np.asarray(teacher.act_batch(obs, infos))
        controlled = infos["controlled"] & running[:, None]
        actions = labels.astype(np.float64)
        for b in np.flatnonzero(controlled.any(axis=1)):  # per swarm, not per agent
            rows = controlled[b]
            xs[b].append(obs[b][rows])
            ys[b].append(np.clip(labels[b][rows], -1.0, 1.0))
            if learner is not None:
                actions[b][rows] = np.asarray(learner(obs[b]))[rows]
        actions = np.where(batch.alive[..., None], actions, 0.0)
        obs, _, _, done = batch.step(np.clip(actions, -1.0, 1.0))
        running &= batch.alive.any(axis=1) & (not done)
    x = [part for swarm in xs for part in swarm]
    y = [part for swarm in ys for part in swarm]
    if not x:
        return np.zeros((0, batch.obs_dim), np.float32), np.zeros((0, batch.dim), np.float32)
    return np.concatenate(x).astype(np.float32), np.concatenate(y).astype(np.float32)


def sb3_learner(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    """An SB3 model's deterministic action as a :func:`teacher_batch` learner."""
    return lambda obs: model.predict(obs, deterministic=True)[0]


def fit_mean(
    mean_of: Callable[[Any], Any],
    optimizer: Any,
    obs: Any,
    target: Any,
    epochs: int,
    batches: Callable[[], Iterable[Any]],
) -> float:
    """Fit a policy's mean action to the teacher's labels by mini-batch MSE (the DAgger step).

    Parameters
    ----------
    mean_of
        Maps an ``(b, D)`` observation tensor to the ``(b, n)`` mean action.
    optimizer
        A torch optimizer over the policy's parameters (kept by the caller across rounds or not).
    obs, target
        ``(S, D)`` observations and ``(S, n)`` teacher actions (tensors).
    epochs
        Passes over the data.
    batches
        Called once per epoch; yields index tensors that partition ``range(S)`` (the caller's
        seeded shuffle).

    Returns
    -------
    float
        The last epoch's mean loss (NaN when ``epochs`` is 0).
    """
    import torch

    loss_value = float("nan")
    for _ in range(epochs):
        total = 0.0
        for rows in batches():
            loss = torch.mean((mean_of(obs[rows]) - target[rows]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(rows)
        loss_value = total / len(obs)
    return loss_value


def _fit(model: Any, x: np.ndarray, y: np.ndarray, args: DaggerArgs, rng: np.random.Generator):
    """Fit the SB3 policy's mean action to ``y``; returns the last epoch's loss."""
    import torch

    policy = model.policy

    def batches() -> list[Any]:
        order = rng.permutation(len(x))
        return [
            torch.as_tensor(order[start : start + args.batch_size])
            for start in range(0, len(x), args.batch_size)
        ]

    return fit_mean(
        lambda obs: policy.get_distribution(obs).distribution.mean,
        torch.optim.Adam(policy.parameters(), lr=args.learning_rate),
        torch.as_tensor(x),
        torch.as_tensor(y),
        args.epochs,
        batches,
    )


def dagger(args: DaggerArgs, model: Any | None = None) -> tuple[Any, list[dict[str, float]]]:
    """Run DAgger; returns the PPO model and one record per round (dataset size, loss).

    ``model``: continue from this SB3 PPO model (its env must match), else a new one with the
    DNN-preserving start of ``agents.train`` (residual mode). A policy that normalizes its
    observations (:class:`agents.sb3_features.NormalizedFeatures`) has its statistics
    fitted on round 0's teacher episodes and then frozen.
    """
    import torch
    from stable_baselines3 import PPO

    from agents.sb3_features import fit_observation_statistics, uses_normalization
    from baselines.policies import make_policy
    from swarm_cover_env.vector import SwarmCoverVecEnv

    config = args.env_config()
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    if model is None:
        vec = SwarmCoverVecEnv(n_envs=1, seed=args.seed, config=config)
        model = PPO("MlpPolicy", vec, seed=args.seed, n_steps=64, batch_size=64, verbose=0)
        if config.action.mode == "residual":
            dnn_preserving_start(model, -2.0)
    teacher = make_policy(args.teacher)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    history = []
    total = args.rounds * args.episodes_per_round
    with tqdm(total=total, desc=f"DAgger({args.teacher})", leave=False) as bar:
        for round_index in range(args.rounds):
            learner = None if round_index == 0 else sb3_learner(model)
            first = args.seed_base + args.seed + round_index * args.episodes_per_round
            seeds = range(first, first + args.episodes_per_round)
            # None per episode without a mix: the env's configured faults
            faults = [fault_case(args.fault_mix, e) for e in range(args.episodes_per_round)]
            x, y = teacher_batch(config, teacher, learner, seeds, faults)  # one batch
            xs.append(x)
            ys.append(y)
            bar.update(args.episodes_per_round)
            x_all, y_all = np.concatenate(xs), np.concatenate(ys)
            if round_index == 0 and uses_normalization(model):
                # the statistics of the teacher's own episodes, then frozen (as in MAPPO)
                fit_observation_statistics(model, x_all)
            loss = _fit(model, x_all, y_all, args, rng)
            history.append({"round": round_index, "samples": len(x_all), "loss": loss})
    return model, history
