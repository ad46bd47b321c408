"""Per-agent observations, the global state, and the per-step geometry of B swarms at once.

Every feature is normalized and clipped to ``[-OBS_BOUND, OBS_BOUND]``; the table is in the
:class:`~swarm_cover_env.env.SwarmCoverEnv` docstring. Everything here works on a batch of B
swarms of N agents with arrays ``(B, N, ...)`` and no Python loop over swarms or agents, so that
the PettingZoo env (B = 1) and the batched vector envs run the same code and give the same
numbers, bit for bit:

* :class:`SwarmIndex` is one k-d tree over the live agents of all B swarms. Each swarm sits on
  its own level of an extra coordinate, ``swarm × gap`` with ``gap`` a power of two larger than
  any distance within a swarm: distances within a swarm are computed exactly as without it (the
  extra coordinate differs by exactly 0), and no query can reach across swarms.
* :class:`CoverageTracker` keeps each target sample's nearest agent between steps and re-queries
  only the samples whose nearest agent may have changed (a bound from the agents' displacement);
  the Lloyd cost it returns is exact at every step.
* :class:`SensingField` is the density of target samples around a point, precomputed on a grid at
  reset and interpolated (bilinear, trilinear in 3D): O(1) per agent.
* :class:`StepFrame` is the geometry of one step that observations, rewards and metrics share,
  each piece computed on first use.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from functools import cached_property
from typing import Any, ClassVar, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from swarm_cover_env.config import ObservationConfig
from swarm_cover_env.core.control import chain_state
from swarm_cover_env.core.dynamics import QuadParams
from swarm_cover_env.core.kernels import (
    await_count,
    coverage_aside_kernel,
    field_read_kernel,
    lloyd_search_kernel,
    nearest_two_kernel,
    neighbours_kernel,
    neighbours_shared_kernel,
    observe_kernel,
    sample_tiles,
)
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.workers import Pending, run_aside, threads
from swarm_cover_env.core.zones import TargetZone, zone_groups

__all__ = [
    "OBS_BOUND",
    "CoverageTracker",
    "Observer",
    "SensingField",
    "StepFrame",
    "SwarmIndex",
    "TargetSet",
    "zone_groups",
]

OBS_BOUND = 10.0  # every normalized feature is clipped to [-10, 10]
# threads of a k-d tree query (results do not depend on it; on 2 cores, thread start-up
# costs more than it saves at these sizes)
QUERY_WORKERS = 1
N_ROLES = len(Role)
# Grid spacing of the sensing field, in sensing radii: the count in a disc of radius r changes
# over a length r, so r/4 keeps the interpolation error near the zone's rim to a few samples.
SENSING_GRID = 0.25
# A swarm whose every sample must be re-queried anyway is re-anchored when more than this share
# of its samples failed the nearest-agent bound (a fresh anchor makes the bound tight again).
REANCHOR_SHARE = 0.25
# Relative gap under which the k-th and (k+1)-th neighbour count as tied (a k-d tree's rounding
# may order them either way; such rows are settled exhaustively).
NEAR_TIE = 1e-9


def _swarm_gap(*extents: float) -> float:
    """A power of two above twice every extent: the spacing of the swarms' levels."""
    largest = max(1.0, *(float(e) for e in extents))
    return float(2.0 ** np.ceil(np.log2(4.0 * largest + 1.0)))


class TargetSet:
    """The target samples of B swarms, concatenated.

    Parameters
    ----------
    targets
        B arrays ``(M_b, n)`` of samples (m).

    Attributes
    ----------
    points
        ``(M, n)`` all samples, swarm after swarm.
    swarm
        ``(M,)`` the swarm of each sample.
    starts, counts
        ``(B,)`` first index and number of each swarm's samples.
    """

    def __init__(self, targets: Sequence[np.ndarray]) -> None:
        self.per_swarm = [np.asarray(t, dtype=np.float64) for t in targets]
        self.counts = np.array([len(t) for t in self.per_swarm], dtype=np.int64)
        if np.any(self.counts == 0):
            raise ValueError(f"every swarm needs target samples, got counts {self.counts}")
        self.points = np.concatenate(self.per_swarm)
        self.swarm = np.repeat(np.arange(len(self.per_swarm)), self.counts)
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        self.extent = float(np.abs(self.points).max())

    @cached_property
    def tiles(self) -> tuple[np.ndarray, ...]:
        """The samples' tiles for the compiled nearest-agent search (:func:`sample_tiles`)."""
        return sample_tiles(self.points, self.starts, self.counts)

    @cached_property
    def swarm_tiles(self) -> np.ndarray:
        """``(B + 1,)`` int64: swarm b's tiles are ``swarm_tiles[b]`` to ``swarm_tiles[b + 1]``."""
        tile_swarm = self.tiles[-1]  # sorted: the tiles come swarm after swarm
        return np.searchsorted(tile_swarm, np.arange(len(self.counts) + 1)).astype(np.int64)

    def swarm_mean(self, values: np.ndarray) -> np.ndarray:
        """``(B,)`` mean of per-sample ``values (M,)`` over each swarm's samples."""
        return np.add.reduceat(values, self.starts) / self.counts


