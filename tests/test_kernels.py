"""Compiled kernels: each equals the numpy code it replaces, and both equal brute force."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_cover_env.actions import ActionMap
from swarm_cover_env.batch import SwarmCoverBatchEnv
from swarm_cover_env.config import ActionConfig, ObservationConfig, RewardConfig
from swarm_cover_env.core import kernels
from swarm_cover_env.core.control import Gains, closed_loop_rates
from swarm_cover_env.core.dynamics import QuadParams
from swarm_cover_env.core.workers import use_threads
from swarm_cover_env.core.zones import Ball, Disc
from swarm_cover_env.observations import CoverageTracker, StepFrame, TargetSet
from swarm_cover_env.rewards import RewardModel

pytestmark = pytest.mark.skipif(not kernels.numba_available(), reason="numba is not installed")

TOLERANCE = 1e-12


def _random_states(rng: np.random.Generator, count: int) -> np.ndarray:
    x = np.empty((14, count))
    x[0:6] = rng.normal(0, 10, (6, count))
    x[6:8] = rng.uniform(-1.2, 1.2, (2, count))
    x[8] = rng.uniform(-np.pi, np.pi, count)
    x[9:12] = rng.normal(0, 2, (3, count))
    x[12] = rng.uniform(0.5, 20, count)
    x[13] = rng.normal(0, 3, count)
    return x


@pytest.mark.parametrize(
    "params",
    [QuadParams(), QuadParams(mass=1.3), QuadParams(max_thrust_snap=50.0, max_angular_accel=4.0)],
    ids=["specific-thrust", "mass", "limits"],
)
def test_closed_loop_kernel_equals_numpy(params):
    rng = np.random.default_rng(3)
    x = _random_states(rng, 500)
    x[12, :5] = 0.0  # singular thrust
    x[6, 5:8] = np.pi / 2  # singular roll
    desired = rng.normal(0, 20, (3, 500))
    gains = Gains.from_poles(1.7, 2.3)
    results = {}
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            out = np.empty((14, 500))
            u, bad, saturated, _ = closed_loop_rates(
                x.copy(), desired, gains, params, singular="flag", out=out
            )
            results[name] = (u, bad, saturated, out)
    (u0, bad0, sat0, out0), (u1, bad1, sat1, out1) = results["numpy"], results["numba"]
    np.testing.assert_array_equal(bad0, bad1)
    assert bad0[:8].all()
    np.testing.assert_allclose(out1, out0, rtol=TOLERANCE, atol=TOLERANCE)
    np.testing.assert_allclose(u1, u0, rtol=TOLERANCE, atol=TOLERANCE)
    if params.has_limits:
        np.testing.assert_array_equal(sat0, sat1)
        assert sat0.any()
    else:
        assert sat0 is None and sat1 is None


def test_closed_loop_kernel_outputs_overlapping_inputs_give_the_distinct_arrays_values():
    """The kernel is compiled for outputs apart from its inputs; overlapping ones are copied."""
    rng = np.random.default_rng(8)
    x = _random_states(rng, 300)
    desired = rng.normal(0, 20, (3, 300))
    gains, params = Gains.from_poles(1.7, 2.3), QuadParams(max_thrust_snap=50.0)
    with kernels.use_backend("numba"):
        want = np.empty((14, 300))
        closed_loop_rates(x, desired, gains, params, singular="flag", out=want)
        joined = np.empty((17, 300))  # the rates and the desired positions in one buffer
        joined[14:] = desired
        closed_loop_rates(x, joined[14:], gains, params, singular="flag", out=joined[:14])
        # each agent's rates written over the next agent's state, before it is read
        shifted = np.empty((14, 301))
        shifted[:, :300] = x
        closed_loop_rates(
            shifted[:, :300], desired, gains, params, singular="flag", out=shifted[:, 1:]
        )
    np.testing.assert_array_equal(joined[:14], want)
    np.testing.assert_array_equal(shifted[:, 1:], want)


@pytest.mark.skipif(not kernels.numba_available(), reason="numba is not installed")
def test_the_vectorized_kernels_are_compiled_with_noalias_on_this_numba():
    """numba's flags hook is there, so these loops vectorize (a missing hook only slows them)."""
    from numba.core.compiler import Flags

    for kernel in (kernels._closed_loop_compiled, kernels._nearest_pass, kernels._nearest_pass_2d):
        assert kernel._compiler._customize_flags(Flags()).noalias
    assert not kernels._observe_compiled._compiler._customize_flags(Flags()).noalias


