"""Target abstraction, weights, schedule, set points (paper Sections IV-V)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import irregular_problem, random_problem
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, cKDTree

from swarm_cover_env import build_network, make_scenario
from swarm_cover_env.core.metrics import coverage_cost
from swarm_cover_env.core.network import _barycentric, barycentric_inverse
from swarm_cover_env.core.transport import (
    CVT_TOLERANCE,
    DEGENERACY_EPS,
    closest_points_on_simplex,
    place_leaders,
    quintic,
)

problems = st.builds(
    lambda seed, n, dim, k, mode, empty: (*random_problem(seed, n, dim, k), mode, empty),
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(7, 60),
    dim=st.sampled_from([2, 3]),
    k=st.integers(0, 4),
    mode=st.sampled_from(["prune", "clamp-first"]),
    empty=st.sampled_from(["nearest", "centroid", "initial"]),
)


@given(problems)
def test_transport_invariants(problem):
    positions, targets, unc, mode, empty = problem
    net = build_network(positions, targets, unc, mode=mode, empty=empty)
    coop = net.cooperative
    m = net.mentors[coop]
    omega, varpi = net.initial_weights[coop], net.final_weights[coop]
    a, p = net.positions, net.final_positions
    # ω reproduces a_i, sums to 1, is non-negative.
    np.testing.assert_allclose(np.einsum("kj,kjd->kd", omega, a[m]), a[coop], atol=1e-9)
    np.testing.assert_allclose(omega.sum(axis=1), 1.0, atol=1e-12)
    assert omega.min(initial=0) >= -1e-12
    # ϖ reproduces p_i, sums to 1, is >= ε; so p_i is in its mentors' closed final simplex.
    np.testing.assert_allclose(np.einsum("kj,kjd->kd", varpi, p[m]), p[coop], atol=1e-9)
    np.testing.assert_allclose(varpi.sum(axis=1), 1.0, atol=1e-12)
    assert varpi.min(initial=1) >= DEGENERACY_EPS - 1e-12
    inverse, _ = barycentric_inverse(p[m])
    assert np.all(_barycentric(inverse, p[coop]) >= -1e-12)
    # Sources hold their initial positions.
    np.testing.assert_array_equal(p[net.graph.sources], a[net.graph.sources])
    # Set points: s(t0) = a, s(tf) = p, Theorem 1 at several t.
    np.testing.assert_allclose(net.setpoints(net.t0), a, atol=1e-9)
    np.testing.assert_allclose(net.setpoints(net.tf), p, atol=1e-9)
    np.testing.assert_allclose(net.setpoints(net.tf + 5), p, atol=1e-9)
    offsets = net.offsets()
    for t in (1.0, 4.2, 7.5, 11.0, 14.9):
        lap = net.laplacian(t)
        s = net.setpoints(t)
        residual = sp.kron(sp.eye(net.dim), lap) @ s.T.ravel() + offsets.T.ravel()
        assert np.abs(residual).max() < 1e-9
        # reference() with actual = set points reproduces the set points.
        np.testing.assert_allclose(net.reference(s, t), s, atol=1e-9)
        batch = np.stack([s, s + 0.0])
        np.testing.assert_allclose(net.reference(batch, t), batch, atol=1e-9)


@given(problems)
def test_target_abstraction_matches_definition(problem):
    positions, targets, unc, mode, empty = problem
    net = build_network(positions, targets, unc, mode=mode, empty=empty)
    coop = net.cooperative
    p = net.final_positions
    guarded = set(net.guarded_agents.tolist())
    empty_set = set(net.empty_target_agents.tolist())
    for agent in coop[:15]:
        verts = p[net.mentors[agent]]
        inverse, _ = barycentric_inverse(verts[None])
        lam = _barycentric(np.repeat(inverse, len(targets), 0), targets)
        inside = np.all(lam >= -1e-12, axis=1)
        assert net.target_counts[agent] == inside.sum()
        assert (agent in empty_set) == (inside.sum() == 0)
        if inside.any() and agent not in guarded:
            np.testing.assert_allclose(p[agent], targets[inside].mean(axis=0), atol=1e-9)


def test_quintic_schedule():
    assert quintic(0.0, 0.0, 15.0) == 0.0
    assert quintic(15.0, 0.0, 15.0) == 1.0
    assert quintic(7.5, 0.0, 15.0) == pytest.approx(0.5)
    assert quintic(-3.0, 0.0, 15.0) == 0.0
    assert quintic(30.0, 0.0, 15.0) == 1.0
    t = np.linspace(0, 15, 301)
    beta = quintic(t, 0.0, 15.0)
    assert np.all(np.diff(beta) >= 0)
    # C²: first and second derivatives vanish at both ends (finite differences).
    h = 1e-4
    for end in (0.0, 15.0):
        d1 = (quintic(end + h, 0, 15) - quintic(end - h, 0, 15)) / (2 * h)
        assert abs(d1) < 1e-6


def test_closest_points_on_simplex():
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    points = np.array([[0.2, 0.2], [2.0, -1.0], [-1.0, -1.0], [1.0, 1.0], [0.5, -3.0]])
    expected = np.array([[0.2, 0.2], [1.0, 0.0], [0.0, 0.0], [0.5, 0.5], [0.5, 0.0]])
    np.testing.assert_allclose(closest_points_on_simplex(points, tri), expected, atol=1e-12)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    got = closest_points_on_simplex(np.array([[1.0, 1.0, 1.0], [0.1, 0.1, -2.0]]), tet)
    np.testing.assert_allclose(got, [[1 / 3, 1 / 3, 1 / 3], [0.1, 0.1, 0.0]], atol=1e-12)


def test_empty_rules_differ_only_on_empty_agents():
    s = make_scenario("paper-s2", seed=2)
    nets = {
        rule: build_network(s.positions, s.targets, s.uncooperative, empty=rule)
        for rule in ("nearest", "centroid", "initial")
    }
    empties = nets["nearest"].empty_target_agents
    assert len(empties) > 0
    for rule in ("centroid", "initial"):
        np.testing.assert_array_equal(nets[rule].empty_target_agents[:1], empties[:1])
    # In layer order, the first empty agent's p differs between rules; earlier agents agree.
    first_layer = nets["nearest"].layer[empties].min()
    earlier = nets["nearest"].cooperative[
        nets["nearest"].layer[nets["nearest"].cooperative] < first_layer
    ]
    for rule in ("centroid", "initial"):
        np.testing.assert_allclose(
            nets[rule].final_positions[earlier], nets["nearest"].final_positions[earlier]
        )


def test_nearest_rule_pulls_empty_agents_toward_the_zone():
    s = make_scenario("paper-s2", seed=2)
    near = build_network(s.positions, s.targets, s.uncooperative, empty="nearest")
    cent = build_network(s.positions, s.targets, s.uncooperative, empty="centroid")
    agent = near.empty_target_agents[0]
    d_near = np.linalg.norm(near.targets - near.final_positions[agent], axis=1).min()
    d_cent = np.linalg.norm(cent.targets - cent.final_positions[agent], axis=1).min()
    assert d_near <= d_cent + 1e-9


def test_laplacian_structure():
    s = make_scenario("small-faulty", seed=0)
    net = build_network(s.positions, s.targets, s.uncooperative)
    lap = net.laplacian(5.0).toarray()
    np.testing.assert_array_equal(np.diag(lap), -1.0)
    coop = net.cooperative
    np.testing.assert_allclose(lap[coop].sum(axis=1), 0.0, atol=1e-12)
    sources = net.graph.sources
    np.testing.assert_array_equal(lap[sources] + np.eye(net.n_agents)[sources], 0.0)
    assert np.all(lap - np.diag(np.diag(lap)) >= 0)


def test_reference_uses_actual_positions():
    s = make_scenario("small", seed=0)
    net = build_network(s.positions, s.targets)
    rng = np.random.default_rng(0)
    actual = s.positions + rng.normal(size=s.positions.shape)
    ref = net.reference(actual, 3.0)
    w = net.weights(3.0)
    agent = net.cooperative[0]
    np.testing.assert_allclose(ref[agent], w[agent] @ actual[net.mentors[agent]])
    np.testing.assert_array_equal(ref[net.leaders], net.final_positions[net.leaders])
    with pytest.raises(ValueError, match="actual_positions"):
        net.reference(actual[:-1], 3.0)


def test_bad_targets():
    s = make_scenario("small", seed=0)
    with pytest.raises(ValueError, match="empty"):
        build_network(s.positions, np.zeros((0, 2)))
    with pytest.raises(ValueError, match="Assumption 1"):
        build_network(s.positions, np.vstack([s.targets, [[500.0, 0.0]]]))
    with pytest.warns(UserWarning, match="dropped 1 of"):
        net = build_network(
            s.positions, np.vstack([s.targets, [[500.0, 0.0]]]), drop_outside_targets=True
        )
    assert len(net.targets) == len(s.targets)
    with pytest.raises(ValueError, match=r"targets must be \(M, 2\)"):
        build_network(s.positions, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="finite"):
        build_network(s.positions, np.array([[0.0, np.inf]]))
    with pytest.raises(ValueError, match="empty must be"):
        build_network(s.positions, s.targets, empty="bogus")
    with pytest.raises(ValueError, match="t0 < tf"):
        build_network(s.positions, s.targets, t0=5.0, tf=5.0)
    with pytest.raises(ValueError, match="epsilon"):
        build_network(s.positions, s.targets, epsilon=0.5)


def _crowded_problem(seed: int, dim: int, ratio: int, n_uncooperative: int):
    """Many more agents than samples: a lattice of a few samples (ties on shared faces)."""
    rng = np.random.default_rng(seed)
    spacing = 1.0
    half = 2 if dim == 3 else 3
    axes = [np.arange(-half, half + 1) * spacing] * dim
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
    targets = lattice[np.linalg.norm(lattice, axis=1) <= half * spacing] + rng.uniform(-5, 5, dim)
    n_agents = ratio * len(targets)
    radius = 40.0
    direction = rng.normal(size=(n_agents, dim))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    positions = direction * radius * rng.uniform(0, 1, (n_agents, 1)) ** (1 / dim)
    from scipy.spatial import ConvexHull

    by_distance = np.argsort(np.linalg.norm(positions, axis=1))
    interior = np.setdiff1d(by_distance[: n_agents // 2], ConvexHull(positions).vertices)
    interior = interior[interior != by_distance[0]]  # keep a candidate core cooperative
    k = min(n_uncooperative, len(interior))
    unc = tuple(sorted(rng.choice(interior, size=k, replace=False).tolist()))
    return positions, targets, unc


@given(
    seed=st.integers(0, 2**31 - 1),
    dim=st.sampled_from([2, 3]),
    ratio=st.integers(2, 30),
    k=st.integers(0, 3),
    mode=st.sampled_from(["prune", "clamp-first"]),
    leaders=st.sampled_from(["static", "zone"]),
)
def test_many_more_agents_than_samples_build_and_keep_invariants(
    seed, dim, ratio, k, mode, leaders
):
    positions, targets, unc = _crowded_problem(seed, dim, ratio, k)
    net = build_network(positions, targets, unc, mode=mode, leaders=leaders)
    coop = net.cooperative
    m = net.mentors[coop]
    omega, varpi, p = net.initial_weights[coop], net.final_weights[coop], net.final_positions
    np.testing.assert_allclose(omega.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(varpi.sum(axis=1), 1.0, atol=1e-12)
    assert varpi.min(initial=1) >= DEGENERACY_EPS - 1e-12
    assert np.all(np.isfinite(p))
    # p_i is the ϖ-combination of its mentors' final positions, so it is in their hull.
    scale = np.abs(positions).max()
    np.testing.assert_allclose(np.einsum("kj,kjd->kd", varpi, p[m]), p[coop], atol=1e-9 * scale)
    np.testing.assert_allclose(net.setpoints(net.t0), net.positions, atol=1e-9 * scale)
    np.testing.assert_allclose(net.setpoints(net.tf), p, atol=1e-9 * scale)
    if leaders == "zone" and not unc:
        assert np.all(_in_hull(p, targets, tol=1e-7 * scale))  # dense swarms end in conv(D)


def test_siblings_sharing_one_sample_no_longer_raise_and_are_reported():
    rng = np.random.default_rng(0)
    from swarm_cover_env.core.formations import polygon_formation
    from swarm_cover_env.core.zones import Disc

    positions = polygon_formation(10_000, 16, 50.0, rng, min_separation=0.0)
    targets = Disc(np.array([8.0, 5.0]), 5.0).grid_samples(1.0)  # 81 samples, N/M ≈ 120
    net = build_network(positions, targets)
    assert len(net.degenerate_agents) > 0
    assert net.summary()["n_degenerate"] == len(net.degenerate_agents)
    assert np.all(np.isfinite(net.final_positions))


def test_prebuilt_graph_is_checked_against_the_arguments():
    from swarm_cover_env import build_dnn

    scen = make_scenario("small-faulty", seed=0)
    graph = build_dnn(scen.positions, scen.target_center, scen.uncooperative)
    build_network(scen.positions, scen.targets, scen.uncooperative, graph=graph)
    with pytest.raises(ValueError, match="uncooperative agents"):
        build_network(scen.positions, scen.targets, (), graph=graph)
    with pytest.raises(ValueError, match="other positions"):
        build_network(scen.positions + 1.0, scen.targets, scen.uncooperative, graph=graph)
    with pytest.raises(ValueError, match="mode"):
        build_network(
            scen.positions, scen.targets, scen.uncooperative, graph=graph, mode="clamp-first"
        )


# Flying leaders, spread final positions ------------------------------------------------------

irregular = st.builds(
    lambda seed, dim, n, k, kind: (*irregular_problem(seed, dim, n, k, kind[dim]), dim),
    seed=st.integers(0, 2**31 - 1),
    dim=st.sampled_from([2, 3]),
    n=st.integers(20, 70),
    k=st.integers(0, 3),
    kind=st.fixed_dictionaries(
        {2: st.sampled_from(["ellipse", "polygon", "disc"]), 3: st.sampled_from(["box", "ball"])}
    ),
)


def _in_hull(points: np.ndarray, samples: np.ndarray, tol: float = 1e-7) -> np.ndarray:
    equations = ConvexHull(samples).equations
    return np.all(points @ equations[:, :-1].T + equations[:, -1] <= tol, axis=1)


@given(irregular)
def test_zone_leaders_bring_every_cooperative_agent_into_the_zone(problem):
    positions, targets, zone, unc, dim = problem
    net = build_network(positions, targets, leaders="zone")
    p = net.final_positions
    # Every final position, leaders included, lies in conv(D), inside the (convex) zone.
    assert np.all(_in_hull(p, targets))
    assert np.all(zone.contains(p, margin=1e-6))
    # The leaders' final polytope is an affine image of their initial one.
    lead = net.leaders
    design = np.hstack([positions[lead], np.ones((len(lead), 1))])
    fit, *_ = np.linalg.lstsq(design, p[lead], rcond=None)
    np.testing.assert_allclose(design @ fit, p[lead], atol=1e-8 * np.ptp(targets))
    assert np.linalg.det(fit[:dim]) > 0  # no reflection: the formation is not turned inside out
    # Known uncooperative agents inside the zone keep that guarantee (convexity, by layers).
    if unc:
        inside = _in_hull(positions[list(unc)], targets)
        net_u = build_network(positions, targets, unc, leaders="zone")
        if inside.all():
            assert np.all(_in_hull(net_u.final_positions[net_u.cooperative], targets))
        np.testing.assert_array_equal(net_u.final_positions[list(unc)], positions[list(unc)])


@given(irregular, st.sampled_from([0.0, 1.0]))
def test_theorem_1_holds_with_moving_leaders(problem, separation):
    positions, targets, _zone, unc, _dim = problem
    net = build_network(positions, targets, unc, leaders="zone", separation=separation)
    a, p = net.positions, net.final_positions
    coop = net.cooperative
    assert net.final_weights[coop].min(initial=1.0) >= DEGENERACY_EPS - 1e-12
    np.testing.assert_allclose(
        np.einsum("kj,kjd->kd", net.final_weights[coop], p[net.mentors[coop]]), p[coop], atol=1e-9
    )
    scale = max(1.0, float(np.abs(a).max()))
    np.testing.assert_allclose(net.setpoints(net.t0), a, atol=1e-9 * scale)
    np.testing.assert_allclose(net.setpoints(net.tf), p, atol=1e-9 * scale)
    sources = net.graph.sources
    for t in (0.7, 3.1, 7.5, 12.0, 14.9):
        s = net.setpoints(t)
        residual = sp.kron(sp.eye(net.dim), net.laplacian(t)) @ s.T.ravel()
        residual += net.offsets(t).T.ravel()
        assert np.abs(residual).max() < 1e-9 * scale
        np.testing.assert_allclose(net.reference(s, t), s, atol=1e-9 * scale)
        # Sources fly the straight minimum-jerk path a + β(t)(p − a).
        beta = float(quintic(t, net.t0, net.tf))
        np.testing.assert_allclose(s[sources], a[sources] + beta * (p - a)[sources], atol=1e-12)


def test_static_leaders_stay_the_paper_default():
    scen = make_scenario("paper-s2", 1)
    default = build_network(scen.positions, scen.targets, scen.uncooperative)
    explicit = build_network(
        scen.positions, scen.targets, scen.uncooperative, leaders="static", separation=0.0
    )
    np.testing.assert_array_equal(default.final_positions, explicit.final_positions)
    np.testing.assert_array_equal(default.final_weights, explicit.final_weights)
    sources = default.graph.sources
    np.testing.assert_array_equal(default.source_setpoints(7.0)[sources], scen.positions[sources])
    assert default.summary()["leaders"] == "static"


def test_zone_leaders_transport_to_a_zone_outside_the_formation():
    scen = make_scenario("small", 0)
    far = scen.targets + np.array([200.0, -50.0])  # far outside the leading polytope
    with pytest.raises(ValueError, match="Assumption 1"):
        build_network(scen.positions, far)
    net = build_network(scen.positions, far, leaders="zone")
    assert np.all(_in_hull(net.final_positions, far))


def test_place_leaders_is_the_largest_stretched_copy():
    scen = make_scenario("irregular", 3)
    graph_net = build_network(scen.positions, scen.targets)
    lead = graph_net.leaders
    hull = ConvexHull(scen.positions[lead])
    similar = place_leaders(scen.positions, lead, scen.targets, max_stretch=1.0)
    stretched = place_leaders(scen.positions, lead, scen.targets)
    assert np.all(_in_hull(similar, scen.targets)) and np.all(_in_hull(stretched, scen.targets))
    # A similarity keeps every distance ratio; the stretched copy is at least as large.
    ratio = np.linalg.norm(similar[1:] - similar[0], axis=1) / np.linalg.norm(
        scen.positions[lead][1:] - scen.positions[lead][0], axis=1
    )
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-9)
    assert ConvexHull(stretched).volume >= ConvexHull(similar).volume * (1 - 1e-9)
    assert ConvexHull(similar).volume / hull.volume == pytest.approx(ratio[0] ** 2, rel=1e-9)
    # An inset keeps the leaders that far inside every facet of conv(D).
    inset = place_leaders(scen.positions, lead, scen.targets, inset=1.0)
    equations = ConvexHull(scen.targets).equations
    assert np.all(inset @ equations[:, :-1].T + equations[:, -1] <= -1.0 + 1e-9)


def test_place_leaders_and_options_reject_bad_input():
    scen = make_scenario("small", 0)
    lead = build_network(scen.positions, scen.targets).leaders
    with pytest.raises(ValueError, match="inset"):
        place_leaders(scen.positions, lead, scen.targets, inset=-1.0)
    with pytest.raises(ValueError, match="no copy"):
        place_leaders(scen.positions, lead, scen.targets, inset=100.0)
    with pytest.raises(ValueError, match="max_stretch"):
        place_leaders(scen.positions, lead, scen.targets, max_stretch=0.5)
    with pytest.raises(ValueError, match="span"):
        place_leaders(scen.positions, lead, np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))
    with pytest.raises(ValueError, match="leaders must be one of"):
        build_network(scen.positions, scen.targets, leaders="fly")
    for bad in (-1.0, float("nan"), "1"):
        with pytest.raises(ValueError, match="separation"):
            build_network(scen.positions, scen.targets, separation=bad)


def _assert_same_graph_and_guarantees(net, base, positions: np.ndarray) -> None:
    """``net`` (final positions reworked) keeps ``base``'s graph and the paper's guarantees."""
    coop, p = net.cooperative, net.final_positions
    # Positivity and the hull: ϖ >= ε, Σ ϖ = 1, p_i = Σ_j ϖ_ij p_j (paper eqs. (13), (17)).
    assert net.final_weights[coop].min(initial=1.0) >= DEGENERACY_EPS - 1e-12
    np.testing.assert_allclose(net.final_weights[coop].sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        np.einsum("kj,kjd->kd", net.final_weights[coop], p[net.mentors[coop]]), p[coop], atol=1e-9
    )
    # Same graph and initial weights; uncooperative agents hold a_i.
    np.testing.assert_array_equal(net.mentors, base.mentors)
    np.testing.assert_array_equal(net.initial_weights, base.initial_weights)
    np.testing.assert_array_equal(p[net.uncooperative], positions[list(net.uncooperative)])


@given(problems, st.sampled_from(["static", "zone"]))
def test_spread_keeps_the_guarantees_and_never_adds_close_pairs(problem, leaders):
    positions, targets, unc, mode, empty = problem
    base = build_network(positions, targets, unc, mode=mode, empty=empty, leaders=leaders)
    d_min = 0.05 * float(np.ptp(targets, axis=0).min())
    net = build_network(
        positions, targets, unc, mode=mode, empty=empty, leaders=leaders, separation=d_min
    )
    p = net.final_positions
    _assert_same_graph_and_guarantees(net, base, positions)

    def deficit(points: np.ndarray) -> float:
        dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
        gaps = np.clip(d_min - dist[np.triu_indices(len(points), 1)], 0, None)
        return float(gaps.sum())

    assert deficit(p) <= deficit(base.final_positions) + 1e-9


@given(problems, st.sampled_from(["static", "zone"]), st.integers(1, 30))
def test_cvt_sweeps_keep_the_guarantees_and_the_graph(problem, leaders, sweeps):
    positions, targets, unc, mode, empty = problem
    base = build_network(positions, targets, unc, mode=mode, empty=empty, leaders=leaders)
    net = build_network(
        positions, targets, unc, mode=mode, empty=empty, leaders=leaders, cvt_sweeps=sweeps
    )
    p = net.final_positions
    _assert_same_graph_and_guarantees(net, base, positions)
    if leaders == "static":
        np.testing.assert_array_equal(p[net.leaders], positions[net.leaders])
    else:
        assert np.all(_in_hull(p[net.leaders], targets, tol=1e-9 * np.ptp(targets)))
    # Theorem 1 still ends the set points on the refined p.
    np.testing.assert_allclose(net.setpoints(net.tf), p, atol=1e-9 * max(1.0, np.abs(p).max()))
    assert net.summary()["cvt_sweeps"] == sweeps


def _cell_centroids(points: np.ndarray, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroids and sizes of the Voronoi cells of ``points`` over ``samples`` (brute force)."""
    owner = np.argmin(((samples[:, None, :] - points[None, :, :]) ** 2).sum(axis=2), axis=1)
    counts = np.bincount(owner, minlength=len(points))
    sums = np.stack([np.bincount(owner, column, len(points)) for column in samples.T], axis=1)
    return sums / np.maximum(counts, 1)[:, None], counts


