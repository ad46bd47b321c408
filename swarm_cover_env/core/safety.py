"""A minimal pairwise-separation safety filter on desired positions (docs/design.md, "Separation").

The tracking law (paper eq. (29)) drives each quadcopter toward its desired position; if two
desired positions are closer than the safety distance, the agents will be too. The filter
returns desired positions that are at least ``distance`` apart wherever it can, changing them
as little as it can: a projected Jacobi relaxation of the constraints
``‖q_i − q_j‖ >= distance`` (position-based dynamics). Each sweep finds the violating pairs
with one k-d tree over every swarm of the batch (swarms are shifted apart so that no pair
crosses two swarms), moves both agents of a pair apart along their line by half the deficit
(the whole deficit when the other agent is fixed), averages the corrections of an agent over
its pairs, and repeats. No per-agent Python loop; the cost of a sweep is that of one k-d tree
query. Fixed agents (world-driven: faulty, overridden) are obstacles the others avoid.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import expm
from scipy.spatial import cKDTree

from swarm_cover_env.core.validation import as_finite_array, check_positive

__all__ = [
    "SAFETY_BUFFER",
    "SAFETY_ITERATIONS",
    "PredictiveSeparation",
    "close_pairs",
    "pair_threshold",
    "safety_filter",
    "separate_flat",
    "separation_pushes",
]

SAFETY_ITERATIONS = 8  # sweeps per call: corrections shrink geometrically, 8 leave < 1 cm here
# The filter separates predicted positions by distance + buffer (m): the prediction holds the
# desired position over the horizon, which the next filter calls then change.
SAFETY_BUFFER = 0.5
BUFFER_MOTION = 0.5  # m: an agent with this much motion ahead (or more) keeps the whole buffer
# Look-ahead times in units of the closed loop's time constant 1/λ (1 to 3 s at λ = 2).
HORIZON_POLES = (2.0, 3.0, 4.0, 6.0)
SWERVE = 0.5  # share of a push turned sideways (keep-right), see separate_flat
MAX_REFERENCE_RATE = 20.0  # m/s per axis; a faster change of r_d is a jump (rebuild), not motion


def close_pairs(
    points: np.ndarray,
    distance: float,
    shift: np.ndarray | None = None,
    extra: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``i < j`` of ``points (K, d)`` closer than their threshold, in lexicographic order.

    The threshold of a pair is ``distance``, plus ``max(extra_i, extra_j)`` when ``extra``
    ``(K,)`` is given. A k-d tree finds candidates (on ``points + shift`` when swarms are
    shifted apart) with a slightly larger radius; membership is then decided on the exact
    distances of the unshifted points and the pairs are sorted, so the result (and every sum
    over it) does not depend on the tree, the shift or the other swarms of a batch: batched
    equals single, bit for bit.
    """
    probe = points if shift is None else points + shift
    reach = distance + (0.0 if extra is None else float(np.max(extra, initial=0.0)))
    pairs = cKDTree(probe).query_pairs(reach + 1e-6, output_type="ndarray")
    if len(pairs) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    i, j = pairs.min(axis=1), pairs.max(axis=1)
    gap = points[i] - points[j]
    limit = pair_threshold(distance, i, j, extra)
    keep = np.einsum("kd,kd->k", gap, gap) < limit * limit
    i, j = i[keep], j[keep]
    order = np.lexsort((j, i))
    return i[order], j[order]


def pair_threshold(
    distance: float, i: np.ndarray, j: np.ndarray, extra: np.ndarray | None
) -> float | np.ndarray:
    """``distance + max(extra_i, extra_j)`` per pair (just ``distance`` without ``extra``).

    The larger margin counts: a moving agent keeps its whole buffer against one at rest.
    """
    return distance if extra is None else distance + np.maximum(extra[i], extra[j])