class SwarmIndex:
    """One k-d tree over the live agents of B swarms, with swarms kept apart.

    Parameters
    ----------
    positions
        ``(B, N, n)`` positions (m).
    alive
        ``(B, N)`` bool.
    gap
        Spacing of the swarms' levels on the extra coordinate (see :func:`_swarm_gap`).

    Attributes
    ----------
    live
        ``(L,)`` flat indices ``b·N + i`` of the live agents, in order.
    tree
        The k-d tree over ``(L, n + 1)`` lifted points, or None when no agent is alive.
    """

    def __init__(self, positions: np.ndarray, alive: np.ndarray, gap: float) -> None:
        self.n_swarms, self.n_agents, self.dim = positions.shape
        self.gap = gap
        self.live = np.flatnonzero(alive.ravel())
        self.swarm_of_live = self.live // self.n_agents
        flat = positions.reshape(-1, self.dim)
        self.tree = (
            cKDTree(self.lift(flat[self.live], self.swarm_of_live)) if len(self.live) else None
        )

    def lift(self, points: np.ndarray, swarm: np.ndarray) -> np.ndarray:
        """``(K, n + 1)`` points with their swarm's level appended."""
        return np.concatenate([points, (swarm * self.gap)[:, None]], axis=1)

    def query(self, points: np.ndarray, swarm: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest live agents of each point's own swarm.

        Returns ``(dist, flat)``, each ``(K, k)``: distances (inf where the swarm has fewer
        live agents) and flat agent indices (-1 there).
        """
        if self.tree is None:
            return np.full((len(points), k), np.inf), np.full((len(points), k), -1)
        dist, idx = self.tree.query(self.lift(points, swarm), k=k, workers=QUERY_WORKERS)
        dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
        found = idx < len(self.live)
        flat = np.where(found, self.live[np.minimum(idx, len(self.live) - 1)], -1)
        other = found & (flat // self.n_agents != swarm[:, None])
        missing = ~found | other | (dist >= self.gap)
        return np.where(missing, np.inf, dist), np.where(missing, -1, flat)


class CoverageTracker:
    """The Lloyd cost of B swarms step after step, exact, re-querying only what may change.

    Each sample keeps its nearest agent and a lower bound on its distance to every other agent
    of its swarm, both relative to an anchor (the positions when the swarm was last re-anchored).
    If every agent of the swarm moved at most δ since the anchor, a sample whose distance to its
    kept agent is at most ``bound − δ`` still has it as nearest; the others are re-queried.

    Parameters
    ----------
    targets
        The samples.
    n_agents
        N.
    """

    def __init__(self, targets: TargetSet, n_agents: int) -> None:
        self.targets = targets
        self.n_agents = n_agents
        self.nearest = np.full(len(targets.points), -1, dtype=np.int64)
        self.bound = np.full(len(targets.points), -np.inf)
        self.anchor: np.ndarray | None = None

    def squared_distances(
        self, positions: np.ndarray, alive: np.ndarray, index: SwarmIndex | Callable[[], SwarmIndex]
    ) -> np.ndarray:
        """``(M,)`` squared distance of each sample to its nearest live agent (inf if none).

        ``index`` is the k-d tree of the live agents, or a function that builds it (the
        compiled path needs none).
        """
        pts, swarm = self.targets.points, self.targets.swarm
        kernel = nearest_two_kernel()
        if kernel is not None:
            d2, _, _ = self.nearest_two(positions, alive, need_second=False)
            return d2
        n = positions.shape[-1]
        flat = positions.reshape(-1, n)
        if self.anchor is None:
            self.anchor = positions.copy()
        moved = np.linalg.norm(positions - self.anchor, axis=-1)
        drift = np.where(alive, moved, 0.0).max(axis=1)
        kept_alive = (self.nearest >= 0) & alive.ravel()[np.maximum(self.nearest, 0)]
        diff = pts - flat[np.maximum(self.nearest, 0)]
        d2 = np.einsum("md,md->m", diff, diff)
        stale = ~kept_alive | (np.sqrt(d2) > self.bound - drift[swarm])
        if stale.any():
            share = np.bincount(swarm[stale], minlength=len(drift)) / self.targets.counts
            fresh = share > REANCHOR_SHARE
            if fresh.any():
                self.anchor[fresh] = positions[fresh]
                drift[fresh] = 0.0
                stale |= fresh[swarm]
            rows = np.flatnonzero(stale)
            if callable(index):
                index = index()
            dist, who = index.query(pts[rows], swarm[rows], 2)
            self.nearest[rows] = who[:, 0]
            self.bound[rows] = dist[:, 1] - drift[swarm[rows]]
            ok = who[:, 0] >= 0
            diff = pts[rows] - flat[np.maximum(who[:, 0], 0)]
            d2[rows] = np.where(ok, np.einsum("md,md->m", diff, diff), np.inf)
        return d2

    def nearest_two(
        self, positions: np.ndarray, alive: np.ndarray, *, need_second: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Compiled exact search: ``(best_d2, second_d2, nearest)``, each ``(M,)``.

        Squared distances to the nearest and second agent (the second exact with
        ``need_second``, inf where none; not searched, inf, without) and the flat index of
        each sample's nearest agent (-1 where none), which is also kept as ``nearest`` (see
        :func:`~swarm_cover_env.core.kernels.nearest_two_kernel`). Only on the numba backend.
        The returned arrays are this call's own: a caller on another thread reads no shared
        state.
        """
        kernel = nearest_two_kernel()
        targets = self.targets
        m = len(targets.points)
        best, second = np.empty(m), np.empty(m)
        local = np.empty(m, dtype=np.int64)
        kernel(
            *targets.tiles,
            np.ascontiguousarray(positions, dtype=np.float64),
            np.ascontiguousarray(alive),
            need_second,
            best,
            second,
            local,
        )
        nearest = np.where(local >= 0, local + targets.swarm * self.n_agents, -1)
        self.nearest = nearest
        self.bound.fill(-np.inf)  # the numpy path's bounds no longer hold: it re-queries all
        return best, second, nearest

    def search_aside(
        self, positions: np.ndarray, alive: np.ndarray, *, need_second: bool
    ) -> SharedSearch:
        """:meth:`nearest_two` and :meth:`cost_of` its result, compiled, started aside.

        Started on the helper thread (:func:`~swarm_cover_env.core.workers.run_aside`) as one
        compiled call, which holds the GIL only at its ends; the calling thread may join in
        (:meth:`SharedSearch.help`). The result, ``(best_d2, second_d2, nearest, cost)``, is
        that of :meth:`nearest_two` and the ``(B,)`` Lloyd cost (m², NaN for a swarm with no
        live agent), bit for bit, whichever thread searched which swarm. The tracker's own
        state is updated when the result is fetched, in the fetching thread. ``positions`` and
        ``alive`` must not change before then. Only on the numba backend; the returned arrays
        are this call's own.
        """
        args, finish = self.search_arguments(positions, alive, need_second=need_second)
        chunks = work_chunks(len(self.targets.counts))[1]
        return SharedSearch(lloyd_search_kernel(), args, finish, chunks=chunks)

    def search_arguments(
        self, positions: np.ndarray, alive: np.ndarray, *, need_second: bool
    ) -> tuple[tuple[Any, ...], Callable[[], tuple[np.ndarray, ...]]]:
        """The Lloyd search's kernel arguments on fresh buffers, and what reads its result.

        The arguments of :func:`~swarm_cover_env.core.kernels.lloyd_search_kernel` for
        :meth:`search_aside` or a call that runs it with other work.
        """
        targets = self.targets
        m = len(targets.points)
        best, second = np.empty(m), np.empty(m)
        nearest = np.empty(m, dtype=np.int64)
        cost = np.empty(len(targets.counts))
        args = (
            *targets.tiles,
            np.ascontiguousarray(positions, dtype=np.float64),
            np.ascontiguousarray(alive),
            need_second,
            targets.starts,
            targets.counts,
            targets.swarm_tiles,
            work_chunks(len(targets.counts))[0],  # swarms per chunk
            np.zeros(1, dtype=np.int64),  # chunks claimed
            best,
            second,
            nearest,
            cost,
            np.zeros(1, dtype=np.int64),  # chunks done
        )

        def finish() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            self.nearest = nearest
            self.bound.fill(-np.inf)  # as nearest_two: the numpy path re-queries all
            return best, second, nearest, cost

        return args, finish

    def cost(
        self,
        positions: np.ndarray,
        alive: np.ndarray,
        index: SwarmIndex | Callable[[], SwarmIndex],
    ) -> np.ndarray:
        """``(B,)`` Lloyd cost (m²): mean squared distance of a swarm's samples to its agents.

        NaN for a swarm with no live agent.
        """
        return self.cost_of(self.squared_distances(positions, alive, index), alive)

    def cost_of(self, d2: np.ndarray, alive: np.ndarray) -> np.ndarray:
        """``(B,)`` Lloyd cost (m²) from ``(M,)`` squared nearest distances (inf where none).

        NaN for a swarm with no live agent in ``alive (B, N)``.
        """
        cost = self.targets.swarm_mean(np.where(np.isfinite(d2), d2, 0.0))
        return np.where(alive.any(axis=1), cost, np.nan)


SEARCH_CHUNKS = 16  # pieces of a batch's Lloyd search (and neighbour pass) the threads share


def work_chunks(n_swarms: int) -> tuple[int, int]:
    """``(swarms per chunk, chunks)`` of the shared work on ``n_swarms`` swarms."""
    chunk = max(1, -(-n_swarms // SEARCH_CHUNKS))
    return chunk, -(-n_swarms // chunk)


# atomic reads in the wait for the helper's last chunk (a few milliseconds) before the result
# waits for the helper's call to return instead
SPINS = 2_000_000


class SharedSearch:
    """Compiled work in chunks, started on the helper thread, which the calling thread may join.

    Parameters
    ----------
    kernel, args
        A kernel whose concurrent calls on the same arguments share the work, chunk by chunk
        (:func:`~swarm_cover_env.core.kernels.lloyd_search_kernel`,
        :func:`~swarm_cover_env.core.kernels.neighbours_shared_kernel`), and its arguments,
        the last of which is the ``(1,)`` int64 count of chunks done.
    finish
        Called in the fetching thread once the work is done; gives the result.
    chunks
        The number of chunks.
    running
        The helper's call if it is already started (by a call that runs several such kernels
        one after the other, :func:`~swarm_cover_env.core.kernels.coverage_aside_kernel`);
        by default ``kernel(*args)`` is started here.
    """

    def __init__(
        self,
        kernel: Any,
        args: tuple[Any, ...],
        finish: Callable[[], tuple[np.ndarray, ...]],
        *,
        chunks: int,
        running: Pending[Any] | None = None,
    ) -> None:
        self._kernel, self._args, self._finish = kernel, args, finish
        self._chunks, self._finished = chunks, args[-1]
        self._running = run_aside(kernel, *args) if running is None else running
        self._spins = SPINS if threads() > 1 else 0  # with one thread, nobody else is at it
        self._value: tuple[np.ndarray, ...] | None = None

    def help(self) -> None:
        """Do the chunks the helper has not claimed yet, in this thread (GIL released)."""
        if self._value is None:
            self._kernel(*self._args)

    def result(self) -> tuple[np.ndarray, ...]:
        """The result, once every chunk is done, then :func:`finish` (once).

        Every chunk done is enough (a short wait without the GIL, for the helper's last
        chunk); the helper's call is waited for, and its exception raised here, only if that
        wait runs out.
        """
        if self._value is None:
            if not await_count(self._finished, self._chunks, self._spins):
                self._running.result()
            self._value = self._finish()
            self._args = ()
        return self._value


class SensingField:
    """Count and first moment of the target samples within the sensing radius, on a grid.

    At reset the exact count and coordinate sum of the samples within ``radius`` of every grid
    node (spacing ``SENSING_GRID · radius``, covering the samples plus one radius and one cell)
    are computed once per distinct sample set; at a step each agent reads them by multilinear
    interpolation. The field is zero beyond the grid, which is farther than ``radius`` from
    every sample.

    Parameters
    ----------
    targets
        The samples.
    radius
        Sensing radius (m).
    """

    # fields of recent sample sets: every reset of a fixed zone reuses the same grid
    _cache: ClassVar[OrderedDict[tuple[bytes, float], tuple[np.ndarray, ...]]] = OrderedDict()

    def __init__(self, targets: TargetSet, radius: float) -> None:
        self.radius = radius
        self.spacing = SENSING_GRID * radius
        self.dim = targets.points.shape[1]
        grids = [self._grid(t) for t in targets.per_swarm]
        self.origin = np.stack([g[0] for g in grids])
        self.shape = np.stack([g[1] for g in grids])
        # swarms flying one sample set read one copy of its grid (the cache hands out the
        # same arrays), which then stays in cache between the agents' reads
        distinct: list[tuple[np.ndarray, ...]] = []
        slot: list[int] = []
        for g in grids:
            found = next((q for q, h in enumerate(distinct) if h is g), None)
            if found is None:
                found = len(distinct)
                distinct.append(g)
            slot.append(found)
        sizes = np.array([len(g[2]) for g in distinct])
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self.offset = starts[np.array(slot)]
        self.count = np.concatenate([g[2] for g in distinct])
        self.moment = np.concatenate([g[3] for g in distinct])
        self.max_count = np.array([max(1.0, g[2].max()) for g in grids])
        strides = np.ones_like(self.shape)
        for d in range(self.dim - 2, -1, -1):
            strides[:, d] = strides[:, d + 1] * self.shape[:, d + 1]
        self.strides = strides
        corners = np.array(np.meshgrid(*[[0, 1]] * self.dim, indexing="ij")).reshape(self.dim, -1)
        self.corners = corners.T  # (2^n, n)

    def _grid(self, targets: np.ndarray) -> tuple[np.ndarray, ...]:
        key = (np.ascontiguousarray(targets).tobytes(), self.radius)
        cached = self._cache.get(key)
        if cached is not None:
            self._cache.move_to_end(key)
            return cached
        pad = self.radius + self.spacing
        low = targets.min(axis=0) - pad
        shape = np.ceil((targets.max(axis=0) + pad - low) / self.spacing).astype(np.int64) + 1
        axes = [low[d] + self.spacing * np.arange(shape[d]) for d in range(self.dim)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.dim)
        pairs = cKDTree(nodes).sparse_distance_matrix(
            cKDTree(targets), self.radius, output_type="ndarray"
        )
        count = np.bincount(pairs["i"], minlength=len(nodes)).astype(np.float64)
        moment = np.stack(
            [
                np.bincount(pairs["i"], weights=targets[pairs["j"], d], minlength=len(nodes))
                for d in range(self.dim)
            ],
            axis=1,
        )
        entry = (low, shape, count, moment)
        self._cache[key] = entry
        while len(self._cache) > 8:
            self._cache.popitem(last=False)
        return entry

    def read(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated ``(count (B, N), moment (B, N, n))`` at ``(B, N, n)`` positions."""
        n = self.dim
        kernel = field_read_kernel()
        if kernel is not None:
            count, moment = np.empty(positions.shape[:2]), np.empty(positions.shape)
            kernel(
                np.asarray(positions, dtype=np.float64),  # the kernel reads views in place
                self.origin,
                self.shape,
                self.strides,
                self.offset,
                self.spacing,
                self.corners,
                self.count,
                self.moment,
                count,
                moment,
            )
            return count, moment
        u = (positions - self.origin[:, None, :]) / self.spacing
        top = (self.shape - 1)[:, None, :]
        u = np.clip(u, 0.0, top)
        cell = np.minimum(np.floor(u), top - 1).astype(np.int64)
        frac = u - cell
        count = np.zeros(positions.shape[:2])
        moment = np.zeros(positions.shape)
        for corner in self.corners:  # 2^n corners, not agents
            weight = np.prod(np.where(corner, frac, 1.0 - frac), axis=-1)
            node = self.offset[:, None] + np.einsum("bkd,bd->bk", cell + corner, self.strides)
            count += weight * self.count[node]
            moment += weight[..., None] * self.moment[node]
        return count, moment.reshape(positions.shape[0], positions.shape[1], n)


class _Search(NamedTuple):
    """One compiled Lloyd search of a frame (:meth:`CoverageTracker.search`)."""

    best: np.ndarray  # (M,) squared distance of each sample to its nearest agent (m²)
    second: np.ndarray  # (M,) to the second-nearest; inf unless the credit was planned
    nearest: np.ndarray  # (M,) flat index of the nearest agent, -1 where none
    cost: np.ndarray  # (B,) Lloyd cost, StepFrame.coverage_cost


class StepFrame:
    """Geometry of one step of B swarms, each piece computed on first use.

    Parameters
    ----------
    positions
        ``(B, N, 3)`` actual positions (m).
    alive
        ``(B, N)`` bool, agents still flying.
    dim
        Dimension n of the mission (planar missions use x-y).
    zones
        The swarms grouped by zone, from :func:`zone_groups` (usually one group).
    margin
        Convergence margin (0.1 = 10 %).
    targets
        The swarms' target samples.
    coverage
        The episode's :class:`CoverageTracker` (it keeps state between steps).
    plan
        ``(k, distances)``: the neighbour count and close-count distances this step will ask
        for, computed together in one compiled pass when first needed (others are computed
        on request).
    hint
        ``(B·N, h)`` flat indices of likely neighbours, e.g. the previous frame's
        :attr:`planned_neighbours`: the compiled pass runs faster with them and gives the same
        result whatever they hold.
    credit
        Whether this step will ask for :attr:`coverage_credit`: the compiled Lloyd search then
        finds each sample's second-nearest agent in the pass that gives the cost.
    """

    def __init__(
        self,
        positions: np.ndarray,
        alive: np.ndarray,
        dim: int,
        zones: Sequence[tuple[TargetZone, np.ndarray]],
        margin: float,
        targets: TargetSet,
        coverage: CoverageTracker,
        plan: tuple[int, Sequence[float]] = (1, ()),
        hint: np.ndarray | None = None,
        credit: bool = False,
    ) -> None:
        self.positions = positions
        self._credit = bool(credit)
        self._lloyd_pending: SharedSearch | None = None
        self._pairs_pending: SharedSearch | None = None
        self._hint = hint
        self._plan_k, self._plan_distances = int(plan[0]), [float(d) for d in plan[1]]
        self.planar = np.ascontiguousarray(positions[..., :dim])
        self.alive = alive
        self.dim = dim
        self.n_swarms, self.n_agents = alive.shape
        self._zones, self._margin, self._targets = zones, margin, targets
        self._coverage = coverage

    @cached_property
    def index(self) -> SwarmIndex:
        """The k-d tree of the live agents of all swarms."""
        extent = float(np.abs(self.planar[self.alive]).max()) if self.alive.any() else 1.0
        return SwarmIndex(self.planar, self.alive, _swarm_gap(extent, self._targets.extent))

    @cached_property
    def inside(self) -> np.ndarray:
        """``(B, N)`` bool: inside the zone scaled by ``1 + margin`` (paper Section VII)."""
        return self._inside()

    def _inside(self) -> np.ndarray:
        if len(self._zones) == 1 and len(self._zones[0][1]) == self.n_swarms:
            # one zone for every swarm: no gather, no scatter
            zone = self._zones[0][0]
            return zone.contains(self.planar[..., : zone.dim], margin=self._margin)
        out = np.zeros(self.alive.shape, dtype=bool)
        for zone, swarms in self._zones:  # distinct zones
            out[swarms] = zone.contains(self.planar[swarms][..., : zone.dim], margin=self._margin)
        return out

    def start_coverage(self) -> None:
        """Start the planned neighbour pass and the Lloyd search on the helper thread.

        Both in one compiled call on buffers allocated here (:mod:`~.core.workers`,
        :func:`~swarm_cover_env.core.kernels.coverage_aside_kernel`), so that the helper takes
        the GIL only to start and end it. The neighbour reads (:meth:`neighbours_k`,
        :meth:`close_counts`) join the first part, :attr:`coverage_cost` and
        :attr:`coverage_credit` the second: each does the chunks the helper has not reached
        and waits for the one it is on. The Lloyd search alone when the pass has run or has
        no compiled kernel. Does nothing on the numpy backend, whose search shares the k-d
        tree with the rest of the step, or when the search has already run or started.
        """
        started = "_lloyd" in self.__dict__ or self._lloyd_pending is not None
        if lloyd_search_kernel() is None or started:
            return
        with_pass = (
            neighbours_kernel(self.n_agents) is not None and "_planned_pairs" not in self.__dict__
        )
        if not with_pass:
            self._lloyd_pending = self._coverage.search_aside(
                self.planar, self.alive, need_second=self._credit
            )
            return
        pass_args, pass_finish = self._pair_arguments(max(1, self._plan_k), self._plan_distances)
        chunk, chunks = work_chunks(self.n_swarms)
        pass_args = (*pass_args, chunk, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64))
        search_args, search_finish = self._coverage.search_arguments(
            self.planar, self.alive, need_second=self._credit
        )
        running = run_aside(coverage_aside_kernel(), *pass_args, *search_args)
        self._pairs_pending = SharedSearch(
            neighbours_shared_kernel(self.n_agents),
            pass_args,
            pass_finish,
            chunks=chunks,
            running=running,
        )
        self._lloyd_pending = SharedSearch(
            lloyd_search_kernel(),
            search_args,
            search_finish,
            chunks=chunks,
            running=running,
        )

    @cached_property
    def _lloyd(self) -> _Search:
        """The compiled search (:class:`_Search`); if it was started aside, this thread joins."""
        pending, self._lloyd_pending = self._lloyd_pending, None
        if pending is None:
            pending = self._coverage.search_aside(self.planar, self.alive, need_second=self._credit)
        pending.help()  # the chunks the helper has not reached, here, rather than waiting
        return _Search(*pending.result())

    @cached_property
    def coverage_cost(self) -> np.ndarray:
        """``(B,)`` Lloyd cost (m²), mean squared distance of a sample to its nearest agent.

        NaN for a swarm with no live agent.
        """
        if nearest_two_kernel() is not None:
            return self._lloyd.cost
        return self._coverage.cost(self.planar, self.alive, lambda: self.index)

    @cached_property
    def coverage_credit(self) -> np.ndarray:
        """``(B, N)`` each live agent's difference credit ``H_{−i} − H`` of the Lloyd cost (m²).

        ``H_{−i}`` is the cost without agent i: the samples of its Voronoi cell fall to their
        second-nearest agent, so ``H_{−i} − H = (1/M) Σ_{d ∈ V_i} (‖d − r_{2(d)}‖² − ‖d − r_i‖²)``,
        one two-nearest query for all agents. Its gradient in ``r_i`` is the team's (``H_{−i}``
        does not depend on ``r_i``): when only agent i moves, its credit changes by exactly
        ``−ΔH``. Zeros for lost agents, and for a lone agent (its cell is everything).
        """
        targets = self._targets
        if nearest_two_kernel() is not None:
            search = self._lloyd  # waits for a search started aside
            best, second, who = search.best, search.second, search.nearest
            if not self._credit:  # that search left the second-nearest out
                best, second, who = self._coverage.nearest_two(
                    self.planar, self.alive, need_second=True
                )
            gain = np.where(np.isfinite(second), second - best, 0.0)
        else:
            dist, found = self.index.query(targets.points, targets.swarm, 2)
            pair = np.isfinite(dist[:, 1])
            gain = np.where(pair, dist[:, 1] ** 2 - dist[:, 0] ** 2, 0.0)
            who = found[:, 0]
        credit = np.bincount(
            np.maximum(who, 0), weights=gain, minlength=self.n_swarms * self.n_agents
        ).reshape(self.n_swarms, self.n_agents)
        return credit / targets.counts[:, None]

    def neighbours_k(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Each agent's k nearest other live agents of its swarm, ties broken by index.

        Returns ``(dist, flat)``, each ``(B, N, k)``: distances (m; inf where fewer exist) and
        flat indices ``b·N + j`` (-1 there). Equal distances are ordered by agent index, and a
        row whose k-th distance ties with the next is resolved exhaustively, so that the set
        does not depend on the tree's layout (B = 1 and B swarms give the same neighbours).
        """
        B, N = self.n_swarms, self.n_agents
        if neighbours_kernel(N) is not None:
            if k <= max(1, self._plan_k):
                dist, who, _ = self._planned_pairs
                return dist[..., :k], who[..., :k]
            return self._pair_pass(k, [])[:2]
        flat_pos = self.planar.reshape(B * N, -1)
        swarm = np.repeat(np.arange(B), N)
        _, who = self.index.query(flat_pos, swarm, k + 2)
        own = np.arange(B * N)[:, None]
        # distances recomputed in one formula (the compiled pass's), so that near-ties order
        # the same on both paths
        dist = np.where(who >= 0, pair_squared_distances(flat_pos, own, np.maximum(who, 0)), np.inf)
        dist = np.where(who == own, np.inf, dist)
        who = np.where(who == own, -1, who)
        order = np.lexsort((np.where(who < 0, B * N, who), dist), axis=-1)
        dist = np.take_along_axis(dist, order, axis=1)
        who = np.take_along_axis(who, order, axis=1)
        # After dropping self there are k + 1 candidates; the k-th kept is unambiguous unless it
        # (nearly) ties with the (k+1)-th: the tree's own rounding may then have left out an
        # agent that ties, so such rows are resolved over their whole swarm.
        tie = np.zeros(B * N, bool)
        if k:
            finite = np.isfinite(dist[:, k])  # then the k-th is finite too (sorted)
            gap = np.subtract(dist[:, k], dist[:, k - 1], out=np.full(B * N, np.inf), where=finite)
            tie = finite & (gap <= NEAR_TIE * np.maximum(dist[:, k], 1.0))
        rows = np.flatnonzero(tie & self.alive.ravel())
        if len(rows):  # near-ties only: rare, resolved over each row's whole swarm
            mates = (rows // N)[:, None] * N + np.arange(N)[None, :]
            d = pair_squared_distances(flat_pos, rows[:, None], mates)
            d = np.where(self.alive.ravel()[mates] & (mates != rows[:, None]), d, np.inf)
            pick = np.lexsort((mates, d), axis=-1)[:, :k]
            dist[rows, :k] = np.take_along_axis(d, pick, axis=1)
            who[rows, :k] = np.where(
                np.isfinite(dist[rows, :k]), np.take_along_axis(mates, pick, axis=1), -1
            )
        dist, who = np.sqrt(dist[:, :k]), who[:, :k]
        dead = ~self.alive.ravel()
        dist[dead], who[dead] = np.inf, -1
        return dist.reshape(B, N, k), who.reshape(B, N, k)

    @cached_property
    def min_separation(self) -> np.ndarray:
        """``(B,)`` smallest distance between two live agents (m); inf with fewer than two."""
        dist, _ = self.nearest_one
        return dist[..., 0].min(axis=1)

    @cached_property
    def nearest_one(self) -> tuple[np.ndarray, np.ndarray]:
        """``neighbours_k(1)``, shared by the minimum separation."""
        return self.neighbours_k(1)

    def _pair_pass(self, k: int, distances: Sequence[float]) -> tuple[np.ndarray, ...]:
        """The compiled all-pairs pass: ``(dist (B, N, k), flat (B, N, k), close (D, B, N))``."""
        args, finish = self._pair_arguments(k, distances)
        neighbours_kernel(self.n_agents)(*args)
        return finish()

    def _pair_arguments(
        self, k: int, distances: Sequence[float]
    ) -> tuple[tuple[Any, ...], Callable[[], tuple[np.ndarray, ...]]]:
        """The pass's arguments on fresh output buffers, and what reads its result."""
        B, N = self.n_swarms, self.n_agents
        dist, who = np.empty((B * N, k)), np.empty((B * N, k), dtype=np.int64)
        limits = np.array(distances, dtype=np.float64).reshape(-1)
        close = np.empty((len(limits), B * N))
        hint = self._hint
        if hint is None or hint.shape[0] != B * N or not k:
            hint = _NO_HINT
        args = (self.planar, np.ascontiguousarray(self.alive), k, limits, hint, dist, who, close)

        def finish() -> tuple[np.ndarray, ...]:
            return dist.reshape(B, N, k), who.reshape(B, N, k), close.reshape(-1, B, N)

        return args, finish

    @cached_property
    def _planned_pairs(self) -> tuple[np.ndarray, ...]:
        pending, self._pairs_pending = self._pairs_pending, None
        if pending is not None:
            pending.help()  # the chunks the helper has not reached, here, rather than waiting
            return pending.result()
        return self._pair_pass(max(1, self._plan_k), self._plan_distances)

    @property
    def planned_neighbours(self) -> np.ndarray | None:
        """``(B·N, k)`` flat neighbour indices of the planned pass if it ran, else None.

        What the next frame takes as its ``hint``.
        """
        pairs = self.__dict__.get("_planned_pairs")
        return None if pairs is None else pairs[1].reshape(self.n_swarms * self.n_agents, -1)

    def close_counts(self, distance: float) -> np.ndarray:
        """``(B, N)`` number of live agents of its swarm within ``distance`` of each agent."""
        if neighbours_kernel(self.n_agents) is not None:
            if distance in self._plan_distances:
                return self._planned_pairs[2][self._plan_distances.index(distance)]
            return self._pair_pass(0, [distance])[2][0]
        close = np.zeros(self.n_swarms * self.n_agents)
        index = self.index
        if index.tree is not None and distance < index.gap:
            pairs = index.tree.query_pairs(distance, output_type="ndarray")
            if len(pairs):
                close = np.bincount(
                    index.live[pairs.ravel()], minlength=self.n_swarms * self.n_agents
                ).astype(np.float64)
        return close.reshape(self.n_swarms, self.n_agents)


_NO_HINT = np.full((0, 0), -1, dtype=np.int64)  # for the compiled pass: no neighbour known


def pair_squared_distances(flat: np.ndarray, rows: np.ndarray, mates: np.ndarray) -> np.ndarray:
    """Squared distances ``‖p_mate − p_row‖²`` (m²) for broadcastable indices into ``flat (K, n)``.

    The sum of squares runs coordinate by coordinate, as the compiled neighbour pass does, so
    both give the same floating-point value (and order near-ties alike).
    """
    total = np.zeros(np.broadcast_shapes(rows.shape, mates.shape))
    for c in range(flat.shape[1]):
        diff = flat[mates, c] - flat[rows, c]
        total += diff * diff
    return total


class Observer:
    """Builds the per-agent observations ``(B, N, D)`` and global states of B swarms.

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
        if config.reference:
            self.size += 2 * n
        self.state_size = n_agents * (2 * n + N_ROLES) + 2

    def reset(
        self, targets: TargetSet, zone_centers: np.ndarray, workspace_scales: np.ndarray
    ) -> None:
        """Prepare for an episode of B swarms: ``(B, n)`` zone centres, ``(B,)`` scales L."""
        self.center = zone_centers[:, None, :]
        self.scale = workspace_scales[:, None, None]
        # per swarm L and the velocity, acceleration and jerk scales (the peak speed of a move
        # of size L and its derivatives, docs/model.md), (B, 4); every feature reads them here
        lam, scale = self.lam, workspace_scales
        self._scales = np.stack(
            [scale, 0.25 * lam * scale, 0.15 * lam**2 * scale, 0.2 * lam**3 * scale], axis=1
        )
        self.field = SensingField(targets, self.config.sensing_radius)
        if self.config.reference:
            # One tree over every swarm's samples, swarms on levels of an extra coordinate (as
            # in SwarmIndex). The gap covers every point an agent of the workspace can reach;
            # a point farther out, whose query may land in another swarm, is re-asked of its
            # own swarm's samples alone (see _reference_features).
            self.targets = targets
            reach = float(np.max(np.abs(zone_centers))) + 2.0 * float(np.max(workspace_scales))
            self.target_gap = _swarm_gap(targets.extent, reach)
            lifted = np.column_stack([targets.points, targets.swarm * self.target_gap])
            self.target_tree = cKDTree(lifted)

    def _phase(self, t: float, beta: np.ndarray) -> np.ndarray:
        return np.stack([np.full(len(beta), min(1.0, t / self.mission_time)), beta], axis=1)

    def observe(
        self,
        frame: StepFrame,
        state: np.ndarray,
        params: QuadParams,
        mentors: np.ndarray,
        roles: np.ndarray,
        t: float,
        beta: np.ndarray,
        reference: np.ndarray | None = None,
    ) -> np.ndarray:
        """``(B, N, D)`` float32 observations; rows of lost agents are zeros.

        Parameters
        ----------
        frame
            This step's geometry (its ``alive`` marks the agents observed).
        state
            ``(B, N, 14)`` quadcopter states.
        params
            Quadcopter parameters (for the chain state r, ṙ, r̈, r⃛).
        mentors
            ``(B, N, n+1)`` mentor indices of the current DNNs, -1 where none.
        roles
            ``(B, N)`` current role codes.
        t, beta
            Mission time (s) and ``(B,)`` schedule values β(t).
        reference
            ``(B, N, n)`` the DNN's desired positions (m); needed, and only read, when
            ``config.reference`` is on.

        Raises
        ------
        ValueError
            If ``config.reference`` is on and ``reference`` is missing or of another shape.
        """
        cfg, n, k = self.config, self.dim, self.config.k_neighbors
        B, N = roles.shape
        kernel = observe_kernel()
        if kernel is not None:
            return self._observe_compiled(
                kernel, frame, state, params, mentors, roles, t, beta, reference
            )
        r, v, a, j = (x[..., :n] for x in chain_state(state, params))
        scale, vel_scale, acc_scale, jerk_scale = self._scales.T[:, :, None, None]
        parts = [(r - self.center) / scale, v / vel_scale, a / acc_scale, j / jerk_scale]
        has = mentors[..., 0] >= 0
        safe = np.where(mentors >= 0, mentors, np.arange(N)[None, :, None])
        gathered = r[np.arange(B)[:, None, None], safe]  # (B, N, n+1, n)
        rel = (gathered - r[:, :, None, :]) / scale[..., None]
        rel[~has] = 0.0
        parts += [rel.reshape(B, N, -1), has[..., None].astype(float)]
        if k:
            _, who = frame.neighbours_k(k)
            found = who >= 0
            flat_r, flat_v = r.reshape(B * N, n), v.reshape(B * N, n)
            safe_who = np.maximum(who, 0)
            dpos = (flat_r[safe_who] - r[:, :, None, :]) / scale[..., None]
            dvel = (flat_v[safe_who] - v[:, :, None, :]) / vel_scale[..., None]
            block = np.concatenate([dpos, dvel], axis=3) * found[..., None]
            parts.append(block.reshape(B, N, -1))
        count, moment = self.field.read(r)
        sensed = count > 1e-9
        centroid = np.where(sensed[..., None], moment / np.maximum(count, 1e-9)[..., None], r)
        parts += [
            (centroid - r) / cfg.sensing_radius,
            (count / self.field.max_count[:, None])[..., None],
        ]
        parts.append(np.broadcast_to(self._phase(t, beta)[:, None, :], (B, N, 2)))
        parts.append(np.eye(N_ROLES)[roles])
        if cfg.reference:
            parts += self._reference_features(r, reference)
        obs = np.clip(np.concatenate(parts, axis=2), -OBS_BOUND, OBS_BOUND).astype(np.float32)
        obs[~frame.alive] = 0.0
        return obs

    def _observe_compiled(
        self,
        kernel: Any,
        frame: StepFrame,
        state: np.ndarray,
        params: QuadParams,
        mentors: np.ndarray,
        roles: np.ndarray,
        t: float,
        beta: np.ndarray,
        reference: np.ndarray | None,
    ) -> np.ndarray:
        """:meth:`observe` on the compiled builder (same features, same values)."""
        cfg, n, k = self.config, self.dim, self.config.k_neighbors
        B, N = roles.shape
        positions = state[..., :n]
        # the field first: the neighbour pass may still be running aside
        count, moment = self.field.read(positions)
        who = frame.neighbours_k(k)[1] if k else np.zeros((B, N, 0), dtype=np.int64)
        # the kernel leaves the reference block alone: it is filled below
        # float32 rows written by the kernel: each value is rounded once, as astype would,
        # and the clip to ±10 (exact in float32) commutes with that rounding
        out = (np.zeros if cfg.reference else np.empty)((B, N, self.size), dtype=np.float32)
        kernel(
            # the simulator's state view is strided (its rows are the state components); the
            # kernel reads it in place instead of copying it
            np.asarray(state, dtype=np.float64),
            n,
            params.thrust_scale,
            params.g,
            np.ascontiguousarray(mentors, dtype=np.int64),
            np.ascontiguousarray(who, dtype=np.int64),
            count,
            np.ascontiguousarray(moment),
            np.ascontiguousarray(roles, dtype=np.int64),
            np.ascontiguousarray(frame.alive),
            np.ascontiguousarray(self.center[:, 0, :]),
            self._scales,
            float(cfg.sensing_radius),
            self.field.max_count,
            min(1.0, t / self.mission_time),
            np.ascontiguousarray(beta, dtype=np.float64),
            N_ROLES,
            OBS_BOUND,
            out,
        )
        obs = out
        if cfg.reference:
            tail = np.concatenate(self._reference_features(positions, reference), axis=2)
            tail = np.clip(tail, -OBS_BOUND, OBS_BOUND).astype(np.float32)
            tail[~frame.alive] = 0.0
            obs[..., self.size - 2 * n :] = tail
        return obs

    def _reference_features(self, r: np.ndarray, reference: np.ndarray | None) -> list[np.ndarray]:
        """``(r_d − r) / L`` and ``(g − r_d) / L``, g the sample of D nearest to ``r_d``."""
        if reference is None or reference.shape != r.shape:
            got = None if reference is None else reference.shape
            raise ValueError(
                f"ObservationConfig.reference needs the (B, N, n) = {r.shape} desired "
                f"positions, got {got}"
            )
        B, N, n = r.shape
        swarm = np.repeat(np.arange(B), N)
        flat = reference.reshape(B * N, n)
        _, nearest = self.target_tree.query(
            np.hstack([flat, swarm[:, None] * self.target_gap]), workers=QUERY_WORKERS
        )
        for b in np.unique(swarm[self.targets.swarm[nearest] != swarm]):
            # points beyond the gap's reach (a drifting agent far out): exact, per swarm
            rows = np.flatnonzero((swarm == b) & (self.targets.swarm[nearest] != swarm))
            own = self.targets.per_swarm[b]
            _, found = cKDTree(own).query(flat[rows])
            nearest[rows] = self.targets.starts[b] + found
        to_target = self.targets.points[nearest].reshape(B, N, n) - reference
        return [(reference - r) / self.scale, to_target / self.scale]

    def global_state(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        roles: np.ndarray,
        t: float,
        beta: np.ndarray,
    ) -> np.ndarray:
        """``(B, state_size)`` float32: every agent's normalized position, velocity, role; τ, β."""
        n = self.dim
        B = roles.shape[0]
        vel_scale = self._scales[:, 1, None, None]
        feats = np.concatenate(
            [
                (positions[..., :n] - self.center) / self.scale,
                velocities[..., :n] / vel_scale,
                np.eye(N_ROLES)[roles],
            ],
            axis=2,
        ).reshape(B, -1)
        out = np.concatenate([feats, self._phase(t, beta)], axis=1)
        return np.clip(out, -OBS_BOUND, OBS_BOUND).astype(np.float32)