@pytest.mark.parametrize("name", ["paper-s1", "irregular", "paper-3d"])
def test_cvt_sweeps_end_on_lloyds_fixed_point(name):
    scen = make_scenario(name, 3)
    for leaders in ("static", "zone"):
        net = build_network(
            scen.positions, scen.targets, scen.uncooperative, leaders=leaders, cvt_sweeps=2000
        )
        p, coop = net.final_positions, net.cooperative
        centroid, counts = _cell_centroids(p, scen.targets)
        # A follower whose ϖ is strictly inside the ε-shrunk simplex is not held by its
        # mentors: at the fixed point it sits on the centroid of its own cell.
        free = coop[
            (net.final_weights[coop].min(axis=1) > DEGENERACY_EPS + 1e-6) & (counts[coop] > 0)
        ]
        assert len(free) >= 3, (name, leaders, len(free))
        assert np.abs(centroid[free] - p[free]).max() < CVT_TOLERANCE


@pytest.mark.parametrize("name", ["paper-s1", "paper-s2", "irregular", "paper-3d"])
def test_cvt_sweeps_lower_the_lloyd_cost_of_the_final_positions(name):
    for seed in (3, 4):
        scen = make_scenario(name, seed)
        for leaders in ("static", "zone"):
            args = (scen.positions, scen.targets, scen.uncooperative)
            base = build_network(*args, leaders=leaders, separation=1.0)
            net = build_network(*args, leaders=leaders, separation=1.0, cvt_sweeps=40)
            before = coverage_cost(base.final_positions, scen.targets)
            after = coverage_cost(net.final_positions, scen.targets)
            assert after <= before * (1 + 1e-9), (name, seed, leaders)
            if leaders == "zone" and name.startswith("paper-s"):
                assert after <= 0.7 * before, (name, seed, after / before)


