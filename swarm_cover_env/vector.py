"""Batched vector environments: B swarms in one simulator, as arrays or as an SB3 VecEnv.

Both classes drive one :class:`~swarm_cover_env.batch.SwarmBatch` (the array class lives in
:mod:`swarm_cover_env.batch`, which needs no SB3; it is re-exported here). Observations,
rewards, terminations and resets are arrays over ``(B, N)``, computed with no Python loop over
swarms or agents, and they equal B :class:`~swarm_cover_env.env.SwarmCoverEnv` on the same
seeds bit for bit (the same code runs with B = 1 there).

* :class:`SwarmCoverBatchEnv`: a Gymnasium-style array API, ``reset() -> (B, N, D)`` and
  ``step(actions (B, N, n))``, with per-agent masks (``infos["controlled"]``,
  ``infos["alive"]``) for world-driven and lost agents and same-step auto-reset.
* :class:`SwarmCoverVecEnv`: a stable-baselines3 VecEnv with one slot per controlled agent
  (parameter sharing), the standard way to train one decentralized policy for a swarm.

All B swarms share the clock: episodes have a fixed horizon, so every swarm ends and resets at
the same step. A swarm whose agents are all lost before the horizon waits for it (its slots are
dead).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from swarm_cover_env.batch import SwarmBatch, SwarmCoverBatchEnv, batch_infos, check_actions
from swarm_cover_env.config import config_from_kwargs
from swarm_cover_env.observations import OBS_BOUND

__all__ = ["SwarmCoverBatchEnv", "SwarmCoverVecEnv"]


class SwarmCoverVecEnv(VecEnv):
    """SB3 VecEnv over B swarms, one slot per controlled agent.

    World-driven agents (leaders, uncooperative agents) never get a slot, so they cannot pollute
    learning. Episode bookkeeping follows SB3's conventions (as in ``DummyVecEnv``): when the
    episodes end, each slot reports ``done``, ``infos[i]["terminal_observation"]`` and
    ``infos[i]["TimeLimit.truncated"]``, and the swarms are reset. A slot whose agent leaves
    control mid-episode (crash, or a fault that makes it world-driven) reports ``done`` once
    with its terminal observation; until the reset it is a dead slot: observation zeros,
    reward 0, ``done`` False and ``infos[i]["dead"]`` True (mask those transitions if your
    algorithm can). Returned arrays are copies.

    Each swarm has as many slots as it has controlled agents at the first reset. On random
    hulls (``irregular*``: :func:`~swarm_cover_env.core.registry.leader_count_varies`), whose
    number of leaders changes with the formation, it has one per agent but its uncooperative
    ones, an upper bound for every formation; a reset with fewer controlled agents than slots
    (a smaller formation, or faults active at reset) fills the swarm's first slots in index
    order and pads the rest with dead slots until the next reset (their :meth:`slot_infos`
    are those of a leader of the swarm, ``controlled`` False).

    Episode statistics, as SB3's ``Monitor``/``VecMonitor`` would give them: when a slot's
    episode ends (its swarm's, or its agent's when lost), its info carries ``info["episode"]``
    with the slot's return ``r``, length ``l``, wall time ``t`` (s since the VecEnv was built)
    and the team's final convergence ``rate`` and coverage cost ``coverage`` (H_T/H_0). SB3 logs
    ``rollout/ep_rew_mean`` and ``rollout/ep_len_mean`` from it; ``agents.train`` adds the rate
    and coverage. Per-slot infos of every step (reference actions, roles, faults) are arrays in
    :meth:`slot_infos`, so the step makes no per-agent dictionaries.

    Parameters
    ----------
    n_envs
        Number of swarms B (>= 1).
    seed
        Base seed: swarm k is reset with ``seed + k`` first, then with fresh seeds drawn from a
        generator seeded by ``seed`` (fresh entropy when None).
    min_seed
        Fresh seeds are drawn uniformly from ``[min_seed, 2**31 - 1)``: a trainer keeps its
        formations clear of every evaluation seed below it.
    swarm_options
        Reset options of every reset of each swarm, one dict (or None) per swarm, e.g.
        ``[{"faults": []}, {"faults": ["static:0.1:unknown"]}]`` to train under a fault mix;
        options given to one reset by :meth:`set_options` are merged over them. A swarm's
        options must not give it more controlled agents than it has slots.
    **env_kwargs
        :class:`~swarm_cover_env.config.EnvConfig` fields (or ``config=``).

    Raises
    ------
    ValueError
        If ``n_envs`` < 1, ``swarm_options`` has another length than ``n_envs``, a scenario
        has no controlled agent, or a reset gives a swarm more controlled agents than slots.
    """

    def __init__(
        self,
        n_envs: int = 1,
        seed: int | None = 0,
        swarm_options: Sequence[dict[str, Any] | None] | None = None,
        min_seed: int = 0,
        **env_kwargs: Any,
    ) -> None:
        if not 0 <= int(min_seed) < 2**31 - 1:
            raise ValueError(f"min_seed must be in [0, 2**31 - 1), got {min_seed}")
        self._min_seed = int(min_seed)
        self.config = config_from_kwargs(env_kwargs.pop("config", None), env_kwargs)
        self.batch = SwarmBatch(self.config, n_envs)
        if swarm_options is not None and len(swarm_options) != self.batch.n_envs:
            raise ValueError(
                f"swarm_options has {len(swarm_options)} entries for {self.batch.n_envs} swarms"
            )
        self._swarm_options = [dict(o or {}) for o in (swarm_options or [None] * self.batch.n_envs)]
        self._seed_rng = np.random.default_rng(seed)
        # seed=None: fresh entropy, so unseeded VecEnvs do not all replay seed 0's episodes
        base = int(self._seed_rng.integers(2**31 - 1)) if seed is None else int(seed)
        self.batch.reset(
            [base + k for k in range(self.batch.n_envs)],
            [o or None for o in self._swarm_options],
        )
        ctrl = self.batch.controlled
        if np.any(ctrl.sum(axis=1) == 0):
            raise ValueError("the scenario has no controlled agent: nothing to learn")
        self._per_swarm = self._capacity(ctrl)
        self._firsts = np.concatenate([[0], np.cumsum(self._per_swarm)[:-1]])
        self._slot_flat, self._padding = self._layout(ctrl)
        self.render_mode = None
        d, n = self.batch.obs_dim, self.batch.dim
        super().__init__(
            len(self._slot_flat),
            gymnasium.spaces.Box(-OBS_BOUND, OBS_BOUND, (d,), np.float32),
            gymnasium.spaces.Box(-1.0, 1.0, (n,), np.float32),
        )
        self._obs = np.zeros((self.num_envs, self.batch.obs_dim), dtype=np.float32)
        self._dead = np.zeros(self.num_envs, dtype=bool)
        self._slot_returns = np.zeros(self.num_envs)
        self._wall = time.perf_counter()
        self._actions: np.ndarray | None = None
        self._fresh = True  # the constructor's reset stands for the first reset()

    def _capacity(self, controlled: np.ndarray) -> np.ndarray:
        # slots per swarm: its controlled agents now, or, on random hulls whose number of
        # leaders changes with the formation, every agent but its uncooperative ones
        if self.config.leader_count_varies:
            episode = self.batch.running()
            uncooperative = [len(scen.uncooperative) for scen in episode.scenarios]
            return self.batch.n_agents - np.array(uncooperative, dtype=np.int64)
        return controlled.sum(axis=1)

    def _layout(self, controlled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Each swarm's controlled agents fill its first slots in index order; the rest are
        # padding, which points at the swarm's first agent not controlled (its infos say so)
        # and is a dead slot until the next reset.
        n_agents = self.batch.n_agents
        rank = np.cumsum(controlled, axis=1) - 1
        taken = (self._firsts[:, None] + rank)[controlled]
        filler = np.arange(self.batch.n_envs) * n_agents + np.argmin(controlled, axis=1)
        flat = np.repeat(filler, self._per_swarm)
        flat[taken] = np.flatnonzero(controlled.ravel())
        padding = np.ones(len(flat), dtype=bool)
        padding[taken] = False
        return flat, padding

    @property
    def padding(self) -> np.ndarray:
        """``(num_slots,)`` bool, slots that no agent fills this episode (dead until reset)."""
        return self._padding.copy()

    @property
    def n_swarms(self) -> int:
        """B, the number of swarms behind the slots."""
        return self.batch.n_envs

    def _reset_swarms(self) -> None:
        b = self.batch.n_envs
        seeds: list[int | None] = []
        opts: list[dict[str, Any] | None] = []
        for k in range(b):
            slot = int(self._firsts[k])
            given = self._seeds[slot] if self._seeds else None
            if given is None:
                given = int(self._seed_rng.integers(self._min_seed, 2**31 - 1))
            seeds.append(given)
            once = dict(self._options[slot] or {}) if self._options else {}
            merged = {**self._swarm_options[k], **once}
            opts.append(merged or None)
        self.batch.reset(seeds, opts)
        self._after_reset()

    def _after_reset(self) -> None:
        ctrl = self.batch.controlled
        counts = ctrl.sum(axis=1)
        if np.any(counts > self._per_swarm):
            k = int(np.flatnonzero(counts > self._per_swarm)[0])
            raise ValueError(
                f"env {k}: {int(counts[k])} controlled agents after reset, the VecEnv "
                f"has {int(self._per_swarm[k])} slots for it"
            )
        self._slot_flat, self._padding = self._layout(ctrl)
        obs = self.batch.observe()
        self._obs[:] = obs.reshape(-1, self.batch.obs_dim)[self._slot_flat]
        self._obs[self._padding] = 0.0
        self._dead[:] = self._padding
        self._slot_returns[:] = 0.0
        self._slot_lengths = 0

    def reset(self) -> np.ndarray:  # type: ignore[override]
        """Reset every swarm; ``(num_slots, obs_dim)`` float32 observations.

        Seeds from :meth:`seed` and options from :meth:`set_options` apply to this reset only
        (a swarm takes those of its first slot), as in SB3's ``DummyVecEnv``; ``reset_infos``
        holds each slot's info.
        """
        if self._fresh and all(s is None for s in self._seeds) and not any(self._options):
            self._after_reset()
        else:
            self._reset_swarms()
        self._fresh = False
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = self._slot_info_dicts()
        return self._obs.copy()

    def drop_pending_seeds(self) -> None:
        """Forget seeds given by :meth:`seed` for the next reset: it keeps the VecEnv's own.

        SB3's model constructor seeds its env (slot i gets ``seed + i``, so swarm k the
        seed plus its first slot's index); a trainer that chose its formations calls this
        after building the model.
        """
        self._reset_seeds()

    def slot_infos(self) -> dict[str, np.ndarray]:
        """Per-slot info arrays now: the batch infos (see :class:`SwarmCoverBatchEnv`) per slot."""
        infos = batch_infos(self.batch)
        return {
            key: value.reshape(-1, *value.shape[2:])[self._slot_flat]
            for key, value in infos.items()
        }

    def _slot_info_dicts(self) -> list[dict[str, Any]]:
        arrays = self.slot_infos()
        return [{k: v[i] for k, v in arrays.items()} for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        """Store ``(num_slots, n)`` actions for :meth:`step_wait`.

        Raises
        ------
        ValueError
            On a wrong shape, dtype or non-finite values.
        """
        self._actions = check_actions(actions, (self.num_envs, *self.action_space.shape))

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step every swarm with the stored actions; reset them at the horizon.

        Raises
        ------
        ValueError
            If :meth:`step_async` was not called first.
        """
        if self._actions is None:
            raise ValueError("step_wait() without step_async(): call step(actions)")
        batch = self.batch
        full = np.zeros((batch.n_envs * batch.n_agents, batch.dim))
        used = ~self._padding
        full[self._slot_flat[used]] = self._actions[used]
        self._actions = None
        obs, rewards, terminated, over = batch.step(full.reshape(batch.n_envs, batch.n_agents, -1))
        slot_obs = obs.reshape(-1, batch.obs_dim)[self._slot_flat]
        live = ~self._dead
        slot_rewards = np.where(live, rewards.ravel()[self._slot_flat], 0.0)
        self._slot_returns += slot_rewards
        self._slot_lengths += 1
        still = batch.controlled.ravel()[self._slot_flat]
        lost = live & (terminated.ravel()[self._slot_flat] | ~still)
        dones = lost | (live & over)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for slot in np.flatnonzero(self._dead):
            infos[slot] = {"dead": True}
        if dones.any():
            rates = batch.convergence_rates()
            coverage = batch.coverage_costs() / batch.initial_coverage_costs
            swarm = self._slot_flat // batch.n_agents
            wall = round(time.perf_counter() - self._wall, 6)
            term = terminated.ravel()[self._slot_flat]
            for slot in np.flatnonzero(dones):
                infos[slot] = {
                    "episode": {
                        "r": float(self._slot_returns[slot]),
                        "l": int(self._slot_lengths),
                        "t": wall,
                        "rate": float(rates[swarm[slot]]),
                        "coverage": float(coverage[swarm[slot]]),
                    },
                    "terminal_observation": slot_obs[slot].copy(),
                    "TimeLimit.truncated": bool(over) and not bool(term[slot]),
                }
        if not over:
            self._dead |= lost
        slot_obs[self._dead] = 0.0
        self._obs[:] = slot_obs
        if over:
            self._reset_swarms()
        return self._obs.copy(), slot_rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        """Nothing to release."""

    # VecEnv plumbing -------------------------------------------------------------------
    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The attribute of the batch (or of this VecEnv) for each slot."""
        holder = self.batch if hasattr(self.batch, attr_name) else self
        value = getattr(holder, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute on the batch."""
        setattr(self.batch, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method of the batch once; its result is repeated for each slot."""
        result = getattr(self.batch, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        """No gymnasium wrappers are used inside: False for every slot."""
        return [False for _ in self._indices(indices)]

    def slot_agents(self) -> Sequence[tuple[int, str]]:
        """``(swarm index, agent name)`` of every slot, in slot order."""
        n = self.batch.n_agents
        return [(int(f // n), f"uas_{int(f % n)}") for f in self._slot_flat]