def test_closed_loop_kernel_raises_on_singular_agents_like_numpy():
    x = _random_states(np.random.default_rng(0), 10)
    x[12, 4] = 0.0
    for name in ("numpy", "numba"):
        with kernels.use_backend(name), pytest.raises(RuntimeError, match=r"indices \[4\]"):
            closed_loop_rates(x, np.zeros((3, 10)), Gains.from_poles(), QuadParams(), out=x * 0)


ANGLES = st.floats(-2 * kernels.TRIG_REDUCTION_LIMIT, 2 * kernels.TRIG_REDUCTION_LIMIT)


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    # error in units of the last place of the larger of the two (so a zero crossing is fair)
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(got), np.abs(want)))


@settings(max_examples=80)
@given(angles=st.lists(ANGLES, min_size=1, max_size=300))
def test_sincos_is_within_two_ulp_of_libm(angles):
    # each within 1 ulp of the correctly rounded value, so at most 2 apart
    a = np.array(angles)
    sine, cosine = kernels.sincos(a)
    assert sine.shape == cosine.shape == a.shape
    assert _ulps(sine, np.sin(a)).max() <= 2.0
    assert _ulps(cosine, np.cos(a)).max() <= 2.0


def test_sincos_covers_the_quadrants_and_the_edges():
    rng = np.random.default_rng(17)
    quarter = np.arange(-400, 401) * (np.pi / 2)
    a = np.concatenate(
        [
            rng.uniform(-np.pi, np.pi, 20_000),
            rng.normal(0, 1e-3, 2_000),
            quarter,
            quarter + 1e-9,
            np.nextafter(quarter, np.inf),
            [0.0, -0.0, np.pi / 4, -np.pi / 4, 5e-324, kernels.TRIG_REDUCTION_LIMIT],
        ]
    )
    sine, cosine = kernels.sincos(a)
    assert _ulps(sine, np.sin(a)).max() <= 1.0
    assert _ulps(cosine, np.cos(a)).max() <= 1.0
    # beyond the reduction's range, and the non-finite, are libm's own values
    far = np.array([2048.5, 1.5e5, -3.2e7, 1e300])
    np.testing.assert_array_equal(kernels.sincos(far)[0], np.sin(far))
    np.testing.assert_array_equal(kernels.sincos(far)[1], np.cos(far))
    with np.errstate(invalid="ignore"):
        odd = kernels.sincos(np.array([np.inf, -np.inf, np.nan]))
    assert np.isnan(odd[0]).all() and np.isnan(odd[1]).all()


@settings(max_examples=60)
@given(
    angles=st.lists(
        st.one_of(ANGLES, st.floats(allow_nan=True, allow_infinity=True)), min_size=1, max_size=64
    ),
    rows=st.integers(1, 3),
)
def test_sincos_kernel_equals_numpy_bit_for_bit(angles, rows):
    a = np.tile(np.array(angles), (rows, 1))
    with np.errstate(invalid="ignore"):
        want = kernels.sincos(a)
    sines, cosines = np.empty_like(a), np.empty_like(a)
    kernels.sincos_kernel()(a, sines, cosines)
    np.testing.assert_array_equal(sines, want[0])
    np.testing.assert_array_equal(cosines, want[1])


def test_rk4_stage_kernels_equal_numpy_bit_for_bit():
    rng = np.random.default_rng(23)
    x, k1, k2, k3, k4 = (rng.normal(0, 10, (14, 333)) for _ in range(5))
    stage, finish = kernels.rk4_stage_kernel()
    out = np.empty_like(x)
    stage(x, k1, 0.025, out)
    np.testing.assert_array_equal(out, k1 * 0.025 + x)
    fused = x.copy()
    finish(fused, k1, k2, k3, k4, 0.05)
    want = x + (k1 + 2.0 * (k2 + k3) + k4) * (0.05 / 6.0)
    np.testing.assert_array_equal(fused, want)
    with kernels.use_backend("numpy"):
        assert kernels.rk4_stage_kernel() is None and kernels.sincos_kernel() is None


@pytest.mark.parametrize("scenario", ["small-faulty", "irregular-3d-u"])
def test_simulator_trajectories_equal_on_both_backends_bit_for_bit(scenario):
    # the closed loop, its trigonometry, the RK4 stages and the DNN's mixing, 2D and 3D,
    # with uncooperative agents as clamped sources
    from swarm_cover_env import build_network, make_scenario
    from swarm_cover_env.core.sim import SimConfig, Simulator

    nets = []
    for seed in range(3):
        sc = make_scenario(scenario, seed=seed)
        nets.append(build_network(sc.positions, sc.targets, uncooperative=sc.uncooperative))
    states = {}
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            sim = Simulator(nets, SimConfig(dt=0.02))
            for _ in range(150):
                sim.step()
            states[name] = sim.state.copy()
    np.testing.assert_array_equal(states["numba"], states["numpy"])