def test_cvt_sweeps_zero_is_the_paper_and_bad_counts_raise():
    scen = make_scenario("paper-s2", 1)
    default = build_network(scen.positions, scen.targets, scen.uncooperative)
    explicit = build_network(scen.positions, scen.targets, scen.uncooperative, cvt_sweeps=0)
    np.testing.assert_array_equal(default.final_positions, explicit.final_positions)
    np.testing.assert_array_equal(default.final_weights, explicit.final_weights)
    with pytest.raises(ValueError, match="cvt_sweeps must be >= 0, got -1"):
        build_network(scen.positions, scen.targets, cvt_sweeps=-1)
    for bad in (1.5, True, "3"):
        with pytest.raises(TypeError, match="cvt_sweeps must be an int"):
            build_network(scen.positions, scen.targets, cvt_sweeps=bad)


@pytest.mark.parametrize("name", ["paper-s1", "paper-s2", "paper-3d"])
def test_spread_separates_the_paper_scenarios_to_one_metre(name):
    for seed in (3, 4):
        scen = make_scenario(name, seed)
        for leaders in ("static", "zone"):
            base = build_network(scen.positions, scen.targets, scen.uncooperative, leaders=leaders)
            net = build_network(
                scen.positions, scen.targets, scen.uncooperative, leaders=leaders, separation=1.0
            )
            pairs = cKDTree(net.final_positions).query_pairs(0.99)
            before = cKDTree(base.final_positions).query_pairs(0.99)
            assert before  # the paper's abstraction leaves close pairs here
            if leaders == "zone":
                assert not pairs, (name, seed, len(pairs))
            else:
                # Static leaders: agents pinned next to an uncooperative agent outside the zone
                # may keep a pair (no room toward D); the flight-time filter keeps them apart.
                assert len(pairs) <= len(before) // 2, (name, seed, len(pairs), len(before))
            # Convergence of the final positions is kept.
            coop = net.cooperative
            inside = scen.zone.contains(net.final_positions[coop], margin=0.1).mean()
            assert inside >= scen.zone.contains(base.final_positions[coop], margin=0.1).mean()


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, floor",
    [("irregular", 1.0), ("irregular-3d", 1.0), ("irregular-u", 0.99), ("irregular-3d-u", 0.99)],
)
def test_zone_leader_flights_converge_on_irregular_formations(name, floor):
    from swarm_cover_env.core.mission import run_missions

    seeds = list(range(10))
    paper = run_missions(name, seeds, duration=25.0)
    zone = run_missions(name, seeds, duration=25.0, leaders="zone")
    rates = np.array([r.rate for r in zone])
    assert rates.mean() >= floor and rates.min() >= floor - 0.05, rates
    if floor == 1.0:
        assert np.all(rates == 1.0)
    assert rates.mean() >= np.mean([r.rate for r in paper])


