"""Pure metrics of positions, zones, samples and networks (paper Section VII).

All functions take positions with any leading batch axes ``(..., N, d)``; for planar missions
(2D zone, 3D positions) only x-y enter zone tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from swarm_cover_env.core.zones import TargetZone

__all__ = [
    "DEFAULT_MARGIN",
    "collision_pairs",
    "converged",
    "convergence_rate",
    "coverage_cost",
    "final_error",
    "min_separation",
    "path_length",
    "time_to_rate",
    "tracking_error",
    "wasserstein2",
]

DEFAULT_MARGIN = 0.1  # the paper's 10 % margin beyond the zone border


def _planar(positions: np.ndarray, dim: int) -> np.ndarray:
    return np.asarray(positions, dtype=np.float64)[..., :dim]


def converged(positions: Any, zone: TargetZone, margin: float = DEFAULT_MARGIN) -> np.ndarray:
    """Whether each agent lies in the zone scaled by ``1 + margin`` (the paper's rule).

    Parameters
    ----------
    positions
        ``(..., N, d)`` positions, d >= zone.dim (extra axes such as altitude are ignored).
    zone
        Target zone.
    margin
        Relative enlargement about the zone centre (0.1 = the paper's 10 %).

    Returns
    -------
    numpy.ndarray
        ``(..., N)`` bool.
    """
    return zone.contains(_planar(positions, zone.dim), margin=margin)


def convergence_rate(
    positions: Any,
    zone: TargetZone,
    cooperative: Any,
    margin: float = DEFAULT_MARGIN,
) -> np.ndarray:
    """Fraction of cooperative agents converged (uncooperative ones excluded, paper Sec. VII).

    Parameters
    ----------
    positions
        ``(..., N, d)`` positions.
    zone
        Target zone.
    cooperative
        ``(N,)`` bool mask or index array of ``V_c`` (or ``(..., N)`` masks per env).
    margin
        Margin as in :func:`converged`.

    Returns
    -------
    numpy.ndarray
        ``(...)`` rates in [0, 1] (NaN-free: an empty V_c gives 1).

    Raises
    ------
    ValueError
        If the mask does not match N.
    """
    inside = converged(positions, zone, margin)
    n_agents = inside.shape[-1]
    mask = np.asarray(cooperative)
    if mask.dtype != bool:
        full = np.zeros(n_agents, dtype=bool)
        full[mask.astype(np.int64)] = True
        mask = full
    if mask.shape[-1] != n_agents:
        raise ValueError(f"cooperative has {mask.shape[-1]} entries, positions have {n_agents}")
    count = mask.sum(axis=-1)
    hits = (inside & mask).sum(axis=-1)
    return np.where(count > 0, hits / np.maximum(count, 1), 1.0)


def final_error(positions: Any, final_positions: Any) -> np.ndarray:
    """``‖r_i − p_i‖`` per agent, ``(..., N)`` (m); uses the first n axes of ``positions``."""
    p = np.asarray(final_positions, dtype=np.float64)
    return np.linalg.norm(_planar(positions, p.shape[-1]) - p, axis=-1)


def tracking_error(positions: Any, setpoints: Any) -> np.ndarray:
    """``‖r_i − s_i(t)‖`` per agent, ``(..., N)`` (m)."""
    s = np.asarray(setpoints, dtype=np.float64)
    return np.linalg.norm(_planar(positions, s.shape[-1]) - s, axis=-1)


def min_separation(positions: Any) -> np.ndarray:
    """Smallest inter-agent distance of each swarm, ``(...)`` (m), by a k-d tree per swarm."""
    pos = np.asarray(positions, dtype=np.float64)
    flat = pos.reshape(-1, *pos.shape[-2:])
    out = np.empty(len(flat))
    for k, swarm in enumerate(flat):
        dist, _ = cKDTree(swarm).query(swarm, k=2)
        out[k] = dist[:, 1].min()
    return out.reshape(pos.shape[:-2])


def time_to_rate(times: Any, rates: Any, level: float = 0.9) -> np.ndarray:
    """First time at which the rate reaches ``level`` (s), NaN where it never does.

    Parameters
    ----------
    times
        ``(F,)`` times.
    rates
        ``(F, ...)`` rates over time.
    level
        Threshold in [0, 1].
    """
    t = np.asarray(times, dtype=np.float64)
    r = np.asarray(rates, dtype=np.float64)
    reached = r >= level - 1e-12
    first = np.argmax(reached, axis=0)
    return np.where(reached.any(axis=0), t[first], np.nan)


def coverage_cost(positions: Any, samples: Any) -> float:
    """Lloyd (CVT) energy ``H = mean_d min_i ‖d − r_i‖²`` of the target samples (m²).

    ``positions (N, d)`` with d >= n (extra axes ignored), ``samples (M, n)``. Divide by the
    value at t = 0 for a normalized cost.

    Raises
    ------
    ValueError
        If there are no agents or no samples.
    """
    pts = np.asarray(samples, dtype=np.float64)
    pos = _planar(positions, pts.shape[-1])
    if len(pos) == 0 or len(pts) == 0:
        raise ValueError("coverage_cost needs at least one agent and one sample")
    dist, _ = cKDTree(pos).query(pts)
    return float(np.mean(dist**2))


def wasserstein2(
    positions: Any,
    samples: Any,
    rng: np.random.Generator | None = None,
    max_points: int = 800,
) -> float:
    """Wasserstein-2 distance (m) between the agents and the target samples, equal masses.

    Both sets are uniform empirical measures. With N agents and M samples, each agent is
    replicated k = max(1, min(M, max_points) // N) times and N·k samples are drawn without
    replacement (seeded), then the exact optimal matching of the two equal-size sets is found
    with ``scipy.optimize.linear_sum_assignment``. It is exact when M = N·k (e.g. M = N) and an
    unbiased subsample estimate otherwise.

    Raises
    ------
    ValueError
        If either set is empty.
    """
    pts = np.asarray(samples, dtype=np.float64)
    pos = _planar(positions, pts.shape[-1])
    if len(pos) == 0 or len(pts) == 0:
        raise ValueError("wasserstein2 needs non-empty point sets")
    rng = rng or np.random.default_rng(0)
    k = max(1, min(len(pts), max_points) // len(pos))
    size = len(pos) * k
    if size > len(pts):
        chosen = rng.choice(len(pts), size=size, replace=True)
    elif size == len(pts):
        chosen = np.arange(len(pts))
    else:
        chosen = rng.choice(len(pts), size=size, replace=False)
    left = np.repeat(pos, k, axis=0)
    right = pts[chosen]
    cost = np.sum((left[:, None, :] - right[None, :, :]) ** 2, axis=2)
    rows, cols = linear_sum_assignment(cost)
    return float(np.sqrt(cost[rows, cols].mean()))


def path_length(trajectory: Any) -> np.ndarray:
    """Length of each agent's path (m) from positions ``(F, N, d)`` sampled in time, ``(N,)``."""
    traj = np.asarray(trajectory, dtype=np.float64)
    return np.linalg.norm(np.diff(traj, axis=0), axis=-1).sum(axis=0)


def collision_pairs(trajectory: Any, distance: float) -> int:
    """Number of distinct agent pairs that ever come closer than ``distance`` (m).

    ``trajectory (F, N, d)``: positions over time.
    """
    traj = np.asarray(trajectory, dtype=np.float64)
    seen: set[tuple[int, int]] = set()
    for frame in traj:
        pairs = cKDTree(frame).query_pairs(distance, output_type="ndarray")
        seen.update(map(tuple, pairs.tolist()))
    return len(seen)
