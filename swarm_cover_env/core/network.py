"""The layered feed-forward mentor-mentee graph: Algorithm 1 (Nominal DNN) and 2 (Actual DNN).

Paper Section III. From the initial positions ``a_i`` in R^n (n = 2 or 3):

1. the boundary agents ``V_B`` are the vertices of the convex hull (docs/design.md, "Boundary");
2. the core leader is the agent of ``V − (V_B ∪ V_u)`` nearest the target centre (docs/design.md);
3. the leading polytope is split into a fan (2D) or cone (3D) of simplices from the core over
   the hull facets, so that ``N_L = N_B`` in 2D (docs/design.md);
4. layer by layer, every open simplex ``Q`` picks its best-centred member as mentee ``c_Q``
   (largest minimum barycentric coordinate, ties to the lowest index), links it to the
   n+1 vertices of ``Q`` (its mentors) and is replaced by the stellar subdivision
   ``EXP(Q, c_Q)`` (docs/design.md); the other members go to the first child, in vertex order, whose
   closed simplex holds them (docs/design.md); children without members close.

All simplices of a layer are processed at once (numpy, batched (n+1)x(n+1) inverses), so the
cost is O(N log N) for well-spread formations: each layer touches every unassigned agent once
and the depth grows like log N. Point location inside ``EXP(Q, c)`` needs no search: with
barycentric coordinates λ of a point and μ of ``c`` with respect to ``Q``, the point lies in the
child that replaces vertex k iff ``λ_j − μ_j λ_k / μ_k ≥ 0`` for all j.

Uncooperative agents ``V_u`` (Algorithm 2; docs/design.md):

* ``mode="prune"`` (default, the abstract's "prunes edges"): the Nominal DNN is built over all
  agents; an uncooperative agent still subdivides the simplex it was chosen in, but loses its
  incoming edges and becomes a layer-0 clamped source.
* ``mode="clamp-first"`` (the literal "V_0 ← V_0 ∪ V_u"): the uncooperative agents are inserted
  into the initial triangulation as layer-0 vertices before any cooperative mentee is chosen.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.validation import as_finite_array, as_index_array

__all__ = ["DNNGraph", "barycentric_inverse", "build_dnn"]

Mode = Literal["prune", "clamp-first"]
# Closed-simplex tolerance on barycentric coordinates (docs/design.md, "Initial simplices").
BARY_TOL = 1e-12
CHILD_TOL = 1e-12  # a child of EXP(Q, c) whose replaced coordinate μ_k is below this is flat


@dataclass(frozen=True, eq=False)
class DNNGraph:
    """The feed-forward DNN of a formation (output of :func:`build_dnn`).

    Attributes
    ----------
    positions
        ``(N, n)`` float64 initial positions ``a_i`` the graph was built from (m).
    boundary
        ``(N_B,)`` int64 hull-vertex agents ``V_B`` (counter-clockwise in 2D).
    core
        The core leader ``b_{N_B+1}``.
    uncooperative
        ``(|V_u|,)`` int64 sorted uncooperative agents.
    mode
        ``"prune"`` or ``"clamp-first"``.
    layer
        ``(N,)`` int64 layer of each agent in the Actual DNN (0 for leaders and ``V_u``).
    nominal_layer
        ``(N,)`` int64 layer in the Nominal DNN (differs from ``layer`` only for ``V_u`` in prune
        mode).
    mentors
        ``(N, n+1)`` int64 mentor set ``N_i`` of each cooperative agent (-1 where none).
    parent
        ``(N,)`` int64: for an agent chosen as mentee of simplex Q, the mentee whose subdivision
        created Q (-1 when Q is an initial simplex or for sources); Q lies inside that agent's
        own mentor simplex, which lets the target abstraction search samples hierarchically.
    initial_simplices
        ``(N_L, n+1)`` int64 the initial fan/cone ``S_1 .. S_{N_L}``.
    """

    positions: np.ndarray
    boundary: np.ndarray
    core: int
    uncooperative: np.ndarray
    mode: str
    layer: np.ndarray
    nominal_layer: np.ndarray
    mentors: np.ndarray
    parent: np.ndarray
    initial_simplices: np.ndarray

    @property
    def dim(self) -> int:
        """Dimension n of the motion space."""
        return int(self.positions.shape[1])

    @property
    def n_agents(self) -> int:
        """Team size N."""
        return int(self.positions.shape[0])

    @property
    def leaders(self) -> np.ndarray:
        """``V_0 = V_B ∪ {core}``, sorted ``(N_B + 1,)`` int64."""
        return np.sort(np.append(self.boundary, self.core))

    @property
    def sources(self) -> np.ndarray:
        """``V̂_0 = V_0 ∪ V_u``: every agent with no mentors, sorted int64."""
        return np.sort(np.concatenate([self.boundary, [self.core], self.uncooperative]))

    @property
    def cooperative(self) -> np.ndarray:
        """``V_c``: agents that follow mentors, sorted int64."""
        return np.flatnonzero(self.mentors[:, 0] >= 0)

    @property
    def roles(self) -> np.ndarray:
        """``(N,)`` int8 role codes indexing :data:`~swarm_cover_env.core.roles.ROLE_NAMES`."""
        role = np.full(self.n_agents, Role.COOPERATIVE, dtype=np.int8)
        role[self.boundary] = Role.BOUNDARY
        role[self.core] = Role.CORE
        role[self.uncooperative] = Role.UNCOOPERATIVE
        return role

    @property
    def depth(self) -> int:
        """Number of mentee layers M (the largest layer index)."""
        return int(self.layer.max())

    @property
    def layer_sizes(self) -> np.ndarray:
        """``(M+1,)`` number of agents introduced at each layer (``|V̂_l|``)."""
        return np.bincount(self.layer, minlength=self.depth + 1)

    def layer_members(self) -> list[np.ndarray]:
        """Cooperative agents of each mentee layer 1..M, in index order (forward order)."""
        coop = self.cooperative
        order = coop[np.argsort(self.layer[coop], kind="stable")]
        bounds = np.searchsorted(self.layer[order], np.arange(1, self.depth + 2))
        return [order[bounds[k] : bounds[k + 1]] for k in range(self.depth)]

    def edges(self) -> np.ndarray:
        """``(|E|, 2)`` int64 directed edges (mentor, mentee) of the Actual DNN."""
        coop = self.cooperative
        mentees = np.repeat(coop, self.dim + 1)
        return np.stack([self.mentors[coop].ravel(), mentees], axis=1)


def _small_inverse(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form inverse and determinant of a batch of 2x2 or 3x3 matrices ``(..., n, n)``.

    Rows with a zero determinant get a zero inverse (callers mask them by the determinant).
    """
    n = matrix.shape[-1]
    if n == 2:
        a, b = matrix[..., 0, 0], matrix[..., 0, 1]
        c, d = matrix[..., 1, 0], matrix[..., 1, 1]
        det = a * d - b * c
        adj = np.stack([np.stack([d, -b], -1), np.stack([-c, a], -1)], -2)
    else:
        r0, r1, r2 = matrix[..., 0, :], matrix[..., 1, :], matrix[..., 2, :]
        c0, c1, c2 = np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)
        det = np.einsum("...i,...i->...", r0, c0)
        adj = np.stack([c0, c1, c2], axis=-1)  # columns are cofactor rows: adj = cof^T
    safe = np.where(det != 0, det, 1.0)
    return np.where((det != 0)[..., None, None], adj / safe[..., None, None], 0.0), det


