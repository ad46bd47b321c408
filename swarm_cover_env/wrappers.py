"""PettingZoo wrappers for clients that need a fixed set of agents (SuperSuit, Tianshou).

Crash faults remove agents from ``env.agents`` mid-episode, as PettingZoo specifies. Several
client libraries cannot follow that:

* SuperSuit 3.11's ``black_death_v3`` ends an episode only when every agent is terminated *and*
  truncated, so an episode that ends on the time limit (truncated, not terminated) never ends
  and the next step meets a finished env; its vector env (``pettingzoo_env_to_vec_env_v1``)
  refuses a missing agent even where it offers ``black_death``;
* Tianshou's PettingZoo adapter ends the whole episode at the first terminated agent.

:func:`constant_agents` keeps every possible agent present until the episode ends, as
``black_death`` means to: PettingZoo's API requires an agent reported terminated to leave
``agents``, so a crashed agent is not reported terminated. From its crash on it observes
zeros, earns 0, has ``info["departed"] = True`` (False for the others) and its actions are
ignored, until the episode ends for everyone: then every agent gets the final flags,
truncated at the time limit, terminated when all agents are gone. The episode ends when the
wrapped env has no agent left.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

__all__ = ["ConstantAgents", "constant_agents"]


class ConstantAgents(BaseParallelWrapper):
    """A parallel env whose ``agents`` stay ``possible_agents`` until the episode ends.

    See the module docstring for what departed agents observe and report.

    Parameters
    ----------
    env
        A PettingZoo parallel env with Box observation spaces (``SwarmCoverEnv`` or a wrapper
        of it).

    Raises
    ------
    TypeError
        If an agent's observation space is not a ``gymnasium.spaces.Box``.
    """

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        import gymnasium

        for agent in env.possible_agents:
            if not isinstance(env.observation_space(agent), gymnasium.spaces.Box):
                raise TypeError(f"agent {agent!r}: constant_agents needs Box observations")
        self.possible_agents = list(env.possible_agents)
        self.agents: list[str] = []
        self._last_infos: dict[str, dict[str, Any]] = {}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Reset the env; every possible agent is present (zeros for any absent at reset)."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        self._last_infos = {a: dict(infos.get(a, {})) for a in self.possible_agents}
        live = set(self.env.agents)
        return self._complete(obs), {
            a: {**self._last_infos[a], "departed": a not in live} for a in self.agents
        }

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, Any], ...]:
        """Step the env with the actions of its live agents; complete the dicts for the rest.

        Raises
        ------
        ValueError
            If the episode has ended (call ``reset``), or as the env does for bad actions.
        """
        if not self.agents:
            raise ValueError("step() called on a finished episode: call reset()")
        live = set(self.env.agents)
        obs, rewards, _, truncs, infos = self.env.step(
            {a: v for a, v in actions.items() if a in live}
        )
        for agent, info in infos.items():
            self._last_infos[agent] = dict(info)
        ended = not self.env.agents
        if ended:
            # the time limit ends every slot, also those whose agent crashed earlier; an
            # episode whose agents all crashed ends terminated
            limit = any(bool(v) for v in truncs.values())
            trunc = dict.fromkeys(self.possible_agents, limit)
            term = dict.fromkeys(self.possible_agents, not limit)
        else:
            trunc = dict.fromkeys(self.possible_agents, False)
            term = dict.fromkeys(self.possible_agents, False)
        still = set(self.env.agents)
        out_infos = {
            a: {**self._last_infos.get(a, {}), "departed": a not in still and not ended}
            for a in self.possible_agents
        }
        out_rewards = {a: float(rewards.get(a, 0.0)) for a in self.possible_agents}
        completed = self._complete(obs)
        if ended:
            self.agents = []
        return completed, out_rewards, term, trunc, out_infos

    def _complete(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {
            a: obs[a] if a in obs else np.zeros_like(self.env.observation_space(a).low)
            for a in self.possible_agents
        }


def constant_agents(env: Any) -> ConstantAgents:
    """Wrap a parallel env so that its agent set stays fixed until the episode ends.

    The way crash faults work with SuperSuit (instead of ``black_death_v3``) and Tianshou::

        env = constant_agents(swarm_cover_v0.parallel_env(scenario="small", faults=("crash:2@1",)))
        vec = supersuit.pettingzoo_env_to_vec_env_v1(env)
    """
    return ConstantAgents(env)
