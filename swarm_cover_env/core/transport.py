"""DNN transport: target abstraction, barycentric weights, weight schedule and global set points.

Paper Sections IV-V. Given a :class:`~swarm_cover_env.core.network.DNNGraph`:

* final desired positions ``p_i`` (eqs. (12)-(13)) in layer order, mentors first: ``D_i`` is
  the set of target samples in the closed simplex of the mentors' final positions and ``p_i``
  their mean. Leaders and uncooperative agents hold ``p_i = a_i``. An empty ``D_i`` (undefined
  in the paper) follows ``empty``; a final simplex that would fold is guarded by blending
  ``p_i`` toward the mentors' centroid until ``min ϖ >= ε``; a sliver final simplex keeps the
  guarded initial weights (docs/design.md, "Target abstraction", "Degeneracy guard",
  "Degenerate final simplices");
* initial and final barycentric weights ω, ϖ (eqs. (16)-(17));
* the schedule ``w(t) = (1 − β) ω + β ϖ`` with the quintic ``β = 10τ³ − 15τ⁴ + 6τ⁵``
  (eq. (18));
* the communication matrix ``L(t)`` (eq. (19)) and the global set points ``S(t)`` of Theorem 1,
  obtained by forward substitution in layer order (``L̃22`` is unit lower-triangular);
* the reference ``r_{i,d} = Σ_j w_ij(t) r_j`` from the mentors' actual positions (eq. (2)).
"""

from __future__ import annotations

import itertools
import time
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog, minimize
from scipy.spatial import ConvexHull, QhullError, cKDTree

from swarm_cover_env.core.network import (
    DNNGraph,
    Mode,
    _barycentric,
    _check_formation,
    _convex_hull,
    barycentric_inverse,
    build_dnn,
)
from swarm_cover_env.core.safety import close_pairs, separation_pushes
from swarm_cover_env.core.validation import as_finite_array, as_index_array, check_positive

__all__ = [
    "EMPTY_RULES",
    "LEADER_RULES",
    "TransportNetwork",
    "build_network",
    "closest_points_on_simplex",
    "place_leaders",
    "quintic",
]

EmptyRule = Literal["nearest", "centroid", "initial"]
EMPTY_RULES = ("nearest", "centroid", "initial")
LeaderRule = Literal["static", "zone"]
LEADER_RULES = ("static", "zone")
# Largest ratio between the scale factors of the leaders' affine image along the zone's principal
# axes: beyond it the follower simplices become slivers (docs/design.md, "Leaders that fly").
MAX_STRETCH = 3.0
SPREAD_PATIENCE = 20  # sweeps without a smaller total deficit before the spread stops (no room)
SPREAD_ITERATIONS = 100  # sweeps of the separation spread per layer (it stops once no pair is left)
CVT_TOLERANCE = 1e-3  # m: the Lloyd refinement stops once no final position moves farther
DEGENERACY_EPS = 0.02  # ε: smallest final barycentric weight (docs/design.md, "Degeneracy guard")
# A final mentor simplex whose shape ratio (|det| over the longest edge to the n-th power) is
# below this is a sliver: barycentric coordinates in it carry errors of about 1e-16 / ratio,
# so ϖ is not computed from D_i there (the agent keeps its initial weights, guarded).
SLIVER_TOL = 1e-7