def _brute_two(points, swarm, agents, alive):
    d = ((points[:, None, :] - agents[swarm]) ** 2).sum(-1)
    d = np.where(alive[swarm], d, np.inf)
    d = np.concatenate([d, np.full((len(d), 1), np.inf)], axis=1)  # a second even for N = 1
    order = np.argsort(d, axis=1, kind="stable")
    best = np.take_along_axis(d, order[:, :2], axis=1)
    who = np.where(np.isfinite(best[:, 0]), order[:, 0], -1)
    return best[:, 0], best[:, 1], who


SEARCH_SHAPES = {  # the swarms of the nearest-agent search properties
    "seed": st.integers(0, 2**31 - 1),
    "dim": st.sampled_from([2, 3]),
    "n_swarms": st.integers(1, 4),
    "need_second": st.booleans(),
}


@settings(max_examples=60)
@given(**SEARCH_SHAPES, n_agents=st.integers(1, 40), lattice=st.booleans())
def test_nearest_two_equals_brute_force(seed, dim, n_swarms, n_agents, lattice, need_second):
    rng = np.random.default_rng(seed)
    if lattice:  # exact ties everywhere: agents and samples on one integer grid
        agents = rng.integers(-4, 5, (n_swarms, n_agents, dim)).astype(float)
        per = [rng.integers(-6, 7, (int(rng.integers(1, 300)), dim)).astype(float)]
        per += [per[0]] * (n_swarms - 1)
    else:
        agents = rng.normal(0, 10, (n_swarms, n_agents, dim))
        per = [rng.uniform(-15, 15, (int(rng.integers(1, 300)), dim)) for _ in range(n_swarms)]
    alive = rng.random((n_swarms, n_agents)) > 0.3
    targets = TargetSet(per)
    m = len(targets.points)
    best, second = np.empty(m), np.empty(m)
    who = np.empty(m, dtype=np.int64)
    with kernels.use_backend("numba"):
        kernels.nearest_two_kernel()(*targets.tiles, agents, alive, need_second, best, second, who)
    want_best, want_second, want_who = _brute_two(targets.points, targets.swarm, agents, alive)
    np.testing.assert_array_equal(best, want_best)
    if need_second:
        np.testing.assert_array_equal(second, want_second)
    else:  # not searched
        assert np.all(second == np.inf)
    np.testing.assert_array_equal(who, want_who)  # lowest index among equal distances


@settings(max_examples=40)
@given(
    **SEARCH_SHAPES,
    n_agents=st.integers(1, 30),
    samples=st.integers(1, 700),
    joined=st.booleans(),
    threads=st.sampled_from([1, 2]),
)
def test_lloyd_search_kernel_equals_the_search_and_numpy_cost(
    seed, dim, n_swarms, n_agents, samples, need_second, joined, threads
):
    """The fused search: nearest_two's distances, flat indices and cost_of's cost, bit for bit.

    Whether the calling thread joins the helper (and on one thread or two).
    """
    rng = np.random.default_rng(seed)
    agents = rng.normal(0, 10, (n_swarms, n_agents, dim))
    per = [rng.uniform(-15, 15, (int(rng.integers(1, samples + 1)), dim)) for _ in range(n_swarms)]
    alive = rng.random((n_swarms, n_agents)) > 0.3
    alive[rng.integers(n_swarms)] = rng.random() < 0.5  # a swarm with no live agent, at times
    targets = TargetSet(per)
    with kernels.use_backend("numba"), use_threads(threads):
        tracker = CoverageTracker(targets, n_agents)
        search = tracker.search_aside(agents, alive, need_second=need_second)
        if joined:
            search.help()
        best, second, nearest, cost = search.result()
        want_best, want_second, want_nearest = CoverageTracker(targets, n_agents).nearest_two(
            agents, alive, need_second=need_second
        )
    np.testing.assert_array_equal(best, want_best)
    np.testing.assert_array_equal(second, want_second)
    np.testing.assert_array_equal(nearest, want_nearest)
    np.testing.assert_array_equal(tracker.nearest, want_nearest)
    want_cost = CoverageTracker(targets, n_agents).cost_of(want_best, alive)
    np.testing.assert_array_equal(cost, want_cost)  # NaN where no agent flies, as cost_of
    assert np.isnan(cost[~alive.any(axis=1)]).all()


