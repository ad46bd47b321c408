"""Single-agent Gymnasium facade: one centralized controller for all controlled agents.

Observation: the concatenated per-agent observations of the formation's cooperative followers
(the agents a policy controls when no fault is injected), in index order, one slot each;
action: their concatenated actions; reward: the mean of their rewards. World-driven agents
(leaders, the scenario's uncooperative agents) have no slot, so they cannot pollute learning.
A slot keeps its agent for the episode: a faulty agent's slot still observes it, a crashed
agent's slot observes zeros, and either's action is ignored; the episode terminates when no
slot's agent is flying.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from swarm_cover_env.batch import check_actions
from swarm_cover_env.core.faults import eligible_agents
from swarm_cover_env.env import SwarmCoverEnv

__all__ = ["SwarmCoverGymEnv"]


class SwarmCoverGymEnv(gymnasium.Env):
    """Centralized Gymnasium view of :class:`~swarm_cover_env.env.SwarmCoverEnv`.

    The spaces hold ``n_slots`` slots of one agent each. By default that is the number of
    cooperative followers of the first formation, which every formation of a scenario with a
    fixed boundary shares. On random hulls (``irregular*``, where the number of leaders varies
    with the seed, :func:`~swarm_cover_env.core.registry.leader_count_varies`) it is every
    agent but the scenario's uncooperative ones, an upper bound on any formation's followers:
    a formation with fewer fills the first slots and pads the rest (observation zeros, action
    ignored). ``info["slot_agents"]`` gives each slot's agent index (-1 for padding) and
    ``info["slot_mask"]`` the slots whose action drives an agent now. Faults, at reset or
    later, make agents world-driven without moving the slots.

    Parameters
    ----------
    render_mode
        ``"rgb_array"``, ``"human"`` or None.
    n_slots
        The number of slots, to fix the spaces for scenarios of other sizes; by default as
        above.
    **kwargs
        :class:`~swarm_cover_env.config.EnvConfig` fields.

    Raises
    ------
    TypeError
        If ``n_slots`` is not an int.
    ValueError
        If ``n_slots`` is below the first formation's number of followers or above N.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self, render_mode: str | None = None, n_slots: int | None = None, **kwargs: Any
    ) -> None:
        self.inner = SwarmCoverEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.inner.reset(seed=0)
        followers = self._followers()
        n_agents = self.inner.n_agents
        if n_slots is None:
            n_slots = len(followers)
            if self.inner.config.leader_count_varies:
                n_slots = n_agents - len(self.inner.episode.scenarios[0].uncooperative)
        if isinstance(n_slots, bool) or not isinstance(n_slots, int | np.integer):
            raise TypeError(f"n_slots must be an int, got {type(n_slots).__name__}")
        if not len(followers) <= n_slots <= n_agents:
            raise ValueError(
                f"n_slots must be between the formation's {len(followers)} cooperative "
                f"followers and N = {n_agents}, got {n_slots}"
            )
        self.n_slots = int(n_slots)
        self._fill_slots(followers)
        dim, obs_dim = self.inner.dim, self.inner.obs_dim
        self.observation_space = gymnasium.spaces.Box(
            -10.0, 10.0, (self.n_slots * obs_dim,), np.float32
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (self.n_slots * dim,), np.float32)

    def _followers(self) -> np.ndarray:
        # the agents a policy controls in this formation when no fault is injected: the
        # followers of the Nominal DNN, but for the scenario's own uncooperative agents
        episode = self.inner.episode
        return eligible_agents(episode.nominal_roles[0], episode.scenarios[0].uncooperative)

    def _fill_slots(self, followers: np.ndarray) -> None:
        self.slot_agents = np.full(self.n_slots, -1, dtype=np.int64)
        self.slot_agents[: len(followers)] = followers
        self.slots = followers
        self.names = [self.inner.possible_agents[i] for i in followers]

    def _joint(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        joint = np.zeros((self.n_slots, self.inner.obs_dim), np.float32)
        for k, name in enumerate(self.names):
            if name in obs:
                joint[k] = obs[name]
        return joint.ravel()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the inner env; info holds the team metrics, the joint reference action and slots.

        Raises
        ------
        ValueError
            If the new formation has more cooperative followers than the facade has slots.
        """
        super().reset(seed=seed)
        obs, infos = self.inner.reset(seed=seed, options=options)
        followers = self._followers()
        if len(followers) > self.n_slots:
            raise ValueError(
                f"this formation has {len(followers)} cooperative followers, the facade "
                f"{self.n_slots} slots (pass n_slots= to make room)"
            )
        self._fill_slots(followers)
        return self._joint(obs), self._info(infos)

    def _info(self, infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        reference = np.zeros((self.n_slots, self.inner.dim), np.float32)
        reference[: len(self.slots)] = self.inner.reference_actions()[self.slots]
        mask = np.zeros(self.n_slots, dtype=bool)
        mask[: len(self.slots)] = self.inner.controlled[self.slots]
        return {
            "metrics": self.inner.team_metrics(),
            "reference_action": reference.ravel(),
            "slot_agents": self.slot_agents.copy(),
            "slot_mask": mask,
        }

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the joint action ``(n_slots * n,)``; padding and world-driven slots are ignored.

        Raises
        ------
        ValueError
            On a non-numeric dtype, a wrong shape or a non-finite entry (in any slot).
        """
        # the whole joint action, ignored slots too: a policy's NaN is never dropped unseen
        arr = check_actions(action, self.action_space.shape)
        per_slot = arr.reshape(self.n_slots, self.inner.dim)
        ctrl = self.inner.controlled
        live = set(self.inner.agents)
        actions = {
            name: per_slot[k]
            for k, name in enumerate(self.names)
            if ctrl[self.slots[k]] and name in live
        }
        obs, rewards, _terms, truncs, infos = self.inner.step(actions)
        earned = [rewards[n] for n in self.names if n in rewards]
        reward = float(np.mean(earned)) if earned else 0.0
        terminated = not bool(self.inner.alive[self.slots].any())
        truncated = bool(truncs) and all(truncs.values()) and not terminated
        return self._joint(obs), reward, terminated, truncated, self._info(infos)

    def render(self) -> np.ndarray | None:
        """Render the inner env."""
        return self.inner.render()

    def close(self) -> None:
        """Close the inner env."""
        self.inner.close()
