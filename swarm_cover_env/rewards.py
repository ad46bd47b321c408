"""Per-agent rewards: team coverage progress plus local zone, collision and effort terms.

The terms and their scopes are tabled in :class:`~swarm_cover_env.env.SwarmCoverEnv`;
weights are in :class:`~swarm_cover_env.config.RewardConfig`.
"""

from __future__ import annotations

import numpy as np

from swarm_cover_env.config import RewardConfig
from swarm_cover_env.observations import StepFrame

__all__ = ["RewardModel"]


class RewardModel:
    """Computes ``(N,)`` rewards step by step from the shared :class:`StepFrame`.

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

    def reset(self, initial_cost: float, initial_credit: np.ndarray | None = None) -> None:
        """Start an episode whose coverage cost is ``initial_cost`` (H_0, m²).

        ``initial_credit`` is the ``(N,)`` difference credit at reset (needed when
        ``coverage_credit > 0``).
        """
        self.initial_cost = initial_cost
        self.previous_cost = initial_cost
        self.previous_credit = None if initial_credit is None else initial_credit.copy()

    def __call__(self, frame: StepFrame, actions: np.ndarray, controlled: np.ndarray) -> np.ndarray:
        """``(N,)`` rewards of this step for ``(N, n)`` clipped actions.

        ``reward_i = coverage + credit_i + (1 − mix) · mean_{j controlled} local_j
        + mix · local_i``, ``credit_i`` the step gain of agent i's difference credit.
        """
        cfg = self.config
        cost = frame.coverage_cost
        cost = self.initial_cost if cost is None else cost
        coverage = cfg.coverage * (self.previous_cost - cost) / max(self.initial_cost, 1e-12)
        self.previous_cost = cost
        close = frame.close_counts(cfg.safety_distance)
        local = (
            cfg.in_zone * frame.inside
            - cfg.collision * close
            - cfg.effort * np.sum(actions**2, axis=1)
        ) / self.max_steps
        team_local = float(local[controlled].mean()) if controlled.any() else 0.0
        reward = coverage + (1 - cfg.local_mix) * team_local + cfg.local_mix * local
        if cfg.coverage_credit > 0:
            credit = frame.coverage_credit
            previous = credit if self.previous_credit is None else self.previous_credit
            gain = np.where(controlled, credit - previous, 0.0)
            reward = reward + cfg.coverage_credit * gain / max(self.initial_cost, 1e-12)
            self.previous_credit = credit.copy()
        return reward
