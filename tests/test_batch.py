"""The batched engine: B swarms as arrays equal B single envs; exact geometry behind it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_cover_env.batch import SwarmCoverBatchEnv
from swarm_cover_env.config import ActionConfig, ObservationConfig, RewardConfig
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.workers import use_threads
from swarm_cover_env.env import SwarmCoverEnv
from swarm_cover_env.observations import CoverageTracker, StepFrame, TargetSet
from swarm_cover_env.vector import SwarmCoverVecEnv


def _run_singles(kwargs, seeds, actions):
    envs = [SwarmCoverEnv(**kwargs) for _ in seeds]
    out = []
    for env, seed in zip(envs, seeds, strict=True):
        obs, _ = env.reset(seed=seed)
        rows = [np.stack([obs[a] for a in env.possible_agents])]
        rewards, terms = [], []
        for step_actions in actions:
            ctrl = env.controlled
            act = {
                a: step_actions[env.agent_index[a]] for a in env.agents if ctrl[env.agent_index[a]]
            }
            obs, rew, term, _, _ = env.step(act)
            rows.append(
                np.stack(
                    [obs.get(a, np.zeros(env.obs_dim, np.float32)) for a in env.possible_agents]
                )
            )
            rewards.append([rew.get(a, 0.0) for a in env.possible_agents])
            terms.append([term.get(a, False) for a in env.possible_agents])
        out.append((np.stack(rows), np.array(rewards), np.array(terms), env.team_metrics()))
    return out


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "small", "faults": ("random-walk:1@0.5", "crash:1@1.0"), "mission_time": 3.0},
        {
            "scenario": "small",
            "action": ActionConfig(mode="residual"),
            "reward": RewardConfig(coverage_credit=1.0),
        },
        {"scenario": "paper-s2", "mission_time": 1.0},
        {
            "scenario": "small",
            "observation": ObservationConfig(reference=True),
            "action": ActionConfig(mode="residual"),
            "faults": ("drift:2@0.5", "crash:1@1.0"),
            "mission_time": 3.0,
        },
    ],
    ids=["faults", "residual-credit", "paper-s2", "reference-obs"],
)
def test_batched_env_equals_single_envs_bit_for_bit(kwargs):
    seeds = [3, 5, 8]
    probe = SwarmCoverEnv(**kwargs)
    steps = min(25, probe.max_cycles)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, len(seeds), probe.n_agents, probe.dim)).astype(np.float32)
    per_env = [_run_singles(kwargs, [seed], actions[:, b])[0] for b, seed in enumerate(seeds)]
    batch = SwarmCoverBatchEnv(len(seeds), **kwargs)
    obs, _ = batch.reset(seed=seeds)
    got_obs, got_rew, got_term = [obs], [], []
    for t in range(steps):
        obs, rew, term, _, infos = batch.step(actions[t])
        got_obs.append(infos.get("final_obs", obs))
        got_rew.append(rew)
        got_term.append(term)
    got_obs, got_rew, got_term = np.stack(got_obs), np.stack(got_rew), np.stack(got_term)
    for b, (obs_b, rew_b, term_b, _) in enumerate(per_env):
        np.testing.assert_array_equal(got_obs[:, b], obs_b)
        np.testing.assert_array_equal(got_rew[:, b], rew_b)
        np.testing.assert_array_equal(got_term[:, b], term_b)
    assert got_term.any() == ("faults" in kwargs)  # the crash fault terminates an agent


def test_reference_features_are_the_dnn_set_point_and_the_nearest_sample():
    plain = SwarmCoverEnv(scenario="small", faults=("static:2",))
    env = SwarmCoverEnv(
        scenario="small", faults=("static:2",), observation=ObservationConfig(reference=True)
    )
    assert env.obs_dim == plain.obs_dim + 2 * env.dim
    obs, _ = env.reset(seed=4)
    base, _ = plain.reset(seed=4)
    for _ in range(30):  # into the flight, where set points and positions differ
        obs, *_ = env.step({a: np.zeros(env.dim, np.float32) for a in env.agents})
        base, *_ = plain.step({a: np.zeros(env.dim, np.float32) for a in plain.agents})
    scale = float(np.max(np.linalg.norm(env.scenario.positions - env.scenario.zone.center, axis=1)))
    ref, pos = env.reference_positions(), env.agent_positions()
    samples = env.scenario.targets
    nearest = samples[np.argmin(((ref[:, None] - samples[None]) ** 2).sum(-1), axis=1)]
    n = env.dim
    for a in env.agents:
        i = env.agent_index[a]
        np.testing.assert_array_equal(obs[a][: plain.obs_dim], base[a])
        np.testing.assert_allclose(obs[a][-2 * n : -n], (ref[i] - pos[i]) / scale, atol=1e-6)
        np.testing.assert_allclose(obs[a][-n:], (nearest[i] - ref[i]) / scale, atol=1e-6)
    assert np.abs(np.stack([obs[a][-2 * n : -n] for a in env.agents])).max() > 1e-3


def test_reference_features_find_the_own_swarm_beyond_the_gap():
    from swarm_cover_env.observations import Observer

    observer = Observer(ObservationConfig(reference=True), 2, 1, 1.0, 10.0)
    targets = TargetSet([np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 5.0]])])
    observer.reset(targets, np.zeros((2, 2)), np.ones(2))
    far = np.array([[[0.0, -5e3]], [[0.0, 6.0]]])  # swarm 0's point is far beyond the gap
    features = observer._reference_features(np.zeros_like(far), far)
    np.testing.assert_allclose(features[1][:, 0], [[0.0, 5e3], [0.0, -1.0]])
    with pytest.raises(ValueError, match="desired positions"):
        observer._reference_features(np.zeros_like(far), None)


def test_vecenv_slots_equal_single_env_agents():
    kwargs = {"scenario": "small", "mission_time": 2.0}
    vec = SwarmCoverVecEnv(n_envs=2, seed=40, **kwargs)
    first = vec.reset()
    singles = []
    for k in range(2):
        env = SwarmCoverEnv(**kwargs)
        obs, _ = env.reset(seed=40 + k)
        singles.append((env, obs))
    for slot, (k, name) in enumerate(vec.slot_agents()):
        np.testing.assert_array_equal(first[slot], singles[k][1][name])
    rng = np.random.default_rng(1)
    for _ in range(5):
        act = rng.uniform(-1, 1, (vec.num_envs, 2)).astype(np.float32)
        obs, rewards, _, _ = vec.step(act)
        for k, (env, _) in enumerate(singles):
            mine = {name: act[s] for s, (kk, name) in enumerate(vec.slot_agents()) if kk == k}
            o, r, *_ = env.step(mine)
            for s, (kk, name) in enumerate(vec.slot_agents()):
                if kk == k:
                    np.testing.assert_array_equal(obs[s], o[name])
                    assert rewards[s] == np.float32(r[name])


def test_array_env_masks_autoreset_and_episode_statistics():
    env = SwarmCoverBatchEnv(2, scenario="small", mission_time=1.0)
    obs, infos = env.reset(seed=0)
    assert obs.shape == (2, 20, env.single_observation_space.shape[0])
    assert infos["controlled"].shape == (2, 20) and infos["controlled"].sum() == 22
    assert infos["reference_action"].shape == (2, 20, 2)
    zeros = np.zeros(env.action_space.shape)
    for step in range(10):
        obs, rewards, term, trunc, infos = env.step(zeros)
        assert rewards.shape == (2, 20) and not term.any()
        assert trunc.all() == (step == 9)
    assert {"final_obs", "final_info", "episode"} <= set(infos)
    assert not np.array_equal(infos["final_obs"], obs)  # obs is the next episode's
    assert infos["episode"]["r"].shape == (2, 20) and np.all(infos["episode"]["l"] == 10)
    assert np.all((infos["episode"]["rate"] >= 0) & (infos["episode"]["rate"] <= 1))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 20, 3)))
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.full(env.action_space.shape, np.nan))
    for bad in (np.inf, -np.inf):  # the clip to [-1, 1] must not turn them into valid actions
        infinite = np.zeros(env.action_space.shape)
        infinite[1, 3, 0] = bad
        with pytest.raises(ValueError, match="not finite at index 1"):
            env.step(infinite)
    with pytest.raises(ValueError, match="seed must be"):
        env.reset(seed=[1, 2, 3])


def test_same_seed_same_batch_and_a_dead_swarm_waits():
    def run():
        env = SwarmCoverBatchEnv(2, scenario="small", faults=("random-walk:2@0.3",))
        obs, _ = env.reset(seed=[9, 10])
        rng = np.random.default_rng(2)
        out = [obs]
        for _ in range(8):
            out.append(env.step(rng.uniform(-1, 1, env.action_space.shape))[0])
        return np.stack(out)

    np.testing.assert_array_equal(run(), run())


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_swarms=st.integers(1, 3),
    n_agents=st.integers(1, 9),
    speed=st.floats(0.05, 4.0),
)
def test_coverage_tracker_is_exact_along_random_motion(seed, n_swarms, n_agents, speed):
    """The kept nearest agents give the brute-force Lloyd cost at every step, deaths included,
    and each swarm's cost does not depend on the others in the batch."""
    rng = np.random.default_rng(seed)
    targets = TargetSet(
        [rng.uniform(-6, 6, (int(rng.integers(5, 40)), 2)) for _ in range(n_swarms)]
    )
    tracker = CoverageTracker(targets, n_agents)
    singles = [CoverageTracker(TargetSet([t]), n_agents) for t in targets.per_swarm]
    pos = rng.uniform(-8, 8, (n_swarms, n_agents, 3))
    alive = np.ones((n_swarms, n_agents), dtype=bool)
    for _ in range(12):
        pos[..., :2] += rng.normal(0, speed, (n_swarms, n_agents, 2))
        alive &= rng.random((n_swarms, n_agents)) > 0.05
        frame = StepFrame(pos, alive, 2, [], 0.1, targets, tracker)
        cost = frame.coverage_cost
        for b, samples in enumerate(targets.per_swarm):
            live = pos[b, alive[b], :2]
            if not len(live):
                assert np.isnan(cost[b])
                continue
            brute = np.min(((samples[:, None] - live[None]) ** 2).sum(-1), axis=1).mean()
            assert cost[b] == pytest.approx(brute, rel=1e-12, abs=1e-12)
            one = StepFrame(
                pos[b : b + 1], alive[b : b + 1], 2, [], 0.1, TargetSet([samples]), singles[b]
            )
            assert one.coverage_cost[0] == cost[b]