def test_concurrent_calls_of_the_lloyd_search_share_its_chunks():
    """Two threads on one call's arguments: each chunk once, the arrays as one call fills them."""
    rng = np.random.default_rng(3)
    n_swarms, n_agents = 40, 25
    agents = rng.normal(0, 10, (n_swarms, n_agents, 2))
    alive = rng.random((n_swarms, n_agents)) > 0.1
    targets = TargetSet([rng.uniform(-15, 15, (400, 2)) for _ in range(n_swarms)])
    m = len(targets.points)

    def arguments(chunk):
        outputs = (np.empty(m), np.empty(m), np.empty(m, dtype=np.int64), np.empty(n_swarms))
        head = (*targets.tiles, agents, alive, False, targets.starts, targets.counts)
        done = np.zeros(1, dtype=np.int64)
        return (*head, targets.swarm_tiles, chunk, np.zeros(1, dtype=np.int64), *outputs, done)

    with kernels.use_backend("numba"):
        kernel = kernels.lloyd_search_kernel()
        alone = arguments(n_swarms)  # one chunk: one call does everything
        kernel(*alone)
        shared = arguments(1)
        workers = [threading.Thread(target=kernel, args=shared) for _ in range(2)]
        for worker in workers:
            worker.start()
        kernel(*shared)  # a third caller on the same arguments
        for worker in workers:
            worker.join()
    claimed = shared[13][0]
    assert claimed == n_swarms + 3  # every chunk claimed once, then one failed claim per caller
    assert shared[-1][0] == n_swarms  # every chunk counted done once
    for got, want in zip(shared[-5:-1], alone[-5:-1], strict=True):
        np.testing.assert_array_equal(got, want)


@settings(max_examples=60)
@given(values=st.lists(st.floats(0, 1e6), min_size=1, max_size=1200), cut=st.integers(0, 1200))
def test_compiled_sum_is_numpys_reduceat_bit_for_bit(values, cut):
    array = np.array(values)
    cut = min(cut, len(array) - 1)
    want = np.add.reduceat(array, [0, cut] if cut else [0])
    got = [kernels._reduceat_sum(array, 0, cut or len(array))]
    if cut:
        got.append(kernels._reduceat_sum(array, cut, len(array) - cut))
    assert got == list(want)


SWARM_SHAPES = {  # the swarms of the neighbour-pass properties (see _swarms)
    "seed": st.integers(0, 2**31 - 1),
    "dim": st.sampled_from([2, 3]),
    "n_swarms": st.integers(1, 3),
    "n_agents": st.integers(2, 60),
    "lattice": st.booleans(),
}


def _swarms(rng, dim, n_swarms, n_agents, lattice):
    """Positions ``(B, N, 3)`` (on a lattice: many ties), alive mask and targets of B swarms."""
    pos = np.zeros((n_swarms, n_agents, 3))
    if lattice:
        pos[..., :dim] = rng.integers(-3, 4, (n_swarms, n_agents, dim))
    else:
        pos[..., :dim] = rng.normal(0, 8, (n_swarms, n_agents, dim))
    alive = rng.random((n_swarms, n_agents)) > 0.2
    return pos, alive, TargetSet([rng.uniform(-5, 5, (20, dim))] * n_swarms)


def _planned_frame(at, alive, dim, targets, k, hint=None):
    """A frame of ``at (B, N, 3)`` planning k neighbours and the close count at 1 m."""
    return StepFrame(
        at,
        alive,
        dim,
        [],
        0.1,
        targets,
        CoverageTracker(targets, alive.shape[1]),
        plan=(k, (1.0,)),
        hint=hint,
    )


@settings(max_examples=40)
@given(**SWARM_SHAPES, k=st.integers(0, 6))
def test_neighbours_kernel_equals_numpy_path(seed, dim, n_swarms, n_agents, k, lattice):
    rng = np.random.default_rng(seed)
    pos, alive, targets = _swarms(rng, dim, n_swarms, n_agents, lattice)
    distances = (0.0, 1.0, 1.5)

    def frame():
        return StepFrame(
            pos, alive, dim, [], 0.1, targets, CoverageTracker(targets, n_agents), plan=(k, ())
        )

    results = {}
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            f = frame()
            results[name] = (
                f.neighbours_k(k) if k else None,
                [f.close_counts(d) for d in distances],
                f.min_separation,
            )
    (nb0, close0, sep0), (nb1, close1, sep1) = results["numpy"], results["numba"]
    if k:
        np.testing.assert_array_equal(nb1[1], nb0[1])
        np.testing.assert_allclose(nb1[0], nb0[0], rtol=TOLERANCE, atol=0)
    for c0, c1 in zip(close0, close1, strict=True):
        np.testing.assert_array_equal(c1, c0)
    np.testing.assert_allclose(sep1, sep0, rtol=TOLERANCE, atol=0)


