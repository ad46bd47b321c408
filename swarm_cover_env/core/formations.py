"""Initial formations: boundary agents on a convex polytope and a Poisson-disk interior fill.

The paper's scenarios (Section VII) place the boundary agents on a regular polygon and the
other agents inside it; :func:`polygon_formation` builds such a formation in 2D and
:func:`polytope_formation` its 3D analogue on a regular polytope. Rows ``0 .. N_B - 1`` are
the boundary agents, the rest the interior.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull
from scipy.stats import qmc

from swarm_cover_env.core.kernels import poisson_accept_kernel
from swarm_cover_env.core.validation import as_finite_array, check_positive

__all__ = [
    "HULL_ATTEMPTS",
    "POLYTOPES",
    "NoRoomError",
    "irregular_formation",
    "poisson_disk_sample",
    "polygon_formation",
    "polytope_formation",
]

# Grid cells of the Poisson-disk sampler. SciPy's Bridson sampler places about one point per
# two cells at roughly a millisecond each, so 1e5 cells take about a minute; the registered
# scenarios need at most 2.4e3 (paper-3d), a 2000-agent swarm about 1e4. Beyond it, uniform
# interior agents (min_separation 0) scale to 1e5 agents in a second.
MAX_POISSON_CELLS = 1e5
# Uniform draws per requested interior agent before a fill gives up: a formation's interior
# takes a quarter or more of its bounding box, so a fill this far from done is an empty region.
MAX_REJECTION_DRAWS = 1000
HULL_ATTEMPTS = 8  # random hulls drawn for one irregular formation before giving up


# The attributes of SciPy's PoissonDisk (1.10 to 1.17) that its sampling loop reads; where one
# is missing the engine's own ``random`` is used.
_ENGINE_STATE = (
    "rng",
    "d",
    "l_bounds",
    "u_bounds",
    "cell_size",
    "grid_size",
    "radius",
    "radius_factor",
    "radius_squared",
    "ncandidates",
    "hypersphere_method",
    "sample_grid",
    "sample_pool",
    "num_generated",
)


def poisson_disk_sample(engine: qmc.PoissonDisk, n: int) -> np.ndarray:
    """``engine.random(n)`` of a fresh SciPy ``PoissonDisk``, the same points at compiled speed.

    Bridson's sampler as SciPy runs it: the same random draws in the same order (centres and
    candidates from ``engine.rng``), with the test of each candidate against the grid done by
    :func:`~swarm_cover_env.core.kernels.poisson_accept_kernel` instead of SciPy's per-candidate
    numpy calls (about 50 us each; a 100-agent formation makes ~5e3 of them). The result, and
    what is left of ``rng``, equal SciPy's bit for bit (a test holds them equal); on the numpy
    backend, for an engine that already drew, or where SciPy's internals differ, it is
    ``engine.random(n)`` itself.

    Parameters
    ----------
    engine
        A ``scipy.stats.qmc.PoissonDisk`` with ``hypersphere="volume"`` or ``"surface"`` and no
        optimization.
    n
        Number of points wanted (fewer come back when the space is full).

    Returns
    -------
    numpy.ndarray
        ``(n', d)`` points in the engine's bounds, ``n' <= n``.
    """
    kernel = poisson_accept_kernel()
    if (
        kernel is None
        or n <= 0
        or not isinstance(getattr(engine, "rng", None), np.random.Generator)
        or not all(hasattr(engine, name) for name in _ENGINE_STATE)
        or engine.num_generated
        or len(engine.sample_pool)
        or getattr(engine, "optimization_method", None) is not None
    ):
        return engine.random(n)
    grid = engine.sample_grid.reshape(-1, engine.d)  # a view: accepted points land in it
    grid_size = np.asarray(engine.grid_size, dtype=np.int64)
    lower = np.asarray(engine.l_bounds, dtype=np.float64)
    upper = np.asarray(engine.u_bounds, dtype=np.float64)
    cell_size, radius_squared = float(engine.cell_size), float(engine.radius_squared)
    reach = engine.radius * engine.radius_factor
    first = engine.rng.uniform(engine.l_bounds, engine.u_bounds)
    # the first point enters unconditionally (a negative radius accepts it into the empty grid)
    kernel(grid, grid_size, lower, upper, cell_size, -1.0, first[None, :], 1, np.empty(1, np.int64))
    pool, drawn = [first], [first]
    accepted = np.empty(engine.ncandidates, dtype=np.int64)
    while pool and len(drawn) < n:
        center = pool.pop(int(engine.rng.integers(len(pool))))
        candidates = engine.hypersphere_method(center, reach, engine.ncandidates)
        count = kernel(
            grid,
            grid_size,
            lower,
            upper,
            cell_size,
            radius_squared,
            candidates,
            n - len(drawn),
            accepted,
        )
        for row in accepted[:count]:
            pool.append(candidates[row])
            drawn.append(candidates[row])
    engine.sample_pool = pool
    engine.num_generated += len(drawn) + n  # SciPy counts the drawn in _random, n in random
    return np.array(drawn)


class NoRoomError(ValueError):
    """A region holds fewer Poisson-disk spaced points than asked for."""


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
    if count > 1 and min_separation > float(np.max(high - low)):
        raise ValueError(
            f"min_separation={min_separation} m is wider than the formation "
            f"({float(np.max(high - low)):.3g} m): no two interior agents fit"
        )
    if min_separation == 0 or count == 1:  # one agent needs no spacing
        out: list[np.ndarray] = []
        have = drawn = 0
        while have < count:
            if drawn > MAX_REJECTION_DRAWS * (count + 8):
                # a region this small (or empty: an edge margin wider than the formation)
                # would make the loop run for ever
                raise ValueError(
                    f"the region where interior agents may go holds {have / drawn:.2g} of its "
                    f"bounding box (found {have} of {count} agents in {drawn:,} draws): "
                    "enlarge the formation or lower its edge margin"
                )
            size = 2 * (count - have) + 16
            batch = rng.uniform(low, high, size=(size, dim))
            batch = batch[inside(batch)]
            out.append(batch)
            have += len(batch)
            drawn += size
        return np.concatenate(out)[:count]
    side = float(np.max(high - low))
    # Bridson's sampler keeps a grid of (side / r)^d cells: bound it before it is allocated.
    # in logarithms: (side / min_separation) ** dim over- or underflows for extreme values
    log_cells = dim * (math.log10(side) - math.log10(min_separation)) if side > 0 else -math.inf
    cells = 10.0 ** min(log_cells, 300.0)
    if not log_cells <= math.log10(MAX_POISSON_CELLS):
        raise ValueError(
            f"min_separation={min_separation} m is too small for a formation {side:.3g} m "
            f"across ({cells:.3g} sampler cells, at most {MAX_POISSON_CELLS:.0e}); raise it, "
            "or give 0 for uniform interior agents"
        )
    engine = qmc.PoissonDisk(d=dim, radius=min_separation / side, rng=rng)
    # Bridson's sampler grows the set sequentially; a modest oversample of the box is enough
    # (filling the whole box is several times slower). Fall back to a full fill if short.
    probe = low + side * rng.random((4096, dim))
    inside_fraction = max(inside(probe).mean(), 1e-3)
    wanted = int(np.ceil(2.0 * count / inside_fraction)) + 8
    candidates = low + side * poisson_disk_sample(engine, wanted)
    candidates = candidates[inside(candidates)]
    if len(candidates) < count:
        engine.reset()
        candidates = low + side * engine.fill_space()
        candidates = candidates[inside(candidates)]
    if len(candidates) < count:
        raise NoRoomError(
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
# Unit vertex sets of the 3D boundary polytopes (scaled to the circumradius when used).
POLYTOPES: dict[str, np.ndarray] = {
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
    if boundary not in POLYTOPES:
        raise ValueError(f"unknown polytope {boundary!r}; known: {sorted(POLYTOPES)}")
    unit = POLYTOPES[boundary]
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


def irregular_formation(
    n_agents: int,
    dim: int,
    rng: np.random.Generator,
    *,
    radius: float = 40.0,
    n_candidates: int | None = None,
    min_separation: float = 4.0,
    edge_agents: int = 0,
    center: Any = None,
) -> np.ndarray:
    """A formation with an irregular convex hull: random radii, a random stretch, edge agents.

    The boundary comes from ``n_candidates`` jittered directions (2D: one angle per sector; 3D:
    a Fibonacci sphere with Gaussian jitter) at radii drawn in ``[0.65, 1] · radius``,
    stretched by a random factor in ``[0.6, 1]`` along a random axis and rotated at random;
    the vertices of their convex hull are the boundary agents (candidates that are not
    vertices are dropped, so N_B varies with the seed). ``edge_agents`` agents sit exactly on
    hull facets (the case of agents collinear with an edge, or coplanar with a face), the rest
    is a Poisson-disk fill at least ``min_separation / 2`` inside the facets.

    Parameters
    ----------
    n_agents
        Team size N (boundary included).
    dim
        2 or 3.
    rng
        Randomness of the whole formation.
    radius
        Largest boundary radius (m).
    n_candidates
        Boundary candidates (default 10 in 2D, 16 in 3D).
    min_separation
        Poisson-disk spacing of the interior (m); 0 gives uniform points.
    edge_agents
        Agents placed on the hull facets (not vertices).
    center
        Centre (default the origin in 2D and (0, 0, 60) m in 3D, airborne).

    Returns
    -------
    numpy.ndarray
        ``(N, dim)``; rows ``0 .. N_B-1`` are the hull vertices, then the edge agents, then the
        interior.

    Raises
    ------
    ValueError
        On a bad dimension or counts, or if the hull holds fewer than N agents
        (:class:`NoRoomError` when :data:`HULL_ATTEMPTS` random hulls leave no room for the
        interior at ``min_separation``).
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    check_positive(radius, "radius")
    sep = check_positive(min_separation, "min_separation", allow_zero=True)
    count = (10 if dim == 2 else 16) if n_candidates is None else int(n_candidates)
    if count < dim + 1:
        raise ValueError(f"n_candidates must be >= {dim + 1}, got {count}")
    if edge_agents < 0:
        raise ValueError(f"edge_agents must be >= 0, got {edge_agents}")
    if center is None:
        ctr = np.array([0.0, 0.0]) if dim == 2 else np.array([0.0, 0.0, 60.0])
    else:
        ctr = as_finite_array(center, "center", ndim=1, last_dim=dim)
    # A random hull can be too thin for the interior at this spacing (about 3 draws in 1000 at
    # the scenarios' settings): the hull is then drawn again from the same generator, so a
    # formation that fits at once is the same as without the retry.
    args = (n_agents, dim, rng, radius, count, sep, edge_agents, ctr)
    for _ in range(HULL_ATTEMPTS - 1):
        try:
            return _irregular_draw(*args)
        except NoRoomError:
            pass
    try:
        return _irregular_draw(*args)
    except NoRoomError as exc:
        raise NoRoomError(f"{exc} (in {HULL_ATTEMPTS} random hulls)") from None


def _irregular_draw(
    n_agents: int,
    dim: int,
    rng: np.random.Generator,
    radius: float,
    count: int,
    sep: float,
    edge_agents: int,
    ctr: np.ndarray,
) -> np.ndarray:
    """One draw of :func:`irregular_formation`'s hull and agents (checked arguments)."""
    # Stratified directions with jitter: irregular, yet around the whole centre (a hull from
    # directions bunched on one side would be a sliver with no room for the interior).
    if dim == 2:
        angle = 2 * np.pi * (np.arange(count) + rng.uniform(0.1, 0.9, count)) / count
        direction = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    else:
        k = np.arange(count) + 0.5
        polar = np.arccos(1 - 2 * k / count)
        azimuth = np.pi * (1 + 5**0.5) * k
        direction = np.stack(
            [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], 1
        )
        direction += rng.normal(scale=0.25, size=direction.shape)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = direction * rng.uniform(0.65, 1.0, (count, 1))
    rotation, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    stretch = np.ones(dim)
    stretch[0] = rng.uniform(0.6, 1.0)
    points = ctr + radius * (points * stretch) @ rotation.T
    hull = ConvexHull(points)
    vertices = points[hull.vertices]  # counter-clockwise in 2D
    n_boundary = len(vertices)
    if n_agents < n_boundary + 2 + edge_agents:
        raise ValueError(
            f"n_agents must be >= N_B + 2 + edge_agents = {n_boundary + 2 + edge_agents} for "
            f"this hull, got {n_agents}"
        )
    facets = hull.simplices[rng.integers(0, len(hull.simplices), edge_agents)]
    mix = rng.dirichlet(np.full(dim, 4.0), edge_agents)  # away from the facet's corners
    on_edges = np.einsum("kj,kjd->kd", mix, points[facets])
    equations = hull.equations
    margin = max(sep / 2, 1e-9)

    def inside(candidates: np.ndarray) -> np.ndarray:
        return np.all(candidates @ equations[:, :-1].T + equations[:, -1] <= -margin, axis=1)

    low, high = points.min(axis=0), points.max(axis=0)
    interior = _fill_interior(inside, low, high, n_agents - n_boundary - edge_agents, sep, rng)
    return np.vstack([vertices, on_edges, interior])
