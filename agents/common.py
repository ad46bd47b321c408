"""What training and imitation share: the env a policy learns in, and its DNN-preserving start."""

from __future__ import annotations

from typing import Any

__all__ = ["build_env_config", "check_teacher", "dnn_preserving_start"]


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
