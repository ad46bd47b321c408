"""Initial formations, target zones and their samples, and the named scenarios.

A :class:`Scenario` is plain data: the initial positions ``a_i`` of the team, the finite target
set ``D`` (paper Section IV), the zone it samples, and the indices of the uncooperative agents
``V_u`` (paper Section III-B). Nothing here knows about the DNN; :mod:`swarm_cover_env.transport`
turns a scenario into a transport network.

Named scenarios (``make_scenario(name, seed)``):

=============  ===  =====================  ======================================  ========
name           dim  formation              target zone                             V_u
=============  ===  =====================  ======================================  ========
paper-s1       2    95 agents, 16-gon      disc r=20 m at (8, 5), 1 m grid         0
paper-s2       2    100 agents, 14-gon     disc r=20 m at (8, 5), 1 m grid         5
paper-3d       3    80 agents, icosahedron ball r=15 m at (5, 3, 62), 2 m grid     0
paper-3d-u     3    80 agents, icosahedron ball r=15 m at (5, 3, 62), 2 m grid     4
small          2    20 agents, 8-gon       disc r=8 m at (2, 1), 1 m grid          0
small-faulty   2    24 agents, 8-gon       disc r=8 m at (2, 1), 1 m grid          2
=============  ===  =====================  ======================================  ========

The paper-s* geometry follows ``shared/docs/paper-decisions.md`` items 18-19: boundary agents on a
regular polygon of radius 50 m, interior agents Poisson-disk sampled (minimum separation 4 m,
kept 2 m inside the edges). The 3D formations are centred 60 m above the ground (z = 0), so
every agent starts airborne. A scenario can also be loaded from a TOML file, see
:func:`load_scenario_file`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull
from scipy.stats import qmc

from swarm_cover_env._validation import as_finite_array, as_index_array, check_positive

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised only on Python 3.10
    import tomli as tomllib

__all__ = [
    "Ball",
    "Box",
    "ConvexPolygon",
    "Disc",
    "Ellipse",
    "Polygon",
    "Scenario",
    "TargetZone",
    "available_scenarios",
    "l_shape",
    "load_scenario_file",
    "make_scenario",
    "polygon_formation",
    "polytope_formation",
    "star",
]

DEFAULT_ALTITUDE = 10.0  # m, common altitude h of planar missions (paper-decisions item 17)


# --------------------------------------------------------------------------------------------
# Target zones
# --------------------------------------------------------------------------------------------
class TargetZone:
    """Base class of target zones: a closed region of R^n with a centre.

    Subclasses implement :meth:`_contains_unscaled`; :meth:`contains` adds the margin, which is a
    homothety about :attr:`center` (the paper's "10 % margin": margin=0.1 scales the zone by 1.1).
    """

    dim: int
    center: np.ndarray

    def _contains_unscaled(self, points: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box ``(low, high)`` of the zone, each ``(n,)`` in metres."""
        raise NotImplementedError

    def contains(self, points: Any, margin: float = 0.0) -> np.ndarray:
        """Whether each point lies in the zone scaled by ``1 + margin`` about its centre.

        Parameters
        ----------
        points
            ``(..., n)`` positions in metres.
        margin
            Relative enlargement, >= 0 (0.1 is the paper's 10 % margin).

        Returns
        -------
        numpy.ndarray
            ``(...,)`` bool.

        Raises
        ------
        ValueError
            If ``points`` has the wrong last dimension or is not finite, or ``margin`` < 0.
        """
        pts = as_finite_array(points, "points", last_dim=self.dim)
        scale = 1.0 + check_positive(margin, "margin", allow_zero=True)
        flat = pts.reshape(-1, self.dim)
        inside = self._contains_unscaled(self.center + (flat - self.center) / scale)
        return inside.reshape(pts.shape[:-1])

    def grid_samples(self, spacing: float) -> np.ndarray:
        """Samples of the zone on a regular grid of ``spacing`` metres aligned with the centre.

        Returns
        -------
        numpy.ndarray
            ``(M, n)`` float64 points inside the zone, in lexicographic grid order.

        Raises
        ------
        ValueError
            If ``spacing`` is not positive or the grid holds no point of the zone.
        """
        step = check_positive(spacing, "spacing")
        low, high = self.bounds()
        axes = []
        for axis in range(self.dim):
            k_low = math.floor((low[axis] - self.center[axis]) / step)
            k_high = math.ceil((high[axis] - self.center[axis]) / step)
            axes.append(self.center[axis] + step * np.arange(k_low, k_high + 1))
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.dim)
        samples = grid[self._contains_unscaled(grid)]
        if len(samples) == 0:
            raise ValueError(f"spacing={spacing} is too coarse: the grid holds no zone point")
        return samples

    def random_samples(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` points drawn uniformly from the zone by rejection, ``(count, n)`` float64.

        Raises
        ------
        ValueError
            If ``count`` < 1.
        """
        if int(count) < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        low, high = self.bounds()
        out: list[np.ndarray] = []
        have = 0
        while have < count:
            batch = rng.uniform(low, high, size=(max(64, 2 * (count - have)), self.dim))
            batch = batch[self._contains_unscaled(batch)]
            out.append(batch)
            have += len(batch)
        return np.concatenate(out)[:count]

    def sample(
        self,
        kind: str = "grid",
        *,
        spacing: float = 1.0,
        count: int = 1000,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Target samples: ``kind="grid"`` (spacing in m) or ``"random"`` (count, rng).

        Raises
        ------
        ValueError
            If ``kind`` is unknown or ``rng`` is missing for random sampling.
        """
        if kind == "grid":
            return self.grid_samples(spacing)
        if kind == "random":
            if rng is None:
                raise ValueError("random sampling needs rng (a numpy Generator)")
            return self.random_samples(count, rng)
        raise ValueError(f"samples kind must be 'grid' or 'random', got {kind!r}")

    def outline(self, resolution: int = 256, margin: float = 0.0) -> np.ndarray:
        """A closed outline of the 2D zone scaled by ``1 + margin``, ``(K, 2)``, for drawing."""
        raise NotImplementedError(f"{type(self).__name__} has no planar outline")


@dataclass(frozen=True, eq=False)
class Disc(TargetZone):
    """Disc of ``radius`` metres about ``center`` (2D); the paper's target zone."""

    center: np.ndarray
    radius: float
    dim: int = field(default=2, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "center", as_finite_array(self.center, "center", ndim=1, last_dim=2)
        )
        object.__setattr__(self, "radius", check_positive(self.radius, "radius"))

    def _contains_unscaled(self, points: np.ndarray) -> np.ndarray:
        offset = points - self.center
        return np.einsum("ij,ij->i", offset, offset) <= self.radius**2 * (1 + 1e-12)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box of the disc."""
        return self.center - self.radius, self.center + self.radius

    def outline(self, resolution: int = 256, margin: float = 0.0) -> np.ndarray:
        """Circle of radius ``radius * (1 + margin)``."""
        angle = np.linspace(0, 2 * np.pi, resolution)
        r = self.radius * (1 + margin)
        return self.center + r * np.stack([np.cos(angle), np.sin(angle)], axis=1)


@dataclass(frozen=True, eq=False)
class Ellipse(TargetZone):
    """Ellipse with semi-axes ``(a, b)`` metres rotated by ``angle`` radians about ``center``."""

    center: np.ndarray
    semi_axes: tuple[float, float]
    angle: float = 0.0
    dim: int = field(default=2, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "center", as_finite_array(self.center, "center", ndim=1, last_dim=2)
        )
        a, b = (check_positive(s, "semi_axes") for s in self.semi_axes)
        object.__setattr__(self, "semi_axes", (a, b))

    def _local(self, points: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.angle), math.sin(self.angle)
        offset = points - self.center
        return np.stack(
            [c * offset[:, 0] + s * offset[:, 1], -s * offset[:, 0] + c * offset[:, 1]], axis=1
        )

    def _contains_unscaled(self, points: np.ndarray) -> np.ndarray:
        local = self._local(points) / np.asarray(self.semi_axes)
        return np.einsum("ij,ij->i", local, local) <= 1 + 1e-12

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box of the rotated ellipse."""
        a, b = self.semi_axes
        c, s = math.cos(self.angle), math.sin(self.angle)
        half = np.array([math.hypot(a * c, b * s), math.hypot(a * s, b * c)])
        return self.center - half, self.center + half

    def outline(self, resolution: int = 256, margin: float = 0.0) -> np.ndarray:
        """Ellipse outline scaled by ``1 + margin``."""
        t = np.linspace(0, 2 * np.pi, resolution)
        a, b = (s * (1 + margin) for s in self.semi_axes)
        c, s = math.cos(self.angle), math.sin(self.angle)
        x, y = a * np.cos(t), b * np.sin(t)
        return self.center + np.stack([c * x - s * y, s * x + c * y], axis=1)


@dataclass(frozen=True, eq=False)
class Polygon(TargetZone):
    """Simple polygon (convex or not) with ``vertices`` ``(K, 2)`` in order; centre = area centroid.

    Containment uses the even-odd rule, vectorized over points and edges.
    """

    vertices: np.ndarray
    dim: int = field(default=2, init=False)
    center: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        verts = as_finite_array(self.vertices, "vertices", ndim=2, last_dim=2)
        if len(verts) < 3:
            raise ValueError(f"a polygon needs >= 3 vertices, got {len(verts)}")
        x, y = verts[:, 0], verts[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        area = cross.sum() / 2
        if abs(area) < 1e-12:
            raise ValueError("polygon vertices are degenerate (zero area)")
        centroid = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6 * area)
        object.__setattr__(self, "vertices", verts)
        object.__setattr__(self, "center", centroid)

    def _contains_unscaled(self, points: np.ndarray) -> np.ndarray:
        start = self.vertices
        end = np.roll(self.vertices, -1, axis=0)
        px, py = points[:, 0:1], points[:, 1:2]
        straddles = (start[:, 1] > py) != (end[:, 1] > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = start[:, 0] + (py - start[:, 1]) * (end[:, 0] - start[:, 0]) / (
                end[:, 1] - start[:, 1]
            )
        crossings = np.count_nonzero(straddles & (px < x_cross), axis=1)
        inside = crossings % 2 == 1
        return inside | self._on_boundary(points)

    def _on_boundary(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        start = self.vertices
        edge = np.roll(self.vertices, -1, axis=0) - start
        rel = points[:, None, :] - start[None, :, :]
        t = np.clip(np.einsum("mkd,kd->mk", rel, edge) / np.einsum("kd,kd->k", edge, edge), 0, 1)
        dist = np.linalg.norm(rel - t[..., None] * edge, axis=-1)
        return np.any(dist <= tol, axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box of the vertices."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def outline(self, resolution: int = 256, margin: float = 0.0) -> np.ndarray:
        """The closed vertex loop scaled by ``1 + margin`` about the centroid."""
        loop = np.vstack([self.vertices, self.vertices[:1]])
        return self.center + (1 + margin) * (loop - self.center)


@dataclass(frozen=True, eq=False)
class ConvexPolygon(Polygon):
    """Convex polygon; vertices are reordered counter-clockwise from their convex hull.

    Raises
    ------
    ValueError
        If the vertices are not in convex position.
    """

    def __post_init__(self) -> None:
        verts = as_finite_array(self.vertices, "vertices", ndim=2, last_dim=2)
        try:
            hull = ConvexHull(verts)
        except Exception as exc:  # scipy raises QhullError for degenerate input
            raise ValueError(f"convex polygon vertices are degenerate: {exc}") from None
        if len(hull.vertices) != len(verts):
            raise ValueError("ConvexPolygon vertices are not in convex position; use Polygon")
        object.__setattr__(self, "vertices", verts[hull.vertices])
        super().__post_init__()


def star(center: Any, outer: float, inner: float, points: int = 5, angle: float = 0.0) -> Polygon:
    """A star-shaped (non-convex) polygon zone with ``points`` tips.

    Raises
    ------
    ValueError
        If radii are not positive, ``inner >= outer`` or ``points < 3``.
    """
    check_positive(outer, "outer")
    check_positive(inner, "inner")
    if inner >= outer or points < 3:
        raise ValueError(
            f"star needs 0 < inner < outer and points >= 3, got {inner}, {outer}, {points}"
        )
    k = np.arange(2 * points)
    radius = np.where(k % 2 == 0, outer, inner)
    theta = angle + np.pi * k / points + np.pi / 2
    ctr = as_finite_array(center, "center", ndim=1, last_dim=2)
    return Polygon(ctr + radius[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1))


def l_shape(corner: Any, width: float, height: float, thickness: float) -> Polygon:
    """An L-shaped (non-convex) polygon zone with its outer corner at ``corner``.

    Raises
    ------
    ValueError
        If ``thickness`` does not fit inside ``width`` and ``height``.
    """
    x0, y0 = as_finite_array(corner, "corner", ndim=1, last_dim=2)
    if not 0 < thickness < min(width, height):
        raise ValueError(f"thickness must be in (0, min(width, height)), got {thickness}")
    return Polygon(
        np.array(
            [
                [x0, y0],
                [x0 + width, y0],
                [x0 + width, y0 + thickness],
                [x0 + thickness, y0 + thickness],
                [x0 + thickness, y0 + height],
                [x0, y0 + height],
            ]
        )
    )


@dataclass(frozen=True, eq=False)
class Ball(TargetZone):
    """Ball of ``radius`` metres about ``center`` (3D)."""

    center: np.ndarray
    radius: float
    dim: int = field(default=3, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "center", as_finite_array(self.center, "center", ndim=1, last_dim=3)
        )
        object.__setattr__(self, "radius", check_positive(self.radius, "radius"))

    def _contains_unscaled(self, points: np.ndarray) -> np.ndarray:
        offset = points - self.center
        return np.einsum("ij,ij->i", offset, offset) <= self.radius**2 * (1 + 1e-12)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box of the ball."""
        return self.center - self.radius, self.center + self.radius


@dataclass(frozen=True, eq=False)
class Box(TargetZone):
    """Axis-aligned box with ``half_extents`` (3,) metres about ``center`` (3D)."""

    center: np.ndarray
    half_extents: np.ndarray
    dim: int = field(default=3, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "center", as_finite_array(self.center, "center", ndim=1, last_dim=3)
        )
        half = as_finite_array(self.half_extents, "half_extents", ndim=1, last_dim=3)
        if np.any(half <= 0):
            raise ValueError(f"half_extents must be > 0, got {half}")
        object.__setattr__(self, "half_extents", half)

    def _contains_unscaled(self, points: np.ndarray) -> np.ndarray:
        return np.all(np.abs(points - self.center) <= self.half_extents * (1 + 1e-12), axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The box itself."""
        return self.center - self.half_extents, self.center + self.half_extents


# --------------------------------------------------------------------------------------------
# Formations
# --------------------------------------------------------------------------------------------
def _fill_interior(
    inside: Callable[[np.ndarray], np.ndarray],
    low: np.ndarray,
    high: np.ndarray,
    count: int,
    min_separation: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Draw ``count`` points where ``inside`` holds, Poisson-disk spaced by ``min_separation``.

    With ``min_separation == 0`` points are uniform (rejection sampling), which scales to 1e5+.
    """
    dim = len(low)
    if count == 0:
        return np.zeros((0, dim))
    if min_separation == 0:
        out: list[np.ndarray] = []
        have = 0
        while have < count:
            batch = rng.uniform(low, high, size=(2 * (count - have) + 16, dim))
            batch = batch[inside(batch)]
            out.append(batch)
            have += len(batch)
        return np.concatenate(out)[:count]
    side = float(np.max(high - low))
    engine = qmc.PoissonDisk(d=dim, radius=min_separation / side, rng=rng)
    # Bridson's sampler grows the set sequentially; a modest oversample of the box is enough
    # (filling the whole box is several times slower). Fall back to a full fill if short.
    probe = low + side * rng.random((4096, dim))
    inside_fraction = max(inside(probe).mean(), 1e-3)
    candidates = low + side * engine.random(int(np.ceil(2.0 * count / inside_fraction)) + 8)
    candidates = candidates[inside(candidates)]
    if len(candidates) < count:
        engine.reset()
        candidates = low + side * engine.fill_space()
        candidates = candidates[inside(candidates)]
    if len(candidates) < count:
        raise ValueError(
            f"min_separation={min_separation} m leaves room for {len(candidates)} interior agents,"
            f" {count} requested; lower min_separation or enlarge the formation"
        )
    chosen = rng.choice(len(candidates), size=count, replace=False)
    return candidates[np.sort(chosen)]


def polygon_formation(
    n_agents: int,
    n_boundary: int,
    radius: float,
    rng: np.random.Generator,
    *,
    min_separation: float = 4.0,
    edge_margin: float | None = None,
    center: Any = (0.0, 0.0),
    rotation: float = 0.0,
) -> np.ndarray:
    """Planar formation: ``n_boundary`` agents on a regular polygon and an interior fill.

    Parameters
    ----------
    n_agents
        Total team size N (boundary included), >= n_boundary + 2.
    n_boundary
        N_B >= 3, the vertices of the regular polygon (the boundary agents V_B).
    radius
        Circumradius of the polygon in metres.
    rng
        Source of randomness for the interior (Poisson-disk) fill.
    min_separation
        Minimum distance between interior agents in metres; 0 gives uniform points.
    edge_margin
        Minimum distance of interior agents from the edges (default ``min_separation / 2``).
    center, rotation
        Placement of the polygon (m, rad).

    Returns
    -------
    numpy.ndarray
        ``(N, 2)`` float64; rows ``0 .. N_B-1`` are the polygon vertices counter-clockwise.

    Raises
    ------
    ValueError
        On counts or sizes out of range, or if the interior cannot hold the agents.
    """
    if n_boundary < 3:
        raise ValueError(f"n_boundary must be >= 3, got {n_boundary}")
    if n_agents < n_boundary + 2:
        raise ValueError(f"n_agents must be >= n_boundary + 2 = {n_boundary + 2}, got {n_agents}")
    check_positive(radius, "radius")
    sep = check_positive(min_separation, "min_separation", allow_zero=True)
    margin = (
        sep / 2
        if edge_margin is None
        else check_positive(edge_margin, "edge_margin", allow_zero=True)
    )
    ctr = as_finite_array(center, "center", ndim=1, last_dim=2)
    theta = rotation + 2 * np.pi * np.arange(n_boundary) / n_boundary
    vertices = ctr + radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    # Inward normals and offsets of the edges; distance to each edge must exceed the margin.
    mid_angle = theta + np.pi / n_boundary
    normals = np.stack([np.cos(mid_angle), np.sin(mid_angle)], axis=1)
    apothem = radius * math.cos(math.pi / n_boundary)

    def inside(points: np.ndarray) -> np.ndarray:
        return np.all((points - ctr) @ normals.T <= apothem - max(margin, 1e-9), axis=1)

    interior = _fill_interior(inside, ctr - radius, ctr + radius, n_agents - n_boundary, sep, rng)
    return np.vstack([vertices, interior])


_PHI = (1 + 5**0.5) / 2  # golden ratio, for the icosahedron
_POLYTOPES: dict[str, np.ndarray] = {
    "tetrahedron": np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float),
    "octahedron": np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float
    ),
    "cube": np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float),
    "icosahedron": np.array(
        [[0, s1, s2 * _PHI] for s1 in (-1, 1) for s2 in (-1, 1)]
        + [[s1, s2 * _PHI, 0] for s1 in (-1, 1) for s2 in (-1, 1)]
        + [[s2 * _PHI, 0, s1] for s1 in (-1, 1) for s2 in (-1, 1)]
    ),
}


def polytope_formation(
    n_agents: int,
    radius: float,
    rng: np.random.Generator,
    *,
    boundary: str = "icosahedron",
    min_separation: float = 4.0,
    edge_margin: float | None = None,
    center: Any = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """3D formation: agents on the vertices of a convex polytope and a Poisson-disk interior fill.

    Parameters
    ----------
    n_agents
        Total team size N, >= N_B + 2.
    radius
        Circumradius of the polytope (m).
    rng
        Randomness for the interior fill.
    boundary
        One of ``tetrahedron``, ``octahedron``, ``cube``, ``icosahedron``.
    min_separation, edge_margin, center
        As in :func:`polygon_formation` (margin to the facets).

    Returns
    -------
    numpy.ndarray
        ``(N, 3)``; rows ``0 .. N_B-1`` are the polytope vertices.

    Raises
    ------
    ValueError
        On an unknown polytope, counts out of range, or an interior too small for the agents.
    """
    if boundary not in _POLYTOPES:
        raise ValueError(f"unknown polytope {boundary!r}; known: {sorted(_POLYTOPES)}")
    unit = _POLYTOPES[boundary]
    unit = unit / np.linalg.norm(unit[0])
    n_boundary = len(unit)
    if n_agents < n_boundary + 2:
        raise ValueError(f"n_agents must be >= {n_boundary + 2} for a {boundary}, got {n_agents}")
    check_positive(radius, "radius")
    sep = check_positive(min_separation, "min_separation", allow_zero=True)
    margin = sep / 2 if edge_margin is None else float(edge_margin)
    ctr = as_finite_array(center, "center", ndim=1, last_dim=3)
    vertices = ctr + radius * unit
    equations = ConvexHull(vertices).equations  # rows [normal, offset], normal outward, unit

    def inside(points: np.ndarray) -> np.ndarray:
        return np.all(points @ equations[:, :3].T + equations[:, 3] <= -max(margin, 1e-9), axis=1)

    interior = _fill_interior(inside, ctr - radius, ctr + radius, n_agents - n_boundary, sep, rng)
    return np.vstack([vertices, interior])


# --------------------------------------------------------------------------------------------
# Scenarios
# --------------------------------------------------------------------------------------------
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
    """

    name: str
    positions: np.ndarray
    targets: np.ndarray
    zone: TargetZone
    uncooperative: tuple[int, ...] = ()
    altitude: float = DEFAULT_ALTITUDE
    description: str = ""

    def __post_init__(self) -> None:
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
        """``a_tc``: the mean of the target samples (paper-decisions item 2), ``(n,)``."""
        return self.targets.mean(axis=0)


def _pick_uncooperative(
    positions: np.ndarray,
    n_boundary: int,
    target_center: np.ndarray,
    count: int,
    rng: np.random.Generator,
) -> tuple[int, ...]:
    """Choose ``count`` uncooperative agents among interior agents, never the would-be core."""
    interior = np.arange(n_boundary, len(positions))
    core = interior[np.argmin(np.linalg.norm(positions[interior] - target_center, axis=1))]
    pool = interior[interior != core]
    if count > len(pool):
        raise ValueError(
            f"n_uncooperative={count} exceeds the {len(pool)} eligible interior agents"
        )
    return tuple(sorted(int(i) for i in rng.choice(pool, size=count, replace=False)))


def _planar(
    name: str,
    description: str,
    *,
    seed: int,
    n_agents: int,
    n_boundary: int,
    radius: float,
    min_separation: float,
    zone_center: tuple[float, float],
    zone_radius: float,
    spacing: float,
    n_uncooperative: int,
    altitude: float = DEFAULT_ALTITUDE,
) -> Scenario:
    rng = np.random.default_rng(seed)
    positions = polygon_formation(n_agents, n_boundary, radius, rng, min_separation=min_separation)
    zone = Disc(np.asarray(zone_center, float), zone_radius)
    targets = zone.grid_samples(spacing)
    unc = _pick_uncooperative(positions, n_boundary, targets.mean(axis=0), n_uncooperative, rng)
    return Scenario(name, positions, targets, zone, unc, altitude, description)


def _spatial(
    name: str,
    description: str,
    *,
    seed: int,
    n_agents: int,
    radius: float,
    boundary: str,
    min_separation: float,
    zone_center: tuple[float, float, float],
    zone_radius: float,
    spacing: float,
    n_uncooperative: int,
    center: tuple[float, float, float] = (0.0, 0.0, 60.0),
) -> Scenario:
    rng = np.random.default_rng(seed)
    positions = polytope_formation(
        n_agents, radius, rng, boundary=boundary, min_separation=min_separation, center=center
    )
    zone = Ball(np.asarray(zone_center, float), zone_radius)
    targets = zone.grid_samples(spacing)
    n_boundary = len(_POLYTOPES[boundary])
    unc = _pick_uncooperative(positions, n_boundary, targets.mean(axis=0), n_uncooperative, rng)
    return Scenario(name, positions, targets, zone, unc, DEFAULT_ALTITUDE, description)


_PAPER_2D = {
    "radius": 50.0,
    "min_separation": 4.0,
    "zone_center": (8.0, 5.0),
    "zone_radius": 20.0,
    "spacing": 1.0,
}
_SMALL_2D = {
    "radius": 20.0,
    "min_separation": 3.0,
    "zone_center": (2.0, 1.0),
    "zone_radius": 8.0,
    "spacing": 1.0,
}
_PAPER_3D = {
    "radius": 50.0,
    "boundary": "icosahedron",
    "min_separation": 6.0,
    "zone_center": (5.0, 3.0, 62.0),
    "zone_radius": 15.0,
    "spacing": 2.0,
}

_REGISTRY: dict[str, tuple[Callable[..., Scenario], dict[str, Any]]] = {
    "paper-s1": (
        _planar,
        {
            "description": "Paper Scenario 1: N=95, 16-gon, full cooperation",
            "n_agents": 95,
            "n_boundary": 16,
            "n_uncooperative": 0,
            **_PAPER_2D,
        },
    ),
    "paper-s2": (
        _planar,
        {
            "description": "Paper Scenario 2: N=100, 14-gon, 5 uncooperative",
            "n_agents": 100,
            "n_boundary": 14,
            "n_uncooperative": 5,
            **_PAPER_2D,
        },
    ),
    "paper-3d": (
        _spatial,
        {
            "description": "3D analogue: N=80, icosahedron, ball target",
            "n_agents": 80,
            "n_uncooperative": 0,
            **_PAPER_3D,
        },
    ),
    "paper-3d-u": (
        _spatial,
        {
            "description": "3D analogue with 4 uncooperative agents",
            "n_agents": 80,
            "n_uncooperative": 4,
            **_PAPER_3D,
        },
    ),
    "small": (
        _planar,
        {
            "description": "Small: N=20, 8-gon, full cooperation (tests, training)",
            "n_agents": 20,
            "n_boundary": 8,
            "n_uncooperative": 0,
            **_SMALL_2D,
        },
    ),
    "small-faulty": (
        _planar,
        {
            "description": "Small: N=24, 8-gon, 2 uncooperative",
            "n_agents": 24,
            "n_boundary": 8,
            "n_uncooperative": 2,
            **_SMALL_2D,
        },
    ),
}


def available_scenarios() -> list[str]:
    """Names accepted by :func:`make_scenario`."""
    return sorted(_REGISTRY)


def make_scenario(name: str | Path, seed: int = 0, **overrides: Any) -> Scenario:
    """Build a named scenario (or load a ``.toml`` scenario file) for ``seed``.

    Parameters
    ----------
    name
        One of :func:`available_scenarios`, or a path to a TOML file (see
        :func:`load_scenario_file`).
    seed
        Seed of the formation (interior fill) and of the choice of uncooperative agents.
    **overrides
        Replace a default parameter of the named scenario (e.g. ``n_agents=200``,
        ``n_uncooperative=10``, ``zone_radius=15``, ``min_separation=0``).

    Returns
    -------
    Scenario

    Raises
    ------
    ValueError
        If ``name`` is unknown (the known names are listed) or a parameter is out of range.
    TypeError
        If an override is not a parameter of the scenario.
    """
    text = str(name)
    if text.endswith(".toml"):
        if overrides:
            raise TypeError("overrides are not accepted with a scenario file; edit the file")
        return load_scenario_file(text, seed=seed)
    if text not in _REGISTRY:
        raise ValueError(
            f"unknown scenario {text!r}; known: {available_scenarios()} (or a path to a .toml file)"
        )
    factory, defaults = _REGISTRY[text]
    unknown = sorted(set(overrides) - set(defaults) - {"altitude"})
    if unknown:
        raise TypeError(
            f"scenario {text!r} has no parameter(s) {unknown}; "
            f"overridable: {sorted(set(defaults) - {'description'})}"
        )
    return factory(text, seed=int(seed), **{**defaults, **overrides})


_TOML_KEYS = {
    "": {"name", "dim", "altitude", "description", "formation", "zone", "samples", "uncooperative"},
    "formation": {
        "kind",
        "n_agents",
        "n_boundary",
        "radius",
        "min_separation",
        "boundary",
        "positions",
        "center",
        "rotation",
    },
    "zone": {
        "kind",
        "center",
        "radius",
        "semi_axes",
        "angle",
        "vertices",
        "half_extents",
        "outer",
        "inner",
        "points",
        "corner",
        "width",
        "height",
        "thickness",
    },
    "samples": {"kind", "spacing", "count", "points"},
    "uncooperative": {"count", "indices"},
}


def _require(table: dict[str, Any], key: str, where: str) -> Any:
    if key not in table:
        raise ValueError(f"scenario file: missing key '{where}{key}'")
    return table[key]


def _zone_from_table(table: dict[str, Any]) -> TargetZone:
    kind = _require(table, "kind", "zone.")
    builders: dict[str, Callable[[], TargetZone]] = {
        "disc": lambda: Disc(
            _require(table, "center", "zone."), _require(table, "radius", "zone.")
        ),
        "ellipse": lambda: Ellipse(
            _require(table, "center", "zone."),
            tuple(_require(table, "semi_axes", "zone.")),
            float(table.get("angle", 0.0)),
        ),
        "polygon": lambda: Polygon(_require(table, "vertices", "zone.")),
        "convex-polygon": lambda: ConvexPolygon(_require(table, "vertices", "zone.")),
        "star": lambda: star(
            _require(table, "center", "zone."),
            _require(table, "outer", "zone."),
            _require(table, "inner", "zone."),
            int(table.get("points", 5)),
        ),
        "l-shape": lambda: l_shape(
            _require(table, "corner", "zone."),
            _require(table, "width", "zone."),
            _require(table, "height", "zone."),
            _require(table, "thickness", "zone."),
        ),
        "ball": lambda: Ball(
            _require(table, "center", "zone."), _require(table, "radius", "zone.")
        ),
        "box": lambda: Box(
            _require(table, "center", "zone."), _require(table, "half_extents", "zone.")
        ),
    }
    if kind not in builders:
        raise ValueError(f"scenario file: zone.kind {kind!r} unknown; known: {sorted(builders)}")
    try:
        return builders[kind]()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scenario file: bad [zone] ({kind}): {exc}") from None


def load_scenario_file(path: str | Path, seed: int = 0) -> Scenario:
    """Load a scenario from a TOML file.

    Layout (all lengths in metres)::

        name = "my-mission"            # optional, default: the file stem
        dim = 2                        # 2 or 3
        altitude = 10.0                # planar missions only
        [formation]
        kind = "polygon"               # "polygon" (2D), "polytope" (3D) or "explicit"
        n_agents = 40
        n_boundary = 8                 # polygon only
        boundary = "icosahedron"       # polytope only
        radius = 30.0
        min_separation = 3.0
        # positions = [[x, y], ...]    # explicit only
        [zone]
        kind = "disc"                  # disc, ellipse, polygon, convex-polygon, star, l-shape,
        center = [0.0, 0.0]            # ball, box
        radius = 10.0
        [samples]
        kind = "grid"                  # "grid" (spacing), "random" (count) or "explicit" (points)
        spacing = 1.0
        [uncooperative]
        count = 2                      # drawn with the seed, or indices = [3, 7]

    Raises
    ------
    ValueError
        If the file is not valid TOML, a key is unknown or missing (the key is named), or a value
        is out of range.
    """
    file = Path(path)
    if not file.is_file():
        raise ValueError(f"scenario file {str(file)!r} does not exist")
    try:
        data = tomllib.loads(file.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scenario file {file}: invalid TOML: {exc}") from None
    for section, allowed in _TOML_KEYS.items():
        table = data if section == "" else data.get(section, {})
        if not isinstance(table, dict):
            raise ValueError(f"scenario file: '{section}' must be a table")
        unknown = sorted(set(table) - allowed)
        if unknown:
            prefix = f"{section}." if section else ""
            raise ValueError(
                f"scenario file: unknown key '{prefix}{unknown[0]}'; "
                f"allowed in [{section or 'top level'}]: {sorted(allowed)}"
            )
    rng = np.random.default_rng(seed)
    dim = int(data.get("dim", 2))
    if dim not in (2, 3):
        raise ValueError(f"scenario file: 'dim' must be 2 or 3, got {dim}")
    formation = _require(data, "formation", "")
    kind = _require(formation, "kind", "formation.")
    try:
        if kind == "explicit":
            positions = as_finite_array(
                _require(formation, "positions", "formation."),
                "formation.positions",
                ndim=2,
                last_dim=dim,
            )
            n_boundary = 0
        elif kind == "polygon" and dim == 2:
            n_boundary = int(_require(formation, "n_boundary", "formation."))
            positions = polygon_formation(
                int(_require(formation, "n_agents", "formation.")),
                n_boundary,
                float(_require(formation, "radius", "formation.")),
                rng,
                min_separation=float(formation.get("min_separation", 4.0)),
                center=formation.get("center", (0.0, 0.0)),
                rotation=float(formation.get("rotation", 0.0)),
            )
        elif kind == "polytope" and dim == 3:
            boundary = str(formation.get("boundary", "icosahedron"))
            n_boundary = len(_POLYTOPES.get(boundary, ()))
            positions = polytope_formation(
                int(_require(formation, "n_agents", "formation.")),
                float(_require(formation, "radius", "formation.")),
                rng,
                boundary=boundary,
                min_separation=float(formation.get("min_separation", 4.0)),
                center=formation.get("center", (0.0, 0.0, 0.0)),
            )
        else:
            raise ValueError(
                f"formation.kind {kind!r} is not valid for dim={dim} "
                "(polygon: 2D, polytope: 3D, explicit: any)"
            )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scenario file: bad [formation]: {exc}") from None
    zone = _zone_from_table(_require(data, "zone", ""))
    if zone.dim != dim:
        raise ValueError(
            f"scenario file: zone.kind {zone.__class__.__name__} is {zone.dim}D, dim is {dim}"
        )
    samples = data.get("samples", {"kind": "grid", "spacing": 1.0})
    sample_kind = samples.get("kind", "grid")
    if sample_kind == "explicit":
        targets = as_finite_array(
            _require(samples, "points", "samples."), "samples.points", ndim=2, last_dim=dim
        )
    else:
        try:
            targets = zone.sample(
                sample_kind,
                spacing=float(samples.get("spacing", 1.0)),
                count=int(samples.get("count", 1000)),
                rng=rng,
            )
        except ValueError as exc:
            raise ValueError(f"scenario file: bad [samples]: {exc}") from None
    unc_table = data.get("uncooperative", {})
    if "indices" in unc_table:
        uncooperative = tuple(unc_table["indices"])
    elif "count" in unc_table:
        if n_boundary == 0:
            hull = ConvexHull(positions)
            n_boundary_mask = np.zeros(len(positions), bool)
            n_boundary_mask[hull.vertices] = True
            order = np.concatenate(
                [np.flatnonzero(n_boundary_mask), np.flatnonzero(~n_boundary_mask)]
            )
            picked = _pick_uncooperative(
                positions[order],
                int(n_boundary_mask.sum()),
                targets.mean(axis=0),
                int(unc_table["count"]),
                rng,
            )
            uncooperative = tuple(sorted(int(order[i]) for i in picked))
        else:
            uncooperative = _pick_uncooperative(
                positions, n_boundary, targets.mean(axis=0), int(unc_table["count"]), rng
            )
    else:
        uncooperative = ()
    return Scenario(
        name=str(data.get("name", file.stem)),
        positions=positions,
        targets=targets,
        zone=zone,
        uncooperative=uncooperative,
        altitude=float(data.get("altitude", DEFAULT_ALTITUDE)),
        description=str(data.get("description", f"from {file.name}")),
    )