def quintic(t: Any, t0: float, tf: float) -> np.ndarray:
    """The minimum-jerk schedule β(t) = 10τ³ − 15τ⁴ + 6τ⁵, τ = (t − t0)/(tf − t0) clamped to [0, 1].

    Paper eq. (w-schedule); C² with β(t0) = 0, β(tf) = 1. Works elementwise on arrays.
    """
    tau = np.clip((np.asarray(t, dtype=np.float64) - t0) / (tf - t0), 0.0, 1.0)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def _closest_on_segments(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    edge = end - start
    length2 = np.einsum("...d,...d->...", edge, edge)
    t = np.einsum("...d,...d->...", points - start, edge) / np.where(length2 > 0, length2, 1.0)
    return start + np.clip(t, 0.0, 1.0)[..., None] * edge


def closest_points_on_simplex(
    points: Any, vertices: Any, *, known_outside: bool = False
) -> np.ndarray:
    """Euclidean projection of each point onto its closed simplex (2D triangle or 3D tetrahedron).

    A point inside is its own projection; otherwise the projection lies on an edge (clamped
    segment projection) or, in 3D, inside a triangular face (kept when its barycentric
    coordinates in the face are non-negative).

    Parameters
    ----------
    points
        ``(K, n)`` query points.
    vertices
        ``(K, n+1, n)`` one simplex per point, or ``(n+1, n)`` shared by all.
    known_outside
        Skip the inside test when the caller knows no point lies in its simplex.

    Returns
    -------
    numpy.ndarray
        ``(K, n)`` projections.
    """
    pts = np.asarray(points, dtype=np.float64)
    verts = np.broadcast_to(
        np.asarray(vertices, dtype=np.float64), (len(pts), *np.shape(vertices)[-2:])
    )
    n_vertices = verts.shape[1]
    best = np.full(len(pts), np.inf)
    out = np.zeros_like(pts)

    def consider(candidate: np.ndarray) -> None:
        dist = np.einsum("kd,kd->k", candidate - pts, candidate - pts)
        better = dist < best
        best[better] = dist[better]
        out[better] = candidate[better]

    for i, j in itertools.combinations(range(n_vertices), 2):
        consider(_closest_on_segments(pts, verts[:, i], verts[:, j]))
    if pts.shape[1] == 3:
        for face in itertools.combinations(range(n_vertices), 3):
            a, b, c = (verts[:, f] for f in face)
            normal = np.cross(b - a, c - a)
            norm2 = np.einsum("kd,kd->k", normal, normal)
            height = np.einsum("kd,kd->k", pts - a, normal) / np.where(norm2 > 0, norm2, 1.0)
            foot = pts - height[:, None] * normal
            # barycentric coordinates of the foot in the face, from sub-triangle areas
            u = np.einsum("kd,kd->k", np.cross(c - b, foot - b), normal)
            v = np.einsum("kd,kd->k", np.cross(a - c, foot - c), normal)
            w = np.einsum("kd,kd->k", np.cross(b - a, foot - a), normal)
            inside_face = (u >= 0) & (v >= 0) & (w >= 0) & (norm2 > 0)
            consider(np.where(inside_face[:, None], foot, np.inf))
    if not known_outside:
        inside = _inside_simplices(pts, verts)
        out[inside] = pts[inside]
    return out


def _inside_simplices(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    inverse, _ = barycentric_inverse(vertices)
    return np.all(_barycentric(inverse, points) >= -1e-12, axis=1)


def _ball_candidates(
    tree: cKDTree, vertices: np.ndarray, extra: np.ndarray | float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (simplex row, sample) for samples within the simplex's circumscribing ball + extra."""
    centroid = vertices.mean(axis=1)
    radius = np.linalg.norm(vertices - centroid[:, None, :], axis=2).max(axis=1)
    hits = tree.query_ball_point(centroid, radius * (1 + 1e-9) + extra + 1e-9)
    lengths = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
    if lengths.sum() == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    owner = np.repeat(np.arange(len(hits)), lengths)
    sample = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits if len(h)])
    return owner, sample


def _ragged_gather(
    owners: np.ndarray, starts: np.ndarray, lengths: np.ndarray, values: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Expand ``values[starts[k] : starts[k] + lengths[k]]`` for each k, tagged by ``owners[k]``."""
    total = int(lengths.sum())
    owner = np.repeat(owners, lengths)
    within = np.arange(total) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    return owner, values[np.repeat(starts, lengths) + within]


def _nearest_points(
    tree: cKDTree, targets: np.ndarray, vertices: np.ndarray, chunk_pairs: int = 2_000_000
) -> np.ndarray:
    """For each simplex, the point of it closest to the target set (empty rule "nearest").

    Exact. The simplices hold no sample (their D_i is empty), so projections lie on their
    boundaries. The samples nearest the vertices and the centroid give an upper bound δ on the
    simplex-to-set distance; a better sample lies within δ + R of the centroid (R the radius
    about the centroid). Those candidates are screened with the facet-plane lower bound
    ``max_j(−λ_j / |∇λ_j|)`` and only the survivors are projected exactly.
    """
    k, n_vertices, dim = vertices.shape
    centroid = vertices.mean(axis=1)
    radius = np.linalg.norm(vertices - centroid[:, None, :], axis=2).max(axis=1)
    probes = np.concatenate([vertices, centroid[:, None, :]], axis=1).reshape(-1, dim)
    _, probe_hit = tree.query(probes)
    probe_owner = np.repeat(np.arange(k), n_vertices + 1)
    probe_proj = closest_points_on_simplex(
        targets[probe_hit], vertices[probe_owner], known_outside=True
    )
    probe_dist = np.linalg.norm(probe_proj - targets[probe_hit], axis=1).reshape(k, -1)
    best_dist = probe_dist.min(axis=1)
    best_point = probe_proj.reshape(k, n_vertices + 1, dim)[np.arange(k), probe_dist.argmin(axis=1)]
    inverse, _ = barycentric_inverse(vertices)
    gradient_norm = np.linalg.norm(inverse[..., :-1], axis=-1)  # (k, n+1)
    scaled = inverse / np.where(gradient_norm > 0, gradient_norm, 1.0)[..., None]
    reach = radius + best_dist + 1e-9
    count = tree.query_ball_point(centroid, reach, return_length=True)
    cuts = np.searchsorted(np.cumsum(count), np.arange(chunk_pairs, count.sum(), chunk_pairs))
    for rows in np.split(np.arange(k), cuts + 1):
        if len(rows) == 0:
            continue
        hits = tree.query_ball_point(centroid[rows], reach[rows])
        owner = np.repeat(rows, count[rows])
        sample = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
        bound = -_barycentric(scaled[owner], targets[sample]).min(axis=1)
        keep = bound < best_dist[owner]
        owner, sample = owner[keep], sample[keep]
        if len(owner) == 0:
            continue
        proj = closest_points_on_simplex(targets[sample], vertices[owner], known_outside=True)
        dist = np.linalg.norm(proj - targets[sample], axis=1)
        order = np.lexsort((sample, dist, owner))  # nearest first, ties to the lowest sample
        first = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
        better = dist[first] < best_dist[owner[first]]
        best_dist[owner[first][better]] = dist[first][better]
        best_point[owner[first][better]] = proj[first][better]
    return best_point


def _zone_halfspaces(targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Facets ``H x + h <= 0`` of conv(D), the convex stand-in of the zone for leader placement."""
    dim = targets.shape[1]
    try:
        hull = ConvexHull(targets)
    except QhullError:
        raise ValueError(
            f"leaders='zone' needs target samples that span R^{dim} (their convex hull is the "
            f"region the leaders are placed in), got {len(targets)} degenerate samples"
        ) from None
    return hull.equations[:, :-1], hull.equations[:, -1]


def place_leaders(
    positions: Any,
    leaders: Any,
    targets: Any,
    *,
    inset: float = 0.0,
    max_stretch: float = MAX_STRETCH,
) -> np.ndarray:
    """Final positions of flying leaders: the largest affine image of their polytope in conv(D).

    The leaders' final positions are ``p_k = c + R diag(s) Rᵀ (a_k − ā)``, with ``ā`` the
    centroid of the leaders' initial positions, ``R`` the principal axes of the target samples
    (eigenvectors of their covariance) and ``s > 0`` the scale factors along them. ``(s, c)``
    solve the convex program

        maximize Σ_d log s_d   subject to   H p_k + h <= −inset  for every leader k,
                                            s_i <= max_stretch · s_j,

    where ``H x + h <= 0`` are the facets of the convex hull of the target samples D: the leaders'
    polytope is the largest (in volume) axis-stretched copy of the initial one that fits in
    conv(D). The constraints are linear in (s, c), so the feasible set is convex; the similarity
    solution (all s_d equal, a linear program solved by HiGHS) starts SLSQP, and the result is
    scaled back about ``c`` if rounding left any constraint violated. Because the map is affine,
    every follower's initial barycentric coordinates keep their meaning in the final polytope
    (docs/design.md, "Leaders that fly").

    Parameters
    ----------
    positions
        ``(N, n)`` initial positions ``a_i`` (m).
    leaders
        Indices of the agents to place (``V_0``: the boundary agents and the core).
    targets
        ``(M, n)`` target samples D; their convex hull must have an interior.
    inset
        Distance (m) the leaders keep inside the facets of conv(D), >= 0.
    max_stretch
        Largest ratio between two scale factors, >= 1 (1 keeps the shape: a similarity).

    Returns
    -------
    numpy.ndarray
        ``(len(leaders), n)`` final positions, in the same order as ``leaders``.

    Raises
    ------
    ValueError
        On bad shapes, degenerate targets, a negative inset, ``max_stretch < 1``, or an inset
        so large that no copy of the polytope fits.
    """
    pts = as_finite_array(positions, "positions", ndim=2, last_dim=(2, 3))
    tgt = as_finite_array(targets, "targets", ndim=2, last_dim=pts.shape[1])
    idx = as_index_array(leaders, "leaders", len(pts))
    check_positive(inset, "inset", allow_zero=True)
    if not (np.isfinite(max_stretch) and max_stretch >= 1):
        raise ValueError(f"max_stretch must be >= 1, got {max_stretch!r}")
    dim = pts.shape[1]
    normals, offsets = _zone_halfspaces(tgt)
    corners = pts[idx]
    centre = corners.mean(axis=0)
    _, axes = np.linalg.eigh(np.cov(tgt.T))
    local = (corners - centre) @ axes  # (L, n) leaders in the zone's principal frame
    along = normals @ axes  # (F, n)
    # Row (facet f, leader k) of the constraints in the variables x = (s_1..s_n, c_1..c_n).
    scale_part = (local[None, :, :] * along[:, None, :]).reshape(-1, dim)
    shift_part = np.repeat(normals, len(corners), axis=0)
    bound = np.repeat(-inset - offsets, len(corners))

    similar = linprog(
        np.r_[-1.0, np.zeros(dim)],
        A_ub=np.hstack([scale_part.sum(axis=1, keepdims=True), shift_part]),
        b_ub=bound,
        bounds=[(0, None)] + [(None, None)] * dim,
        method="highs",
    )
    if similar.status != 0 or similar.x[0] <= 1e-9:
        raise ValueError(
            f"no copy of the leaders' polytope fits {inset} m inside the convex hull of the "
            "target samples; lower the inset"
        )
    x0 = np.r_[np.full(dim, similar.x[0]), similar.x[1:]]
    a_ub = np.hstack([scale_part, shift_part])
    pairs = [(i, j) for i in range(dim) for j in range(dim) if i != j]
    stretch = np.zeros((len(pairs), 2 * dim))
    for row, (i, j) in enumerate(pairs):
        stretch[row, i], stretch[row, j] = -1.0, max_stretch  # s_i <= κ s_j
    constraints = [
        {"type": "ineq", "fun": lambda x: bound - a_ub @ x, "jac": lambda x: -a_ub},
        {"type": "ineq", "fun": lambda x: stretch @ x, "jac": lambda x: stretch},
    ]
    floor = 1e-6 * similar.x[0]
    result = minimize(
        lambda x: -np.sum(np.log(np.maximum(x[:dim], floor))),
        x0,
        jac=lambda x: np.r_[-1.0 / np.maximum(x[:dim], floor), np.zeros(dim)],
        method="SLSQP",
        bounds=[(floor, None)] * dim + [(None, None)] * dim,
        constraints=constraints,
        options={"maxiter": 200, "ftol": 1e-10},
    )
    x = result.x if result.success and np.all(np.isfinite(result.x)) else x0
    if np.sum(np.log(x[:dim])) < np.sum(np.log(x0[:dim])):
        x = x0
    scales, shift = x[:dim], x[dim:]
    # SLSQP meets the constraints only to its tolerance: shrink about c until they hold exactly.
    slack = bound - shift_part @ shift
    load = scale_part @ scales
    if np.any(load > slack):
        tight = load > 0
        scales = scales * min(1.0, float(np.min(slack[tight] / load[tight])) * (1 - 1e-12))
    return shift + (local * scales) @ axes.T


def _step_within(
    start: np.ndarray, step: np.ndarray, normals: np.ndarray, offsets: np.ndarray
) -> np.ndarray:
    """Largest ``τ in [0, 1]`` per row with ``start + τ·step`` inside ``H x + h <= 0``, ``(K,)``."""
    rate = step @ normals.T
    room = -(start @ normals.T + offsets)  # offsets (F,) or per row (K, F)
    limit = np.where(rate > 0, room / np.where(rate > 0, rate, 1.0), np.inf)
    return np.clip(limit.min(axis=1), 0.0, 1.0)


def _spread(
    final: np.ndarray,
    weights: np.ndarray,
    mentors: np.ndarray,
    layers: list[np.ndarray],
    movable: np.ndarray,
    d_min: float,
    epsilon: float,
    zone: tuple[np.ndarray, np.ndarray],
    leaders: np.ndarray | None = None,
    iterations: int = SPREAD_ITERATIONS,
) -> tuple[np.ndarray, np.ndarray]:
    """Spread final positions to ``d_min`` apart while keeping every follower in its mentors' hull.

    Projected Jacobi relaxation of the pairwise constraints ``‖p_i − p_j‖ >= d_min``. Each
    sweep finds the pairs closer than ``d_min`` and pushes them apart along their line
    (:func:`~swarm_cover_env.core.safety.separation_pushes`). No push takes an agent farther
    out of conv(D) than it was before plus ``d_min / 2``; flying leaders stay inside it, so
    every follower does. Then, in layer order, every movable follower takes the point of its
    mentors' ε-shrunk final simplex nearest its wanted position (its own position when it was
    not pushed, so a mentor's move does not drag it), which gives ϖ_i >= ε and
    ``p_i = Σ_j ϖ_ij p_j`` exactly: the paper's positivity and hull guarantees hold after every
    sweep. It stops when no pair is left, after ``iterations`` sweeps, or when the pairs' total
    deficit has not decreased (by 1 %) for :data:`SPREAD_PATIENCE` sweeps; where the simplices
    leave no room, pairs remain (the flight-time safety filter is the separate guard).

    Parameters
    ----------
    final
        ``(N, n)`` final positions from the target abstraction.
    weights
        ``(N, n+1)`` their ϖ (rows of sources unused).
    mentors
        ``(N, n+1)`` mentor indices (-1 for sources).
    layers
        Followers of each mentee layer, in forward order.
    movable
        ``(N,)`` bool: followers whose ϖ may change, and flying leaders.
    d_min
        Separation (m), > 0.
    epsilon
        Smallest barycentric weight kept.
    zone
        ``(H, h)``: the facets ``H x + h <= 0`` of conv(D) (inset for flying leaders).
    leaders
        The flying leaders (movable, kept in ``zone``); None when leaders are static.
    iterations
        Maximum number of sweeps.

    Returns
    -------
    final, weights
        The spread positions ``(N, n)`` and weights ``(N, n+1)``.
    """
    pos = final.copy()
    varpi = weights.copy()
    normals, offsets = zone
    goal = d_min * (1 + 1e-6)
    allowed = np.maximum((pos @ normals.T + offsets).max(axis=1), 0.0) + 0.5 * d_min
    if leaders is not None:
        allowed[leaders] = 0.0
    best, since_best = np.inf, 0
    for _ in range(iterations):
        i, j = close_pairs(pos, goal)
        if len(i) == 0:
            break
        # Where the zone has no room the pairs never vanish: stop once their total deficit
        # stops decreasing.
        gap = pos[i] - pos[j]
        deficit = float(np.sum(goal - np.sqrt(np.einsum("kd,kd->k", gap, gap))))
        if deficit < 0.99 * best:
            best, since_best = deficit, 0
        else:
            since_best += 1
            if since_best >= SPREAD_PATIENCE:
                break
        keep = movable[i] | movable[j]
        i, j = i[keep], j[keep]
        if len(i) == 0:
            break
        push = separation_pushes(pos, i, j, movable, goal)
        # No push takes an agent farther out of conv(D) than it was before the spread plus
        # d_min/2 (so that agents crowded just outside it can still part); flying leaders stay
        # in conv(D), so every follower does.
        excess = np.maximum((pos @ normals.T + offsets).max(axis=1), allowed)
        scale = _step_within(pos, push, normals, offsets[None, :] - excess[:, None])
        wanted = pos + scale[:, None] * push
        if leaders is not None:
            pos[leaders] = wanted[leaders]
        _place_followers(pos, varpi, wanted, mentors, layers, movable, epsilon)
    return pos, varpi


def _place_followers(
    pos: np.ndarray,
    varpi: np.ndarray,
    wanted: np.ndarray,
    mentors: np.ndarray,
    layers: list[np.ndarray],
    movable: np.ndarray,
    epsilon: float,
) -> None:
    """Put each follower, in layer order, where its mentors' ε-shrunk simplex is nearest ``wanted``.

    In place on ``pos`` ``(N, n)`` and ``varpi`` ``(N, n+1)``. A movable follower takes the
    point of ``{Σ λ_k v_k : λ_k >= ε}`` (``v_k`` its mentors' current final positions) nearest
    its ``wanted`` row; the others keep their ϖ and follow their mentors. Afterwards every
    follower has ``ϖ_i >= ε`` and ``p_i = Σ_j ϖ_ij p_j`` exactly, so the paper's positivity
    and hull guarantees hold.
    """
    n = pos.shape[1]
    for members in layers:
        verts = pos[mentors[members]]
        inverse, _ = barycentric_inverse(verts)
        lam = np.where(
            movable[members, None], _barycentric(inverse, wanted[members]), varpi[members]
        )
        out = lam.min(axis=1) < epsilon
        if np.any(out):
            shrunk = (1 - (n + 1) * epsilon) * verts[out] + epsilon * verts[out].sum(
                axis=1, keepdims=True
            )
            nearest = closest_points_on_simplex(wanted[members[out]], shrunk)
            lam[out] = _barycentric(inverse[out], nearest)
        lam = np.maximum(lam, epsilon)
        lam /= lam.sum(axis=1, keepdims=True)
        varpi[members] = lam
        pos[members] = np.einsum("kj,kjd->kd", lam, verts)


def _lloyd_refine(
    final: np.ndarray,
    weights: np.ndarray,
    mentors: np.ndarray,
    layers: list[np.ndarray],
    movable: np.ndarray,
    targets: np.ndarray,
    epsilon: float,
    zone: tuple[np.ndarray, np.ndarray],
    leaders: np.ndarray | None,
    sweeps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Move the final positions toward a centroidal Voronoi tessellation of D, graph kept.

    Constrained Lloyd iteration (Lloyd 1982; Cortés et al. 2004) on the abstraction's
    output. Each sweep assigns every sample of D to its nearest final position (every agent
    owns a cell: sources, uncooperative agents and static leaders too) and asks every movable
    agent for the centroid of its cell (an agent with an empty cell stays). Flying leaders
    step toward it as far as conv(D) allows; then, in layer order, every movable follower
    takes the point of its mentors' ε-shrunk final simplex nearest its centroid
    (:func:`_place_followers`), so ϖ_i >= ε and ``p_i = Σ_j ϖ_ij p_j`` hold after every sweep:
    the hull, positivity and Theorem 1's set points are the paper's, only ``p`` differs.
    Lloyd's cost ``Σ_s min_i ‖s − p_i‖²`` does not increase over an unconstrained sweep; the
    projections make it a heuristic here, which is why the sweep count is bounded. It stops
    after ``sweeps`` sweeps or when no position moves by more than 1 mm.

    Parameters
    ----------
    final, weights, mentors, layers, movable, epsilon, zone, leaders
        As for :func:`_spread`.
    targets
        ``(M, n)`` samples D.
    sweeps
        Maximum number of sweeps, >= 1.

    Returns
    -------
    final, weights
        The refined positions ``(N, n)`` and weights ``(N, n+1)``.
    """
    n = final.shape[1]
    pos = final.copy()
    varpi = weights.copy()
    normals, offsets = zone
    for _ in range(sweeps):
        _, owner = cKDTree(pos).query(targets)
        counts = np.bincount(owner, minlength=len(pos))
        sums = np.stack(
            [np.bincount(owner, weights=targets[:, d], minlength=len(pos)) for d in range(n)],
            axis=1,
        )
        centroid = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], pos)
        before = pos.copy()
        if leaders is not None:
            step = centroid[leaders] - pos[leaders]
            pos[leaders] += _step_within(pos[leaders], step, normals, offsets)[:, None] * step
        _place_followers(pos, varpi, centroid, mentors, layers, movable, epsilon)
        if np.abs(pos - before).max() < CVT_TOLERANCE:
            break
    return pos, varpi


@dataclass(frozen=True, eq=False)
class TransportNetwork:
    """The paper's DNN transport for one formation and target set (see :func:`build_network`).

    Attributes
    ----------
    graph
        The :class:`~swarm_cover_env.core.network.DNNGraph` (layers and mentors).
    targets
        ``(M, n)`` target samples ``D`` actually used (after any drop).
    final_positions
        ``(N, n)`` ``p_i`` (eq. (13)) with the empty-D_i rule and degeneracy guard applied.
    initial_weights, final_weights
        ``(N, n+1)`` ω and ϖ aligned with ``graph.mentors`` (zero rows for non-cooperative agents).
    target_counts
        ``(N,)`` ``|D_i|`` (0 for leaders and uncooperative agents).
    empty_target_agents
        Sorted cooperative agents whose ``D_i`` was empty.
    guarded_agents
        Sorted cooperative agents whose ``p_i`` the degeneracy guard moved.
    degenerate_agents
        Sorted cooperative agents whose mentors' final simplex is a sliver or flat (shape
        ratio below :data:`SLIVER_TOL`): their ϖ is their initial ω lifted to min ϖ ≥ ε and
        ``p_i = Σ_j ϖ_ij p_j`` (docs/design.md, "Degenerate final simplices").
    empty
        The empty-D_i rule used.
    leader_rule
        ``"static"`` (the paper: leaders hold ``p_i = a_i``) or ``"zone"`` (leaders fly to the
        affine image of their polytope placed by :func:`place_leaders`).
    separation
        The ``d_min`` (m) the final positions were spread to (0: the paper's abstraction).
    cvt_sweeps
        Most constrained Lloyd sweeps applied to the final positions (0: the paper's
        abstraction).
    t0, tf
        Start and end of the weight schedule (s).
    build_seconds
        Wall time of the build (graph + abstraction + weights).
    """

    graph: DNNGraph
    targets: np.ndarray
    final_positions: np.ndarray
    initial_weights: np.ndarray
    final_weights: np.ndarray
    target_counts: np.ndarray
    empty_target_agents: np.ndarray
    guarded_agents: np.ndarray
    degenerate_agents: np.ndarray
    empty: str
    t0: float
    tf: float
    leader_rule: str = "static"
    separation: float = 0.0
    cvt_sweeps: int = 0
    build_seconds: float = 0.0
    _layers: list[np.ndarray] = field(default_factory=list, repr=False)
    _safe_mentors: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]
    _cooperative_mask: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]

    # Convenience views of the graph ------------------------------------------------------
    @property
    def dim(self) -> int:
        """Dimension n."""
        return self.graph.dim

    @property
    def n_agents(self) -> int:
        """Team size N."""
        return self.graph.n_agents

    @property
    def positions(self) -> np.ndarray:
        """``(N, n)`` initial positions ``a_i``."""
        return self.graph.positions

    @property
    def leaders(self) -> np.ndarray:
        """``V_0``: boundary agents and the core."""
        return self.graph.leaders

    @property
    def boundary(self) -> np.ndarray:
        """``V_B``."""
        return self.graph.boundary

    @property
    def core(self) -> int:
        """The core leader."""
        return self.graph.core

    @property
    def uncooperative(self) -> np.ndarray:
        """``V_u``."""
        return self.graph.uncooperative

    @property
    def cooperative(self) -> np.ndarray:
        """``V_c``."""
        return self.graph.cooperative

    @property
    def layer(self) -> np.ndarray:
        """``(N,)`` layer of each agent."""
        return self.graph.layer

    @property
    def mentors(self) -> np.ndarray:
        """``(N, n+1)`` mentors, -1 where none."""
        return self.graph.mentors

    @property
    def depth(self) -> int:
        """Number of mentee layers M."""
        return self.graph.depth

    # Schedule ----------------------------------------------------------------------------
    def beta(self, t: float) -> float:
        """β(t) of the quintic schedule."""
        return float(quintic(t, self.t0, self.tf))

    def weights(self, t: float) -> np.ndarray:
        """``w(t) = (1 − β) ω + β ϖ``, ``(N, n+1)`` aligned with ``mentors`` (eq. (18))."""
        b = self.beta(t)
        return (1.0 - b) * self.initial_weights + b * self.final_weights

    def laplacian(self, t: float) -> sp.csr_matrix:
        """The communication matrix ``L(t)`` (eq. (19)) as ``(N, N)`` CSR.

        Diagonal −1; row i of a cooperative agent holds ``w_ij(t)`` at its mentors' columns.
        """
        w = self.weights(t)
        coop = self.cooperative
        rows = np.concatenate([np.arange(self.n_agents), np.repeat(coop, self.dim + 1)])
        cols = np.concatenate([np.arange(self.n_agents), self.mentors[coop].ravel()])
        vals = np.concatenate([-np.ones(self.n_agents), w[coop].ravel()])
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.n_agents, self.n_agents))

    def source_setpoints(self, t: float) -> np.ndarray:
        """``(N, n)`` set points of the sources at t: ``a_i + β(t) (p_i − a_i)``.

        Only source rows (leaders, uncooperative agents) are meaningful; cooperative rows hold
        the same formula. Static sources (``p_i = a_i``, always so for uncooperative agents and
        for leaders under ``leader_rule="static"``) stay at ``a_i`` exactly; flying leaders
        follow the straight minimum-jerk path of the schedule.
        """
        a = self.positions
        return a + self.beta(t) * (self.final_positions - a)

    def offsets(self, t: float | None = None) -> np.ndarray:
        """``O(t)`` of Theorem 1 as ``(N, n)``: the sources' set points, 0 for cooperative agents.

        ``t=None`` gives the final value (``p_i`` for sources), which is ``O`` at every t for
        static leaders.
        """
        out = self.final_positions.copy() if t is None else self.source_setpoints(t)
        out[self.cooperative] = 0.0
        return out

    def setpoints(self, t: float) -> np.ndarray:
        """Global desired positions ``s_i(t)``, ``(N, n)`` (Theorem 1, eq. (20)).

        Solves ``(I_n ⊗ L(t)) S + O(t) = 0`` by forward substitution layer by layer (mentors
        are in strictly lower layers), the sources on their paths of :meth:`source_setpoints`;
        ``s(t0) = a`` and ``s(tf) = p``.
        """
        w = self.weights(t)
        s = self.source_setpoints(t)
        for members in self._layers:
            s[members] = np.einsum("kj,kjd->kd", w[members], s[self.mentors[members]])
        return s

    def reference(self, actual_positions: Any, t: float) -> np.ndarray:
        """Desired positions ``r_{i,d}(t)`` from actual positions (paper eq. (2)).

        Parameters
        ----------
        actual_positions
            ``(..., N, n)`` actual positions ``r_j(t)`` (any leading batch axes).
        t
            Time (s).

        Returns
        -------
        numpy.ndarray
            ``(..., N, n)``: ``Σ_j w_ij(t) r_j`` for cooperative agents, the set points of
            :meth:`source_setpoints` for sources (``p_i`` when static).

        Raises
        ------
        ValueError
            If the trailing shape is not ``(N, n)``.
        """
        actual = np.asarray(actual_positions, dtype=np.float64)
        if actual.shape[-2:] != (self.n_agents, self.dim):
            raise ValueError(
                f"actual_positions must end in {(self.n_agents, self.dim)}, got {actual.shape}"
            )
        w = self.weights(t)
        gathered = actual[..., self._safe_mentors, :]  # (..., N, n+1, n)
        mixed = np.einsum("nk,...nkd->...nd", w, gathered)
        return np.where(self._cooperative_mask[:, None], mixed, self.source_setpoints(t))

    def summary(self) -> dict[str, Any]:
        """Counts for tables and JSON: N, N_B, core, depth, layer sizes, empty count, time."""
        return {
            "n_agents": self.n_agents,
            "dim": self.dim,
            "n_boundary": len(self.boundary),
            "core": self.core,
            "n_uncooperative": len(self.uncooperative),
            "n_cooperative": len(self.cooperative),
            "n_initial_simplices": len(self.graph.initial_simplices),
            "depth": self.depth,
            "layer_sizes": self.graph.layer_sizes.tolist(),
            "n_targets": len(self.targets),
            "n_empty_targets": len(self.empty_target_agents),
            "empty_target_agents": self.empty_target_agents.tolist(),
            "n_guarded": len(self.guarded_agents),
            "n_degenerate": len(self.degenerate_agents),
            "mode": self.graph.mode,
            "empty": self.empty,
            "leaders": self.leader_rule,
            "separation": self.separation,
            "cvt_sweeps": self.cvt_sweeps,
            "t0": self.t0,
            "tf": self.tf,
            "build_seconds": self.build_seconds,
        }


def _check_targets(
    targets: Any, positions: np.ndarray, drop_outside_targets: bool, static_leaders: bool = True
) -> np.ndarray:
    dim = positions.shape[1]
    tgt = as_finite_array(targets, "targets", ndim=2)
    if tgt.shape[0] == 0:
        raise ValueError("targets: the target set D is empty")
    if tgt.shape[1] != dim:
        raise ValueError(f"targets must be (M, {dim}) like positions, got {tgt.shape}")
    if not static_leaders:  # flying leaders carry the polytope to D: Assumption 1 is not needed
        return tgt
    equations = _convex_hull(positions).equations
    extent = np.ptp(positions, axis=0).max()
    outside = np.any(tgt @ equations[:, :-1].T + equations[:, -1] > 1e-9 * extent, axis=1)
    if np.any(outside):
        count = int(outside.sum())
        if not drop_outside_targets:
            first = int(np.flatnonzero(outside)[0])
            raise ValueError(
                f"targets: {count} of {len(tgt)} samples lie outside the leading polytope "
                f"(Assumption 1), e.g. sample {first} at {tgt[first].tolist()}; pass "
                "drop_outside_targets=True to drop them"
            )
        warnings.warn(
            f"dropped {count} of {len(tgt)} target samples outside the leading "
            "polytope (Assumption 1)",
            UserWarning,
            stacklevel=3,
        )
        tgt = tgt[~outside]
        if len(tgt) == 0:
            raise ValueError("targets: every sample lies outside the leading polytope")
    return tgt


def _check_graph(graph: DNNGraph, positions: Any, uncooperative: Iterable[int], mode: str) -> None:
    """Refuse a prebuilt graph of another formation, V_u or reading of Algorithm 2."""
    pts = _check_formation(positions)
    if pts.shape != graph.positions.shape or not np.array_equal(pts, graph.positions):
        raise ValueError("graph was built from other positions than the positions given")
    unc = np.unique(np.asarray(list(uncooperative), dtype=np.int64))
    if not np.array_equal(unc, np.sort(graph.uncooperative)):
        raise ValueError(
            f"graph has uncooperative agents {np.sort(graph.uncooperative).tolist()}, "
            f"the arguments {unc.tolist()}"
        )
    if graph.mode != mode:
        raise ValueError(f"graph was built with mode={graph.mode!r}, the arguments say {mode!r}")


def build_network(
    positions: Any,
    targets: Any,
    uncooperative: Iterable[int] = (),
    *,
    mode: Mode = "prune",
    empty: EmptyRule = "nearest",
    t0: float = 0.0,
    tf: float = 15.0,
    epsilon: float = DEGENERACY_EPS,
    drop_outside_targets: bool = False,
    graph: DNNGraph | None = None,
    leaders: LeaderRule = "static",
    leader_inset: float = 0.0,
    separation: float = 0.0,
    cvt_sweeps: int = 0,
) -> TransportNetwork:
    """Build the DNN transport of a formation toward a target set (paper Sections III-V).

    Parameters
    ----------
    positions
        ``(N, n)`` initial positions ``a_i`` (m), n in {2, 3}.
    targets
        ``(M, n)`` target samples ``D`` (m), inside the leading polytope (Assumption 1).
    uncooperative
        Indices of ``V_u`` (static, ``p_i = a_i``).
    mode
        Reading of Algorithm 2: ``"prune"`` (default) or ``"clamp-first"``.
    empty
        Rule for an empty ``D_i``: ``"nearest"`` (default: the point of the mentors' final simplex
        closest to D), ``"centroid"`` (its centroid) or ``"initial"`` (ϖ = ω).
    t0, tf
        Weight schedule interval (s), ``tf > t0``.
    epsilon
        Smallest final barycentric weight kept by the degeneracy guard, in [0, 1/(n+1)).
    drop_outside_targets
        Drop samples outside the leading polytope with a warning instead of raising.
    graph
        A prebuilt graph to reuse (must match ``positions`` and ``uncooperative``).
    leaders
        ``"static"`` (default, the paper): leaders hold ``p_i = a_i`` and the targets must lie
        in the leading polytope. ``"zone"``: the leaders (boundary and core) fly to the affine
        image of their polytope placed in conv(D) by :func:`place_leaders`; the targets may lie
        anywhere (docs/design.md, "Leaders that fly").
    leader_inset
        With ``leaders="zone"``: distance (m) the leaders keep inside conv(D).
    separation
        ``d_min`` (m): when > 0, each layer's final positions are spread to at least ``d_min``
        from every agent placed before them and from each other where their mentors' simplices
        leave room, keeping ϖ >= ε (see :func:`_spread`); 0 (default) is the paper's
        abstraction.
    cvt_sweeps
        When > 0, at most this many constrained Lloyd sweeps move the abstraction's final
        positions toward a centroidal Voronoi tessellation of D before the spread, each
        follower kept in its mentors' ε-shrunk final simplex (see :func:`_lloyd_refine`;
        docs/design.md, "Final positions on a centroidal tessellation"); 0 (default) is the
        paper's abstraction.

    Returns
    -------
    TransportNetwork

    Raises
    ------
    ValueError
        For bad positions (see :func:`~swarm_cover_env.core.network.build_dnn`), an empty or
        mis-shaped target set, targets outside the leading polytope, an unknown rule, bad times,
        or a ``graph`` built from other positions or another V_u. Degenerate final simplices
        never raise: see ``degenerate_agents``.
    """
    started = time.perf_counter()
    if empty not in EMPTY_RULES:
        raise ValueError(f"empty must be one of {EMPTY_RULES}, got {empty!r}")
    if leaders not in LEADER_RULES:
        raise ValueError(f"leaders must be one of {LEADER_RULES}, got {leaders!r}")
    if not (np.isfinite(t0) and np.isfinite(tf) and tf > t0):
        raise ValueError(f"need finite t0 < tf, got t0={t0}, tf={tf}")
    check_positive(separation, "separation", allow_zero=True)
    if isinstance(cvt_sweeps, bool) or not isinstance(cvt_sweeps, (int, np.integer)):
        raise TypeError(f"cvt_sweeps must be an int, got {type(cvt_sweeps).__name__}")
    if cvt_sweeps < 0:
        raise ValueError(f"cvt_sweeps must be >= 0, got {cvt_sweeps}")
    static = leaders == "static"
    if graph is None:
        pts = _check_formation(positions)
        tgt = _check_targets(targets, pts, drop_outside_targets, static)
        graph = build_dnn(pts, tgt.mean(axis=0), uncooperative, mode=mode)
    else:
        _check_graph(graph, positions, uncooperative, mode)
        tgt = _check_targets(targets, graph.positions, drop_outside_targets, static)
    n = graph.dim
    if not 0.0 <= epsilon < 1.0 / (n + 1):
        raise ValueError(f"epsilon must be in [0, 1/(n+1)) = [0, {1 / (n + 1):.3f}), got {epsilon}")
    a = graph.positions
    mentors = graph.mentors
    layers = graph.layer_members()
    coop = graph.cooperative

    initial_inverse, _ = barycentric_inverse(a[mentors[coop]])
    omega = np.zeros((graph.n_agents, n + 1))
    omega[coop] = _barycentric(initial_inverse, a[coop])

    tree = cKDTree(tgt)
    p = a.copy()  # uncooperative agents (and static leaders) hold p_i = a_i
    if not static:
        p[graph.leaders] = place_leaders(a, graph.leaders, tgt, inset=leader_inset)
    varpi = np.zeros_like(omega)
    counts = np.zeros(graph.n_agents, dtype=np.int64)
    empty_agents: list[np.ndarray] = []
    guarded: list[np.ndarray] = []
    degenerate: list[np.ndarray] = []
    # D_i of the previous layer, as ragged rows: samples[start[i] : start[i] + count[i]].
    prev_start = np.zeros(graph.n_agents, dtype=np.int64)
    prev_samples = np.zeros(0, dtype=np.int64)
    coop_mask = np.zeros(graph.n_agents, dtype=bool)
    coop_mask[coop] = True
    for level, members in enumerate(layers, start=1):
        verts = p[mentors[members]]  # (m, n+1, n) mentors' final positions
        inverse, volume = barycentric_inverse(verts)
        sliver = volume < SLIVER_TOL
        # A simplex created by a cooperative mentee c lies inside c's own final simplex (ϖ_c >= ε
        # keeps p_c interior), so its samples are among D_c; others search the k-d tree.
        parent = graph.parent[members]
        nested = (parent >= 0) & coop_mask[np.maximum(parent, 0)]
        nested &= graph.layer[np.maximum(parent, 0)] == level - 1
        rows = np.flatnonzero(nested)
        owner_n, sample_n = _ragged_gather(
            rows, prev_start[parent[rows]], counts[parent[rows]], prev_samples
        )
        rest = np.flatnonzero(~nested)
        owner_b, sample_b = _ball_candidates(tree, verts[rest])
        owner = np.concatenate([owner_n, rest[owner_b]])
        sample = np.concatenate([sample_n, sample_b])
        lam = _barycentric(inverse[owner], tgt[sample])
        keep = np.all(lam >= -1e-12, axis=1)
        owner, sample = owner[keep], sample[keep]
        order = np.argsort(owner, kind="stable")
        owner, sample = owner[order], sample[order]
        count = np.bincount(owner, minlength=len(members))
        prev_start[members] = np.cumsum(count) - count
        prev_samples = sample
        sums = np.stack(
            [np.bincount(owner, weights=tgt[sample, d], minlength=len(members)) for d in range(n)],
            axis=1,
        )
        new_p = sums / np.maximum(count, 1)[:, None]
        if np.any(count == 0):
            empty_agents.append(members[count == 0])
        hollow = (count == 0) & ~sliver  # slivers get their weights below, not a target point
        if np.any(hollow):
            if empty == "nearest":
                new_p[hollow] = _nearest_points(tree, tgt, verts[hollow])
            elif empty == "centroid":
                new_p[hollow] = verts[hollow].mean(axis=1)
            else:
                new_p[hollow] = np.einsum("kj,kjd->kd", omega[members[hollow]], verts[hollow])
        weights = np.zeros((len(members), n + 1))
        sound = ~sliver
        weights[sound] = _barycentric(inverse[sound], new_p[sound])
        low = np.where(sound, weights.min(axis=1), 1.0)
        fix = low < epsilon
        if np.any(fix):
            # Blend toward the centroid (weights 1/(n+1)) just enough to lift min ϖ to ε.
            share = ((epsilon - low[fix]) / (1.0 / (n + 1) - low[fix]))[:, None]
            new_p[fix] = (1 - share) * new_p[fix] + share * verts[fix].mean(axis=1)
            weights[fix] = (1 - share) * weights[fix] + share / (n + 1)
            guarded.append(members[fix])
        if np.any(sliver):
            # Siblings whose D_i hold the same few samples get (nearly) the same p_i, so a
            # mentee's final simplex can be a sliver and ϖ from it would be noise: keep the
            # initial weights ω, lifted to min ϖ ≥ ε, and place p_i by them (exact, in the hull).
            start = omega[members[sliver]]
            low0 = start.min(axis=1)
            share = np.clip((epsilon - low0) / (1.0 / (n + 1) - low0), 0.0, 1.0)[:, None]
            weights[sliver] = (1 - share) * start + share / (n + 1)
            new_p[sliver] = np.einsum("kj,kjd->kd", weights[sliver], verts[sliver])
            degenerate.append(members[sliver])
        p[members] = new_p
        varpi[members] = weights
        counts[members] = count

    if separation > 0 or cvt_sweeps > 0:
        movable = coop_mask.copy()
        if degenerate:
            movable[np.concatenate(degenerate)] = False  # sliver simplices: ϖ would be noise
        normals, offsets = _zone_halfspaces(tgt)
        flying = None
        if not static:
            movable[graph.leaders] = True
            flying = graph.leaders
            offsets = offsets + leader_inset
        if cvt_sweeps > 0:
            p, varpi = _lloyd_refine(
                p,
                varpi,
                mentors,
                layers,
                movable,
                tgt,
                epsilon,
                (normals, offsets),
                flying,
                cvt_sweeps,
            )
        if separation > 0:
            p, varpi = _spread(
                p, varpi, mentors, layers, movable, separation, epsilon, (normals, offsets), flying
            )

    return TransportNetwork(
        graph=graph,
        targets=tgt,
        final_positions=p,
        initial_weights=omega,
        final_weights=varpi,
        target_counts=counts,
        empty_target_agents=np.sort(np.concatenate(empty_agents))
        if empty_agents
        else np.zeros(0, np.int64),
        guarded_agents=np.sort(np.concatenate(guarded)) if guarded else np.zeros(0, np.int64),
        degenerate_agents=np.sort(np.concatenate(degenerate))
        if degenerate
        else np.zeros(0, np.int64),
        empty=empty,
        t0=float(t0),
        tf=float(tf),
        leader_rule=leaders,
        separation=float(separation),
        cvt_sweeps=int(cvt_sweeps),
        build_seconds=time.perf_counter() - started,
        _layers=layers,
        _safe_mentors=np.where(mentors >= 0, mentors, 0),
        _cooperative_mask=coop_mask,
    )