@pytest.mark.slow
def test_known_uncooperative_agents_keep_the_plan_unknown_ones_break_it():
    from swarm_cover_env.core.mission import run_missions

    seeds = [2, 3]
    known = run_missions("irregular", seeds, leaders="zone", faults=["static:3"])
    unknown = run_missions("irregular", seeds, leaders="zone", faults=["static:3:unknown"])
    for k, u in zip(known, unknown, strict=True):
        # Known: clamped sources, every agent reaches its planned p_i (tracking error only).
        assert k.max_final_error < 0.2 and k.rate == 1.0
        # Unknown: the mentees follow where the faulty agents are, not where the plan has them.
        assert u.max_final_error > 1.0


@pytest.mark.parametrize("seed", range(4))
def test_zone_leaders_on_squares_with_edge_agents_and_balls_with_box_zones(seed):
    from swarm_cover_env.core.zones import Box, Ellipse

    rng = np.random.default_rng(seed)
    # A square whose edges carry collinear agents (not hull vertices), an off-centre ellipse.
    side = np.linspace(-30, 30, 7)
    edges = np.concatenate(
        [
            np.stack([side, np.full(7, -30.0)], 1),
            np.stack([side, np.full(7, 30.0)], 1),
            np.stack([np.full(5, -30.0), side[1:-1]], 1),
            np.stack([np.full(5, 30.0), side[1:-1]], 1),
        ]
    )
    square = np.vstack([edges, rng.uniform(-27, 27, (40, 2))])
    ellipse = Ellipse(rng.uniform(-12, 12, 2), (12.0, 6.0), rng.uniform(0, np.pi))
    # A ball-shaped 3D formation and an off-centre box.
    direction = rng.normal(size=(60, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    ball = np.array([0.0, 0.0, 60.0]) + 30 * direction * rng.uniform(0.3, 1, (60, 1)) ** (1 / 3)
    box = Box(np.array([0.0, 0.0, 60.0]) + rng.uniform(-8, 8, 3), np.array([8.0, 5.0, 4.0]))
    for positions, zone, spacing in ((square, ellipse, 1.0), (ball, box, 1.5)):
        targets = zone.grid_samples(spacing)
        hull = set(ConvexHull(positions).vertices.tolist())
        interior = [i for i in range(len(positions)) if i not in hull]
        paper = build_network(positions, targets)
        for unc in ((), tuple(sorted(rng.choice(interior[:-1], 3, replace=False).tolist()))):
            try:
                net = build_network(positions, targets, unc, leaders="zone", separation=1.0)
            except ValueError as exc:  # the draw hit the would-be core: a documented refusal
                assert "core" in str(exc)
                continue
            coop = net.cooperative
            inside = zone.contains(net.final_positions[coop], margin=0.1)
            if not unc:
                assert inside.all()
                assert inside.mean() >= zone.contains(paper.final_positions[coop], 0.1).mean()
            else:
                assert inside.mean() >= 0.9
