"""MAPPO and IPPO on TorchRL over the batched swarm env, in one file read top to bottom.

Every controlled agent acts with one shared actor, a Gaussian policy whose mean comes from an
MLP of the agent's own observation. The critic is also shared.

* ``critic="mappo"``: the critic is centralized. It reads the global state
  :meth:`SwarmBatch.state <swarm_cover_env.batch.SwarmBatch.state>` (every agent's position,
  velocity and role, plus τ and β) with the agent's own observation appended. That is MAPPO's
  agent-specific global state, and it gives one value per agent, because the rewards are per
  agent.
* ``critic="ippo"``: the critic reads only the agent's own observation.

TorchRL provides the pieces: ``MLP``, ``ProbabilisticActor`` with ``IndependentNormal``,
``ClipPPOLoss`` and the functional GAE. The env is
:class:`~swarm_cover_env.batch.SwarmCoverBatchEnv`: B swarms stepped as ``(B, N)`` arrays,
with no PettingZoo dicts.

An iteration runs one whole episode in each of the B swarms, seeded by
``(seed, iteration)``. The episode's horizon is its end: the state carries τ, so no bootstrap
is needed. Then come ``epochs`` passes of clipped PPO over the (step, swarm, agent) samples of
the agents that were controlled and alive. Because of this structure a resumed run repeats
the uninterrupted one exactly: each iteration's seeds, the torch generator and the optimizer
are all in the checkpoint.

The default action mode is ``residual``, with a DNN-preserving start: the actor's last layer
is zero and log σ = −2. The untrained policy therefore flies the paper's DNN transport
(Sec. III), and learning adds residual offsets to it.

Observations are normalized by statistics fitted once, on the first rollout. They are frozen
after that, so the policy that collected a batch is the one PPO's ratio is taken against; they
are saved with the weights. The env's velocity, acceleration and jerk features have standard
deviations of 0.03, 0.005 and 0.001, which an MLP would barely see without this step.

Outputs go to the run directory ``out/{scenario}__{critic}__s{seed}``:

* ``args.json``;
* ``progress.csv``, one row per iteration, rewritten atomically;
* ``checkpoint_{iteration}.pt``;
* ``policy.pt``, the last checkpoint's policy alone (:func:`export_policy`);
* ``learning_curve.png``;
* ``tensorboard/``, with ``logger="tensorboard"``: the same rows as TensorBoard scalars
  (``tensorboard --logdir RUN_DIR/tensorboard``);
* ``summary.json``, the learned policy against the DNN on ``eval_seeds``.

Any of the ``.pt`` files evaluates as ``swarm-cover eval SCENARIO --policies
dnn,torchrl:PATH`` (:class:`TorchRLPolicy`), in the world it was trained in.

Usage: ``python -m agents.mappo small --iterations 30`` (``--help`` lists the arguments).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import io
import itertools
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.common import (
    DAGGER_SEED_BASE,
    RunArgs,
    adam,
    check_args_file,
    check_fault_mix,
    check_teacher,
    fault_case,
    write_atomic,
)
from agents.tblog import TensorBoardLog, check_logger
from baselines.policies import PerAgentFront
from swarm_cover_env.results import file_digest

__all__ = [
    "MappoArgs",
    "TorchRLPolicy",
    "build_actor",
    "dagger_warm_start",
    "export_policy",
    "load_checkpoint",
    "main",
    "parse_scenario_entry",
    "train_mappo",
]

CHECKPOINT_FORMAT = "swarm-cover-mappo/1"
# May change between a run and its resumption: the budget, and where the run directory lives
# (a moved run resumes from its new place).
_RESUMABLE_FIELDS = ("iterations", "resume", "out", "logger")
FIT_SAMPLES = 50_000  # samples of the first rollout the critic's input statistics are fitted on
VALUE_ROWS = 65_536  # (step, swarm, agent) rows per chunk of the value pass before an update
# DAgger warm start (formations from agents.common.DAGGER_SEED_BASE); the fit follows
# agents.dagger's settings.
DAGGER_EPOCHS, DAGGER_BATCH, DAGGER_LR = 20, 256, 1e-3


@dataclass(frozen=True)
class MappoArgs(RunArgs):
    """MAPPO/IPPO settings.

    Attributes
    ----------
    scenario
        Scenario name or ``.toml`` path.
    critic
        ``"mappo"`` (centralized critic on the global state) or ``"ippo"`` (own observation).
    iterations
        Training iterations. Each one is an episode in each of the ``n_envs`` swarms, followed
        by ``epochs`` PPO passes.
    n_envs
        B, the swarms stepped together.
    epochs
        PPO passes over the samples per iteration.
    minibatch_size
        Samples per gradient step.
    lr
        Adam's learning rate.
    gamma
        The discount.
    lmbda
        GAE's λ.
    clip_epsilon
        PPO's clip of the probability ratio.
    entropy_coeff
        Weight of the entropy bonus.
    critic_coeff
        Weight of the value loss.
    max_grad_norm
        Clip of the gradient norm.
    hidden
        Hidden layer widths of the actor and of the critic.
    log_std_init
        Initial log σ of the actions (state independent, learned).
    seed
        Seed of the networks, the sampling and the training formations. Iteration k uses
        formation seeds ``10_000 + 1_000_003·seed + k·B + b``, which stay clear of the
        evaluation seeds.
    out
        Parent directory of the run directory.
    checkpoint_every
        Save a checkpoint every this many iterations (and always after the last one).
    resume
        Continue from the newest checkpoint in the run directory.
    eval_seeds
        Held-out formation seeds of the final comparison with the DNN.
    action_mode
        The env's action mode. ``"residual"`` makes the DNN-preserving start exact.
    env
        Further :class:`~swarm_cover_env.config.EnvConfig` fields as JSON data (see
        :func:`agents.common.build_env_config`), e.g. ``{"mission_time": 10.0}``.
    fault_mix
        Fault cases of the training swarms, cycled over them: swarm b of every iteration gets
        ``fault_mix[b % len(fault_mix)]``, a fault spec (``"static:0.05:unknown"``, as in
        :func:`~swarm_cover_env.core.faults.parse_fault_spec`) or ``"none"``. Empty (the
        default): every swarm has the env's configured faults. Training under unknown faults
        is how a policy learns to leave a mentor that does not fly the schedule.
    scenario_mix
        Scenarios of the training iterations, cycled: every swarm of iteration k flies
        ``scenario_mix[k % len(scenario_mix)]`` (one batch is one team size), and episode e
        of every DAgger round flies ``scenario_mix[e % len(scenario_mix)]``. Each a scenario
        name or ``.toml`` path, optionally with overrides of a named scenario's settings
        after a colon: ``"paper-s1:n_agents=120"``, ``"irregular:n_agents=40,
        n_uncooperative=2"`` (:func:`parse_scenario_entry`). The observation does not depend
        on N, so one actor learns every team; team sizes that differ need the local critic
        (``critic="ippo"``: the global state grows with N). Empty (the default): ``scenario``
        throughout. ``scenario`` stays the run's name, its saved world and the summary's
        comparison.
    world_mix
        Worlds of the training iterations, cycled: every swarm of iteration k flies
        ``world_mix[k % len(world_mix)]`` (one simulator flies a batch in one world), and
        DAgger round r flies ``world_mix[r % len(world_mix)]``; each a world text, ``"ideal"``
        or ``"wind.speed=5,wind.gust=1,sensing.position_noise=0.1"``
        (:func:`~swarm_cover_env.core.world.world_from_text`). Empty (the default): the
        env's world throughout. Domain randomization over the imperfect world.
    teacher
        A scripted policy of the harness (e.g. ``"dnn-lloyd"``) distilled into the actor by
        DAgger before the first iteration of a fresh run (:func:`dagger_warm_start`); the
        actor's observation statistics are then fitted on the teacher's own episodes.
    dagger_rounds
        DAgger rounds (round 0 flies the teacher, later ones the actor).
    dagger_episodes
        DAgger episodes per round.
    init_from
        A checkpoint or ``policy.pt`` of this script whose actor (weights, σ and observation
        statistics) starts a fresh run, e.g. a policy trained on ``small`` fine-tuned on
        ``paper-s1``. Its statistics are kept, not refitted; the critic starts fresh. (SB3:
        a model ``.zip`` of that trainer, value function included.)
    coverage_credit
        Weight of the per-agent coverage credit in the reward (``env``'s reward may repeat it,
        not contradict it). The shipped models train with 5.
    logger
        ``"csv"`` (``progress.csv`` only) or ``"tensorboard"`` (also TensorBoard scalars in
        ``RUN_DIR/tensorboard``, :mod:`agents.tblog`; needs the tensorboard package).
    threads
        Torch's intra-op threads. A fixed count, not the machine's, so that a run's numbers
        do not depend on where it runs. The networks' passes (PPO's and DAgger's), not the
        env, take most of a run; two threads cut a PPO iteration by about a quarter on two
        cores.

    Raises
    ------
    ValueError
        On a bad critic, a non-positive count or rate, or a bad env field (named).
    """

    scenario: str = "small"
    critic: str = "mappo"
    iterations: int = 30
    n_envs: int = 16
    epochs: int = 4
    minibatch_size: int = 4096
    lr: float = 3e-4
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.0
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (128, 128)
    log_std_init: float = -2.0
    seed: int = 0
    out: str = "runs"
    checkpoint_every: int = 5
    resume: bool = False
    eval_seeds: tuple[int, ...] = (100, 101, 102)
    action_mode: str = "residual"
    env: dict[str, Any] = field(default_factory=dict)
    fault_mix: tuple[str, ...] = ()
    scenario_mix: tuple[str, ...] = ()
    world_mix: tuple[str, ...] = ()
    teacher: str | None = None
    dagger_rounds: int = 3
    dagger_episodes: int = 4
    init_from: str | None = None
    coverage_credit: float = 5.0
    logger: str = "csv"
    threads: int = 2

    def __post_init__(self) -> None:
        check_logger(self.logger)
        if self.critic not in ("mappo", "ippo"):
            raise ValueError(f"critic must be 'mappo' or 'ippo', got {self.critic!r}")
        if self.teacher is not None:
            check_teacher(self.teacher)
            if self.init_from is not None:
                raise ValueError("give teacher or init_from, not both: each sets the start")
        names = ("iterations", "n_envs", "epochs", "minibatch_size", "checkpoint_every", "threads")
        for name in (*names, "dagger_rounds", "dagger_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        # Written as "not (valid)" so that NaN, which fails every comparison, is refused.
        if not (self.lr > 0 and 0 < self.gamma <= 1 and 0 <= self.lmbda <= 1):
            raise ValueError(
                f"need lr > 0, 0 < gamma <= 1, 0 <= lmbda <= 1; got lr={self.lr}, "
                f"gamma={self.gamma}, lmbda={self.lmbda}"
            )
        for name in ("clip_epsilon", "critic_coeff", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.entropy_coeff >= 0 or not np.isfinite(self.log_std_init):
            raise ValueError(
                f"need entropy_coeff >= 0 and a finite log_std_init; got "
                f"{self.entropy_coeff}, {self.log_std_init}"
            )
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be positive layer widths, got {self.hidden}")
        self.env_config()
        check_fault_mix(self.fault_mix)

        for k, text in enumerate(self.scenario_mix):
            if not isinstance(text, str):
                raise TypeError(f"scenario_mix[{k}] must be a string, got {type(text).__name__}")
            try:
                self.mix_config(k)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"scenario_mix[{k}] {text!r}: {exc}") from None

        from swarm_cover_env.core.world import world_from_text

        for k, text in enumerate(self.world_mix):
            if not isinstance(text, str):
                raise TypeError(f"world_mix[{k}] must be a string, got {type(text).__name__}")
            try:
                world_from_text(text)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"world_mix[{k}]: {exc}") from None

    def reset_options(self, iteration: int = 0) -> list[dict[str, Any]] | None:
        """Per-swarm reset options of ``iteration``: ``fault_mix`` and ``world_mix`` cycled.

        None when both mixes are empty.
        """
        if not self.fault_mix and not self.world_mix:
            return None
        world = self.world_of(iteration)
        return [
            {
                **({"faults": self.episode_faults(b)} if self.fault_mix else {}),
                **({"world": world} if world is not None else {}),
            }
            for b in range(self.n_envs)
        ]

    def mix_config(self, index: int) -> Any:
        """The EnvConfig of iteration (or DAgger episode) ``index``: ``scenario_mix`` cycled.

        Without a mix, :meth:`env_config`. Otherwise the training EnvConfig with the entry's
        scenario and overrides (:func:`parse_scenario_entry`) in place of ``scenario``.

        Raises
        ------
        ValueError
            If the entry is malformed or its scenario does not build (named).
        """
        config = self.env_config()
        if not self.scenario_mix:
            return config
        scenario, overrides = parse_scenario_entry(
            self.scenario_mix[index % len(self.scenario_mix)]
        )
        from swarm_cover_env.core.registry import make_scenario

        make_scenario(scenario, 0, **overrides)  # a bad entry fails here, not mid-training
        return dataclasses.replace(config, scenario=scenario, scenario_overrides=overrides)

    def world_of(self, index: int) -> Any:
        """The world of iteration (or DAgger round) ``index``, None without a ``world_mix``."""
        from swarm_cover_env.core.world import world_from_text

        if not self.world_mix:
            return None
        return world_from_text(self.world_mix[index % len(self.world_mix)])

    def episode_faults(self, index: int) -> list[str] | None:
        """The faults of DAgger episode ``index`` of a round, ``fault_mix`` cycled.

        Episode e flies the case of swarm e of an iteration; None (an empty mix) keeps the
        env's configured faults.
        """
        return fault_case(self.fault_mix, index)

    @property
    def method(self) -> str:
        """The run directory's method part: ``critic``."""
        return self.critic

    def formation_seeds(self, iteration: int) -> list[int]:
        """The B formation seeds of ``iteration`` (disjoint across iterations and seeds)."""
        base = 10_000 + 1_000_003 * self.seed + iteration * self.n_envs
        return [base + b for b in range(self.n_envs)]


