"""The SB3 VecEnv: one slot per (env, controlled agent)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_cover_env.env import SwarmCoverEnv
from swarm_cover_env.vector import SwarmCoverVecEnv


def test_slots_shapes_and_autoreset():
    vec = SwarmCoverVecEnv(n_envs=2, seed=0, scenario="small", mission_time=2.0)
    assert vec.num_envs == 2 * 11  # 20 agents - 8 boundary - 1 core per env
    obs = vec.reset()
    assert obs.shape == (22, vec.observation_space.shape[0]) and obs.dtype == np.float32
    assert all(vec.observation_space.contains(o) for o in obs)
    zeros = np.zeros((22, 2), np.float32)
    for step in range(1, 21):
        obs, rewards, dones, infos = vec.step(zeros)
        assert rewards.shape == (22,) and dones.shape == (22,)
        if step < 20:
            assert not dones.any()
    assert dones.all()  # 2 s / 0.1 s = 20 steps: every slot's episode ended
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        term = info["terminal_observation"]
        assert term.shape == obs.shape[1:]
    assert not np.array_equal(infos[0]["terminal_observation"], obs[0])  # obs is the reset obs
    with pytest.raises(ValueError, match="actions must have shape"):
        vec.step(np.zeros((3, 2)))


def test_same_seed_same_transitions():
    runs = []
    for _ in range(2):
        vec = SwarmCoverVecEnv(n_envs=2, seed=7, scenario="small", faults=("random-walk:1@0.5",))
        rng = np.random.default_rng(1)
        obs = [vec.reset()]
        for _ in range(30):
            o, r, _d, _ = vec.step(rng.uniform(-1, 1, (vec.num_envs, 2)))
            obs.append(np.concatenate([o, r[:, None]], axis=1))
        runs.append(np.stack(obs[1:]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_lost_agent_becomes_a_dead_slot():
    vec = SwarmCoverVecEnv(n_envs=1, seed=0, scenario="small", faults=("freeze:1@0.5",))
    vec.reset()
    seen_done = False
    for _ in range(10):
        _, _, dones, infos = vec.step(np.zeros((vec.num_envs, 2)))
        if dones.any():
            slot = int(np.flatnonzero(dones)[0])
            assert infos[slot]["TimeLimit.truncated"] is False
            seen_done = True
            break
    assert seen_done
    obs, rewards, dones, infos = vec.step(np.zeros((vec.num_envs, 2)))
    assert infos[slot] == {"dead": True} and rewards[slot] == 0 and not dones[slot]
    assert np.all(obs[slot] == 0)
    faulty = vec.batch.running().schedules[0].agents
    assert vec.slot_agents()[slot][1] == f"uas_{int(faulty[0])}"


def test_ppo_runs_on_the_vecenv():
    from stable_baselines3 import PPO

    vec = SwarmCoverVecEnv(n_envs=1, seed=0, scenario="small", mission_time=5.0)
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=88, n_epochs=1, seed=0, verbose=0)
    model.learn(32 * vec.num_envs * 2)
    actions, _ = model.predict(vec.reset(), deterministic=True)
    assert actions.shape == (vec.num_envs, 2)
    assert np.all(np.abs(actions) <= 1.0)


def test_reset_uses_set_options_and_seeds_and_fills_reset_infos():
    vec = SwarmCoverVecEnv(n_envs=2, seed=0, scenario="small")
    vec.set_options({"formation_seed": 5, "faults": ["freeze:2@5"]})
    vec.seed(11)
    vec.reset()
    assert len(vec.reset_infos) == vec.num_envs
    assert all(info["controlled"] and info["fault"] == -1 for info in vec.reset_infos)
    schedules = vec.batch.running().schedules
    assert all(len(s.agents) == 2 for s in schedules)
    expected = SwarmCoverEnv(scenario="small")
    expected.reset(seed=11, options={"formation_seed": 5})
    np.testing.assert_array_equal(vec.batch.scenarios[0].positions, expected.scenario.positions)
    vec.reset()  # options apply to one reset only, as in DummyVecEnv
    assert all(len(s.agents) == 0 for s in vec.batch.running().schedules)


def test_unseeded_vecenvs_do_not_replay_seed_zero():
    seeded = SwarmCoverVecEnv(n_envs=1, seed=0, scenario="small").reset()
    unseeded = [SwarmCoverVecEnv(n_envs=1, seed=None, scenario="small").reset() for _ in range(3)]
    assert not all(np.array_equal(seeded, u) for u in unseeded)


def test_swarm_options_apply_to_every_reset_and_merge_with_one_shot_options():
    # A fault mix over the swarms: swarm 1 flies a static unknown fault in every episode, so
    # its slot count stays fixed; options of one reset are merged over the persistent ones.
    options = [None, {"faults": ["static:1:unknown"]}]
    vec = SwarmCoverVecEnv(n_envs=2, seed=0, swarm_options=options, scenario="small")
    vec.reset()
    plain = SwarmCoverVecEnv(n_envs=2, seed=0, scenario="small")
    counts = vec.batch.controlled.sum(axis=1)
    assert counts[1] == counts[0] - 1 == plain.batch.controlled.sum(axis=1)[1] - 1
    for _ in range(2):
        schedules = vec.batch.running().schedules
        assert [len(s.agents) for s in schedules] == [0, 1]
        vec.set_options({"formation_seed": 7})
        vec.reset()
        first, second = (s.positions for s in vec.batch.scenarios)
        np.testing.assert_array_equal(first, second)  # both swarms on formation 7
    assert [len(s.agents) for s in vec.batch.running().schedules] == [0, 1]
    with pytest.raises(ValueError, match="swarm_options has 1 entries for 2 swarms"):
        SwarmCoverVecEnv(n_envs=2, swarm_options=[None], scenario="small")
    with pytest.raises(ValueError, match=r"min_seed must be in \[0, 2\*\*31 - 1\)"):
        SwarmCoverVecEnv(n_envs=1, min_seed=-1, scenario="small")


def test_random_hulls_pad_each_swarm_to_a_bound_every_formation_fits():
    # irregular formations differ in their number of leaders, so in controlled agents: each
    # swarm keeps N - (its uncooperative agents) slots and pads what a formation leaves free
    vec = SwarmCoverVecEnv(n_envs=3, seed=4, scenario="irregular-u", mission_time=0.3)
    n_agents = vec.batch.n_agents
    assert vec.num_envs == 3 * (n_agents - 3)
    vec.reset()
    counts = set()
    rng = np.random.default_rng(2)
    for step in range(1, 16):
        ctrl = vec.batch.controlled
        counts.update(ctrl.sum(axis=1).tolist())
        agents = vec.slot_agents()
        for k in range(3):
            mine = [name for kk, name in agents[k * (n_agents - 3) : (k + 1) * (n_agents - 3)]]
            real = [f"uas_{j}" for j in np.flatnonzero(ctrl[k])]
            assert mine[: len(real)] == real  # controlled agents first, in index order
        padding = np.concatenate([np.arange(n_agents - 3) >= c for c in ctrl.sum(axis=1)])
        assert np.array_equal(vec.padding, padding)  # this episode's padding slots
        assert not vec.slot_infos()["controlled"][padding].any()
        actions = rng.uniform(-1, 1, (vec.num_envs, 2)).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        if step % 3:  # mid-episode: padding slots are dead
            assert not obs[padding].any() and not rewards[padding].any()
            assert not dones[padding].any()
            assert all(infos[s] == {"dead": True} for s in np.flatnonzero(padding))
    assert len(counts) > 1  # formations of several sizes flew in the same slots


def test_padding_slots_actions_are_ignored():
    runs = []
    for fill in (0.0, 1.0):
        vec = SwarmCoverVecEnv(n_envs=2, seed=9, scenario="irregular", mission_time=1.0)
        vec.reset()
        rng = np.random.default_rng(0)
        seen = []
        for _ in range(6):
            actions = rng.uniform(-1, 1, (vec.num_envs, 2))
            actions[vec.padding] = fill
            obs, rewards, _, _ = vec.step(actions)
            seen.append(np.concatenate([obs, rewards[:, None]], axis=1))
        assert vec.padding.any()
        runs.append(np.stack(seen))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_reset_with_fewer_controlled_agents_pads_and_more_raises():
    vec = SwarmCoverVecEnv(n_envs=2, seed=0, scenario="small", mission_time=0.3)
    full = vec.num_envs
    vec.set_options({"faults": ["static:2"]})  # two agents world-driven from t = 0
    obs = vec.reset()
    assert vec.num_envs == full and not obs[vec.padding].any()
    assert vec.padding.sum() == 2 * 2
    vec.reset()
    assert not vec.padding.any()
    faulty = SwarmCoverVecEnv(
        n_envs=1, seed=0, scenario="small", swarm_options=[{"faults": ["static:1"]}]
    )
    faulty.set_options({"faults": []})
    with pytest.raises(
        ValueError, match="env 0: 11 controlled agents after reset, the VecEnv has 10"
    ):
        faulty.reset()