def separation_pushes(
    pos: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    movable: np.ndarray,
    goal: float | np.ndarray,
    swerve: float = 0.0,
    priority: np.ndarray | None = None,
) -> np.ndarray:
    """One Jacobi sweep of the pairwise constraints ``‖x_i − x_j‖ >= goal``, as moves ``(K, d)``.

    ``goal`` is one distance or one per pair.

    Each pair ``(i[k], j[k])`` (closer than ``goal``, at least one movable) is pushed apart
    along its line by its deficit: half each when both move, all on the movable one otherwise;
    coincident points get a fixed direction per pair (deterministic). ``swerve`` turns that
    share of each push by 90° in the horizontal plane, the same way for both agents of a pair
    (a keep-right rule). With ``priority (K,)``, of two movable agents the one of lower
    priority takes the whole push (equal priorities share it). An agent moves by the mean of its
    pushes; fixed agents do not move.
    """
    diff = pos[i] - pos[j]
    dist = np.linalg.norm(diff, axis=1)
    coincident = dist < 1e-9
    if np.any(coincident):
        # No separating line: a fixed direction per pair keeps the result deterministic.
        angle = (i[coincident] * 2.399963229728653 + j[coincident]) % (2 * np.pi)
        diff[coincident] = 0.0
        diff[coincident, 0], diff[coincident, 1] = np.cos(angle), np.sin(angle)
        dist[coincident] = 1.0
    unit = diff / dist[:, None]
    if swerve:
        unit[:, 0] -= swerve * (diff[:, 1] / dist)
        unit[:, 1] += swerve * (diff[:, 0] / dist)
    need = goal - np.where(coincident, 0.0, dist)
    both = movable[i] & movable[j]
    share_i = np.where(both, 0.5, movable[i].astype(np.float64))
    share_j = np.where(both, 0.5, movable[j].astype(np.float64))
    if priority is not None:
        lower, higher = priority[i] < priority[j], priority[i] > priority[j]
        share_i = np.where(both & lower, 1.0, np.where(both & higher, 0.0, share_i))
        share_j = np.where(both & higher, 1.0, np.where(both & lower, 0.0, share_j))
    push = np.zeros_like(pos)
    hits = np.zeros(len(pos))
    np.add.at(push, i, (share_i * need)[:, None] * unit)
    np.add.at(push, j, -(share_j * need)[:, None] * unit)
    np.add.at(hits, i, share_i > 0)
    np.add.at(hits, j, share_j > 0)
    return push / np.maximum(hits, 1.0)[:, None]


def separate_flat(
    points: np.ndarray,
    env_index: np.ndarray,
    distance: float,
    fixed: np.ndarray | None = None,
    iterations: int = SAFETY_ITERATIONS,
    swerve: float = 0.0,
    extra: np.ndarray | None = None,
    priority: np.ndarray | None = None,
) -> np.ndarray:
    """Separate ``points (K, d)`` of several swarms (``env_index (K,)``) to ``distance`` apart.

    Parameters
    ----------
    points
        ``(K, d)`` desired positions (m), any number of swarms stacked.
    env_index
        ``(K,)`` int swarm of each point; points of different swarms never interact.
    distance
        Safety distance (m), > 0.
    fixed
        ``(K,)`` bool, points that do not move (others keep away from them).
    iterations
        Largest number of sweeps; it stops early when no pair is left.
    extra
        ``(K,)`` optional per-point margins (m): a pair must be ``distance`` plus the larger of
        its two margins apart.
    priority
        ``(K,)`` optional: of two movable points, the lower priority gives way.
    swerve
        Share of each push turned 90° in the horizontal plane (both agents of a pair turn the
        same way about their line, as a keep-right rule): without it an agent heading straight
        for a fixed one is only pushed back and never passes it.

    Returns
    -------
    numpy.ndarray
        ``(K, d)`` filtered positions (a new array; the input is not changed).
    """
    pos = np.array(points, dtype=np.float64)
    if len(pos) < 2:
        return pos
    movable = np.ones(len(pos), dtype=bool) if fixed is None else ~np.asarray(fixed, dtype=bool)
    low = pos.min(axis=0)
    width = float(np.ptp(pos[:, 0])) + 4.0 * distance + 1.0
    shift = np.zeros_like(pos)
    shift[:, 0] = np.asarray(env_index, dtype=np.float64) * width - low[0]
    goal = distance * (1 + 1e-6)
    for _ in range(iterations):
        i, j = close_pairs(pos, goal, shift, extra)
        keep = movable[i] | movable[j]
        i, j = i[keep], j[keep]
        if len(i) == 0:
            break
        pos += separation_pushes(
            pos, i, j, movable, pair_threshold(goal, i, j, extra), swerve, priority
        )
    return pos


