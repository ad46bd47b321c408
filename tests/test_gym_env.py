"""The Gymnasium facade's slots: fixed spaces over formations of other sizes, faults at reset."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import swarm_cover_env  # noqa: F401 - registers the facades
from swarm_cover_env.core.registry import available_scenarios, leader_count_varies
from swarm_cover_env.gym_env import SwarmCoverGymEnv


def _followers(facade: SwarmCoverGymEnv) -> np.ndarray:
    return facade.slot_agents[facade.slot_agents >= 0]


@pytest.mark.parametrize("scenario", ["paper-s1", "paper-s2", "small-faulty", "paper-3d-u"])
def test_fixed_boundary_scenarios_keep_one_slot_per_controlled_agent(scenario):
    facade = SwarmCoverGymEnv(scenario=scenario, max_cycles=3)
    assert not leader_count_varies(scenario)
    for seed in (11, 12):
        _, info = facade.reset(seed=seed)
        # no padding: the slots are exactly the agents controlled at a reset without faults
        assert np.array_equal(facade.slot_agents, np.flatnonzero(facade.inner.controlled))
        assert info["slot_mask"].all()
        assert facade.action_space.shape == (facade.n_slots * facade.inner.dim,)


@pytest.mark.parametrize("scenario", ["irregular", "irregular-u", "irregular-3d"])
def test_random_hulls_pad_to_a_bound_every_formation_fits(scenario):
    facade = SwarmCoverGymEnv(scenario=scenario, max_cycles=4)
    assert leader_count_varies(scenario)
    unc = len(facade.inner.episode.scenarios[0].uncooperative)
    assert facade.n_slots == facade.inner.n_agents - unc
    counts = set()
    for seed in range(30, 42):
        obs, info = facade.reset(seed=seed)
        assert facade.observation_space.contains(obs)
        followers = _followers(facade)
        counts.add(len(followers))
        assert np.array_equal(followers, np.flatnonzero(facade.inner.controlled))
        assert np.array_equal(info["slot_agents"], facade.slot_agents)
        assert info["slot_mask"].sum() == len(followers)
        assert not info["slot_mask"][len(followers) :].any()
        padded = obs.reshape(facade.n_slots, -1)[len(followers) :]
        assert not padded.any()
        assert not info["reference_action"].reshape(facade.n_slots, -1)[len(followers) :].any()
    assert len(counts) > 1  # the formations differ in size, the spaces do not


def test_padding_slots_actions_are_ignored():
    runs = []
    for fill in (0.0, 1.0):
        facade = SwarmCoverGymEnv(scenario="irregular", max_cycles=6)
        facade.reset(seed=3)
        n_followers = len(_followers(facade))
        rng = np.random.default_rng(0)
        obs_seen = []
        for _ in range(5):
            action = rng.uniform(-1, 1, facade.action_space.shape).astype(np.float32)
            action.reshape(facade.n_slots, -1)[n_followers:] = fill
            obs, reward, *_ = facade.step(action)
            obs_seen.append((obs.copy(), reward))
        runs.append(obs_seen)
    for (obs_a, reward_a), (obs_b, reward_b) in zip(*runs, strict=True):
        assert np.array_equal(obs_a, obs_b)
        assert reward_a == reward_b


def test_a_non_finite_action_raises_in_any_slot_padding_included():
    facade = SwarmCoverGymEnv(scenario="irregular", max_cycles=4)
    facade.reset(seed=3)
    padded = np.flatnonzero(facade.slot_agents < 0)
    assert len(padded)
    action = np.zeros((facade.n_slots, facade.inner.dim), np.float32)
    action[padded[0], 1] = np.nan
    with pytest.raises(ValueError, match="actions are not finite at index"):
        facade.step(action.ravel())
    with pytest.raises(ValueError, match=r"actions must have shape \(120,\), got \(3,\)"):
        facade.step(np.zeros(3))
    with pytest.raises(ValueError, match="actions must be numeric"):
        facade.step(np.array(["x"] * facade.action_space.shape[0]))


def test_gym_checkers_pass_on_a_random_hull_in_3d():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make("SwarmCover-v0", scenario="irregular-3d", max_cycles=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check(env.unwrapped, skip_render_check=True)
        sb3_check(env.unwrapped, warn=True)


def test_faults_at_reset_keep_the_slots_and_mask_the_faulty_agents():
    facade = SwarmCoverGymEnv(scenario="paper-s1", max_cycles=5)
    facade.reset(seed=2)
    clean = facade.slot_agents.copy()
    obs, info = facade.reset(seed=2, options={"faults": ["static:3"]})
    assert np.array_equal(facade.slot_agents, clean)  # the same formation, the same slots
    faulty = facade.slot_agents[~info["slot_mask"]]
    assert len(faulty) == 3
    assert not facade.inner.controlled[faulty].any()
    # a faulty agent's slot still observes it; its action is ignored
    rows = obs.reshape(facade.n_slots, -1)[~info["slot_mask"]]
    assert np.abs(rows).sum() > 0
    action = np.zeros(facade.action_space.shape, np.float32)
    stepped = []
    for value in (0.0, 1.0):
        facade.reset(seed=2, options={"faults": ["static:3"]})
        action.reshape(facade.n_slots, -1)[~info["slot_mask"]] = value
        stepped.append(facade.step(action)[0])
    assert np.array_equal(*stepped)


def test_n_slots_is_checked_and_honoured():
    with pytest.raises(ValueError, match="n_slots must be between the formation's 11"):
        SwarmCoverGymEnv(scenario="small", n_slots=10)
    with pytest.raises(ValueError, match="N = 20, got 21"):
        SwarmCoverGymEnv(scenario="small", n_slots=21)
    with pytest.raises(TypeError, match="n_slots must be an int, got float"):
        SwarmCoverGymEnv(scenario="small", n_slots=12.0)
    facade = SwarmCoverGymEnv(scenario="small", n_slots=14, max_cycles=3)
    obs, info = facade.reset(seed=1)
    assert obs.shape == (14 * facade.inner.obs_dim,)
    assert info["slot_mask"].tolist() == [True] * 11 + [False] * 3
    # too few slots for a later formation: a clear error, not a silent truncation
    first = len(_followers(SwarmCoverGymEnv(scenario="irregular", max_cycles=3)))
    tight = SwarmCoverGymEnv(scenario="irregular", n_slots=first, max_cycles=3)
    sizes = {}
    for seed in range(40):
        try:
            tight.reset(seed=seed)
        except ValueError as error:
            assert "slots (pass n_slots= to make room)" in str(error)
            sizes[seed] = "too many"
        else:
            sizes[seed] = len(_followers(tight))
    assert "too many" in sizes.values()


def test_leader_count_varies_names_every_scenario_and_rejects_unknown_ones():
    varying = {name for name in available_scenarios() if leader_count_varies(name)}
    assert varying == {"irregular", "irregular-u", "irregular-3d", "irregular-3d-u"}
    assert not leader_count_varies("my-file.toml")
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        leader_count_varies("nope")


def test_env_config_knows_when_its_formations_vary_in_leaders():
    from swarm_cover_env.config import EnvConfig
    from swarm_cover_env.core.registry import make_scenario

    assert EnvConfig(scenario="irregular-3d").leader_count_varies
    assert not EnvConfig(scenario="irregular-3d", randomize_formation=False).leader_count_varies
    assert not EnvConfig(scenario=make_scenario("irregular", seed=3)).leader_count_varies
    assert not EnvConfig(scenario="paper-s2").leader_count_varies
