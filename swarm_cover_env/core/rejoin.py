"""The rejoin rule: set points that the DNN leaves outside the zone after ``t_f`` fly back to D.

The DNN transport ends at ``t_f`` (the schedule β of eq. (18) reaches 1). After it, the set
point ``r_d`` of a cooperative agent stays outside the zone only when a mentor stopped or
crashed without being known as uncooperative: the barycentric combination of eq. (2) keeps
pulling the mentee out. Such an agent is *stranded*; the rule moves its set point to

    ``r_d + u · min(‖g − r_d‖, v · (t − t_f))``

with ``g`` the sample of D nearest to ``r_d``, ``u`` the unit vector toward it and ``v`` the
rejoin speed: the set point leaves ``r_d`` at a bounded speed and stops at D. The rule needs
the agent's own DNN set point and D, which every agent has in the paper's setting, and it
changes nothing while the DNN's set points are in the zone (without faults, or with known
ones).

Two places use it: the ``dnn-lloyd-rejoin`` teacher (baselines) applies it to its own agents,
and ``EpisodeConfig.rejoin_speed > 0`` makes it part of the world: every cooperative agent's
reference (what the DNN flyer tracks, what residual policies correct) is the rejoined one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from swarm_cover_env.core.validation import check_positive
from swarm_cover_env.core.zones import TargetZone, zone_groups

__all__ = ["REJOIN_SPEED", "RejoinRule"]

REJOIN_SPEED = 4.0  # m/s: the teacher's; about a third of the transport's peak speed in paper-s1


class RejoinRule:
    """The rejoin rule for B swarms, each with its zone and target samples D.

    Parameters
    ----------
    zones
        B target zones (membership without margin decides who is stranded).
    targets
        B sample arrays ``(M_b, n)`` of D (m).
    speed
        Rejoin speed v (m/s), > 0.

    Raises
    ------
    ValueError
        If the sequences differ in length, a sample array is empty or not ``(M, n)`` with
        the zones' n, or the speed is not positive and finite.
    """

    def __init__(
        self,
        zones: Sequence[TargetZone],
        targets: Sequence[np.ndarray],
        speed: float = REJOIN_SPEED,
    ) -> None:
        if len(zones) != len(targets) or not len(zones):
            raise ValueError(
                "zones and targets must be equally many (>= 1), got "
                f"{len(zones)} and {len(targets)}"
            )
        check_positive(speed, "rejoin speed")
        self.speed = float(speed)
        self.dim = zones[0].dim
        self.targets = [np.asarray(t, dtype=np.float64) for t in targets]
        for b, samples in enumerate(self.targets):
            if samples.ndim != 2 or samples.shape[1] != self.dim or not len(samples):
                raise ValueError(
                    f"targets[{b}] must be a non-empty (M, {self.dim}) array, got {samples.shape}"
                )
        self._groups = zone_groups(list(zones))
        self._trees: dict[int, cKDTree] = {}  # built on first use: stranding is rare

    def stranded(
        self, reference: np.ndarray, candidates: np.ndarray, late: np.ndarray
    ) -> np.ndarray:
        """``(B, N)`` bool: candidates whose set point lies outside their zone after ``t_f``.

        Parameters
        ----------
        reference
            ``(B, N, n)`` DNN set points (m); extra trailing coordinates are ignored.
        candidates
            ``(B, N)`` bool, the agents the rule may move (cooperative, alive).
        late
            ``(B,)`` ``t − t_f`` of each swarm (s); only swarms with ``late > 0`` strand agents.
        """
        late = np.asarray(late, dtype=np.float64)
        out = np.zeros(candidates.shape, dtype=bool)
        if not np.any(late > 0):
            return out
        points = reference[..., : self.dim]
        inside = np.zeros(candidates.shape, dtype=bool)
        for zone, swarms in self._groups:  # distinct zones, usually one
            inside[swarms] = zone.contains(points[swarms])
        return candidates & ~inside & (late > 0)[:, None]

    def set_points(
        self, reference: np.ndarray, stranded: np.ndarray, late: np.ndarray
    ) -> np.ndarray:
        """``(B, N, n)`` copy of ``reference`` with the stranded agents' set points moved to D.

        ``reference (B, N, n)`` (m, n the zones' dimension), ``stranded (B, N)`` bool (from
        :meth:`stranded`), ``late (B,)`` seconds past ``t_f``.
        """
        out = np.array(reference[..., : self.dim], dtype=np.float64)
        for b in np.flatnonzero(stranded.any(axis=1)):  # swarms with stranded agents, rare
            rows = stranded[b]
            samples = self.targets[b]
            if b not in self._trees:
                self._trees[b] = cKDTree(samples)
            _, nearest = self._trees[b].query(out[b, rows])
            gap = samples[nearest] - out[b, rows]
            distance = np.linalg.norm(gap, axis=1, keepdims=True)
            travel = np.minimum(distance, self.speed * late[b])
            out[b, rows] = out[b, rows] + gap * (travel / np.maximum(distance, 1e-12))
        return out
