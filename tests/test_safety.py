"""The pairwise-separation safety filter (core.safety) and its use in the simulator."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.linalg import expm

from swarm_cover_env import make_scenario
from swarm_cover_env.core import metrics
from swarm_cover_env.core.mission import run_missions
from swarm_cover_env.core.safety import (
    PredictiveSeparation,
    close_pairs,
    safety_filter,
    separate_flat,
)
from swarm_cover_env.core.sim import SimConfig, Simulator
from swarm_cover_env.core.transport import build_network


def _min_distance(points: np.ndarray) -> float:
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    return float(dist[np.triu_indices(len(points), 1)].min())


@given(
    st.integers(0, 2**31 - 1),
    st.integers(2, 40),
    st.sampled_from([2, 3]),
    st.floats(0.3, 2.0),
)
def test_filter_separates_points_that_have_room(seed, count, dim, distance):
    rng = np.random.default_rng(seed)
    # A loose cluster: the points fit at the distance, but many start closer.
    side = 3.0 * distance * count ** (1.0 / dim)
    points = rng.uniform(0, side, (count, dim))
    out = safety_filter(points, distance, iterations=200)
    assert out.shape == points.shape
    assert _min_distance(out) >= distance * (1 - 1e-3)
    # Points with no close neighbour are not moved at all.
    far = np.array([len(close_pairs(np.vstack([p, points]), distance)[0]) == 1 for p in points])
    np.testing.assert_array_equal(out[far], points[far])
    np.testing.assert_array_equal(safety_filter(points, distance, iterations=200), out)


def test_filter_keeps_fixed_agents_and_swarms_apart():
    points = np.array([[0.0, 0.0], [0.3, 0.0], [5.0, 5.0]])
    fixed = np.array([True, False, False])
    out = safety_filter(points, 1.0, fixed)
    np.testing.assert_array_equal(out[0], points[0])
    assert np.linalg.norm(out[1] - out[0]) >= 1.0 - 1e-6
    # Two swarms at the same coordinates do not interact: batched equals single, bit for bit.
    batch = np.stack([points, points + 0.1])
    both = safety_filter(batch, 1.0, np.stack([fixed, fixed]))
    np.testing.assert_array_equal(both[0], out)
    np.testing.assert_array_equal(both[1], safety_filter(points + 0.1, 1.0, fixed))


def test_filter_rejects_bad_input():
    with pytest.raises(ValueError, match="distance"):
        safety_filter(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match="finite"):
        safety_filter(np.full((3, 2), np.nan), 1.0)
    with pytest.raises(ValueError, match="fixed"):
        safety_filter(np.zeros((3, 2)), 1.0, np.zeros(4, bool))
    with pytest.raises(ValueError, match="iterations"):
        safety_filter(np.zeros((3, 2)), 1.0, iterations=0)
    with pytest.raises(ValueError, match="shape"):
        safety_filter(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="safety_distance"):
        SimConfig(safety_distance=-1.0)
    with pytest.raises(ValueError, match="distance"):
        PredictiveSeparation(0.0, 2.0)


def test_coincident_points_are_parted_deterministically():
    points = np.zeros((3, 2))
    out = separate_flat(points, np.zeros(3, np.int64), 1.0, iterations=50)
    assert _min_distance(out) > 0.5
    np.testing.assert_array_equal(out, separate_flat(points, np.zeros(3, np.int64), 1.0, None, 50))


@pytest.mark.parametrize("lam", [1.0, 2.0, 3.0])
def test_prediction_matches_the_closed_loop_chain(lam):
    """r̂ at each horizon equals the chain r⁗ = λ⁴(r_d − r) − 4λ³ṙ − 6λ²r̈ − 4λr⃛ integrated."""
    filt = PredictiveSeparation(1.0, lam, near_horizon=0.25)  # every horizon, the near one too
    assert len(filt.horizons) == len(PredictiveSeparation(1.0, lam).horizons) + 1
    rng = np.random.default_rng(0)
    r, v, a, j = (rng.normal(size=3) for _ in range(4))
    desired = rng.normal(size=3)
    companion = np.zeros((4, 4))
    companion[[0, 1, 2], [1, 2, 3]] = 1.0
    companion[3] = [-(lam**4), -4 * lam**3, -6 * lam**2, -4 * lam]
    for k, horizon in enumerate(filt.horizons):
        exact = desired + (expm(companion * horizon) @ np.stack([r - desired, v, a, j]))[0]
        phi = filt.phi[k]
        predicted = desired + phi[0] * (r - desired) + phi[1] * v + phi[2] * a + phi[3] * j
        np.testing.assert_allclose(predicted, exact, atol=1e-12)
        assert 0 < filt.gain[k] < 1


def _closest_crossing(near_horizon: float, speed: float, offset: float, lam: float = 2.0) -> float:
    """Two agents 6 m apart close head-on, each asking for a set point on the other's side.

    Their chains are integrated as the filter predicts them (r⁗ = λ⁴(r_d − r) − …, small
    Euler steps), the filter called every 0.1 s; returns their closest distance (m).
    """
    filt = PredictiveSeparation(1.0, lam, near_horizon=near_horizon)
    r = np.array([[-3.0, 0.0], [3.0, offset]])
    v = np.array([[speed, 0.0], [-speed, 0.0]])
    a, j = np.zeros((2, 2)), np.zeros((2, 2))
    heading = np.array([[1.0, 0.0], [-1.0, 0.0]])
    dt, period, t, closest, desired = 0.005, 0.1, 0.0, np.inf, r
    for step in range(int(4.0 / dt)):
        if step % round(period / dt) == 0:
            # the asked set points run ahead of the agents, through each other
            desired = filt(r + heading * 4.0 * speed / lam, (r, v, a, j), np.zeros(2, int), t=t)
        snap = -(lam**4) * (r - desired) - 4 * lam**3 * v - 6 * lam**2 * a - 4 * lam * j
        r, v, a, j = r + dt * v, v + dt * a, a + dt * j, j + dt * snap
        t += dt
        closest = min(closest, float(np.linalg.norm(r[0] - r[1])))
    return closest


@pytest.mark.parametrize("speed", [2.5, 3.5])
@pytest.mark.parametrize("offset", [0.0, 0.3])
def test_the_near_horizon_keeps_agents_that_swap_sides_apart(speed, offset):
    # Closing at 5-7 m/s, the pair crosses within the standard shortest look-ahead (1 s at
    # λ = 2): the predictions there are already past each other and the filter lets go.
    assert _closest_crossing(0.0, speed, offset) < 1.0
    assert _closest_crossing(0.5, speed, offset) >= 1.0


def test_the_near_horizon_is_off_bit_for_bit_and_checks_its_input():
    rng = np.random.default_rng(3)
    desired = rng.uniform(0, 30, (12, 2))
    chain = (desired + rng.normal(0, 2, (12, 2)), *(rng.normal(0, 1, (12, 2)) for _ in range(3)))
    index = np.zeros(12, int)
    np.testing.assert_array_equal(
        PredictiveSeparation(1.0, 2.0, near_horizon=0.0)(desired, chain, index),
        PredictiveSeparation(1.0, 2.0)(desired, chain, index),
    )
    with pytest.raises(ValueError, match="near_horizon"):
        PredictiveSeparation(1.0, 2.0, near_horizon=-0.5)
    with pytest.raises(ValueError, match="safety_near_horizon needs a safety_distance"):
        SimConfig(safety_near_horizon=0.5)
    with pytest.raises(ValueError, match="safety_near_horizon"):
        SimConfig(safety_distance=1.0, safety_near_horizon=float("nan"))


def test_batched_flight_with_the_filter_equals_single_flights():
    scens = [make_scenario("small", s) for s in (0, 1)]
    nets = [build_network(s.positions, s.targets, leaders="zone") for s in scens]
    config = SimConfig(dt=0.05, control_period=0.1, safety_distance=1.0)
    batch = Simulator(nets, config)
    singles = [Simulator([n], config) for n in nets]
    for _ in range(60):
        batch.step()
        for sim in singles:
            sim.step()
    for k, sim in enumerate(singles):
        np.testing.assert_array_equal(batch.state[k], sim.state[0])


def test_filter_off_is_the_paper_controller_bit_for_bit():
    scen = make_scenario("small", 2)
    net = build_network(scen.positions, scen.targets)
    plain = Simulator([net], SimConfig(dt=0.05))
    zero = Simulator([net], SimConfig(dt=0.05, safety_distance=0.0))
    for _ in range(40):
        plain.step()
        zero.step()
    np.testing.assert_array_equal(plain.state, zero.state)


@pytest.mark.slow
@pytest.mark.parametrize("name, floor", [("paper-s1", 1.0), ("paper-s2", 0.98)])
@pytest.mark.parametrize("leaders", ["static", "zone"])
def test_separated_flights_keep_one_metre_and_converge(name, floor, leaders):
    """Acceptance: 20 formations, spread + filter at 1 m: min distance over the flight >= 0.95 m."""
    seeds = list(range(20))
    plain = run_missions(name, seeds, leaders=leaders)
    safe = run_missions(
        name, seeds, leaders=leaders, separation=1.0, config=SimConfig(safety_distance=1.0)
    )
    worst = min(r.min_separation for r in safe)
    assert worst >= 1.0 - 0.05, worst
    rates = np.array([r.rate for r in safe])
    assert rates.mean() >= floor - 1e-12
    assert rates.mean() >= np.mean([r.rate for r in plain]) - 0.005
    # Without the options the paper's flights do come closer than a metre.
    assert min(r.min_separation for r in plain) < 0.5
    pairs = [metrics.collision_pairs(r.positions, 1.0) for r in safe]
    plain_pairs = [metrics.collision_pairs(r.positions, 1.0) for r in plain]
    assert sum(pairs) <= 0.05 * sum(plain_pairs), (sum(pairs), sum(plain_pairs))


# Irregular formations whose zones hold 1.6-1.7 m² per agent: too little for the filter's 1 m
# (and its look-ahead buffer), so without the zone rule it pushes agents out.
CROWDED = (375, 306)


def test_the_zone_rule_keeps_every_set_point_that_was_in_the_zone_in_it():
    scens = [make_scenario("irregular", s) for s in CROWDED]
    nets = [build_network(s.positions, s.targets, leaders="zone", separation=1.0) for s in scens]
    config = SimConfig(
        dt=0.05, control_period=0.1, reference="hold", safety_distance=1.0, safety_in_zone=True
    )
    sim = Simulator(nets, config, zones=[s.zone for s in scens])
    held_back = 0
    for _ in range(250):
        wanted = sim.desired_positions()[..., :2]
        sim.step(sim.desired_positions())
        flown = sim.last_held[:2].T.reshape(wanted.shape)
        for k, scen in enumerate(scens):
            was_in = scen.zone.contains(wanted[k])
            assert scen.zone.contains(flown[k][was_in]).all()
            held_back += int(np.sum(was_in & (np.linalg.norm(flown[k] - wanted[k], axis=1) > 0)))
    assert held_back > 0  # the filter did act on set points in the zone


def test_the_zone_rule_keeps_a_crowded_team_in_its_zone_where_the_filter_alone_does_not():
    def rates(in_zone: bool) -> np.ndarray:
        config = SimConfig(dt=0.05, safety_distance=1.0, safety_in_zone=in_zone)
        flights = run_missions("irregular", CROWDED, config=config, leaders="zone", separation=1.0)
        return np.array([r.rate for r in flights])

    assert np.all(rates(True) == 1.0)
    assert np.all(rates(False) < 0.9)


def test_the_zone_rule_is_off_bit_for_bit_without_crowding_and_checks_its_input():
    scen = make_scenario("small", 4)
    net = build_network(scen.positions, scen.targets, leaders="zone", separation=1.0)
    plain = Simulator([net], SimConfig(dt=0.05, safety_distance=1.0))
    with_zone = Simulator(
        [net], SimConfig(dt=0.05, safety_distance=1.0, safety_in_zone=True), zones=[scen.zone]
    )
    for _ in range(40):  # small's zone has room: no push leaves it, nothing is held back
        plain.step()
        with_zone.step()
    np.testing.assert_array_equal(plain.state, with_zone.state)
    with pytest.raises(ValueError, match="needs a safety_distance > 0"):
        SimConfig(safety_in_zone=True)
    with pytest.raises(TypeError, match="must be a bool"):
        SimConfig(safety_distance=1.0, safety_in_zone="yes")
    config = SimConfig(safety_distance=1.0, safety_in_zone=True)
    with pytest.raises(ValueError, match="needs the swarms' zones"):
        Simulator([net], config)
    with pytest.raises(ValueError, match=r"one zone per swarm \(1\), got 2"):
        Simulator([net], config, zones=[scen.zone, scen.zone])
    ball = make_scenario("paper-3d", 0).zone
    with pytest.raises(ValueError, match="zones\\[0\\] is 3D, the missions are 2D"):
        Simulator([net], config, zones=[ball])