def parse_scenario_entry(text: str) -> tuple[str, dict[str, Any]]:
    """``"paper-s1:n_agents=120,n_uncooperative=6"`` as ``("paper-s1", {"n_agents": 120, ...})``.

    A scenario name or ``.toml`` path, then optionally a colon and comma-separated
    ``setting=value`` overrides of the named scenario's settings
    (:func:`~swarm_cover_env.core.registry.make_scenario`); a value is read as JSON
    (``120``, ``15.5``, ``[8, 5]``), else kept as text.

    Raises
    ------
    ValueError
        If the name is empty or an override is not ``setting=value``.
    """
    name, _, rest = text.partition(":")
    name = name.strip()
    if not name:
        raise ValueError(f"scenario entry {text!r} has no scenario name")
    overrides: dict[str, Any] = {}
    # split on commas outside brackets, so that a list value keeps its commas
    items, depth, current = [], 0, ""
    for char in rest:
        depth += (char in "[") - (char in "]")
        if char == "," and depth == 0:
            items.append(current)
            current = ""
        else:
            current += char
    items.append(current)
    for item in (i.strip() for i in items):
        if not item:
            continue
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ValueError(f"scenario override {item!r} of {text!r} is not setting=value")
        try:
            overrides[key.strip()] = json.loads(value)
        except ValueError:
            overrides[key.strip()] = value.strip()
    return name, overrides