def safety_filter(
    desired: Any,
    distance: float,
    fixed: Any = None,
    iterations: int = SAFETY_ITERATIONS,
) -> np.ndarray:
    """Desired positions of B swarms moved apart to ``distance`` (see the module docstring).

    Parameters
    ----------
    desired
        ``(B, N, d)`` or ``(N, d)`` desired positions (m).
    distance
        Safety distance (m), > 0.
    fixed
        Optional bool mask of the same leading shape: agents that do not move.
    iterations
        Largest number of relaxation sweeps, >= 1.

    Returns
    -------
    numpy.ndarray
        Filtered positions, the shape of ``desired``.

    Raises
    ------
    ValueError
        On non-finite positions, a non-positive distance, a mask of the wrong shape or
        ``iterations < 1``.
    """
    arr = as_finite_array(desired, "desired")
    if arr.ndim not in (2, 3) or arr.shape[-1] not in (2, 3):
        raise ValueError(
            f"desired must be (N, d) or (B, N, d) with d = 2 or 3, got shape {arr.shape}"
        )
    check_positive(distance, "distance")
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"iterations must be a whole number >= 1, got {iterations!r}")
    batch = arr.reshape(-1, *arr.shape[-2:])
    mask = None
    if fixed is not None:
        mask = np.asarray(fixed, dtype=bool)
        if mask.shape != arr.shape[:-1]:
            raise ValueError(f"fixed must have shape {arr.shape[:-1]}, got {mask.shape}")
        mask = mask.reshape(-1)
    env_index = np.repeat(np.arange(len(batch)), batch.shape[1])
    out = separate_flat(batch.reshape(-1, arr.shape[-1]), env_index, distance, mask, iterations)
    return out.reshape(arr.shape)


