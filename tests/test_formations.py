"""Irregular formations and off-centre zones (core.formations, core.registry)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull
from scipy.stats import qmc

from swarm_cover_env import make_scenario
from swarm_cover_env.core import registry
from swarm_cover_env.core.formations import (
    HULL_ATTEMPTS,
    NoRoomError,
    irregular_formation,
    poisson_disk_sample,
)
from swarm_cover_env.core.kernels import use_backend
from swarm_cover_env.core.registry import ZONE_KINDS, irregular_zone


@given(st.integers(0, 2**31 - 1), st.sampled_from([2, 3]), st.integers(0, 3))
def test_irregular_formation_layout(seed, dim, edge_agents):
    sep = 3.0 if dim == 2 else 4.0
    positions = irregular_formation(
        50, dim, np.random.default_rng(seed), min_separation=sep, edge_agents=edge_agents
    )
    assert positions.shape == (50, dim)
    hull = ConvexHull(positions)
    n_boundary = len(hull.vertices)
    # Rows 0 .. N_B-1 are the hull vertices; then the facet agents, then the interior.
    np.testing.assert_array_equal(np.sort(hull.vertices), np.arange(n_boundary))
    side = positions @ hull.equations[:, :-1].T + hull.equations[:, -1]
    on_facet = np.abs(side).min(axis=1) < 1e-9
    edges = slice(n_boundary, n_boundary + edge_agents)
    assert on_facet[edges].all()
    interior = positions[n_boundary + edge_agents :]
    assert np.all(side[n_boundary + edge_agents :] <= -sep / 2 + 1e-9)
    dist = np.linalg.norm(interior[:, None] - interior[None], axis=-1)
    assert dist[np.triu_indices(len(interior), 1)].min() >= sep - 1e-9
    again = irregular_formation(
        50, dim, np.random.default_rng(seed), min_separation=sep, edge_agents=edge_agents
    )
    np.testing.assert_array_equal(again, positions)


@pytest.mark.parametrize("dim", [2, 3])
def test_irregular_zones_are_off_centre_inside_the_hull(dim):
    for seed in range(6):
        rng = np.random.default_rng(seed)
        positions = irregular_formation(60, dim, rng, min_separation=0.0)
        hull = ConvexHull(positions)
        for kind in ZONE_KINDS[dim]:
            zone, targets = irregular_zone(positions, kind, np.random.default_rng(seed))
            assert zone.dim == dim and 300 <= len(targets) <= 1200
            assert np.all(zone.contains(targets))
            inside = targets @ hull.equations[:, :-1].T + hull.equations[:, -1] <= 1e-9
            assert inside.all()  # Assumption 1 holds for the paper's static leaders


def test_irregular_zone_rejects_a_kind_of_the_other_dimension():
    positions = irregular_formation(30, 2, np.random.default_rng(0), min_separation=0.0)
    with pytest.raises(ValueError, match="unknown in 2D"):
        irregular_zone(positions, "ball", np.random.default_rng(0))


@pytest.mark.parametrize(
    "name, dim, n_unc", [("irregular", 2, 0), ("irregular-u", 2, 3), ("irregular-3d", 3, 0)]
)
def test_irregular_scenarios(name, dim, n_unc):
    kinds = set()
    for seed in range(8):
        scen = make_scenario(name, seed)
        assert scen.dim == dim and scen.n_agents == 60 and len(scen.uncooperative) == n_unc
        kinds.add(scen.description.rsplit(": ", 1)[1])
        # Uncooperative agents are interior agents, never vertices of the hull.
        assert not set(scen.uncooperative) & set(ConvexHull(scen.positions).vertices.tolist())
    assert kinds == set(ZONE_KINDS[dim])  # the zone kind varies with the seed
    first, again = make_scenario(name, 5), make_scenario(name, 5)
    np.testing.assert_array_equal(first.positions, again.positions)
    np.testing.assert_array_equal(first.targets, again.targets)
    assert make_scenario(name, 1, zone_kind=ZONE_KINDS[dim][0]).description.endswith(
        ZONE_KINDS[dim][0]
    )


def test_irregular_formation_rejects_bad_input():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="dim"):
        irregular_formation(30, 4, rng)
    with pytest.raises(ValueError, match="edge_agents"):
        irregular_formation(30, 2, rng, edge_agents=-1)
    with pytest.raises(ValueError, match="n_agents"):
        irregular_formation(8, 2, rng, edge_agents=2)
    with pytest.raises(ValueError, match="n_candidates"):
        irregular_formation(30, 3, rng, n_candidates=3)


@pytest.mark.parametrize("hypersphere", ["volume", "surface"])
@settings(max_examples=30)  # each example runs SciPy's own sampler, about 50 ms per 100 points
@given(
    dim=st.sampled_from([2, 3]),
    radius=st.floats(0.04, 0.4),
    n=st.integers(1, 250),
    seed=st.integers(0, 2**32 - 1),
)
def test_poisson_disk_sample_equals_scipy(hypersphere, dim, radius, n, seed):
    # the compiled candidate test must reproduce SciPy's sampler exactly: points, the grid it
    # leaves, its draw count, and the generator's state afterwards
    def engine():
        rng = np.random.default_rng(seed)
        return qmc.PoissonDisk(d=dim, radius=radius, hypersphere=hypersphere, rng=rng)

    theirs, ours = engine(), engine()
    expected = theirs.random(n)
    with use_backend("auto"):
        got = poisson_disk_sample(ours, n)
    assert got.shape == expected.shape
    assert np.array_equal(got, expected)
    assert np.array_equal(ours.sample_grid, theirs.sample_grid, equal_nan=True)
    assert ours.num_generated == theirs.num_generated
    assert ours.rng.random() == theirs.rng.random()


def test_poisson_disk_sample_falls_back_to_scipy_for_a_used_engine():
    rng = np.random.default_rng(3)
    engine = qmc.PoissonDisk(d=2, radius=0.1, rng=rng)
    head = engine.random(5)
    twin = qmc.PoissonDisk(d=2, radius=0.1, rng=np.random.default_rng(3))
    assert np.array_equal(twin.random(5), head)
    # a second call continues the engine's own pool, as SciPy does
    assert np.array_equal(poisson_disk_sample(engine, 7), twin.random(7))


def test_formations_do_not_depend_on_the_kernel_backend():
    for name in ("paper-s1", "paper-3d", "irregular"):
        built = {}
        for backend in ("numpy", "auto"):
            registry._SCENARIOS.clear()  # the cache would hand back the other backend's build
            with use_backend(backend):
                built[backend] = make_scenario(name, seed=11).positions
        assert np.array_equal(built["numpy"], built["auto"]), name


def test_an_empty_interior_is_refused_instead_of_drawn_for_ever():
    """An edge margin wider than the apothem leaves no room: one line, not an endless loop."""
    from swarm_cover_env.core.formations import polygon_formation

    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="region where interior agents may go holds 0 of"):
        polygon_formation(20, 6, 10.0, rng, min_separation=0.0, edge_margin=50.0)


def test_a_hull_too_thin_for_the_interior_is_drawn_again_and_a_fitting_one_is_kept():
    # about 3 seeds in 1000 of `irregular` draw a first hull with no room for 48 interior
    # agents 4 m apart (434 and 486 among the first 500): they get the next hull instead
    for seed in (434, 486):
        scenario = make_scenario("irregular", seed)
        assert len(scenario.positions) == 60
    # the retry keeps the draw deterministic: one generator state, one formation and one
    # state after it (the shipped models' card episodes on irregular pin the unchanged draws)
    direct, retried = np.random.default_rng(7), np.random.default_rng(7)
    first = irregular_formation(60, 2, direct, min_separation=4.0)
    np.testing.assert_array_equal(first, irregular_formation(60, 2, retried, min_separation=4.0))
    assert direct.random() == retried.random()
    with pytest.raises(NoRoomError, match=f"in {HULL_ATTEMPTS} random hulls"):
        irregular_formation(400, 2, np.random.default_rng(0), min_separation=4.0)