# --- networks -------------------------------------------------------------------------------


def _torch() -> Any:
    try:
        import torch
    except ImportError as exc:  # pragma: no cover - torch is a dependency of .[rl]
        raise ImportError("agents.mappo needs torch: pip install -e '.[rl,torchrl]'") from exc
    return torch


def _normalizer(size: int) -> Any:
    """A frozen affine normalization ``clip((x − mean) / std, ±10)`` with saved statistics."""
    torch = _torch()

    class Normalize(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("mean", torch.zeros(size))
            self.register_buffer("std", torch.ones(size))

        def fit(self, samples: Any) -> None:
            std = samples.std(dim=0)
            # A constant feature (std 0) passes through centred instead of exploding.
            self.mean.copy_(samples.mean(dim=0))
            self.std.copy_(torch.where(std > 1e-8, std, torch.ones_like(std)))

        def forward(self, x: Any) -> Any:
            return ((x - self.mean) / self.std).clamp(-10.0, 10.0)

    return Normalize()


def build_actor(
    obs_dim: int,
    act_dim: int,
    hidden: tuple[int, ...],
    log_std_init: float,
    use_torchrl: bool = True,
) -> Any:
    """The shared actor: ``obs (..., D)`` to the mean and σ of ``(..., n)`` actions.

    A ``torch.nn.Module`` with ``forward(obs) -> (loc, scale)``, a frozen input normalizer
    (``.normalize``), an MLP whose last layer starts at zero (``.body``: the mean action is 0,
    the DNN in residual mode), and a state-independent learned ``log_std``.

    ``use_torchrl=False`` builds the body from plain ``torch.nn`` layers with the same
    parameter names and the same function (Linear and Tanh, alternating), so that a trained
    policy evaluates where only torch is installed.
    """
    torch = _torch()

    def body() -> Any:
        if use_torchrl:
            from torchrl.modules import MLP

            return MLP(
                in_features=obs_dim,
                out_features=act_dim,
                num_cells=list(hidden),
                activation_class=torch.nn.Tanh,
            )
        widths = [obs_dim, *hidden]
        layers: list[Any] = []
        for a, b in itertools.pairwise(widths):
            layers += [torch.nn.Linear(a, b), torch.nn.Tanh()]
        return torch.nn.Sequential(*layers, torch.nn.Linear(widths[-1], act_dim))

    class Actor(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.normalize = _normalizer(obs_dim)
            self.body = body()
            last = self.body[-1]
            torch.nn.init.zeros_(last.weight)
            torch.nn.init.zeros_(last.bias)
            self.log_std = torch.nn.Parameter(torch.full((act_dim,), float(log_std_init)))

        def forward(self, obs: Any) -> tuple[Any, Any]:
            loc = self.body(self.normalize(obs))
            return loc, self.log_std.exp().expand_as(loc)

    return Actor()


def _build_critic(in_dim: int, hidden: tuple[int, ...]) -> Any:
    torch = _torch()
    from torchrl.modules import MLP

    return torch.nn.Sequential(
        _normalizer(in_dim),
        MLP(
            in_features=in_dim,
            out_features=1,
            num_cells=list(hidden),
            activation_class=torch.nn.Tanh,
        ),
    )


def _split_critic(critic: Any, state_dim: int) -> Any:
    """The centralized critic evaluated on (step, swarm) groups: one state, many agents.

    Its first layer on ``[s, o]`` is ``W_s s + W_o o + b``, so the state's part is computed
    once per distinct (step, swarm) of a minibatch and shared by that swarm's agents, which
    saves most of the critic's work (the state is ~15× longer than an observation on
    paper-s1). Same parameters and the same function as ``critic`` (up to rounding: the sum
    is split). ``forward(group (M,), obs (M, D))`` reads the states from :attr:`states`
    ``(U, S)``, set per minibatch; ``group`` indexes them.
    """
    torch = _torch()

    class GroupCritic(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.critic = critic
            self.states: Any = None

        def forward(self, group: Any, obs: Any) -> Any:
            return self.values(self.states, obs, group)

        def values(self, states: Any, obs: Any, group: Any) -> Any:
            """``(..., 1)`` values of ``obs (..., D)``, agent k reading ``states[group[k]]``."""
            norm, body = self.critic[0], self.critic[1]
            first = body[0]
            mean, std = norm.mean, norm.std
            own = ((states - mean[:state_dim]) / std[:state_dim]).clamp(-10.0, 10.0)
            seen = ((obs - mean[state_dim:]) / std[state_dim:]).clamp(-10.0, 10.0)
            shared = torch.nn.functional.linear(own, first.weight[:, :state_dim])
            hidden = shared[group] + torch.nn.functional.linear(
                seen, first.weight[:, state_dim:], first.bias
            )
            for layer in list(body)[1:]:
                hidden = layer(hidden)
            return hidden

    return GroupCritic()


def _critic_input(critic: str, state: Any, obs: Any) -> Any:
    """``(..., C)`` critic features: the global state with the agent's observation, or it alone."""
    torch = _torch()
    if critic == "ippo":
        return obs
    return torch.cat([state, obs], dim=-1)


def _loss_module(actor: Any, critic: Any, args: MappoArgs) -> Any:
    """TorchRL's clipped PPO loss over tensordicts of flat (step, swarm, agent) samples.

    ``critic`` is the centralized critic's :func:`_split_critic` (keys ``group`` and
    ``observation``) or the local critic (key ``critic_input``).
    """
    from tensordict.nn import TensorDictModule
    from torchrl.modules import IndependentNormal, ProbabilisticActor
    from torchrl.objectives import ClipPPOLoss

    policy = ProbabilisticActor(
        TensorDictModule(actor, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=IndependentNormal,
        return_log_prob=True,
    )
    in_keys = ["critic_input"] if args.critic == "ippo" else ["group", "observation"]
    value = TensorDictModule(critic, in_keys=in_keys, out_keys=["state_value"])
    loss = ClipPPOLoss(
        policy,
        value,
        clip_epsilon=args.clip_epsilon,
        entropy_bonus=args.entropy_coeff > 0,
        entropy_coeff=args.entropy_coeff,
        critic_coeff=args.critic_coeff,
        loss_critic_type="l2",
        normalize_advantage=True,
    )
    loss.set_keys(advantage="advantage", value_target="value_target", value="state_value")
    return loss


# --- rollouts -------------------------------------------------------------------------------


def _rollout(env: Any, actor: Any, args: MappoArgs, iteration: int) -> dict[str, Any]:
    """One episode in each swarm with actions sampled from ``actor``; ``(T, B, N, ...)`` arrays."""
    torch = _torch()
    obs, infos = env.reset(
        seed=args.formation_seeds(iteration), options=args.reset_options(iteration)
    )
    steps = env.batch.max_cycles
    rows: dict[str, list[Any]] = {k: [] for k in ("obs", "state", "act", "mask", "rew", "term")}
    episode: dict[str, Any] = {}
    for _ in range(steps):
        mask = infos["controlled"] & infos["alive"]
        obs_t = torch.as_tensor(obs)
        with torch.no_grad():
            loc, scale = actor(obs_t)
            action = loc + scale * torch.randn(loc.shape)
        rows["obs"].append(obs_t)
        rows["state"].append(torch.as_tensor(env.batch.state(), dtype=torch.float32))
        rows["act"].append(action)
        rows["mask"].append(torch.as_tensor(mask))
        # The env takes actions in [-1, 1]; the sample (not the clip) is what the loss rates.
        obs, rewards, terminated, _, infos = env.step(action.clamp(-1.0, 1.0).numpy())
        rows["rew"].append(torch.as_tensor(rewards, dtype=torch.float32))
        rows["term"].append(torch.as_tensor(terminated))
        episode = infos.get("episode", episode)
    if not episode:
        raise RuntimeError("the rollout ended before the episode's horizon")
    data = {k: torch.stack(v) for k, v in rows.items()}
    data["episode"] = episode
    return data


def _advantages(data: dict[str, Any], values: Any, args: MappoArgs) -> tuple[Any, Any]:
    """GAE over each agent's episode: ``(T, B, N)`` advantages and value targets.

    An agent's trajectory ends where it is lost (terminated) or at the horizon; in both
    cases nothing is bootstrapped after it.
    """
    torch = _torch()
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    done = data["term"].clone()
    done[-1] = True
    next_values = torch.cat([values[1:], torch.zeros_like(values[:1])])

    def to_time_last(x: Any) -> Any:  # (T, B, N) -> (B, N, T, 1), GAE's layout
        return x.permute(1, 2, 0).unsqueeze(-1)

    adv, target = generalized_advantage_estimate(
        args.gamma,
        args.lmbda,
        to_time_last(values),
        to_time_last(next_values),
        to_time_last(data["rew"]),
        to_time_last(done),
        to_time_last(done),
        time_dim=-2,
    )
    return adv.squeeze(-1).permute(2, 0, 1), target.squeeze(-1).permute(2, 0, 1)


# --- checkpoints and logs -------------------------------------------------------------------


def _checkpoint(
    args: MappoArgs, config: Any, dims: dict[str, int], nets: dict[str, Any], iteration: int
) -> dict[str, Any]:
    torch = _torch()
    from swarm_cover_env.config import env_config_to_dict

    return {
        "format": CHECKPOINT_FORMAT,
        "iteration": iteration,
        "args": json.loads(json.dumps(asdict(args))),
        "env_config": env_config_to_dict(config),
        "dims": dims,
        "actor": nets["actor"].state_dict(),
        "critic": nets["critic"].state_dict(),
        "optimizer": nets["optimizer"].state_dict(),
        "torch_rng": torch.get_rng_state(),
    }


def _save(path: Path, payload: dict[str, Any]) -> None:
    torch = _torch()
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    write_atomic(path, buffer.getvalue())


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint written by :func:`train_mappo` (tensors and plain data only).

    Raises
    ------
    ValueError
        If the file is missing, unreadable or not a checkpoint of this format.
    """
    torch = _torch()
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no checkpoint file {str(path)!r}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types on a foreign file
        raise ValueError(f"{str(path)!r} is not a readable torch checkpoint: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{str(path)!r} is not a {CHECKPOINT_FORMAT} checkpoint (got {got!r})")
    return data


def export_policy(checkpoint: str | Path, out: str | Path) -> Path:
    """Write the policy of ``checkpoint`` alone (no critic, optimizer or generator) to ``out``.

    The file stays a checkpoint of this format that :class:`TorchRLPolicy` loads (and that
    ``init_from`` accepts), about a tenth of the size: what is shipped in ``agents/models``.

    Raises
    ------
    ValueError
        As :func:`load_checkpoint`.
    """
    data = load_checkpoint(checkpoint)
    slim = {k: v for k, v in data.items() if k not in ("critic", "optimizer", "torch_rng")}
    out = Path(out)
    _save(out, slim)
    return out


def _latest_checkpoint(run_dir: Path) -> Path | None:
    found = sorted(run_dir.glob("checkpoint_*.pt"))
    return found[-1] if found else None


def newest_readable_checkpoint(run_dir: Path) -> tuple[Path, dict[str, Any], list[str]] | None:
    """The newest checkpoint of ``run_dir`` that loads, its data, and why newer ones did not.

    A kill while a checkpoint is written leaves the old file (:func:`write_atomic`), but a
    disk can still damage one: resuming then falls back to the one before, and says so.
    None if no checkpoint loads (or none exists).
    """
    skipped: list[str] = []
    for path in sorted(run_dir.glob("checkpoint_*.pt"), reverse=True):
        try:
            return path, load_checkpoint(path), skipped
        except ValueError as exc:
            skipped.append(f"{path.name} ({exc})")
    return None


LOG_FIELDS = (
    "iteration",
    "agent_transitions",
    "wall_s",
    "ep_return_mean",
    "ep_rate_mean",
    "ep_coverage_mean",
    "loss_objective",
    "loss_critic",
    "kl_approx",
    "clip_fraction",
    "log_std_mean",
)


def _read_log(path: Path, until: int) -> list[dict[str, str]]:
    """The rows of ``progress.csv`` up to iteration ``until`` (later ones are re-run)."""
    if not path.exists():
        return []
    rows = list(csv.DictReader(path.read_text().splitlines()))
    return [r for r in rows if r.get("iteration") and int(r["iteration"]) <= until]


def _write_log(path: Path, rows: list[dict[str, Any]]) -> None:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=LOG_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, out.getvalue())


def plot_curve(run_dir: Path) -> Path | None:
    """``learning_curve.png`` from ``progress.csv``: return, rate and coverage per iteration."""
    rows = _read_log(run_dir / "progress.csv", until=10**9)
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = {
        "ep_return_mean": "mean agent return",
        "ep_rate_mean": "convergence rate",
        "ep_coverage_mean": "coverage H_T/H_0",
    }
    x = [float(r["agent_transitions"]) for r in rows]
    fig, axes = plt.subplots(1, len(series), figsize=(13.5, 3.4))
    for ax, (key, label) in zip(axes, series.items(), strict=True):
        ax.plot(x, [float(r[key]) for r in rows], marker=".")
        ax.set_xlabel("agent transitions")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = run_dir / "learning_curve.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# --- DAgger warm start -----------------------------------------------------------------------


def _shuffled_batches(size: int, generator: Any) -> Any:
    """Index tensors of one seeded shuffle of ``range(size)``, DAGGER_BATCH at a time."""
    return _torch().randperm(size, generator=generator).split(DAGGER_BATCH)


def dagger_warm_start(actor: Any, args: MappoArgs) -> list[dict[str, float]]:
    """Distil ``args.teacher`` into ``actor`` by DAgger (Ross et al., 2011); one record a round.

    Round 0 flies the teacher, later rounds the actor's mean action; every visited state of a
    controlled agent is labelled with the teacher's action (:func:`agents.dagger.teacher_batch`,
    a round's episodes as one batch of swarms; episode e of a round flies
    :meth:`MappoArgs.episode_faults`, so that the teacher shows what to do under the faults
    that training will meet, and scenario ``e mod len(scenario_mix)`` of the mix, its
    episodes of one scenario as one batch; round r flies :meth:`MappoArgs.world_of`). The
    observation statistics are fitted on round 0 and then frozen, as a fresh MAPPO run fits
    them on its first rollout. After each round the actor's mean is fitted to the aggregated
    labels (mean squared error, Adam); σ is left alone.
    """
    torch = _torch()
    from agents.dagger import fit_mean, teacher_batch
    from baselines.policies import make_policy

    assert args.teacher is not None
    config = args.env_config()
    teacher = make_policy(args.teacher)

    def learner(obs: np.ndarray) -> np.ndarray:
        """The actor's mean action for one swarm's observations."""
        with torch.no_grad():
            return actor(torch.as_tensor(obs))[0].clamp(-1.0, 1.0).numpy()

    optimizer = adam(actor.parameters(), DAGGER_LR)
    generator = torch.Generator().manual_seed(args.seed)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    history = []
    groups = len(args.scenario_mix) or 1
    for round_index in range(args.dagger_rounds):
        first = DAGGER_SEED_BASE + 1_000_003 * args.seed + round_index * args.dagger_episodes
        world = args.world_of(round_index)
        # Episode e flies scenario_mix entry e mod len: a round's episodes of one entry as
        # one batch of swarms (one team size per batch).
        for group in range(min(groups, args.dagger_episodes)):
            episodes = range(group, args.dagger_episodes, groups)
            base = config if groups == 1 else args.mix_config(group)
            x, y = teacher_batch(
                base if world is None else dataclasses.replace(base, world=world),
                teacher,
                None if round_index == 0 else learner,
                [first + e for e in episodes],
                [args.episode_faults(e) for e in episodes],
            )
            xs.append(x)
            ys.append(y)
        obs, target = torch.as_tensor(np.concatenate(xs)), torch.as_tensor(np.concatenate(ys))
        if round_index == 0:
            actor.normalize.fit(obs)
        with torch.no_grad():
            # The statistics are frozen, so normalizing every sample once is the same,
            # element for element, as normalizing each minibatch again in every epoch.
            normalized = actor.normalize(obs)
        loss = fit_mean(
            actor.body,
            optimizer,
            normalized,
            target,
            DAGGER_EPOCHS,
            functools.partial(_shuffled_batches, len(obs), generator),
        )
        history.append({"round": round_index, "samples": len(obs), "loss": loss})
    return history


# --- training -------------------------------------------------------------------------------


def _training_envs(args: MappoArgs) -> list[Any]:
    """One batched env per ``scenario_mix`` entry (or the scenario's alone), sizes checked.

    Raises
    ------
    ValueError
        If the entries' observation or action sizes differ (a 2D and a 3D scenario), or their
        global states do while the critic is centralized (named).
    """
    from swarm_cover_env.batch import SwarmCoverBatchEnv

    if not args.scenario_mix:
        return [SwarmCoverBatchEnv(args.n_envs, config=args.env_config())]
    entries = args.scenario_mix
    envs, shapes = [], []
    for k in range(len(entries)):
        env = SwarmCoverBatchEnv(args.n_envs, config=args.mix_config(k))
        batch = env.batch
        batch.reset(args.formation_seeds(0))
        envs.append(env)
        shapes.append((batch.obs_dim, batch.dim, batch.state().shape[-1]))
    for k, (obs_dim, act_dim, state_dim) in enumerate(shapes):
        if (obs_dim, act_dim) != shapes[0][:2]:
            raise ValueError(
                f"scenario_mix[{k}] {entries[k]!r} has observation/action sizes "
                f"{(obs_dim, act_dim)}, scenario_mix[0] {entries[0]!r} {shapes[0][:2]}: "
                "one actor cannot fly both"
            )
        if args.critic == "mappo" and state_dim != shapes[0][2]:
            raise ValueError(
                f"scenario_mix[{k}] {entries[k]!r} has a global state of {state_dim} "
                f"features, scenario_mix[0] {entries[0]!r} {shapes[0][2]} (other team sizes): "
                "the centralized critic needs one size; use critic='ippo'"
            )
    return envs


def train_mappo(args: MappoArgs, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) MAPPO/IPPO, then compare with the DNN; returns ``summary.json``'s data.

    Raises
    ------
    ValueError
        If ``resume`` is set and no checkpoint exists, or the arguments differ from the first
        run's (other than ``iterations``).
    """
    torch = _torch()

    envs = _training_envs(args)  # a mix that cannot train fails before the run directory
    run_dir = args.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    found = newest_readable_checkpoint(run_dir) if args.resume else None
    if args.resume and found is None:
        damaged = sorted(p.name for p in run_dir.glob("checkpoint_*.pt"))
        why = f" ({len(damaged)} damaged: {', '.join(damaged)})" if damaged else ""
        raise ValueError(f"resume: no readable checkpoint in {run_dir}{why}")
    saved: dict[str, Any] | None = None
    if found is not None:
        checkpoint_path, saved, skipped = found
        if skipped:
            print(
                f"resume: skipped the damaged {'; '.join(skipped)}; resuming from "
                f"{checkpoint_path.name}",
                file=sys.stderr,
            )
        if args.iterations < int(saved["iteration"]):
            raise ValueError(
                f"resume: {run_dir} has done {saved['iteration']} iterations; iterations "
                f"{args.iterations} is fewer (give at least {saved['iteration']})"
            )
    check_args_file(args, run_dir, _RESUMABLE_FIELDS)
    torch.set_num_threads(args.threads)
    # With two intra-op threads the centralized critic's backward pass summed in a varying
    # order (its weights differed in the 8th digit after one update, and runs diverged from
    # the third iteration); torch's deterministic kernels cost nothing measurable here.
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        return _train(args, progress, envs, run_dir, saved)
    finally:
        torch.use_deterministic_algorithms(was_deterministic)


def _train(
    args: MappoArgs,
    progress: bool,
    envs: list[Any],
    run_dir: Path,
    saved: dict[str, Any] | None,
) -> dict[str, Any]:
    """:func:`train_mappo`'s body once the run directory and the resume point are settled."""
    torch = _torch()
    from tqdm.auto import tqdm

    config = args.env_config()
    env = envs[0]
    obs_dim, act_dim = env.single_observation_space.shape[0], env.single_action_space.shape[0]
    env.reset(seed=args.formation_seeds(0))
    state_dim = env.batch.state().shape[-1]
    dims = {"obs": obs_dim, "act": act_dim, "state": state_dim}
    critic_dim = obs_dim if args.critic == "ippo" else state_dim + obs_dim
    torch.manual_seed(args.seed)
    actor = build_actor(obs_dim, act_dim, args.hidden, args.log_std_init)
    critic = _build_critic(critic_dim, args.hidden)
    optimizer = adam([*actor.parameters(), *critic.parameters()], args.lr)
    nets = {"actor": actor, "critic": critic, "optimizer": optimizer}
    start = 0
    if saved is not None:
        if saved["dims"] != dims:
            raise ValueError(
                f"resume: checkpoint dims {saved['dims']} differ from the env's {dims}"
            )
        actor.load_state_dict(saved["actor"])
        critic.load_state_dict(saved["critic"])
        optimizer.load_state_dict(saved["optimizer"])
        torch.set_rng_state(saved["torch_rng"])
        start = int(saved["iteration"])
    elif args.init_from is not None:
        warm = load_checkpoint(args.init_from)
        if (warm["dims"]["obs"], warm["dims"]["act"]) != (obs_dim, act_dim):
            raise ValueError(
                f"init_from: {args.init_from!r} has observation/action sizes "
                f"{(warm['dims']['obs'], warm['dims']['act'])}, the env {(obs_dim, act_dim)}"
            )
        if tuple(warm["args"]["hidden"]) != tuple(args.hidden):
            raise ValueError(
                f"init_from: {args.init_from!r} has hidden {tuple(warm['args']['hidden'])}, "
                f"this run {tuple(args.hidden)}"
            )
        actor.load_state_dict(warm["actor"])
    elif args.teacher is not None:
        history = dagger_warm_start(actor, args)
        write_atomic(run_dir / "dagger.json", json.dumps(history, indent=2))
    value_net = critic if args.critic == "ippo" else _split_critic(critic, state_dim)
    loss_module = _loss_module(actor, value_net, args)
    log_rows = _read_log(run_dir / "progress.csv", until=start)
    board = TensorBoardLog(run_dir, log_rows) if args.logger == "tensorboard" else None
    transitions = int(log_rows[-1]["agent_transitions"]) if log_rows else 0
    bar = tqdm(
        range(start, args.iterations), initial=start, total=args.iterations, disable=not progress
    )
    for iteration in bar:
        began = time.perf_counter()
        data = _rollout(envs[iteration % len(envs)], actor, args, iteration)
        if iteration == 0:
            # Fit the normalizers on the first rollout, then freeze them (module docstring).
            chosen = data["mask"]
            if args.init_from is None and args.teacher is None:  # warm starts keep theirs
                actor.normalize.fit(data["obs"][chosen])
            t, b, i = chosen.nonzero(as_tuple=True)
            # At most FIT_SAMPLES evenly spaced samples: the statistics, not the memory of
            # every critic input of the rollout.
            pick = torch.linspace(0, len(t) - 1, min(len(t), FIT_SAMPLES)).long()
            t, b, i = t[pick], b[pick], i[pick]
            critic[0].fit(_critic_input(args.critic, data["state"][t, b], data["obs"][t, b, i]))
        stats = _update(data, actor, value_net, loss_module, optimizer, args, iteration)
        transitions += int(data["mask"].sum())
        episode = data["episode"]
        controlled = data["mask"][0]
        returns = np.asarray(episode["r"])[controlled.numpy()]
        row = {
            "iteration": iteration + 1,
            "agent_transitions": transitions,
            "wall_s": round(time.perf_counter() - began, 3),
            "ep_return_mean": float(returns.mean()),
            "ep_rate_mean": float(np.mean(episode["rate"])),
            "ep_coverage_mean": float(np.mean(episode["coverage"])),
            **stats,
            "log_std_mean": float(actor.log_std.detach().mean()),
        }
        log_rows.append(row)
        _write_log(run_dir / "progress.csv", log_rows)
        if board is not None:
            board.add(row)
        bar.set_postfix(rate=f"{row['ep_rate_mean']:.3f}", cov=f"{row['ep_coverage_mean']:.3f}")
        done = iteration + 1
        if done % args.checkpoint_every == 0 or done == args.iterations:
            _save(
                run_dir / f"checkpoint_{done:05d}.pt", _checkpoint(args, config, dims, nets, done)
            )
    bar.close()
    if board is not None:
        board.close()
    final = _latest_checkpoint(run_dir)
    assert final is not None  # the loop saves after the last iteration, or resumed at the end
    policy_path = run_dir / "policy.pt"
    export_policy(final, policy_path)
    curve = plot_curve(run_dir)
    summary = {
        "run_dir": str(run_dir),
        "policy": policy_path.name,  # relative to the run directory, which may move
        "critic": args.critic,
        "iterations": args.iterations,
        "agent_transitions": transitions,
        "learning_curve": None if curve is None else curve.name,
        **_compare_with_dnn(policy_path, args),
    }
    write_atomic(run_dir / "summary.json", json.dumps(summary, indent=2))
    return summary


def _update(
    data: dict[str, Any],
    actor: Any,
    critic: Any,
    loss_module: Any,
    optimizer: Any,
    args: MappoArgs,
    iteration: int,
) -> dict[str, float]:
    """``epochs`` passes of clipped PPO over the rollout's controlled, live samples.

    ``critic`` is the value network of ``loss_module``: the local critic, or the centralized
    one as :func:`_split_critic`.
    """
    torch = _torch()
    from tensordict import TensorDict

    obs, state = data["obs"], data["state"]
    n_steps, n_swarms, n_agents = obs.shape[:3]
    local = args.critic == "ippo"
    with torch.no_grad():
        # a few steps at a time, so that the hidden layers of every (step, swarm, agent) at
        # once (T·B·N·H floats, gigabytes for large swarms) are never held together
        span = max(1, VALUE_ROWS // (n_swarms * n_agents))
        group = torch.arange(n_swarms).reshape(n_swarms, 1).expand(-1, n_agents)
        parts = []
        for first in range(0, n_steps, span):
            last = min(first + span, n_steps)
            if local:
                parts.append(critic(obs[first:last]).squeeze(-1))
                continue
            # each (step, swarm) state once, its agents reading it
            rows = torch.arange(last - first).reshape(-1, 1, 1) * n_swarms + group
            part = critic.values(
                state[first:last].reshape(-1, state.shape[-1]), obs[first:last], rows
            )
            parts.append(part.squeeze(-1))
        values = torch.cat(parts)
        loc, scale = actor(obs)
        log_prob = torch.distributions.Normal(loc, scale).log_prob(data["act"]).sum(-1)
    advantages, targets = _advantages(data, values, args)
    t_idx, b_idx, i_idx = data["mask"].nonzero(as_tuple=True)
    n_samples = len(t_idx)
    sample_log_prob = loss_module.tensor_keys.sample_log_prob
    generator = torch.Generator().manual_seed(args.seed * 1_000_003 + iteration)
    totals = dict.fromkeys(("loss_objective", "loss_critic", "kl_approx", "clip_fraction"), 0.0)
    steps = 0
    for _ in range(args.epochs):
        order = torch.randperm(n_samples, generator=generator)
        for chunk in order.split(args.minibatch_size):
            t, b, i = t_idx[chunk], b_idx[chunk], i_idx[chunk]
            if local:
                inputs = {"critic_input": obs[t, b, i]}
            else:
                rows, group = torch.unique(t * n_swarms + b, return_inverse=True)
                critic.states = state.reshape(n_steps * n_swarms, -1)[rows]
                inputs = {"group": group}
            batch = TensorDict(
                {
                    "observation": obs[t, b, i],
                    **inputs,
                    "action": data["act"][t, b, i],
                    sample_log_prob: log_prob[t, b, i],
                    "advantage": advantages[t, b, i].unsqueeze(-1),
                    "value_target": targets[t, b, i].unsqueeze(-1),
                },
                batch_size=[len(chunk)],
            )
            out = loss_module(batch)
            loss = out["loss_objective"] + out["loss_critic"]
            if "loss_entropy" in out.keys():  # noqa: SIM118 - a TensorDict, not a dict
                loss = loss + out["loss_entropy"]
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(
                [*actor.parameters(), *critic.parameters()], args.max_grad_norm
            )
            optimizer.step()
            for key in totals:
                if key in out.keys():  # noqa: SIM118 - a TensorDict, not a dict
                    totals[key] += float(out[key].detach().mean())
            steps += 1
    return {k: v / max(steps, 1) for k, v in totals.items()}


def _compare_with_dnn(policy_path: Path, args: MappoArgs) -> dict[str, Any]:
    """The learned policy and the DNN on ``eval_seeds``, in the learned policy's world."""
    from baselines.harness import evaluate

    policy = TorchRLPolicy(policy_path)
    seeds = list(args.eval_seeds)
    learned = evaluate(args.scenario, [policy], seeds)
    dnn = evaluate(args.scenario, ["dnn"], seeds, env_kwargs=policy.env_overrides)

    def mean(rows: list[dict[str, Any]], key: str) -> float:
        return float(np.mean([r[key] for r in rows]))

    return {
        "eval_seeds": seeds,
        "learned_rate": mean(learned, "rate"),
        "learned_coverage": mean(learned, "coverage"),
        "dnn_rate": mean(dnn, "rate"),
        "dnn_coverage": mean(dnn, "coverage"),
    }


# --- the trained policy in the evaluation harness -------------------------------------------


class TorchRLPolicy(PerAgentFront):
    """A :func:`train_mappo` checkpoint as an :class:`baselines.policies.ArrayPolicy`.

    The shared actor's mean action is applied to every agent of the env (the env uses the
    controlled ones); ``env_overrides`` carries the EnvConfig the policy was trained with, so
    the harness evaluates it in that world (a residual policy is scored as residual).

    Raises
    ------
    ValueError
        If the file is not a checkpoint of this format, or, at :meth:`reset`, if the env's
        observation or action size differs from the policy's.
    """

    description = "a TorchRL MAPPO/IPPO actor shared by every controlled agent"

    def __init__(self, path: str | Path) -> None:
        from agents.common import model_env_overrides
        from swarm_cover_env.config import env_config_from_dict

        data = load_checkpoint(path)
        try:
            args = data["args"]
            self.dims = {"obs": int(data["dims"]["obs"]), "act": int(data["dims"]["act"])}
            self.actor = build_actor(
                self.dims["obs"],
                self.dims["act"],
                tuple(int(h) for h in args["hidden"]),
                float(args["log_std_init"]),
                use_torchrl=False,  # evaluation needs torch only (the README's base install)
            )
            self.actor.load_state_dict(data["actor"])
            self.env_config = env_config_from_dict(data["env_config"])
        except KeyError as exc:
            raise ValueError(f"{str(path)!r}: the checkpoint has no {exc} entry") from None
        except (TypeError, ValueError, RuntimeError, AttributeError) as exc:
            # load_state_dict raises RuntimeError on tensors of other shapes than the dims
            text = " ".join(str(exc).split())[:240] or type(exc).__name__
            raise ValueError(f"{str(path)!r}: the checkpoint is inconsistent ({text})") from None
        self.actor.eval()
        self.name = f"torchrl:{Path(path).name}"
        self.model_path = str(path)
        self.model_digest = file_digest(path)
        self.env_overrides = model_env_overrides(self.env_config)

    def reset_batch(self, batch: Any, seeds: Sequence[int]) -> None:
        """Check that the engine's observation and action sizes are the policy's."""
        got = (batch.obs_dim, batch.dim)
        if got != (self.dims["obs"], self.dims["act"]):
            raise ValueError(
                f"{self.name}: env has observation/action sizes {got}, the policy "
                f"{(self.dims['obs'], self.dims['act'])}"
            )

    def act_batch(self, observations: np.ndarray, infos: dict[str, np.ndarray]) -> np.ndarray:
        """``(B, N, n)`` mean actions, clipped to [-1, 1].

        One forward pass per swarm, so that a swarm's actions do not depend on which others
        share its batch (float32 matrix products may round differently with the row count).
        """
        torch = _torch()
        with torch.no_grad():
            blocks = [
                self.actor(torch.as_tensor(np.ascontiguousarray(block)))[0].clamp(-1.0, 1.0)
                for block in observations
            ]
        return torch.stack(blocks).numpy().astype(np.float32)


# --- command line ---------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """``python -m agents.mappo``'s parser: a flag per :class:`MappoArgs` field."""
    from agents.settings import add_options

    parser = argparse.ArgumentParser(
        prog="python -m agents.mappo", description=__doc__.split("\n")[0]
    )
    parser.add_argument("scenario", nargs="?", default=MappoArgs.scenario)
    add_options(parser, MappoArgs, skip=("scenario",))
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``python -m agents.mappo SCENARIO [options]``: train, print the summary as JSON."""
    from agents.settings import from_namespace

    parser = build_parser()
    options = vars(parser.parse_args(argv))
    progress = not options.pop("no_progress")
    try:
        args = from_namespace(MappoArgs, options)
        summary = train_mappo(args, progress=progress)
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