class PredictiveSeparation:
    """The flight-time safety filter of the simulator: separation of predicted positions.

    Under the tracking law (paper eq. (29)) with a desired position ``r_d`` held, the error
    ``e = r − r_d`` of each axis follows the closed-loop chain with four poles at −λ, so the
    position after a horizon h is ``r̂ = r_d + φ·(e, ṙ, r̈, r⃛)`` with ``φ`` the first row of
    ``exp(A h)`` (A the chain's companion matrix): linear in ``r_d`` with gain
    ``g = 1 − φ_0``. A filter on desired positions alone ignores that the agents lag them by
    seconds; this one separates the *predicted* positions ``r̂`` to ``distance + buffer``
    with :func:`separate_flat` and maps the change back, ``r_d' = r_d + (r̂' − r̂)/g``. The
    horizon is ``HORIZON_POLES/λ`` (2 s at λ = 2: long enough for the chain to respond).

    Parameters
    ----------
    distance
        Safety distance (m), > 0.
    lam
        Closed-loop pole λ (1/s) of the position chain.
    buffer
        Extra distance (m) kept between predicted positions.
    near_horizon
        When > 0, one more look-ahead (s), shorter than the standard ``HORIZON_POLES/λ``
        (1 s at λ = 2): two agents whose set points lie on each other's side close at several
        m/s and cross within the shortest standard look-ahead, so their predicted positions
        there are already past each other and the filter lets go as they pass. Separating
        the positions predicted ``near_horizon`` ahead (applied last, with the little
        authority a desired position has over so short a time) keeps them apart. 0: the
        standard horizons only.

    Raises
    ------
    ValueError
        On a non-positive distance or pole, or a negative buffer or near horizon.
    """

    def __init__(
        self,
        distance: float,
        lam: float,
        buffer: float = SAFETY_BUFFER,
        near_horizon: float = 0.0,
    ) -> None:
        check_positive(distance, "distance")
        check_positive(lam, "lam")
        check_positive(buffer, "buffer", allow_zero=True)
        check_positive(near_horizon, "near_horizon", allow_zero=True)
        self.distance = float(distance)
        self.buffer = float(buffer)
        horizons = np.asarray(HORIZON_POLES, dtype=np.float64) / lam
        if near_horizon > 0:
            horizons = np.append(horizons, float(near_horizon))
        self.horizons = horizons
        companion = np.zeros((4, 4))
        companion[[0, 1, 2], [1, 2, 3]] = 1.0
        companion[3] = [-(lam**4), -4 * lam**3, -6 * lam**2, -4 * lam]
        self.phi = np.stack([expm(companion * h)[0] for h in self.horizons])  # (H, 4)
        self.gain = 1.0 - self.phi[:, 0]
        # Response at each horizon to a unit ramp of r_d: the integral of the step response.
        self.ramp = np.empty(len(self.horizons))
        for k, h in enumerate(self.horizons):
            grid = np.linspace(0.0, h, 201)
            step = np.array([1.0 - expm(companion * s)[0, 0] for s in grid])
            self.ramp[k] = float(np.trapezoid(step, grid))
        self.reset()

    def reset(self) -> None:
        """Forget the desired positions seen so far (after a network change: no rate across it)."""
        self._last: np.ndarray | None = None
        self._last_t = -np.inf
        self._rate: np.ndarray | None = None

    def __call__(
        self,
        desired: np.ndarray,
        chain: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        env_index: np.ndarray,
        fixed: np.ndarray | None = None,
        t: float | None = None,
        priority: np.ndarray | None = None,
    ) -> np.ndarray:
        """Filtered desired positions ``(K, d)``.

        The desired positions move (a mentee's follows its mentors): their rate, by finite
        differences between calls at increasing ``t``, enters the prediction through the ramp
        response (clipped to :data:`MAX_REFERENCE_RATE` so a jump does not count as motion).

        Parameters
        ----------
        desired
            ``(K, d)`` desired positions (m), before filtering (d = 2 in planar missions).
        chain
            ``(r, ṙ, r̈, r⃛)``, each ``(K, d)``: the agents' chain states.
        env_index
            ``(K,)`` swarm of each agent.
        fixed
            ``(K,)`` bool, agents whose desired position is kept (world-driven).
        priority
            ``(K,)``: of two agents, the lower priority gives way (the simulator ranks leaders
            above followers: the formation's frame is not pushed out of the zone).
        t
            Time of the call (s); None: no rate term.
        """
        r, v, a, j = chain
        rate = None
        if t is not None:
            fresh = self._last is not None and self._last.shape == desired.shape
            if fresh and t > self._last_t:
                step = (desired - self._last) / (t - self._last_t)
                self._rate = np.clip(step, -MAX_REFERENCE_RATE, MAX_REFERENCE_RATE)
            if t > self._last_t:
                self._last, self._last_t = desired.copy(), t
            if self._rate is not None and self._rate.shape == desired.shape:
                rate = self._rate
        out = np.array(desired, dtype=np.float64)
        # The buffer covers prediction errors, which vanish with the motion still ahead of an
        # agent (its predicted displacement at the longest horizon): agents settled at their
        # separated final positions are left alone.
        far = int(np.argmax(self.horizons))
        phi = self.phi[far]
        ahead = (phi[0] - 1.0) * (r - out) + phi[1] * v + phi[2] * a + phi[3] * j + (out - r)
        if rate is not None:
            ahead += self.ramp[far] * rate
        margin = self.buffer * np.clip(np.linalg.norm(ahead, axis=1) / BUFFER_MOTION, 0.0, 1.0)
        # Longest horizon first: it has the most authority (largest gain); shorter horizons
        # then catch crossings that the long look-ahead passes over.
        for k in np.argsort(-self.horizons):
            phi = self.phi[k]
            predicted = out + phi[0] * (r - out) + phi[1] * v + phi[2] * a + phi[3] * j
            if rate is not None:
                predicted += self.ramp[k] * rate
            moved = separate_flat(
                predicted,
                env_index,
                self.distance,
                fixed,
                swerve=SWERVE,
                extra=margin,
                priority=priority,
            )
            out += (moved - predicted) / self.gain[k]
        return out
