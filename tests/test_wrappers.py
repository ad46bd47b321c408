"""constant_agents: a fixed agent set for SuperSuit and Tianshou, with crash faults."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from swarm_cover_env import swarm_cover_v0
from swarm_cover_env.wrappers import constant_agents

CRASH = ("crash:2@0.5",)


def _env(max_cycles=40):
    return swarm_cover_v0.parallel_env(scenario="small", max_cycles=max_cycles, faults=CRASH)


def test_passes_pettingzoo_parallel_api_test_with_crashes():
    parallel_api_test(constant_agents(_env()), num_cycles=60)


def test_crashed_agents_stay_with_zeros_and_every_slot_ends_on_the_time_limit():
    env, bare = constant_agents(_env()), _env()
    obs, _ = env.reset(seed=3)
    bare.reset(seed=3)
    assert sorted(obs) == sorted(env.possible_agents)
    departed_at: dict[str, int] = {}
    for step in range(40):
        actions = {a: np.zeros(2, np.float32) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        obs_bare, rewards_bare, *_ = bare.step({a: actions[a] for a in bare.agents})
        assert sorted(obs) == sorted(env.possible_agents)
        for agent in env.possible_agents:
            if agent in obs_bare:  # a live agent sees exactly what the env gives
                np.testing.assert_array_equal(obs[agent], obs_bare[agent])
                assert rewards[agent] == rewards_bare[agent]
            else:
                assert not obs[agent].any() and rewards[agent] == 0.0
        if step < 39:
            assert not any(truncs.values()) and not any(terms.values())
            assert env.agents == env.possible_agents
            for agent in env.possible_agents:
                assert infos[agent]["departed"] == (agent not in bare.agents)
                if infos[agent]["departed"]:
                    departed_at.setdefault(agent, step)
    assert len(departed_at) == 2  # the two crashes
    assert all(truncs.values()) and not any(terms.values())  # the time limit ends every slot
    assert not env.agents
    with pytest.raises(ValueError, match="finished episode"):
        env.step({})


@pytest.mark.slow
def test_supersuit_and_sb3_learn_with_crash_faults():
    supersuit = pytest.importorskip("supersuit")
    from stable_baselines3 import PPO

    env = constant_agents(_env(max_cycles=30))
    # seed the PettingZoo env before wrapping: SB3's PPO(seed=...) and reset(seed=...) call
    # a seed() that SuperSuit's ConcatVecEnv lacks; later resets continue the seeded stream
    env.reset(seed=0)
    vec = supersuit.pettingzoo_env_to_vec_env_v1(env)
    vec = supersuit.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="stable_baselines3")
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=160, n_epochs=1, verbose=0)
    model.learn(600)  # several episodes: crashes and time limits, each ending correctly
    assert model.num_timesteps >= 600
    vec.close()


def _tianshou_steps(env, seed):
    """AEC steps of one Tianshou episode (random actions) until it reports done."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for count in range(1, 100_000):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if term or trunc:
            return count
    raise AssertionError("the episode never ended")


@pytest.mark.slow
def test_tianshou_episode_ends_at_the_time_limit_not_at_the_first_crash():
    pytest.importorskip("tianshou")
    from pettingzoo.utils.conversions import parallel_to_aec
    from tianshou.env import PettingZooEnv

    n_agents, cycles = 20, 30
    wrapped = PettingZooEnv(parallel_to_aec(constant_agents(_env(max_cycles=cycles))))
    assert _tianshou_steps(wrapped, seed=1) == n_agents * cycles  # every agent, every cycle
    bare = PettingZooEnv(parallel_to_aec(_env(max_cycles=cycles)))
    assert _tianshou_steps(bare, seed=1) < n_agents * cycles  # Tianshou stops at the crash
