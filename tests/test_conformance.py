"""API conformance on every registered id: PettingZoo's seed and state tests, Gymnasium's
check_env, pickling (EzPickle), and a multi-step bitwise determinism check of our own
(PettingZoo's parallel_seed_test compares a single step only)."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_seed_test, seed_test, state_test

from swarm_cover_env import swarm_cover_v0
from swarm_cover_env.registration import ENV_IDS

IDS = sorted(ENV_IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_pettingzoo_seed_and_state_tests(env_id):
    scenario = ENV_IDS[env_id]
    parallel_seed_test(lambda: pettingzoo.make("parallel", env_id, max_cycles=4), num_cycles=6)
    seed_test(lambda: swarm_cover_v0.env(scenario=scenario, max_cycles=3), num_cycles=4)
    state_test(
        swarm_cover_v0.env(scenario=scenario, max_cycles=3),
        swarm_cover_v0.parallel_env(scenario=scenario, max_cycles=3),
        num_cycles=3,
    )


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id, max_cycles=5)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_raw_env_is_the_aec_env_and_env_wraps_it():
    raw = swarm_cover_v0.raw_env(scenario="small")
    assert isinstance(raw, pettingzoo.AECEnv)
    wrapped = swarm_cover_v0.env(scenario="small")
    assert isinstance(wrapped, pettingzoo.AECEnv) and wrapped.unwrapped is not wrapped
    assert isinstance(swarm_cover_v0.parallel_env(scenario="small"), pettingzoo.ParallelEnv)


def test_pickle_round_trip_of_the_parallel_env():
    env = swarm_cover_v0.parallel_env(scenario="small-faulty", faults=("drift:1@0.5",))
    env.reset(seed=3)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.possible_agents == env.possible_agents and clone.config == env.config
    first, _ = env.reset(seed=5)
    again, _ = clone.reset(seed=5)
    for name in env.possible_agents:
        np.testing.assert_array_equal(first[name], again[name])


def test_pickle_round_trip_of_the_aec_env():
    env = swarm_cover_v0.raw_env(scenario="small", max_cycles=7)
    clone = pickle.loads(pickle.dumps(env))
    env.reset(seed=5)
    clone.reset(seed=5)
    assert clone.agent_selection == env.agent_selection
    np.testing.assert_array_equal(
        env.observe(env.agent_selection), clone.observe(env.agent_selection)
    )


def test_many_steps_bitwise_deterministic_with_faults():
    def rollout():
        env = swarm_cover_v0.parallel_env(
            scenario="small-faulty", faults=("random-walk:2@0.5", "adversarial:1@1")
        )
        obs, _ = env.reset(seed=42)
        rng = np.random.default_rng(0)
        frames = [np.stack([obs[a] for a in env.possible_agents])]
        for _ in range(25):
            actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
            obs, rewards, _, _, _ = env.step(actions)
            frames.append(np.stack([obs[a] for a in sorted(obs)]))
            frames.append(np.array([rewards[a] for a in sorted(rewards)]))
        return frames

    for a, b in zip(rollout(), rollout(), strict=True):
        np.testing.assert_array_equal(a, b)