@settings(max_examples=40)
@given(**SWARM_SHAPES, k=st.integers(1, 6), width=st.integers(0, 8))
def test_neighbour_hint_changes_speed_not_results(seed, dim, n_swarms, n_agents, k, lattice, width):
    # the hint only bounds the k-th distance: last step's neighbours, garbage (other swarms'
    # agents, out-of-range indices, -1, one mate repeated) and no hint all give the unhinted
    # pass's result
    rng = np.random.default_rng(seed)
    pos, alive, targets = _swarms(rng, dim, n_swarms, n_agents, lattice)
    total = n_swarms * n_agents

    def frame(at, hint=None):
        return _planned_frame(at, alive, dim, targets, k, hint)

    with kernels.use_backend("numba"):
        plain = frame(pos)
        want = plain.neighbours_k(k), plain.close_counts(1.0)
        before = frame(pos + rng.normal(0, 0.5, pos.shape))
        before.neighbours_k(k)
        hints = [
            before.planned_neighbours,
            plain.planned_neighbours,
            rng.integers(-2, total + 3, (total, width)),
            np.full((total, width), -1),
            np.repeat(plain.planned_neighbours[:, :1], max(width, 1), axis=1),  # one mate, repeated
        ]
        for hint in hints:
            got = frame(pos, np.ascontiguousarray(hint, dtype=np.int64))
            (dist, who), close = got.neighbours_k(k), got.close_counts(1.0)
            np.testing.assert_array_equal(who, want[0][1])
            np.testing.assert_array_equal(dist, want[0][0])
            np.testing.assert_array_equal(close, want[1])


def test_batch_frames_pass_their_neighbours_on_as_the_next_hint():
    env = SwarmCoverBatchEnv(2, scenario="small")
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape))
    frame = env.batch.frame
    assert frame.planned_neighbours is not None
    env.step(np.zeros(env.action_space.shape))
    np.testing.assert_array_equal(env.batch.frame._hint, frame.planned_neighbours)


def test_concurrent_calls_of_the_shared_neighbour_pass_share_its_chunks():
    """Three callers on one call's arguments: each chunk once, the values of the plain pass."""
    rng = np.random.default_rng(5)
    n_swarms, n_agents, k = 24, 30, 4
    pos, alive, _ = _swarms(rng, 3, n_swarms, n_agents, lattice=True)  # many ties
    limits = np.array([1.0, 2.0])

    def arguments():
        total = n_swarms * n_agents
        outputs = (np.empty((total, k)), np.empty((total, k), dtype=np.int64))
        return (pos, alive, k, limits, np.full((0, 0), -1), *outputs, np.empty((2, total)))

    with kernels.use_backend("numba"):
        alone = arguments()
        kernels.neighbours_kernel(n_agents)(*alone)
        shared = (*arguments(), 1, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64))
        kernel = kernels.neighbours_shared_kernel(n_agents)
        workers = [threading.Thread(target=kernel, args=shared) for _ in range(2)]
        for worker in workers:
            worker.start()
        kernel(*shared)
        for worker in workers:
            worker.join()
        assert kernels.await_count(shared[-1], n_swarms, spins=1)
    assert shared[-2][0] == n_swarms + 3  # every chunk claimed once, one failed claim each
    assert shared[-1][0] == n_swarms  # and counted done once
    for got, want in zip(shared[5:8], alone[5:8], strict=True):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("joined", [False, True])