def test_neighbours_break_exact_ties_by_index_whatever_the_batch():
    # a square lattice: every interior agent has 4 neighbours at 1 m and 4 at sqrt(2) m
    grid = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0)), axis=-1).reshape(-1, 2)
    pos = np.zeros((1, 25, 3))
    pos[0, :, :2] = grid
    targets = TargetSet([grid])
    alive = np.ones((1, 25), dtype=bool)
    one = StepFrame(pos, alive, 2, [], 0.1, targets, CoverageTracker(targets, 25))
    rng = np.random.default_rng(0)
    others = rng.uniform(-50, 50, (3, 25, 3))
    many_pos = np.concatenate([others[:2], pos, others[2:]])
    many_t = TargetSet([grid] * 4)
    many = StepFrame(
        many_pos, np.ones((4, 25), bool), 2, [], 0.1, many_t, CoverageTracker(many_t, 25)
    )
    for k in (1, 2, 3, 5, 6):
        d1, w1 = one.neighbours_k(k)
        d4, w4 = many.neighbours_k(k)
        np.testing.assert_array_equal(d1[0], d4[2])
        np.testing.assert_array_equal(w1[0], w4[2] - 2 * 25)
        for i in range(25):
            dist = np.linalg.norm(grid - grid[i], axis=1)
            order = [j for j in np.lexsort((np.arange(25), dist)) if j != i][:k]
            assert w1[0, i].tolist() == order


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "small", "faults": ("crash:2@0.5",), "mission_time": 2.0},
        {"scenario": "small", "reward": RewardConfig(coverage_credit=1.0), "mission_time": 2.0},
    ],
    ids=["cost", "cost-and-credit"],
)
def test_a_step_is_the_same_bit_for_bit_with_the_lloyd_search_aside_or_inline(kwargs):
    def rollout(count: int) -> list[np.ndarray]:
        with use_threads(count):
            env = SwarmCoverBatchEnv(3, **kwargs)
            obs, _ = env.reset(seed=[4, 9, 11])
            rng = np.random.default_rng(1)
            out = [obs]
            for _ in range(env.batch.max_cycles):
                obs, rew, term, _, infos = env.step(rng.uniform(-1, 1, env.action_space.shape))
                out += [infos.get("final_obs", obs), rew, term, env.batch.coverage_costs()]
            return out

    inline, aside = rollout(1), rollout(2)
    assert len(inline) == len(aside)
    for a, b in zip(inline, aside, strict=True):
        np.testing.assert_array_equal(a, b)


