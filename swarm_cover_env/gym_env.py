"""Single-agent Gymnasium facade: one centralized controller for all controlled agents.

Observation: the concatenated per-agent observations of the agents that are controlled at
reset (cooperative agents), in index order; action: their concatenated actions; reward: the
mean of their rewards. World-driven agents (leaders, uncooperative ones) are not part of the
action, so they cannot pollute learning. An agent that crashes keeps its slot (observation
zeros, action ignored); the episode terminates when every controlled agent is down.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from swarm_cover_env.env import SwarmCoverEnv

__all__ = ["SwarmCoverGymEnv"]


class SwarmCoverGymEnv(gymnasium.Env):
    """Centralized Gymnasium view of :class:`~swarm_cover_env.env.SwarmCoverEnv`.

    The set of controlled agents is fixed by the scenario's roles at the first reset: with
    ``randomize_formation`` every formation of a scenario has the same number of leaders and
    uncooperative agents, so the spaces stay fixed. Faults injected later make agents
    world-driven; their slots then receive zeros and their actions are ignored.

    Parameters
    ----------
    render_mode
        ``"rgb_array"``, ``"human"`` or None.
    **kwargs
        :class:`~swarm_cover_env.config.EnvConfig` fields.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        self.inner = SwarmCoverEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.inner.reset(seed=0)
        self.slots = np.flatnonzero(self.inner.controlled)
        self.names = [self.inner.possible_agents[i] for i in self.slots]
        dim, obs_dim = self.inner.dim, self.inner.obs_dim
        self.observation_space = gymnasium.spaces.Box(
            -10.0, 10.0, (len(self.slots) * obs_dim,), np.float32
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (len(self.slots) * dim,), np.float32)

    def _joint(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        zero = np.zeros(self.inner.obs_dim, np.float32)
        return np.concatenate([obs.get(name, zero) for name in self.names]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the inner env; info holds the team metrics and the joint reference action.

        Raises
        ------
        ValueError
            If the new formation has another number of controlled agents.
        """
        super().reset(seed=seed)
        obs, infos = self.inner.reset(seed=seed, options=options)
        if not np.array_equal(np.flatnonzero(self.inner.controlled), self.slots):
            count = int(self.inner.controlled.sum())
            if count != len(self.slots):
                raise ValueError(
                    f"this episode has {count} controlled agents, the facade {len(self.slots)}"
                )
            self.slots = np.flatnonzero(self.inner.controlled)
            self.names = [self.inner.possible_agents[i] for i in self.slots]
        return self._joint(obs), self._info(infos)

    def _info(self, infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        ref = self.inner.reference_actions()[self.slots].ravel()
        return {"metrics": self.inner.team_metrics(), "reference_action": ref.astype(np.float32)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the joint action ``(n_controlled * n,)``.

        Raises
        ------
        ValueError
            On a wrong shape or non-finite entries.
        """
        arr = np.asarray(action, dtype=np.float64)
        if arr.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {arr.shape}")
        per_agent = arr.reshape(len(self.slots), self.inner.dim)
        ctrl = self.inner.controlled
        live = set(self.inner.agents)
        actions = {
            name: per_agent[k]
            for k, name in enumerate(self.names)
            if ctrl[self.slots[k]] and name in live
        }
        obs, rewards, _terms, truncs, infos = self.inner.step(actions)
        reward = (
            float(np.mean([rewards[n] for n in self.names if n in rewards])) if rewards else 0.0
        )
        terminated = not bool(self.inner.alive[self.slots].any())
        truncated = bool(truncs) and all(truncs.values()) and not terminated
        return self._joint(obs), reward, terminated, truncated, self._info(infos)

    def render(self) -> np.ndarray | None:
        """Render the inner env."""
        return self.inner.render()

    def close(self) -> None:
        """Close the inner env."""
        self.inner.close()
