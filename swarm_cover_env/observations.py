"""Per-agent observations and the global state of the environment.

Every feature is normalized and clipped to ``[-OBS_BOUND, OBS_BOUND]``; the table is in the
:class:`~swarm_cover_env.env.SwarmCoverEnv` docstring. :class:`StepFrame` is the per-step
geometry (one k-d tree of live agents, zone membership, coverage cost) that observations,
rewards and metrics share, computed lazily once per step.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from swarm_cover_env.config import ObservationConfig
from swarm_cover_env.core import metrics
from swarm_cover_env.core.control import chain_state
from swarm_cover_env.core.dynamics import QuadParams
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.zones import TargetZone

__all__ = ["OBS_BOUND", "Observer", "StepFrame"]

OBS_BOUND = 10.0  # every normalized feature is clipped to [-10, 10]
N_ROLES = len(Role)


class StepFrame:
    """Geometry of one step, each piece computed on first use.

    Parameters
    ----------
    positions
        ``(N, 3)`` actual positions (m).
    alive
        ``(N,)`` bool, agents still flying.
    dim
        Dimension n of the mission (planar missions use x-y).
    zone, margin
        Target zone and convergence margin (0.1 = 10 %).
    targets
        ``(M, n)`` target samples.
    """

    def __init__(
        self,
        positions: np.ndarray,
        alive: np.ndarray,
        dim: int,
        zone: TargetZone,
        margin: float,
        targets: np.ndarray,
    ) -> None:
        self.positions = positions
        self.live = np.flatnonzero(alive)
        self.dim = dim
        self._zone, self._margin, self._targets = zone, margin, targets

    @cached_property
    def tree(self) -> cKDTree | None:
        """k-d tree of the live agents' positions (None when none is alive)."""
        return cKDTree(self.positions[self.live, : self.dim]) if len(self.live) else None

    @cached_property
    def inside(self) -> np.ndarray:
        """``(N,)`` bool: inside the zone scaled by ``1 + margin`` (paper Section VII)."""
        return metrics.converged(self.positions, self._zone, self._margin)

    @cached_property
    def coverage_cost(self) -> float | None:
        """Lloyd cost: mean squared distance of each sample to its nearest live agent (m²)."""
        if self.tree is None:
            return None
        dist, _ = self.tree.query(self._targets)
        return float(np.mean(dist**2))

    @cached_property
    def coverage_credit(self) -> np.ndarray:
        """``(N,)`` each live agent's difference credit ``H_{−i} − H`` of the Lloyd cost (m²).

        ``H_{−i}`` is the cost without agent i: the samples of its Voronoi cell fall to their
        second-nearest agent, so ``H_{−i} − H = (1/M) Σ_{d ∈ V_i} (‖d − r_{2(d)}‖² − ‖d − r_i‖²)``,
        one two-nearest query for all agents. Its gradient in ``r_i`` is the team's (``H_{−i}``
        does not depend on ``r_i``): when only agent i moves, its credit changes by exactly
        ``−ΔH``. Zeros for lost agents, and for a lone agent (its cell is everything).
        """
        credit = np.zeros(len(self.positions))
        if self.tree is None or len(self.live) < 2:
            return credit
        dist, idx = self.tree.query(self._targets, k=2)
        gain = dist[:, 1] ** 2 - dist[:, 0] ** 2
        credit[self.live] = np.bincount(idx[:, 0], weights=gain, minlength=len(self.live))
        return credit / len(self._targets)

    @cached_property
    def min_separation(self) -> float:
        """Smallest distance between two live agents (m); inf with fewer than two."""
        if len(self.live) < 2:
            return float("inf")
        dist, _ = self.tree.query(self.tree.data, k=2)  # type: ignore[union-attr]
        return float(dist[:, 1].min())

    def close_counts(self, distance: float) -> np.ndarray:
        """``(N,)`` number of live agents within ``distance`` of each live agent."""
        close = np.zeros(len(self.positions))
        if self.tree is not None:
            pairs = self.tree.query_pairs(distance, output_type="ndarray")
            if len(pairs):
                close = np.bincount(self.live[pairs.ravel()], minlength=len(self.positions))
        return close