def test_credit_asked_of_a_frame_that_did_not_plan_it_equals_a_planned_one():
    env = SwarmCoverBatchEnv(2, scenario="small")
    env.reset(seed=[1, 2])
    env.step(np.random.default_rng(0).uniform(-1, 1, env.action_space.shape))
    batch = env.batch
    frames = [
        StepFrame(
            batch.running().sim.positions,
            batch.alive,
            batch.dim,
            batch.zone_groups,
            0.1,
            batch.targets,
            CoverageTracker(batch.targets, batch.n_agents),
            credit=credit,
        )
        for credit in (False, True)
    ]
    with use_threads(2):
        for frame in frames:
            frame.start_coverage()
        unplanned, planned = (frame.coverage_credit for frame in frames)
    np.testing.assert_array_equal(unplanned, planned)
    np.testing.assert_array_equal(frames[0].coverage_cost, frames[1].coverage_cost)
    assert np.any(planned > 0)


def test_roles_follow_an_injection_between_steps():
    env = SwarmCoverBatchEnv(2, scenario="small")
    env.reset(seed=[1, 2])
    env.step(np.zeros(env.action_space.shape))
    batch = env.batch
    before = batch.roles.copy()
    chosen = batch.running().inject("static:1:unknown", k=1)  # onset now, no re-planning
    after = batch.roles
    assert after[1, chosen[0]] != before[1, chosen[0]]
    np.testing.assert_array_equal(after, batch.running().roles())
    np.testing.assert_array_equal(after[0], before[0])


