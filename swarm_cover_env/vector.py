"""A stable-baselines3 VecEnv with one slot per (environment, controlled agent).

Parameter sharing across agents is the standard way to train one decentralized policy for a
swarm: every controlled agent of every environment is one slot of the VecEnv, with the
per-agent observation and action spaces of :class:`~swarm_cover_env.env.SwarmCoverEnv`.
World-driven agents (leaders, uncooperative agents) never get a slot, so they cannot pollute
learning.

Episode bookkeeping follows SB3's conventions (as in ``DummyVecEnv``): when an environment's
episode ends, each of its slots reports ``done``, ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]``, and the environment is reset automatically. A slot whose
agent leaves control mid-episode (crash, or a fault that makes it world-driven) reports
``done`` once with its terminal observation; until its environment resets it is a dead slot:
observation zeros, reward 0, ``done`` False and ``infos[i]["dead"]`` True (mask those
transitions if your algorithm can). Returned arrays are copies.

Episode statistics, as SB3's ``Monitor``/``VecMonitor`` would give them: when a slot's episode
ends (its environment's, or its agent's when lost), its info carries ``info["episode"]`` with
the slot's return ``r``, length ``l``, wall time ``t`` (s since the VecEnv was built) and the
team's final convergence ``rate`` and coverage cost ``coverage`` (H_T/H_0). SB3 logs
``rollout/ep_rew_mean`` and ``rollout/ep_len_mean`` from it; ``agents.train`` adds the rate and
coverage.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from swarm_cover_env.env import SwarmCoverEnv

__all__ = ["SwarmCoverVecEnv"]


class SwarmCoverVecEnv(VecEnv):
    """SB3 VecEnv over ``n_envs`` :class:`SwarmCoverEnv` copies, one slot per controlled agent.

    Parameters
    ----------
    n_envs
        Number of environments (>= 1).
    seed
        Base seed: environment k is reset with ``seed + k`` first, then with fresh seeds drawn
        from a generator seeded by ``seed``.
    **env_kwargs
        :class:`~swarm_cover_env.config.EnvConfig` fields for every environment.

    Raises
    ------
    ValueError
        If ``n_envs`` < 1 or a scenario has no controlled agent.
    """

    def __init__(self, n_envs: int = 1, seed: int | None = 0, **env_kwargs: Any) -> None:
        if int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be a whole number >= 1, got {n_envs}")
        self.envs = [SwarmCoverEnv(**env_kwargs) for _ in range(int(n_envs))]
        self._seed_rng = np.random.default_rng(seed)
        # seed=None: fresh entropy, so unseeded VecEnvs do not all replay seed 0's episodes
        base = int(self._seed_rng.integers(2**31 - 1)) if seed is None else int(seed)
        self._slots: list[list[str]] = []
        for k, env in enumerate(self.envs):
            env.reset(seed=base + k)
            names = [env.possible_agents[i] for i in np.flatnonzero(env.controlled)]
            if not names:
                raise ValueError("the scenario has no controlled agent: nothing to learn")
            self._slots.append(names)
        self._offsets = np.cumsum([0] + [len(s) for s in self._slots])
        first = self.envs[0]
        super().__init__(
            int(self._offsets[-1]),
            first.observation_space(first.possible_agents[0]),
            first.action_space(first.possible_agents[0]),
        )
        self._obs = np.zeros((self.num_envs, first.obs_dim), dtype=np.float32)
        self._dead = np.zeros(self.num_envs, dtype=bool)
        self._returns = np.zeros(self.num_envs, dtype=np.float64)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._started = time.perf_counter()
        self._actions: np.ndarray | None = None
        self._pending_seed = [base + k for k in range(len(self.envs))]

    # Episode control -------------------------------------------------------------------
    def _reset_env(self, k: int, options: dict[str, Any] | None = None) -> list[dict[str, Any]]:
        env = self.envs[k]
        seed = self._pending_seed[k]
        if seed is None:
            seed = int(self._seed_rng.integers(2**31 - 1))
        self._pending_seed[k] = None
        obs, infos = env.reset(seed=seed, options=options)
        names = [env.possible_agents[i] for i in np.flatnonzero(env.controlled)]
        if len(names) != len(self._slots[k]):
            raise ValueError(
                f"env {k}: {len(names)} controlled agents after reset, the VecEnv "
                f"has {len(self._slots[k])} slots for it"
            )
        self._slots[k] = names
        lo = self._offsets[k]
        for j, name in enumerate(names):
            self._obs[lo + j] = obs[name]
        self._dead[lo : lo + len(names)] = False
        self._returns[lo : lo + len(names)] = 0.0
        self._lengths[lo : lo + len(names)] = 0
        slot_infos = [dict(infos[name]) for name in names]
        self.reset_infos[lo : lo + len(names)] = slot_infos
        return slot_infos

    def reset(self) -> np.ndarray:
        """Reset every environment; ``(num_slots, obs_dim)`` float32 observations.

        Seeds from :meth:`seed` and options from :meth:`set_options` apply to this reset only
        (an environment takes those of its first slot), as in SB3's ``DummyVecEnv``;
        ``reset_infos`` holds each slot's info.
        """
        for k in range(len(self.envs)):
            first = self._offsets[k]
            if self._seeds[first] is not None:
                self._pending_seed[k] = self._seeds[first]
            self._reset_env(k, dict(self._options[first]) or None)
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        """Store ``(num_slots, n)`` actions for :meth:`step_wait`.

        Raises
        ------
        ValueError
            On a wrong shape.
        """
        arr = np.asarray(actions, dtype=np.float64)
        expected = (self.num_envs, *self.action_space.shape)
        if arr.shape != expected:
            raise ValueError(f"actions must have shape {expected}, got {arr.shape}")
        self._actions = arr

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step every environment with the stored actions; auto-reset finished ones.

        Raises
        ------
        ValueError
            If :meth:`step_async` was not called first.
        """
        if self._actions is None:
            raise ValueError("step_wait() without step_async(): call step(actions)")
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for k, env in enumerate(self.envs):
            lo = self._offsets[k]
            names = self._slots[k]
            live = set(env.agents)
            controlled = env.controlled
            actions = {}
            for j, name in enumerate(names):
                if name in live and controlled[env.agent_index[name]]:
                    actions[name] = self._actions[lo + j].astype(np.float32)
            obs, rew, terms, truncs, env_infos = env.step(actions)
            episode_over = not env.agents
            still = env.controlled
            for j, name in enumerate(names):
                slot = lo + j
                if self._dead[slot]:
                    self._obs[slot] = 0.0
                    infos[slot] = {"dead": True}
                    continue
                rewards[slot] = rew.get(name, 0.0)
                self._returns[slot] += rewards[slot]
                self._lengths[slot] += 1
                info = dict(env_infos.get(name, {}))
                lost = terms.get(name, False) or not still[env.agent_index[name]]
                if episode_over or lost:
                    dones[slot] = True
                    info["episode"] = self._episode_stats(env, slot)
                    info["terminal_observation"] = obs.get(name, np.zeros_like(self._obs[slot]))
                    info["TimeLimit.truncated"] = bool(truncs.get(name, False)) and not bool(
                        terms.get(name, False)
                    )
                    if not episode_over:
                        self._dead[slot] = True
                        self._obs[slot] = 0.0
                else:
                    self._obs[slot] = obs[name]
                infos[slot] = info
            if episode_over:
                self._reset_env(k)
        self._actions = None
        return self._obs.copy(), rewards, dones, infos

    def _episode_stats(self, env: SwarmCoverEnv, slot: int) -> dict[str, float]:
        team = env.team_metrics()
        initial = env.initial_coverage_cost
        return {
            "r": float(self._returns[slot]),
            "l": int(self._lengths[slot]),
            "t": round(time.perf_counter() - self._started, 6),
            "rate": float(team["convergence_rate"]),
            "coverage": float(team["coverage_cost"] / initial) if initial else float("nan"),
        }

    def close(self) -> None:
        """Close every environment."""
        for env in self.envs:
            env.close()

    # VecEnv plumbing -------------------------------------------------------------------
    def _env_of(self, indices: VecEnvIndices) -> list[SwarmCoverEnv]:
        slots = (
            range(self.num_envs)
            if indices is None
            else ([indices] if isinstance(indices, int) else list(indices))
        )
        return [self.envs[int(np.searchsorted(self._offsets, s, side="right") - 1)] for s in slots]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute of the environment behind each slot."""
        return [getattr(env, attr_name) for env in self._env_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute on the environments behind the slots."""
        for env in {id(e): e for e in self._env_of(indices)}.values():
            setattr(env, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the environment behind each slot."""
        return [
            getattr(env, method_name)(*method_args, **method_kwargs)
            for env in self._env_of(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """No gymnasium wrappers are used inside: False for every slot."""
        return [False for _ in self._env_of(indices)]

    def slot_agents(self) -> Sequence[tuple[int, str]]:
        """``(env index, agent name)`` of every slot, in slot order."""
        return [(k, name) for k, names in enumerate(self._slots) for name in names]
