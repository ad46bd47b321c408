"""Per-agent rewards: team coverage progress plus local zone, collision and effort terms.

The terms and their scopes are tabled in :class:`~swarm_cover_env.env.SwarmCoverEnv`;
weights are in :class:`~swarm_cover_env.config.RewardConfig`.
"""

from __future__ import annotations

import numpy as np

from swarm_cover_env.config import RewardConfig
from swarm_cover_env.core.kernels import local_rewards_kernel
from swarm_cover_env.observations import StepFrame

__all__ = ["RewardModel"]


class RewardModel:
    """Computes ``(B, N)`` rewards of B swarms step by step from the shared :class:`StepFrame`.

    Parameters
    ----------
    config
        Weights, safety distance, local mix.
    max_steps
        Steps per episode T: local terms are divided by T so that an episode sums to at most
        their weight.
    """

    def __init__(self, config: RewardConfig, max_steps: int) -> None:
        self.config = config
        self.max_steps = max_steps

    def reset(self, initial_cost: np.ndarray, initial_credit: np.ndarray | None = None) -> None:
        """Start an episode whose swarms have coverage costs ``initial_cost`` (H_0, ``(B,)`` m²).

        ``initial_credit`` is the ``(B, N)`` difference credit at reset (needed when
        ``coverage_credit > 0``).
        """
        self.initial_cost = np.array(initial_cost, dtype=np.float64)
        self.previous_cost = self.initial_cost.copy()
        self.previous_credit = None if initial_credit is None else initial_credit.copy()

    def __call__(self, frame: StepFrame, actions: np.ndarray, controlled: np.ndarray) -> np.ndarray:
        """``(B, N)`` rewards of this step for ``(B, N, n)`` clipped actions.

        ``reward_i = coverage + credit_i + (1 − mix) · mean_{j controlled} local_j
        + mix · local_i``, ``credit_i`` the step gain of agent i's difference credit; a swarm
        with no live agent keeps its last cost.
        """
        cfg = self.config
        inside = frame.inside  # first: the search may still be running aside
        cost = frame.coverage_cost
        cost = np.where(np.isnan(cost), self.previous_cost, cost)
        norm = np.maximum(self.initial_cost, 1e-12)
        coverage = cfg.coverage * (self.previous_cost - cost) / norm
        self.previous_cost = cost
        close = frame.close_counts(cfg.safety_distance)
        kernel = local_rewards_kernel()
        if kernel is not None:
            reward = np.empty(controlled.shape)
            kernel(
                np.asarray(inside, dtype=bool),
                np.asarray(close, dtype=np.float64),
                np.asarray(actions, dtype=np.float64),
                np.asarray(controlled, dtype=bool),
                coverage,
                float(cfg.in_zone),
                float(cfg.collision),
                float(cfg.effort),
                float(self.max_steps),
                float(cfg.local_mix),
                reward,
            )
        else:
            # ‖a‖² summed component by component, in np.sum's order (a reduction over a
            # last axis of 2 or 3 costs more than the arithmetic)
            effort = actions[..., 0] ** 2
            for c in range(1, actions.shape[2]):
                effort = effort + actions[..., c] ** 2
            local = (
                cfg.in_zone * inside - cfg.collision * close - cfg.effort * effort
            ) / self.max_steps
            n_ctrl = controlled.sum(axis=1)
            team_local = np.where(
                n_ctrl > 0, np.sum(local * controlled, axis=1) / np.maximum(n_ctrl, 1), 0.0
            )
            reward = (
                coverage[:, None]
                + (1 - cfg.local_mix) * team_local[:, None]
                + cfg.local_mix * local
            )
        if cfg.coverage_credit > 0:
            credit = frame.coverage_credit
            previous = credit if self.previous_credit is None else self.previous_credit
            gain = np.where(controlled, credit - previous, 0.0)
            reward = reward + cfg.coverage_credit * gain / norm[:, None]
            self.previous_credit = credit.copy()
        return reward
