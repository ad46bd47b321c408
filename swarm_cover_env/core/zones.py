"""Target zones: closed regions of R^n with a centre, their samples and their margin.

The paper (Section IV) abstracts the target into a finite set ``D`` of samples; a zone is the
region those samples come from, and the convergence test of Section VII ("inside the zone with
a 10 % margin") is :meth:`TargetZone.contains` with ``margin=0.1``: a homothety of factor 1.1
about the zone's centre.

=================  ===  ==========================================================
zone               dim  parameters
=================  ===  ==========================================================
Disc               2    centre, radius (the paper's zone)
Ellipse            2    centre, semi-axes, angle
Polygon            2    vertices in order (convex or not; even-odd containment)
ConvexPolygon      2    vertices in convex position (reordered counter-clockwise)
star, l_shape      2    non-convex polygons built from a few numbers
Ball               3    centre, radius
Box                3    centre, half extents (axis-aligned)
=================  ===  ==========================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from swarm_cover_env.core.kernels import ball_contains_kernel
from swarm_cover_env.core.validation import as_finite_array, check_positive

__all__ = [
    "MAX_SAMPLES",
    "Ball",
    "Box",
    "ConvexPolygon",
    "Disc",
    "Ellipse",
    "Polygon",
    "TargetZone",
    "l_shape",
    "star",
    "zone_groups",
]

# Samples of D at most (grid points laid over the zone's bounds, or random draws): 2 million
# 3D points are 48 MB, a grid finer than any coverage cost needs; beyond it a mistyped spacing
# would exhaust memory instead of failing.
MAX_SAMPLES = 2_000_000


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
        inside = self._contains_scaled(pts.reshape(-1, self.dim), scale)
        return inside.reshape(pts.shape[:-1])

    def _contains_scaled(self, flat: np.ndarray, scale: float) -> np.ndarray:
        """``(M,)`` membership of checked ``(M, n)`` points in the zone scaled by ``scale``."""
        return self._contains_unscaled(self.center + (flat - self.center) / scale)

    def grid_samples(self, spacing: float) -> np.ndarray:
        """Samples of the zone on a regular grid of ``spacing`` metres aligned with the centre.

        Returns
        -------
        numpy.ndarray
            ``(M, n)`` float64 points inside the zone, in lexicographic grid order.

        Raises
        ------
        ValueError
            If ``spacing`` is not positive, would lay more than :data:`MAX_SAMPLES` grid
            points over the zone's bounds, or the grid holds no point of the zone.
        """
        step = check_positive(spacing, "spacing")
        low, high = self.bounds()
        extent = float(np.max(high - low))
        if not math.isfinite(extent / step):
            raise ValueError(f"spacing={spacing} m is too fine to lay a grid over the zone")
        if step > 1e3 * extent:
            # a grid a thousand times coarser than the zone is a typo, and its points overflow
            raise ValueError(
                f"spacing={spacing} m is coarser than the zone ({extent:.3g} m across) allows"
            )
        axes = []
        for axis in range(self.dim):
            k_low = math.floor((low[axis] - self.center[axis]) / step)
            k_high = math.ceil((high[axis] - self.center[axis]) / step)
            axes.append((k_low, k_high))
        points = math.prod(k_high - k_low + 1 for k_low, k_high in axes)
        if points > MAX_SAMPLES:
            raise ValueError(
                f"spacing={spacing} m would lay about 1e{len(str(points)) - 1} grid points over "
                "the zone's bounds, "
                f"more than {MAX_SAMPLES:,}; use a coarser spacing"
            )
        axes = [
            self.center[axis] + step * np.arange(k_low, k_high + 1)
            for axis, (k_low, k_high) in enumerate(axes)
        ]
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
            If ``count`` < 1 or above :data:`MAX_SAMPLES`.
        """
        if int(count) < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        if int(count) > MAX_SAMPLES:
            raise ValueError(f"count={count} is more than {MAX_SAMPLES:,} samples")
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
class _RoundZone(TargetZone):
    """Euclidean ball of ``radius`` metres about ``center`` in :attr:`dim` dimensions."""

    center: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        center = as_finite_array(self.center, "center", ndim=1, last_dim=self.dim)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", check_positive(self.radius, "radius"))

    def _contains_unscaled(self, points: np.ndarray) -> np.ndarray:
        offset = points - self.center
        # the squared norm component by component, in an order of our own (einsum's changes
        # with the dimension and numpy's build: it sums three terms as (x² + z²) + y²), which
        # the compiled membership test repeats exactly
        squared = offset[:, 0] * offset[:, 0]
        for d in range(1, offset.shape[1]):
            squared = squared + offset[:, d] * offset[:, d]
        return squared <= self.radius**2 * (1 + 1e-12)

    def _contains_scaled(self, flat: np.ndarray, scale: float) -> np.ndarray:
        # one compiled pass when numba is on, the same operations as the numpy path
        kernel = ball_contains_kernel()
        if kernel is None:
            return super()._contains_scaled(flat, scale)
        out = np.empty(len(flat), dtype=bool)
        kernel(np.ascontiguousarray(flat), self.center, scale, self.radius**2 * (1 + 1e-12), out)
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box ``center ± radius``."""
        return self.center - self.radius, self.center + self.radius


@dataclass(frozen=True, eq=False)
class Disc(_RoundZone):
    """Disc of ``radius`` metres about ``center`` (2D); the paper's target zone (Section VII)."""

    dim: int = field(default=2, init=False)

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
        except QhullError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else "qhull failed"
            raise ValueError(f"convex polygon vertices are degenerate: {first}") from None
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
class Ball(_RoundZone):
    """Ball of ``radius`` metres about ``center`` (3D)."""

    dim: int = field(default=3, init=False)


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


def zone_groups(zones: Sequence[TargetZone]) -> list[tuple[TargetZone, np.ndarray]]:
    """``[(zone, swarm indices), ...]``: swarms grouped by identical zone.

    Zones are identical when they are the same object or of one type with equal fields; zone
    membership is then one call per distinct zone.
    """
    groups: list[tuple[TargetZone, list[int]]] = []
    for b, zone in enumerate(zones):
        for first, members in groups:
            if first is zone or _same_zone(first, zone):
                members.append(b)
                break
        else:
            groups.append((zone, [b]))
    return [(zone, np.array(members)) for zone, members in groups]


def _same_zone(a: TargetZone, b: TargetZone) -> bool:
    if type(a) is not type(b):
        return False
    va, vb = vars(a), vars(b)
    return va.keys() == vb.keys() and all(
        np.array_equal(np.asarray(va[k]), np.asarray(vb[k])) for k in va
    )