def test_alive_and_controlled_follow_a_loss_and_earlier_reads_keep_their_values():
    env = SwarmCoverBatchEnv(2, scenario="small", faults=("crash:2@0.5",), mission_time=3.0)
    env.reset(seed=[3, 5])
    batch = env.batch
    before_alive, before_ctrl = batch.alive, batch.controlled
    with pytest.raises(ValueError, match="read-only"):
        before_alive[0, 0] = False
    with pytest.raises(ValueError, match="read-only"):
        before_ctrl[0, 0] = False
    lost = np.zeros_like(before_alive)
    for _ in range(batch.max_cycles - 1):
        _, _, term, _, infos = env.step(np.zeros(env.action_space.shape))
        lost |= term
        # the mask the batch keeps equals the one computed from scratch, every step
        fresh = (batch.roles == Role.COOPERATIVE) & batch.alive
        np.testing.assert_array_equal(batch.controlled, fresh)
        np.testing.assert_array_equal(infos["controlled"], fresh)
        np.testing.assert_array_equal(batch.alive, ~lost)
    assert lost.sum() == 4  # two crashes in each swarm
    assert before_alive.all()  # what was read before the losses is unchanged
    assert before_ctrl[lost].all()  # the crashed agents were controlled before their fault
    assert not batch.controlled[lost].any()
