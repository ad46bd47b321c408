"""The Scenario record: a transport problem as plain data (paper Sections III-IV).

A :class:`Scenario` holds the initial positions ``a_i`` of the team, the finite target set ``D``
(paper Section IV), the zone it samples, and the indices of the uncooperative agents ``V_u``
(paper Section III-B). Nothing here knows about the DNN; :mod:`~swarm_cover_env.core.transport`
turns a scenario into a transport network. Named scenarios are in
:mod:`~swarm_cover_env.core.registry`, scenario files in
:mod:`~swarm_cover_env.core.scenario_files`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm_cover_env.core.validation import as_finite_array, as_index_array, check_positive
from swarm_cover_env.core.world import WorldConfig
from swarm_cover_env.core.zones import TargetZone

__all__ = ["DEFAULT_ALTITUDE", "Scenario", "pick_uncooperative"]

DEFAULT_ALTITUDE = 10.0  # m, common altitude h of planar missions (docs/design.md, "Frames")


@dataclass(frozen=True, eq=False)
class Scenario:
    """A transport problem as data.

    Attributes
    ----------
    name
        Scenario name.
    positions
        ``(N, n)`` float64 initial positions ``a_i`` (m).
    targets
        ``(M, n)`` float64 target samples ``D`` (m).
    zone
        The :class:`TargetZone` the samples were drawn from (for convergence with a margin).
    uncooperative
        Sorted indices of ``V_u`` (paper Section III-B), empty for full cooperation.
    altitude
        Common altitude h of a planar mission (m); unused in 3D.
    description
        One line for tables and plots.
    world
        The world the scenario is flown in by default
        (:class:`~swarm_cover_env.core.world.WorldConfig`; a scenario file's ``[world]``
        table). A configured world that is not the ideal one replaces it as a whole.
    """

    name: str
    positions: np.ndarray
    targets: np.ndarray
    zone: TargetZone
    uncooperative: tuple[int, ...] = ()
    altitude: float = DEFAULT_ALTITUDE
    description: str = ""
    world: WorldConfig = field(default_factory=WorldConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.world, WorldConfig):
            raise TypeError(f"world must be a WorldConfig, got {type(self.world).__name__}")
        positions = as_finite_array(self.positions, "positions", ndim=2, last_dim=(2, 3))
        targets = as_finite_array(self.targets, "targets", ndim=2, last_dim=positions.shape[1])
        if self.zone.dim != positions.shape[1]:
            raise ValueError(f"zone is {self.zone.dim}D but positions are {positions.shape[1]}D")
        unc = as_index_array(self.uncooperative, "uncooperative", len(positions))
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "targets", targets)
        object.__setattr__(self, "uncooperative", tuple(int(i) for i in unc))
        check_positive(self.altitude, "altitude")

    @property
    def dim(self) -> int:
        """Dimension n of the motion space (2 or 3)."""
        return int(self.positions.shape[1])

    @property
    def n_agents(self) -> int:
        """Team size N."""
        return int(self.positions.shape[0])

    @property
    def target_center(self) -> np.ndarray:
        """``a_tc``: the mean of the target samples (docs/design.md, "Core"), ``(n,)``."""
        return self.targets.mean(axis=0)


def pick_uncooperative(
    positions: np.ndarray,
    n_boundary: int,
    target_center: np.ndarray,
    count: int,
    rng: np.random.Generator,
) -> tuple[int, ...]:
    """Choose ``count`` uncooperative agents among interior agents, never the would-be core.

    Parameters
    ----------
    positions
        ``(N, n)`` formation whose first ``n_boundary`` rows are the boundary agents.
    n_boundary
        Number of boundary agents (excluded from the draw).
    target_center
        ``(n,)`` mean of the target samples; the interior agent nearest to it becomes the
        core leader (docs/design.md, "Core") and is never drawn.
    count
        Number of uncooperative agents.
    rng
        Generator of the draw.

    Returns
    -------
    tuple of int
        Sorted agent indices.

    Raises
    ------
    ValueError
        If fewer than ``count`` interior non-core agents exist.
    """
    interior = np.arange(n_boundary, len(positions))
    if count == 0:
        return ()
    if len(interior) == 0:
        raise ValueError(
            f"n_uncooperative={count} needs interior agents; the formation has none "
            f"({len(positions)} agents, all on the boundary)"
        )
    core = interior[np.argmin(np.linalg.norm(positions[interior] - target_center, axis=1))]
    pool = interior[interior != core]
    if count > len(pool):
        raise ValueError(
            f"n_uncooperative={count} exceeds the {len(pool)} eligible interior agents"
        )
    return tuple(sorted(int(i) for i in rng.choice(pool, size=count, replace=False)))
