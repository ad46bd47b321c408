"""What training and imitation share: the env a policy learns in, and its DNN-preserving start."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from swarm_cover_env.results import write_atomic  # one atomic writer (fsync'd), re-exported

__all__ = [
    "DAGGER_SEED_BASE",
    "RunArgs",
    "build_env_config",
    "check_args_file",
    "check_fault_mix",
    "check_teacher",
    "dnn_preserving_start",
    "fault_case",
    "model_env_overrides",
    "write_atomic",
]


# DAgger's formations: round k, episode e of a run with seed s flies 5000 + 1_000_003·s + k·E + e
# (MAPPO's and SB3's trainers alike), clear of every evaluation seed the project publishes.
DAGGER_SEED_BASE = 5_000


def check_teacher(name: str) -> None:
    """Refuse a teacher that is not a scripted policy of the harness.

    Raises
    ------
    ValueError
        If ``name`` is not in :data:`baselines.policies.POLICIES` (the known names are listed).
    """
    from baselines.policies import POLICIES

    if name not in POLICIES:
        raise ValueError(f"teacher must be one of {sorted(POLICIES)}, got {name!r}")


def check_fault_mix(mix: tuple[str, ...] | list[str]) -> None:
    """Refuse a fault mix entry that is neither ``"none"`` nor a fault spec.

    Raises
    ------
    TypeError
        If an entry is not a string (its index named).
    ValueError
        If an entry is not a fault spec (its index and the cause named).
    """
    from swarm_cover_env.core.faults import parse_fault_spec

    for k, case in enumerate(mix):
        if not isinstance(case, str):
            raise TypeError(f"fault_mix[{k}] must be a string, got {type(case).__name__}")
        if case != "none":
            try:
                parse_fault_spec(case)
            except ValueError as exc:
                raise ValueError(f"fault_mix[{k}]: {exc}") from exc


def fault_case(mix: tuple[str, ...] | list[str], index: int) -> list[str] | None:
    """The faults of swarm or episode ``index`` under a cycled mix: ``[]`` for ``"none"``.

    None for an empty mix (keep the env's configured faults).
    """
    if not mix:
        return None
    case = mix[index % len(mix)]
    return [] if case == "none" else [case]


def build_env_config(scenario: str, action_mode: str, env: dict[str, Any]) -> Any:
    """The :class:`~swarm_cover_env.config.EnvConfig` of a scenario, action mode and fields.

    ``env`` holds further EnvConfig fields as JSON data; the ``action``, ``observation`` and
    ``reward`` sub-configurations may be given as dicts of some of their fields (merged into
    the defaults).

    Raises
    ------
    TypeError, ValueError
        On an unknown or out-of-range field (named) or a bad action mode.
    """
    from swarm_cover_env.config import EnvConfig, env_config_from_dict, env_config_to_dict

    data = env_config_to_dict(EnvConfig(scenario=scenario))
    # every field, also those the saved form leaves out at their defaults (world, observer)
    known = sorted(f.name for f in dataclasses.fields(EnvConfig))
    unknown = sorted(set(env) - set(known))
    if unknown:
        raise TypeError(f"env: unknown EnvConfig field(s) {unknown}; known: {known}")
    data["action"]["mode"] = action_mode
    for key, value in env.items():
        if key in ("action", "observation", "reward") and isinstance(value, dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return env_config_from_dict(data)


def dnn_preserving_start(model: Any, log_std: float) -> None:
    """Zero the policy's action head and shrink its exploration: the mean action is 0."""
    import torch

    policy = model.policy
    with torch.no_grad():
        if hasattr(policy, "action_net"):  # PPO / A2C
            policy.action_net.weight.zero_()
            policy.action_net.bias.zero_()
            policy.log_std.fill_(log_std)
        else:  # SAC: state-dependent σ
            actor = policy.actor
            actor.mu.weight.zero_()
            actor.mu.bias.zero_()
            actor.log_std.weight.zero_()
            actor.log_std.bias.fill_(log_std)


def adam(params: Any, lr: float) -> Any:
    """``torch.optim.Adam`` over ``params``, the fused CPU kernel where torch has it (>= 2.4).

    The fused step does the same arithmetic in one pass over each parameter instead of about
    ten small operations: a DAgger step of 256 samples, bound by per-operation overhead, takes
    about 20 % less time. Its rounding differs (≈1e-7), so a run is repeatable on one torch
    build, not across the two kernels.
    """
    import torch

    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # torch < 2.4 fuses on GPUs only
        return torch.optim.Adam(params, lr=lr)


def check_args_file(args: Any, run_dir: Path, resumable: tuple[str, ...]) -> None:
    """Write ``args.json`` (a dataclass's fields) on a fresh run; on resume, refuse changes.

    Parameters
    ----------
    args
        The run's argument dataclass (it has a ``resume`` field).
    run_dir
        The run directory.
    resumable
        Fields that may differ between a run and its resumption (e.g. the total budget).

    Raises
    ------
    ValueError
        On resume, naming the first field whose value differs from the saved one.
    """
    path = run_dir / "args.json"
    current = asdict(args)
    if not args.resume or not path.exists():
        write_atomic(path, json.dumps(current, indent=2))
        return
    saved = json.loads(path.read_text())
    changed = [
        name
        for name in current
        if name not in resumable
        and json.dumps(saved.get(name))
        != json.dumps(list(current[name]) if isinstance(current[name], tuple) else current[name])
    ]
    if changed:
        name = changed[0]
        raise ValueError(
            f"resume: {name} was {saved.get(name)!r} in {path}, now {current[name]!r}; "
            "resume with the first run's arguments (only "
            f"{', '.join(r for r in resumable if r != 'resume')} may change)"
        )


class RunArgs:
    """What the argument dataclasses of the training scripts share (a mixin).

    A subclass has the fields ``scenario``, ``action_mode``, ``env``, ``out`` and ``seed``,
    and names its method (``"ppo"``, ``"mappo"``, ...) in the property ``method``.
    """

    scenario: str
    action_mode: str
    env: dict[str, Any]
    out: str
    seed: int

    @property
    def method(self) -> str:  # pragma: no cover - every subclass overrides it
        """The method's name in the run directory."""
        raise NotImplementedError

    def env_config(self) -> Any:
        """The :class:`~swarm_cover_env.config.EnvConfig` of training (and of evaluation).

        Raises
        ------
        TypeError, ValueError
            On an unknown or out-of-range field of ``env`` or a bad ``action_mode``.

        A ``coverage_credit`` field of the subclass is the reward's weight; ``env``'s reward may
        repeat it, not contradict it (ValueError).
        """
        env = dict(self.env)
        credit = getattr(self, "coverage_credit", None)
        if credit is not None:
            reward = dict(env.get("reward", {}))
            if reward.get("coverage_credit", credit) != credit:
                raise ValueError(
                    f"coverage_credit is {credit:g} but env's reward sets "
                    f"{reward['coverage_credit']!r}: give it once (--coverage-credit)"
                )
            env["reward"] = {**reward, "coverage_credit": credit}
        return build_env_config(self.scenario, self.action_mode, env)

    @property
    def run_dir(self) -> Path:
        """``out/{scenario}__{method}__s{seed}``; a scenario file is named by its stem."""
        stem = Path(self.scenario).stem if self.scenario.endswith(".toml") else self.scenario
        return Path(self.out) / f"{stem}__{self.method}__s{self.seed}"


# EnvConfig fields that belong to the evaluation, not to the model: where, what, which faults
# and in which world (wind, sensing, broadcasts: a model trained in one is evaluated in others).
_EVALUATION_FIELDS = ("scenario", "scenario_overrides", "randomize_formation", "faults", "world")


def model_env_overrides(config: Any | None) -> dict[str, Any]:
    """EnvConfig fields a model must be evaluated with (all but scenario, faults and world)."""
    if config is None:
        return {}
    return {
        f.name: getattr(config, f.name)
        for f in dataclasses.fields(config)
        if f.name not in _EVALUATION_FIELDS
    }