def barycentric_inverse(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses of the augmented vertex matrices of a batch of simplices (paper eq. (14)).

    Parameters
    ----------
    vertices
        ``(..., n+1, n)`` simplex vertices, n in {2, 3}.

    Returns
    -------
    inverse
        ``(..., n+1, n+1)``: ``inverse @ [x; 1]`` gives the barycentric coordinates of ``x``
        (zero for a flat simplex).
    volume_ratio
        ``(...,)`` ``|det|`` of the edge matrix divided by the n-th power of the longest edge
        from the first vertex: 0 for a flat simplex, order 1 for a well-shaped one.
    """
    n = vertices.shape[-1]
    base = vertices[..., 0, :]
    edges = vertices[..., 1:, :] - base[..., None, :]  # (..., n, n), row k = v_{k+1} - v_0
    # Coordinates c with x - v0 = edges^T c, so c = (edges^T)^{-1} (x - v0).
    inv_t, det = _small_inverse(np.swapaxes(edges, -1, -2))
    offset = -np.einsum("...ij,...j->...i", inv_t, base)
    inverse = np.zeros((*vertices.shape[:-2], n + 1, n + 1))
    inverse[..., 1:, :n] = inv_t
    inverse[..., 1:, n] = offset
    inverse[..., 0, :n] = -inv_t.sum(axis=-2)
    inverse[..., 0, n] = 1.0 - offset.sum(axis=-1)
    scale = np.max(np.linalg.norm(edges, axis=-1), axis=-1) ** n
    ratio = np.abs(det) / np.where(scale > 0, scale, 1.0)
    return inverse, ratio


def _barycentric(inverse: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates ``(K, n+1)`` of ``points (K, n)`` given per-point ``inverse``."""
    return np.einsum("kij,kj->ki", inverse[..., :-1], points) + inverse[..., -1]


def _locate_initial(positions: np.ndarray, agents: np.ndarray, simplices: np.ndarray) -> np.ndarray:
    """Index of the first initial simplex whose closed hull holds each agent, ``(K,)`` int64."""
    inverse, _ = barycentric_inverse(positions[simplices])  # (S, n+1, n+1)
    out = np.empty(len(agents), dtype=np.int64)
    chunk = max(1, 2_000_000 // max(1, len(simplices) * (positions.shape[1] + 1)))
    for start in range(0, len(agents), chunk):
        pts = positions[agents[start : start + chunk]]  # (k, n)
        lam = np.einsum("sij,kj->ksi", inverse[..., :-1], pts) + inverse[..., -1]  # (k, S, n+1)
        worst = lam.min(axis=2)
        inside = worst >= -BARY_TOL
        first = np.argmax(inside, axis=1)
        fallback = np.argmax(worst, axis=1)  # rounding left it outside all: take the closest
        out[start : start + chunk] = np.where(inside.any(axis=1), first, fallback)
    return out


def _subdivide_round(
    positions: np.ndarray,
    simplices: np.ndarray,
    members: np.ndarray,
    member_simplex: np.ndarray,
    candidate: np.ndarray,
    creator: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One layer of Algorithm 1 over all open simplices at once.

    Parameters
    ----------
    positions
        ``(N, n)`` initial positions.
    simplices
        ``(S, n+1)`` open simplices (agent ids).
    members
        ``(K,)`` unassigned agents; ``member_simplex (K,)`` the open simplex holding each.
    member_simplex
        See ``members``.
    candidate
        ``(K,)`` bool, whether a member may be chosen as mentee this round.
    creator
        ``(S,)`` the mentee whose subdivision created each open simplex (-1 for the initial fan).

    Returns
    -------
    mentees, mentee_simplex
        Chosen agents and the index of their simplex (their mentor set).
    new_simplices, new_members, new_member_simplex
        The open set of the next round and its members (simplices without a candidate pass
        through unchanged; children with no members are closed).
    new_creator
        ``(S',)`` creator of each new open simplex (this round's mentee, or unchanged).
    """
    n = positions.shape[1]
    inverse, _ = barycentric_inverse(positions[simplices])
    lam = _barycentric(inverse[member_simplex], positions[members])  # (K, n+1)
    score = np.where(candidate, lam.min(axis=1), -np.inf)
    order = np.lexsort((members, -score, member_simplex))
    sorted_simplex = member_simplex[order]
    head = np.ones(len(order), dtype=bool)
    head[1:] = sorted_simplex[1:] != sorted_simplex[:-1]
    first = order[head]
    first = first[np.isfinite(score[first])]  # simplices whose members hold no candidate
    chosen = np.zeros(len(members), dtype=bool)
    chosen[first] = True
    mentees = members[first]
    mentee_simplex = member_simplex[first]

    splits = np.full(len(simplices), -1, dtype=np.int64)  # simplex -> row in mentees
    splits[mentee_simplex] = np.arange(len(mentees))
    mu = lam[first]  # (m, n+1) barycentric coordinates of the mentees
    child_ok = mu > CHILD_TOL  # (m, n+1) children of EXP(Q, c) that are not flat

    rest = ~chosen
    rest_members = members[rest]
    rest_simplex = member_simplex[rest]
    rest_lam = lam[rest]
    row = splits[rest_simplex]
    moving = row >= 0

    # Children ids: passed-through simplices first, then the valid children of each split.
    passed_ids = np.flatnonzero(splits < 0)
    passed_ids = passed_ids[np.isin(passed_ids, rest_simplex[~moving])]
    child_rows, child_k = np.nonzero(child_ok)
    n_passed = len(passed_ids)
    child_index = np.full((len(mentees), n + 1), -1, dtype=np.int64)
    child_index[child_rows, child_k] = n_passed + np.arange(len(child_rows))
    child_vertices = simplices[mentee_simplex[child_rows]].copy()
    child_vertices[np.arange(len(child_rows)), child_k] = mentees[child_rows]

    new_member_simplex = np.empty(len(rest_members), dtype=np.int64)
    passed_map = np.full(len(simplices), -1, dtype=np.int64)
    passed_map[passed_ids] = np.arange(n_passed)
    new_member_simplex[~moving] = passed_map[rest_simplex[~moving]]

    if np.any(moving):
        lam_m = rest_lam[moving]
        mu_m = mu[row[moving]]
        ok_m = child_ok[row[moving]]
        # λ_k/μ_k; flat children (μ_k ≈ 0) get 0 and are masked out of the choice below
        ratio = np.where(ok_m, lam_m / np.where(ok_m, mu_m, 1.0), 0.0)
        # alpha[k, c, j]: coordinate j of the point in child c (vertex c replaced by the mentee)
        alpha = lam_m[:, None, :] - mu_m[:, None, :] * ratio[:, :, None]
        diag = np.arange(n + 1)
        alpha[:, diag, diag] = ratio
        worst = np.where(ok_m, alpha.min(axis=2), -np.inf)
        inside = worst >= -BARY_TOL
        pick = np.where(inside.any(axis=1), np.argmax(inside, axis=1), np.argmax(worst, axis=1))
        new_member_simplex[moving] = child_index[row[moving], pick]

    all_new = (
        np.concatenate([simplices[passed_ids], child_vertices])
        if len(child_vertices)
        else simplices[passed_ids]
    )
    used = np.zeros(len(all_new), dtype=bool)
    used[new_member_simplex] = True
    remap = np.cumsum(used) - 1
    new_creator = np.concatenate([creator[passed_ids], mentees[child_rows]])
    return (
        mentees,
        mentee_simplex,
        all_new[used],
        rest_members,
        remap[new_member_simplex],
        new_creator[used],
    )


def _check_formation(positions: Any) -> np.ndarray:
    pts = as_finite_array(positions, "positions", ndim=2, last_dim=(2, 3))
    n_agents, dim = pts.shape
    if n_agents < dim + 2:
        raise ValueError(
            f"positions: a {dim}D DNN needs at least n+2 = {dim + 2} agents (n+1 boundary "
            f"agents and a core), got {n_agents}"
        )
    unique, inverse, counts = np.unique(pts, axis=0, return_inverse=True, return_counts=True)
    if len(unique) < n_agents:
        dup = np.flatnonzero(counts[inverse.ravel()] > 1)[:2]
        raise ValueError(
            f"positions: agents {int(dup[0])} and {int(dup[1])} share the position "
            f"{pts[dup[0]].tolist()}; initial positions must be distinct"
        )
    return pts


def _convex_hull(pts: np.ndarray) -> ConvexHull:
    dim = pts.shape[1]
    flat = "collinear" if dim == 2 else "coplanar"
    try:
        hull = ConvexHull(pts)
    except QhullError:
        raise ValueError(
            f"positions: degenerate formation, the agents are {flat} (the leading polytope has "
            f"no interior in R^{dim})"
        ) from None
    extent = np.ptp(pts, axis=0).max()
    if hull.volume <= 1e-12 * extent**dim:
        raise ValueError(f"positions: degenerate formation, the agents are nearly {flat}")
    return hull


def build_dnn(
    positions: Any,
    target_center: Any,
    uncooperative: Iterable[int] = (),
    *,
    mode: Mode = "prune",
) -> DNNGraph:
    """Build the Actual DNN of a formation (paper Algorithms 1 and 2).

    Parameters
    ----------
    positions
        ``(N, n)`` initial positions ``a_i`` in metres, n in {2, 3}, N >= n+2, all distinct.
    target_center
        ``(n,)`` target centre ``a_tc`` (the mean of the target samples) used to pick the core.
    uncooperative
        Indices of ``V_u``; interior agents only.
    mode
        ``"prune"`` (default) or ``"clamp-first"``, see the module docstring.

    Returns
    -------
    DNNGraph

    Raises
    ------
    ValueError
        For non-finite or mis-shaped positions, fewer than n+2 agents, duplicate positions, a
        degenerate hull (collinear in 2D, coplanar in 3D), uncooperative indices out of range,
        repeated or on the boundary, no agent left for the core, or an unknown mode.
    """
    pts = _check_formation(positions)
    n_agents, dim = pts.shape
    center = as_finite_array(target_center, "target_center", ndim=1, last_dim=dim)
    if mode not in ("prune", "clamp-first"):
        raise ValueError(f"mode must be 'prune' or 'clamp-first', got {mode!r}")
    unc = as_index_array(list(uncooperative), "uncooperative", n_agents)
    hull = _convex_hull(pts)
    boundary = np.asarray(hull.vertices, dtype=np.int64)  # CCW in 2D
    on_boundary = np.intersect1d(unc, boundary)
    if len(on_boundary):
        raise ValueError(
            f"uncooperative agent {int(on_boundary[0])} is a boundary agent (a vertex of the "
            "convex hull); boundary agents are leaders and cannot be uncooperative"
        )
    eligible = np.setdiff1d(np.arange(n_agents), np.concatenate([boundary, unc]))
    if len(eligible) == 0:
        raise ValueError("no interior cooperative agent is left to serve as the core leader")
    core = int(eligible[np.argmin(np.linalg.norm(pts[eligible] - center, axis=1))])

    if dim == 2:
        facets = np.stack([boundary, np.roll(boundary, -1)], axis=1)
    else:
        facets = np.asarray(hull.simplices, dtype=np.int64)
    initial = np.concatenate([np.full((len(facets), 1), core), facets], axis=1)
    _, volume = barycentric_inverse(pts[initial])
    initial = initial[volume > 1e-12]  # a core on a hull facet makes that cone flat

    layer = np.zeros(n_agents, dtype=np.int64)
    mentors = np.full((n_agents, dim + 1), -1, dtype=np.int64)
    is_unc = np.zeros(n_agents, dtype=bool)
    is_unc[unc] = True
    leader_mask = np.zeros(n_agents, dtype=bool)
    leader_mask[boundary] = True
    leader_mask[core] = True
    members = np.flatnonzero(~leader_mask)
    simplices = initial
    member_simplex = _locate_initial(pts, members, initial)
    creator = np.full(len(simplices), -1, dtype=np.int64)
    parent = np.full(n_agents, -1, dtype=np.int64)

    if mode == "clamp-first":
        while np.any(is_unc[members]):
            inserted, _, simplices, members, member_simplex, creator = _subdivide_round(
                pts, simplices, members, member_simplex, is_unc[members], creator
            )
            if len(inserted) == 0:  # pragma: no cover - every uncooperative member is a candidate
                raise RuntimeError("clamp-first insertion made no progress")

    level = 0
    while len(members):
        level += 1
        everyone = np.ones(len(members), dtype=bool)
        mentees, mentee_simplex, next_simplices, members, member_simplex, next_creator = (
            _subdivide_round(pts, simplices, members, member_simplex, everyone, creator)
        )
        layer[mentees] = level
        mentors[mentees] = simplices[mentee_simplex]
        parent[mentees] = creator[mentee_simplex]
        simplices, creator = next_simplices, next_creator

    nominal_layer = layer.copy()
    if mode == "prune":
        layer[unc] = 0
        mentors[unc] = -1
    return DNNGraph(
        positions=pts,
        boundary=boundary,
        core=core,
        uncooperative=unc,
        mode=mode,
        layer=layer,
        nominal_layer=nominal_layer,
        mentors=mentors,
        parent=parent,
        initial_simplices=initial,
    )