class Observer:
    """Builds the per-agent observation ``(N, D)`` and the global state of one environment.

    Parameters
    ----------
    config
        Neighbour count and sensing radius.
    dim
        Dimension n.
    n_agents
        Team size N.
    lam
        Closed-loop pole λ (1/s): velocity, acceleration and jerk scale with λ, λ², λ³.
    mission_time
        Episode length T (s), for the mission phase τ = t / T.
    """

    def __init__(
        self, config: ObservationConfig, dim: int, n_agents: int, lam: float, mission_time: float
    ) -> None:
        self.config = config
        self.dim, self.n_agents, self.lam, self.mission_time = dim, n_agents, lam, mission_time
        k, n = config.k_neighbors, dim
        self.size = 4 * n + (n + 1) * n + 1 + 2 * k * n + n + 1 + 2 + N_ROLES
        self.state_size = n_agents * (2 * n + N_ROLES) + 2

    def reset(self, targets: np.ndarray, zone_center: np.ndarray, workspace_scale: float) -> None:
        """Prepare for an episode: the sample tree and the densest sensing disc."""
        self.targets = targets
        self.center = zone_center
        self.scale = workspace_scale
        self.sample_tree = cKDTree(targets)
        counts = self.sample_tree.query_ball_point(
            targets, self.config.sensing_radius, return_length=True
        )
        self.max_density = float(max(1, counts.max()))

    def _phase(self, t: float, beta: float) -> np.ndarray:
        return np.array([min(1.0, t / self.mission_time), beta])

    def observe(
        self,
        frame: StepFrame,
        state: np.ndarray,
        params: QuadParams,
        mentors: np.ndarray,
        roles: np.ndarray,
        alive: np.ndarray,
        t: float,
        beta: float,
    ) -> np.ndarray:
        """``(N, D)`` float32 observations; rows of lost agents are zeros.

        Parameters
        ----------
        frame
            This step's geometry.
        state
            ``(N, 14)`` quadcopter states.
        params
            Quadcopter parameters (for the chain state r, ṙ, r̈, r⃛).
        mentors
            ``(N, n+1)`` mentor indices of the current DNN, -1 where none.
        roles
            ``(N,)`` current role codes.
        alive
            ``(N,)`` bool.
        t, beta
            Mission time (s) and schedule value β(t).
        """
        cfg, n, k, N = self.config, self.dim, self.config.k_neighbors, self.n_agents
        lam, scale = self.lam, self.scale
        r, v, a, j = (x[:, :n] for x in chain_state(state, params))
        vel_scale = 0.25 * lam * scale  # peak speed of a move of size L (docs/model.md)
        parts = [
            (r - self.center) / scale,
            v / vel_scale,
            a / (0.15 * lam**2 * scale),
            j / (0.2 * lam**3 * scale),
        ]
        has = mentors[:, 0] >= 0
        safe = np.where(mentors >= 0, mentors, np.arange(N)[:, None])
        rel = (r[safe] - r[:, None, :]) / scale
        rel[~has] = 0.0
        parts += [rel.reshape(N, -1), has[:, None].astype(float)]
        neigh = np.zeros((N, 2 * k * n))
        live = frame.live
        if k and len(live) > 1:
            kk = min(k, len(live) - 1)
            _, idx = frame.tree.query(r, k=kk + 1)  # type: ignore[union-attr]
            idx = live[np.atleast_2d(idx)[:, 1:]]
            dpos = (r[idx] - r[:, None, :]) / scale
            dvel = (v[idx] - v[:, None, :]) / vel_scale
            block = np.concatenate([dpos, dvel], axis=2).reshape(N, -1)
            neigh[:, : block.shape[1]] = block
        parts.append(neigh)
        # Targets sensed by each agent: one sparse distance query between the two trees.
        counts = np.zeros(N)
        sums = np.zeros((N, n))
        if frame.tree is not None:
            pairs = self.sample_tree.sparse_distance_matrix(
                frame.tree, cfg.sensing_radius, output_type="ndarray"
            )
            owner = live[pairs["j"]]
            counts = np.bincount(owner, minlength=N).astype(float)
            sensed = self.targets[pairs["i"]]
            sums = np.stack(
                [np.bincount(owner, weights=sensed[:, d], minlength=N) for d in range(n)], axis=1
            )
        centroid = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], r)
        parts += [(centroid - r) / cfg.sensing_radius, (counts / self.max_density)[:, None]]
        parts.append(np.tile(self._phase(t, beta), (N, 1)))
        parts.append(np.eye(N_ROLES)[roles])
        obs = np.clip(np.concatenate(parts, axis=1), -OBS_BOUND, OBS_BOUND).astype(np.float32)
        obs[~alive] = 0.0
        return obs

    def global_state(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        roles: np.ndarray,
        t: float,
        beta: float,
    ) -> np.ndarray:
        """``(state_size,)`` float32: every agent's normalized position, velocity, role; τ, β."""
        n = self.dim
        vel_scale = 0.25 * self.lam * self.scale
        feats = np.concatenate(
            [
                (positions[:, :n] - self.center) / self.scale,
                velocities[:, :n] / vel_scale,
                np.eye(N_ROLES)[roles],
            ],
            axis=1,
        ).ravel()
        out = np.concatenate([feats, self._phase(t, beta)])
        return np.clip(out, -OBS_BOUND, OBS_BOUND).astype(np.float32)