def test_coverage_started_aside_equals_the_pass_and_search_run_here(threads, joined):
    """start_coverage's one call for both: the neighbours, close counts and cost of a frame
    that computes them in this thread, bit for bit, whether this thread joins or not."""
    env = SwarmCoverBatchEnv(6, scenario="small", reward=RewardConfig(coverage_credit=1.0))
    env.reset(seed=4)
    env.step(np.random.default_rng(0).uniform(-1, 1, env.action_space.shape))
    frame = env.batch.frame
    k, distances = frame._plan_k, frame._plan_distances

    def fresh():
        return StepFrame(
            frame.positions,
            frame.alive,
            frame.dim,
            frame._zones,
            frame._margin,
            frame._targets,
            CoverageTracker(frame._targets, frame.n_agents),
            plan=(k, distances),
            hint=frame._hint,
            credit=True,
        )

    with kernels.use_backend("numba"), use_threads(threads):
        here = fresh()
        want = (
            here.neighbours_k(k),
            [here.close_counts(d) for d in distances],
            here.coverage_cost,
            here.coverage_credit,
        )
        aside = fresh()
        aside.start_coverage()
        assert aside._pairs_pending is not None and aside._lloyd_pending is not None
        if joined:
            aside._pairs_pending.help()
            aside._lloyd_pending.help()
        got = (
            aside.neighbours_k(k),
            [aside.close_counts(d) for d in distances],
            aside.coverage_cost,
            aside.coverage_credit,
        )
    for a, b in zip(got[0], want[0], strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(got[1], want[1], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(got[2], want[2])
    np.testing.assert_array_equal(got[3], want[3])


def test_shared_work_falls_back_to_the_helpers_call_when_the_wait_runs_out(monkeypatch):
    """Chunks not all done within the spin: the result waits for the helper's call (and
    raises its exception here)."""
    import swarm_cover_env.observations as observations

    def failing(*args):
        raise RuntimeError("helper failed")

    monkeypatch.setattr(observations, "await_count", lambda counter, target, spins: False)
    done = np.zeros(1, dtype=np.int64)
    with use_threads(2):
        search = observations.SharedSearch(
            lambda *args: None, (done,), lambda: ("finished",), chunks=1
        )
        assert search.result() == ("finished",)
        broken = observations.SharedSearch(failing, (done,), lambda: ("finished",), chunks=1)
        with pytest.raises(RuntimeError, match="helper failed"):
            broken.result()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n_agents", [1500, 2500])
def test_dense_swarm_neighbours_of_the_compiled_pass_equal_the_tree(dim, n_agents):
    """Swarms of 1,500 (all pairs) and 2,500 agents (grid) on a lattice (many ties): the
    compiled pass, hinted by a moved copy's neighbours or not, gives the k-d tree's."""
    rng = np.random.default_rng(11)
    pos, alive, targets = _swarms(rng, dim, 2, n_agents, lattice=False)
    pos[..., :dim] = rng.integers(-12, 13, (2, n_agents, dim)) * 0.5

    def frame(at, hint=None):
        return _planned_frame(at, alive, dim, targets, 4, hint)

    with kernels.use_backend("numpy"):
        tree = frame(pos)
        want = tree.neighbours_k(4), tree.close_counts(1.0)
    with kernels.use_backend("numba"):
        moved = frame(pos + rng.normal(0, 0.3, pos.shape))
        moved.neighbours_k(4)
        for hint in (None, moved.planned_neighbours):
            got = frame(pos, hint)
            (dist, who), close = got.neighbours_k(4), got.close_counts(1.0)
            np.testing.assert_array_equal(who, want[0][1])
            np.testing.assert_allclose(dist, want[0][0], rtol=TOLERANCE, atol=0)
            np.testing.assert_array_equal(close, want[1])


def test_the_compiled_neighbour_pass_serves_every_swarm_size():
    with kernels.use_backend("numba"):
        assert kernels.neighbours_kernel(kernels.BRUTE_FORCE_AGENTS + 1) is not None
        assert kernels.neighbours_kernel(10) is not None
    with kernels.use_backend("numpy"):
        assert kernels.neighbours_kernel(10) is None


@settings(max_examples=60)
@given(**SWARM_SHAPES, k=st.integers(0, 6), limits=st.sampled_from([(), (1.0,), (0.5, 2.0)]))
def test_grid_neighbour_pass_equals_the_all_pairs_pass(
    seed, dim, n_swarms, n_agents, lattice, k, limits
):
    """The grid pass of large swarms, run here on small ones: the all-pairs pass's neighbours,
    distances and close counts bit for bit (ties on a lattice, lost agents, a flat z)."""
    rng = np.random.default_rng(seed)
    pos, alive, _ = _swarms(rng, dim, n_swarms, n_agents, lattice)
    total = n_swarms * n_agents
    distances = np.array(limits, dtype=np.float64).reshape(-1)

    def outputs():
        return (
            np.empty((total, k)),
            np.empty((total, k), dtype=np.int64),
            np.empty((len(distances), total)),
        )

    want, got = outputs(), outputs()
    kernels._neighbours_compiled(pos, alive, k, distances, np.full((0, 0), -1), *want)
    kept, kept_who = np.empty(max(k, 1)), np.empty(max(k, 1), dtype=np.int64)
    for b in range(n_swarms):
        kernels._grid_neighbours_swarm(pos, alive, b, k, distances, *got, kept, kept_who)
    for a, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, w)


@pytest.mark.parametrize(
    "fields",
    [
        {"scenario": "small", "faults": ("crash:2@0.5", "drift:2@0.3"), "mission_time": 3.0},
        {"scenario": "paper-s1", "reward": RewardConfig(coverage_credit=5.0)},
        {"scenario": "paper-3d", "observation": ObservationConfig(reference=True)},
        {"scenario": "irregular-u"},
    ],
    ids=["faults", "credit", "3d-reference", "irregular"],
)
def test_episodes_equal_on_both_backends(fields):
    """Observations, rewards, terminations and costs of whole batched episodes."""
    results = {}
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            env = SwarmCoverBatchEnv(4, **fields)
            obs, _ = env.reset(seed=11)
            rng = np.random.default_rng(5)
            rows = [(obs, None, None, env.batch.coverage_costs())]
            for _ in range(25):
                obs, rew, term, _, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
                rows.append((obs, rew, term, env.batch.coverage_costs()))
            results[name] = rows
    for row0, row1 in zip(results["numpy"], results["numba"], strict=True):
        np.testing.assert_array_equal(row1[0], row0[0])
        if row0[1] is not None:
            np.testing.assert_allclose(row1[1], row0[1], rtol=0, atol=TOLERANCE)
            np.testing.assert_array_equal(row1[2], row0[2])
        np.testing.assert_allclose(row1[3], row0[3], rtol=TOLERANCE, atol=0)


def test_observations_with_fewer_mates_than_neighbour_slots_equal_on_both_backends():
    """A swarm down to 3 live agents fills its 4 neighbour slots with zeros on both paths."""
    results = {}
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            env = SwarmCoverBatchEnv(2, scenario="small")
            env.reset(seed=3)
            for _ in range(3):
                env.step(np.zeros(env.action_space.shape))
            batch = env.batch
            alive = np.ones_like(batch.alive)
            alive[0, 3:] = False
            batch.alive = alive
            batch.frame = batch.new_frame()
            results[name] = batch.observe()
    np.testing.assert_array_equal(results["numba"], results["numpy"])
    obs = results["numba"]
    assert not obs[0, 3:].any() and obs[1].any()
    k, n = env.config.observation.k_neighbors, 2
    start = 4 * n + (n + 1) * n + 1
    block = obs[0, :3, start : start + 2 * k * n].reshape(3, k, 2 * n)
    assert block[:, :2].any() and not block[:, 2:].any()  # 2 mates each, then empty slots


def test_backend_switch_restores_and_refuses_unknown_names():
    before = kernels.backend()
    with kernels.use_backend("numpy"):
        assert kernels.backend() == "numpy"
        assert kernels.closed_loop_kernel() is None
    assert kernels.backend() == before
    with (
        pytest.raises(ValueError, match="must be one of auto, numba, numpy"),
        kernels.use_backend("fortran"),
    ):
        pass


def test_environment_variable_selects_the_backend():
    code = "from swarm_cover_env.core import kernels; print(kernels.backend())"
    for value, want in (("numpy", "numpy"), ("auto", "numba"), ("NUMBA", "numba")):
        env = {**os.environ, kernels.ENV_VAR: value}
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        assert out.stdout.strip() == want
    env = {**os.environ, kernels.ENV_VAR: "gpu"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode != 0 and "SWARM_COVER_KERNELS must be one of" in out.stderr


def test_package_runs_without_numba():
    code = (
        "import sys; sys.modules['numba'] = None\n"  # makes `import numba` raise ImportError
        "import numpy as np\n"
        "from swarm_cover_env.core import kernels\n"
        "from swarm_cover_env.batch import SwarmCoverBatchEnv\n"
        "assert kernels.backend() == 'numpy' and not kernels.numba_available()\n"
        "env = SwarmCoverBatchEnv(2, scenario='small'); env.reset(seed=0)\n"
        "obs, *_ = env.step(np.zeros(env.action_space.shape))\n"
        "print(obs.shape)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != kernels.ENV_VAR}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip().startswith("(2, 20,")


@settings(max_examples=40)
@given(
    seed=st.integers(0, 2**31 - 1),
    dim=st.sampled_from([2, 3]),
    margin=st.sampled_from([0.0, 0.1, 0.25]),
)
def test_ball_membership_kernel_equals_numpy_path(seed, dim, margin):
    # points within a few 1e-12 of the scaled boundary (its tolerance), where a different
    # rounding would show
    rng = np.random.default_rng(seed)
    center, radius = rng.normal(0, 50, dim), float(rng.uniform(0.5, 40))
    zone = Disc(center, radius) if dim == 2 else Ball(center, radius)
    unit = rng.normal(size=(2000, dim))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    points = center + unit * radius * (1 + margin) * (1 + rng.normal(0, 3e-12, (2000, 1)))
    with kernels.use_backend("numpy"):
        want = zone.contains(points.reshape(40, 50, dim), margin=margin)
    with kernels.use_backend("numba"):
        got = zone.contains(points.reshape(40, 50, dim), margin=margin)
    assert want.any() and not want.all()
    np.testing.assert_array_equal(got, want)


@settings(max_examples=40)
@given(
    seed=st.integers(0, 2**31 - 1),
    mode=st.sampled_from(["offset", "residual", "absolute"]),
    n_swarms=st.integers(1, 4),
    n_agents=st.integers(1, 30),
    dim=st.sampled_from([2, 3]),
    float32=st.booleans(),
)
def test_action_map_kernels_equal_numpy(seed, mode, n_swarms, n_agents, dim, float32):
    """A step's action map and its inverse, bit for bit on both backends."""
    rng = np.random.default_rng(seed)
    action_map = ActionMap(
        ActionConfig(mode=mode, max_offset=float(rng.uniform(0.5, 12))),
        rng.normal(0, 5, (n_swarms, dim)),
        rng.uniform(1, 30, n_swarms),
    )
    actions = rng.uniform(-1, 1, (n_swarms, n_agents, dim)).astype(np.float32 if float32 else float)
    controlled = rng.random((n_swarms, n_agents)) > 0.3
    positions = rng.normal(0, 20, (n_swarms, n_agents, 3))[..., :dim]  # a strided view, as a step
    reference = rng.normal(0, 20, (n_swarms, n_agents, 3))
    wanted = rng.normal(0, 40, (n_swarms, n_agents, dim))  # far ones clip
    wanted[0, 0, 0] = np.nan  # passes through the clip on both paths
    results = {}
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            masked, desired = action_map.command(actions, controlled, positions, reference)
            inverse = action_map.actions(wanted, positions, reference[..., :dim])
            results[name] = (masked, desired, inverse)
    for got, want in zip(results["numba"], results["numpy"], strict=True):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)


class _Frame:
    """What RewardModel reads of a StepFrame, fixed."""

    def __init__(self, rng, n_swarms, n_agents, distance):
        self.coverage_cost = rng.uniform(1, 50, n_swarms)
        self.coverage_cost[rng.random(n_swarms) < 0.2] = np.nan  # a swarm with no live agent
        self.inside = rng.random((n_swarms, n_agents)) > 0.5
        self.coverage_credit = rng.uniform(0, 3, (n_swarms, n_agents))
        self._close = rng.integers(0, 4, (n_swarms, n_agents)).astype(float)
        self._distance = distance

    def close_counts(self, distance):
        assert distance == self._distance
        return self._close


@settings(max_examples=40)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_swarms=st.integers(1, 4),
    n_agents=st.integers(1, 300),
    dim=st.sampled_from([2, 3]),
    local_mix=st.sampled_from([0.0, 0.3, 1.0]),
    credit=st.sampled_from([0.0, 5.0]),
)
def test_local_rewards_kernel_equals_numpy(seed, n_swarms, n_agents, dim, local_mix, credit):
    """Rewards of two steps, bit for bit on both backends (team sums of up to 300 agents)."""
    rng = np.random.default_rng(seed)
    config = RewardConfig(local_mix=local_mix, coverage_credit=credit)
    frames = [_Frame(rng, n_swarms, n_agents, config.safety_distance) for _ in range(2)]
    actions = rng.uniform(-1, 1, (2, n_swarms, n_agents, dim))
    controlled = rng.random((2, n_swarms, n_agents)) > 0.3
    controlled[:, 0] = False  # a swarm without controlled agents: no team term
    initial = rng.uniform(20, 60, n_swarms)
    results = {}
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            model = RewardModel(config, max_steps=250)
            model.reset(initial, frames[0].coverage_credit)
            steps = zip(frames, actions, controlled, strict=True)
            results[name] = [model(f, a, c) for f, a, c in steps]
    for got, want in zip(results["numba"], results["numpy"], strict=True):
        np.testing.assert_array_equal(got, want)


def test_action_map_refuses_arrays_of_other_shapes_on_both_backends():
    action_map = ActionMap(ActionConfig(), np.zeros((2, 2)), np.ones(2))
    good = np.zeros((2, 5, 2))
    reference = np.zeros((2, 5, 3))
    for name in ("numpy", "numba"):
        with kernels.use_backend(name):
            with pytest.raises(ValueError, match="arrays of one shape"):
                action_map.command(np.zeros((2, 4, 2)), np.ones((2, 4), bool), good, reference)
            with pytest.raises(ValueError, match="controlled must have shape"):
                action_map.command(good, np.ones((2, 4), bool), good, reference)
            with pytest.raises(ValueError, match="arrays of one shape"):
                action_map.actions(np.zeros((3, 5, 2)), good, good)
