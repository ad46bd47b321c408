"""Algorithms 1 and 2: structure of the DNN graph."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_problem
from hypothesis import given
from hypothesis import strategies as st

from swarm_cover_env import build_dnn, make_scenario
from swarm_cover_env.core.network import _barycentric, barycentric_inverse

problems = st.builds(
    lambda seed, n, dim, k, mode: (*random_problem(seed, n, dim, k), mode),
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(7, 70),
    dim=st.sampled_from([2, 3]),
    k=st.integers(0, 5),
    mode=st.sampled_from(["prune", "clamp-first"]),
)


@given(problems)
def test_graph_invariants(problem):
    positions, targets, unc, mode = problem
    g = build_dnn(positions, targets.mean(axis=0), unc, mode=mode)
    n = positions.shape[1]
    coop = g.cooperative
    sources = g.sources
    # Roles partition the team: sources have no mentors, cooperative agents have n+1.
    assert len(np.intersect1d(coop, sources)) == 0
    assert len(coop) + len(sources) == len(positions)
    assert np.all(g.mentors[sources] == -1)
    m = g.mentors[coop]
    assert np.all(m >= 0)
    assert all(len(set(row)) == n + 1 for row in m.tolist())
    # Mentors strictly lower.
    assert np.all(g.layer[m] < g.layer[coop][:, None])
    assert np.all(g.layer[sources] == 0)
    assert np.all(g.layer[coop] >= 1)
    # No incoming edge to an uncooperative agent.
    edges = g.edges()
    assert not np.isin(edges[:, 1], g.uncooperative).any()
    # Each cooperative agent is a mentee exactly once: n+1 incoming edges.
    counts = np.bincount(edges[:, 1], minlength=len(positions))
    assert np.all(counts[coop] == n + 1)
    assert np.all(counts[sources] == 0)
    # Mentors' initial simplex is not flat and holds the mentee (closed).
    inverse, ratio = barycentric_inverse(positions[m])
    assert np.all(ratio > 1e-12)
    lam = _barycentric(inverse, positions[coop])
    assert np.all(lam >= -1e-9)
    # Boundary agents are exactly the hull vertices; the core is the nearest eligible agent.
    eligible = np.setdiff1d(np.arange(len(positions)), np.concatenate([g.boundary, unc]))
    dist = np.linalg.norm(positions[eligible] - targets.mean(axis=0), axis=1)
    assert g.core == eligible[np.argmin(dist)]
    if mode == "prune" and len(unc):
        assert np.all(g.nominal_layer[list(unc)] >= 1)


@given(st.integers(0, 2**31 - 1), st.integers(8, 60))
def test_layer_one_mentee_is_best_centred(seed, n_agents):
    positions, targets, _ = random_problem(seed, n_agents, 2, 0)
    g = build_dnn(positions, targets.mean(axis=0))
    layer1 = np.flatnonzero(g.layer == 1)
    non_leaders = np.setdiff1d(np.arange(n_agents), g.leaders)
    for agent in layer1:
        simplex = g.mentors[agent]
        inverse, _ = barycentric_inverse(positions[simplex][None])
        lam = _barycentric(np.repeat(inverse, len(non_leaders), 0), positions[non_leaders])
        inside = np.all(lam >= -1e-12, axis=1)
        scores = lam.min(axis=1)[inside]
        assert scores.max() == pytest.approx(lam[non_leaders == agent].min(), abs=1e-12)


def test_prune_keeps_nominal_structure_for_cooperative_agents():
    s = make_scenario("paper-s2", seed=1)
    nominal = build_dnn(s.positions, s.target_center, ())
    # the core may differ when V_u contains the nominal core; not the case for paper-s2 seeds
    actual = build_dnn(s.positions, s.target_center, s.uncooperative, mode="prune")
    assert nominal.core == actual.core
    coop = actual.cooperative
    np.testing.assert_array_equal(nominal.mentors[coop], actual.mentors[coop])
    np.testing.assert_array_equal(nominal.layer[coop], actual.layer[coop])


def test_clamp_first_puts_uncooperative_agents_in_the_triangulation():
    s = make_scenario("paper-s2", seed=0)
    g = build_dnn(s.positions, s.target_center, s.uncooperative, mode="clamp-first")
    edges = g.edges()
    # Every uncooperative agent is a mentor of someone (it is a vertex of the triangulation)
    # unless its cell holds no other agent.
    used = np.isin(np.asarray(s.uncooperative), edges[:, 0])
    assert used.sum() >= len(s.uncooperative) - 1
    assert np.all(g.nominal_layer[list(s.uncooperative)] == 0)


@pytest.mark.parametrize(
    "name,n,nb,coop,unc",
    [
        ("paper-s1", 95, 16, 78, 0),
        ("paper-s2", 100, 14, 80, 5),
    ],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_facts(name, n, nb, coop, unc, seed):
    s = make_scenario(name, seed=seed)
    g = build_dnn(s.positions, s.target_center, s.uncooperative)
    assert g.n_agents == n
    assert len(g.boundary) == nb
    assert len(g.cooperative) == coop
    assert len(g.uncooperative) == unc
    assert len(g.initial_simplices) == nb  # N_L = N_B in 2D
    assert g.core not in g.boundary


def test_3d_scenario_is_tetrahedral():
    s = make_scenario("paper-3d", seed=0)
    g = build_dnn(s.positions, s.target_center)
    assert g.dim == 3
    assert g.mentors.shape[1] == 4
    assert len(g.boundary) == 12  # icosahedron
    assert len(g.initial_simplices) == 20  # one cone per triangular facet


def test_agents_on_hull_edges_are_ordinary_agents():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    positions = np.vstack([square, [[5, 0], [5, 5], [3, 6], [7, 3]]])  # (5,0) on an edge
    g = build_dnn(positions, [5, 5])
    assert sorted(g.boundary.tolist()) == [0, 1, 2, 3]
    assert 4 in g.cooperative


@pytest.mark.parametrize(
    "positions,message",
    [
        (np.zeros((3, 2)), "at least n\\+2"),
        (np.array([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]], float), "collinear"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.5, 0]], float), "coplanar"),
        (np.array([[0, 0], [1, 0], [0, 1], [1, 1], [1, 1]], float), "agents 3 and 4"),
        (np.array([[0, 0], [1, 0], [0, 1], [np.nan, 1], [0.5, 0.5]]), "finite"),
        (np.zeros((5, 4)), "last dimension"),
        (np.zeros(5), "2 dimensions"),
    ],
)
def test_bad_formations(positions, message):
    with pytest.raises(ValueError, match=message):
        build_dnn(positions, np.zeros(positions.shape[-1] if positions.ndim == 2 else 2))


def test_bad_uncooperative():
    s = make_scenario("small", seed=0)
    with pytest.raises(ValueError, match="out of range"):
        build_dnn(s.positions, s.target_center, [100])
    with pytest.raises(ValueError, match="repeats index 12"):
        build_dnn(s.positions, s.target_center, [12, 12])
    with pytest.raises(ValueError, match="boundary agent"):
        build_dnn(s.positions, s.target_center, [0])
    with pytest.raises(TypeError, match="integer"):
        build_dnn(s.positions, s.target_center, [1.5])
    with pytest.raises(ValueError, match="mode"):
        build_dnn(s.positions, s.target_center, mode="bogus")
