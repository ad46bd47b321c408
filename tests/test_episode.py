"""The episode engine: one object for scenario, networks, faults and simulator of B swarms."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_cover_env import make_scenario
from swarm_cover_env.core.episode import Episode, EpisodeConfig
from swarm_cover_env.core.faults import FaultSpec
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.sim import SimConfig

CONFIG = EpisodeConfig(sim=SimConfig(dt=0.05, control_period=0.1, reference="hold"))
FAULTS = ("drift:2@1", "freeze:1@0.5:unknown")


def _episode(seeds, faults=FAULTS):
    scenarios = [make_scenario("small-faulty", seed=s) for s in seeds]
    return Episode(scenarios, CONFIG, faults=faults, rngs=[np.random.default_rng(s) for s in seeds])


def test_batched_episode_equals_single_episodes_bit_for_bit():
    batched = _episode([3, 4])
    singles = [_episode([3]), _episode([4])]
    for _ in range(40):
        batched.step()
        for single in singles:
            single.step()
    for k, single in enumerate(singles):
        np.testing.assert_array_equal(batched.sim.state[k], single.sim.state[0])
        np.testing.assert_array_equal(batched.roles()[k], single.roles()[0])


def test_scenario_uncooperative_agents_are_static_known_faults_from_t0():
    episode = _episode([0], faults=())
    scen = episode.scenarios[0]
    np.testing.assert_array_equal(episode.active_faulty(), np.array(scen.uncooperative))
    np.testing.assert_array_equal(episode.networks[0].uncooperative, scen.uncooperative)
    start = episode.sim.positions[0, list(scen.uncooperative)]
    for _ in range(30):
        episode.step()
    np.testing.assert_allclose(episode.sim.positions[0, list(scen.uncooperative)], start, atol=1e-9)


def test_known_fault_rebuilds_the_network_at_onset_and_unknown_does_not():
    episode = _episode([0], faults=("freeze:1@1.0", "freeze:1@1.0:unknown"))
    before = episode.networks[0]
    known, unknown = episode.schedules[0].agents[-2:]
    for _ in range(9):
        episode.step()
    assert episode.networks[0] is before  # t = 0.9 s: nothing started
    episode.step()
    assert episode.networks[0] is not before
    assert known in episode.networks[0].uncooperative
    assert unknown not in episode.networks[0].uncooperative
    roles = episode.roles()[0]
    assert roles[known] == roles[unknown] == Role.UNCOOPERATIVE  # both faulty now


def test_inject_and_crash_and_bad_input():
    episode = _episode([1], faults=())
    chosen = episode.inject(FaultSpec(mode="crash", count=1))
    for _ in range(60):
        episode.step()
    assert episode.crashed()[0, chosen].all()
    with pytest.raises(ValueError, match="already faulty"):
        episode.inject(FaultSpec(mode="freeze", agents=tuple(chosen.tolist())))
    with pytest.raises(ValueError, match="rngs must hold"):
        Episode([make_scenario("small")], CONFIG, rngs=[])
    with pytest.raises(ValueError, match=r"scenarios\[1\] has \(N, n, altitude\)"):
        Episode([make_scenario("small"), make_scenario("paper-s1")], CONFIG)
    with pytest.raises(ValueError, match="max_tilt"):
        EpisodeConfig(max_tilt=2.0)


def test_an_agent_that_reaches_the_ground_lies_there_and_the_others_fly_on():
    # A crash cuts the thrust: the agent falls (it is crashed from the cut) and, once below
    # the ground, is no longer integrated, so its state stays finite and fixed however long
    # the mission runs; the agents still flying are integrated as before.
    from swarm_cover_env.core.dynamics import POS

    episode = _episode([2], faults=())
    chosen = episode.inject(FaultSpec(mode="crash", count=1))
    altitude = episode.sim.state[0, chosen, POS][:, 2]
    fall_steps = int(np.ceil(np.sqrt(2 * altitude.max() / 9.81) / 0.1)) + 2
    for _ in range(fall_steps):
        episode.step()
    assert episode.sim.retired[0, chosen].all()
    assert episode.sim.retired.sum() == len(chosen)
    landed = episode.sim.state[0, chosen].copy()
    assert (landed[:, 2] < 0.0).all() and (landed[:, 2] > -2.0).all()  # just below the ground
    flying = ~episode.sim.retired[0]
    before = episode.sim.state[0, flying].copy()
    for _ in range(200):
        episode.step()
    np.testing.assert_array_equal(episode.sim.state[0, chosen], landed)
    assert not np.array_equal(episode.sim.state[0, flying], before)
    assert np.isfinite(episode.sim.state).all()
    with pytest.raises(ValueError, match="mask must be"):
        episode.sim.retire(np.zeros(3, dtype=bool))
