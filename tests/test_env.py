"""The PettingZoo env, its Gymnasium facade, faults and conformance suites."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, render_test

import swarm_cover_env.config
from swarm_cover_env import swarm_cover_v0
from swarm_cover_env.config import EnvConfig, RewardConfig
from swarm_cover_env.core.faults import FaultSpec, parse_fault_spec
from swarm_cover_env.core.mission import run_missions
from swarm_cover_env.core.roles import Role
from swarm_cover_env.env import SwarmCoverEnv


def rollout(env, steps, seed=0, use_reference=True, options=None):
    obs, infos = env.reset(seed=seed, options=options)
    history = []
    for _ in range(steps):
        if not env.agents:
            break
        actions = {
            a: infos[a]["reference_action"] if use_reference else env.action_space(a).sample()
            for a in env.agents
        }
        obs, rewards, terms, truncs, infos = env.step(actions)
        history.append((obs, rewards, terms, truncs))
    return history


@pytest.mark.filterwarnings("error")
def test_parallel_api():
    parallel_api_test(swarm_cover_v0.parallel_env(scenario="small-faulty"), num_cycles=60)


@pytest.mark.filterwarnings("error")
def test_aec_api_checks_observations_in_space():
    api_test(swarm_cover_v0.env(scenario="small"), num_cycles=30)


@pytest.mark.filterwarnings("error")
def test_render_modes():
    render_test(
        lambda render_mode=None: swarm_cover_v0.env(scenario="small", render_mode=render_mode)
    )
    env = swarm_cover_v0.parallel_env(scenario="small", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10
    env.close()


@pytest.mark.filterwarnings("error")
def test_max_cycles():
    max_cycles_test(swarm_cover_v0)


def test_determinism_over_100_steps():
    a = rollout(
        SwarmCoverEnv(scenario="small-faulty", faults=("random-walk:2@1",)),
        100,
        7,
        use_reference=True,
    )
    b = rollout(
        SwarmCoverEnv(scenario="small-faulty", faults=("random-walk:2@1",)),
        100,
        7,
        use_reference=True,
    )
    assert len(a) == len(b) == 100
    for (oa, ra, ta, ua), (ob, rb, tb, ub) in zip(a, b, strict=True):
        assert oa.keys() == ob.keys()
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        assert ra == rb and ta == tb and ua == ub
    c = rollout(SwarmCoverEnv(scenario="small-faulty", faults=("random-walk:2@1",)), 10, 8)
    assert any(not np.array_equal(a[9][0][k], c[9][0][k]) for k in a[9][0])


def test_observations_stay_in_space_with_random_actions():
    env = SwarmCoverEnv(scenario="small", faults=("crash:1@2", "drift:1@1"))
    obs, _ = env.reset(seed=3)
    space = env.observation_space("uas_0")
    assert all(space.contains(o) for o in obs.values())
    for _ in range(80):
        if not env.agents:
            break
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert all(space.contains(o) for o in obs.values())
    assert env.observation_space("uas_0") is env.observation_space("uas_0")
    assert env.observation_space("uas_0") is not env.observation_space("uas_1")


def test_every_agent_has_its_own_spaces():
    env = SwarmCoverEnv(scenario="small")
    first, second = env.action_space("uas_0"), env.action_space("uas_1")
    assert first == second and first is not second
    assert env.action_space("uas_0") is first  # the same object every call
    first.seed(1)
    second.seed(1)
    drawn = first.sample()
    first.sample()  # moving one agent's space ...
    assert np.array_equal(second.sample(), drawn)  # ... leaves the other's where it was
    with pytest.raises(ValueError, match="unknown agent 'uas_99'"):
        env.observation_space("uas_99")
    with pytest.raises(ValueError, match="unknown agent 'x'"):
        env.action_space("x")


def test_actions_of_departed_agents_are_ignored():
    # as PettingZoo's own wrappers do: clients that send every possible agent keep working
    env = SwarmCoverEnv(scenario="small")
    twin = SwarmCoverEnv(scenario="small")
    for e in (env, twin):
        e.reset(seed=0, options={"faults": ["crash:1@0.3"]})
    gone = None
    for _ in range(60):
        acts = {a: np.full(2, 0.2, np.float32) for a in env.agents}
        with_gone = {**acts, **({gone: np.array([np.nan, 9.0])} if gone else {})}
        obs, *_ = env.step(with_gone)
        obs_twin, *_ = twin.step(acts)
        for a in obs:
            np.testing.assert_array_equal(obs[a], obs_twin[a])
        if gone is None:
            left = sorted(set(env.possible_agents) - set(env.agents))
            gone = left[0] if left else None
    assert gone is not None, "the crash never happened"
    with pytest.raises(ValueError, match="unknown agent key 'uas_99'"):
        env.step({**{a: np.zeros(2) for a in env.agents}, "uas_99": np.zeros(2)})


def test_roles_and_overrides_in_infos():
    env = SwarmCoverEnv(scenario="small-faulty")
    _, infos = env.reset(seed=0)
    roles = [env.role_names[infos[a]["role"]] for a in env.possible_agents]
    assert roles.count("boundary") == 8 and roles.count("core") == 1
    assert roles.count("uncooperative") == 2
    for a in env.possible_agents:
        assert infos[a]["controlled"] == (infos[a]["role"] == Role.COOPERATIVE)
        assert infos[a]["action_overridden"] == (not infos[a]["controlled"])
    # Actions of world-driven agents are ignored: random actions for them change nothing.
    env2 = SwarmCoverEnv(scenario="small-faulty")
    _, _infos2 = env2.reset(seed=0)
    base = {a: infos[a]["reference_action"] for a in env.agents}
    noisy = {
        a: (np.ones(2, np.float32) if not infos[a]["controlled"] else base[a]) for a in env.agents
    }
    o1, *_ = env.step(base)
    o2, *_ = env2.step(noisy)
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


def test_reference_actions_reproduce_the_dnn_on_paper_s1():
    env = SwarmCoverEnv(scenario="paper-s1")
    for seed in range(2):
        rollout(env, 1000, options={"formation_seed": seed})
        assert env.team_metrics()["convergence_rate"] == 1.0


@pytest.mark.slow
def test_reference_actions_match_swarm_cover_run():
    env = SwarmCoverEnv(scenario="paper-s1")
    for seed in range(2, 5):
        rollout(env, 1000, options={"formation_seed": seed})
        assert env.team_metrics()["convergence_rate"] == 1.0
    env = SwarmCoverEnv(scenario="paper-s2")
    env_rates = []
    for seed in range(5):
        rollout(env, 1000, options={"formation_seed": seed})
        env_rates.append(env.team_metrics()["convergence_rate"])
    sim_rates = [r.rate for r in run_missions("paper-s2", range(5))]
    assert abs(np.mean(env_rates) - np.mean(sim_rates)) <= 0.02


def test_residual_mode_zero_is_the_dnn():
    env = SwarmCoverEnv(
        scenario="small", action=swarm_cover_env.config.ActionConfig(mode="residual")
    )
    _obs, infos = env.reset(seed=1)
    assert all(np.all(infos[a]["reference_action"] == 0) for a in env.agents)
    while env.agents:
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert env.team_metrics()["convergence_rate"] == 1.0


# Faults -------------------------------------------------------------------------------------
def test_freeze_holds_position_after_onset():
    env = SwarmCoverEnv(scenario="small")
    env.reset(seed=0, options={"faults": [FaultSpec(mode="freeze", count=1, onset=2.0)]})
    agent = int(env.faults.agents[0])
    for _ in range(20):
        env.step(
            {a: np.zeros(2, np.float32) for a in env.agents if env.controlled[env.agent_index[a]]}
        )
    at_onset = env.faults.onset_positions[0].copy()
    for _ in range(100):
        env.step(
            {a: np.zeros(2, np.float32) for a in env.agents if env.controlled[env.agent_index[a]]}
        )
    assert np.linalg.norm(env.sim.positions[0, agent] - at_onset) < 0.05
    assert not env.controlled[agent]


def test_static_known_fault_prunes_edges():
    env = SwarmCoverEnv(scenario="small")
    _, infos = env.reset(seed=0, options={"faults": ["static:3"]})
    faulty = env.faults.agents
    assert np.all(env.network.mentors[faulty] == -1)
    assert not np.isin(env.network.graph.edges()[:, 1], faulty).any()
    assert all(infos[f"uas_{a}"]["role"] == Role.UNCOOPERATIVE for a in faulty)


def test_unknown_fault_keeps_nominal_dnn():
    env = SwarmCoverEnv(scenario="small")
    env.reset(seed=0, options={"faults": ["static:2:unknown"]})
    assert np.all(env.network.mentors[env.faults.agents] >= 0)


def test_silent_agent_mentees_see_stale_position():
    env = SwarmCoverEnv(
        scenario="small", action=swarm_cover_env.config.ActionConfig(mode="residual")
    )
    env.reset(seed=0)
    mentors = env.network.mentors
    # a cooperative agent that mentors someone
    candidates = [a for a in env.network.cooperative if np.isin(a, mentors).any()]
    silent = int(candidates[0])
    env.reset(
        seed=0,
        options={
            "faults": [FaultSpec(mode="silent", agents=(silent,), onset=1.0, awareness="unknown")]
        },
    )
    for _ in range(60):
        env.step(
            {a: np.zeros(2, np.float32) for a in env.agents if env.controlled[env.agent_index[a]]}
        )
    stale = env.faults.onset_positions[0]
    live = env.sim.positions[0, silent]
    assert np.linalg.norm(live - stale) > 0.5  # it flew on
    mentee = int(np.flatnonzero((mentors == silent).any(axis=1))[0])
    w = env.network.weights(env.sim.t)[mentee]
    seen = env.sim.positions[0][:, :2].copy()
    seen[silent] = stale[:2]
    expected = w @ seen[mentors[mentee]]
    ref = env._reference()[mentee, :2]
    np.testing.assert_allclose(ref, expected, atol=1e-9)


def test_crash_terminates_the_agent():
    env = SwarmCoverEnv(scenario="small")
    env.reset(seed=0, options={"faults": ["crash:1@0.5"]})
    agent = f"uas_{int(env.faults.agents[0])}"
    terminated_at = None
    for step in range(200):
        acts = {a: np.zeros(2, np.float32) for a in env.agents}
        _, _, terms, _, _ = env.step(acts)
        if terms.get(agent):
            terminated_at = step
            break
    assert terminated_at is not None
    assert agent not in env.agents


def test_known_crash_does_not_drag_mentees_down_in_3d():
    env = SwarmCoverEnv(scenario="paper-3d")
    _, infos = env.reset(seed=1, options={"faults": ["crash:2@3"]})
    while env.agents:
        _, _, _, _, infos = env.step({a: infos[a]["reference_action"] for a in env.agents})
    assert int((~env.alive).sum()) == 2
    assert set(np.flatnonzero(~env.alive)) == set(env.faults.agents.tolist())


def test_same_seed_same_faults_and_injection():
    a, b = (
        SwarmCoverEnv(scenario="paper-s1", faults=("drift:0.1",)),
        SwarmCoverEnv(scenario="paper-s1", faults=("drift:0.1",)),
    )
    a.reset(seed=5)
    b.reset(seed=5)
    np.testing.assert_array_equal(a.faults.agents, b.faults.agents)
    assert len(a.faults.agents) == 8  # 10 % of 78 cooperative agents
    a.step({n: np.zeros(2, np.float32) for n in a.agents})
    chosen = a.inject_fault("adversarial:2")
    assert len(chosen) == 2 and not np.intersect1d(chosen, a.faults.agents[:8]).size
    assert all(not a.controlled[c] for c in chosen)


def test_fault_spec_parsing_and_errors():
    spec = parse_fault_spec("silent:0.1@2:unknown")
    assert spec.mode == "silent" and spec.fraction == 0.1 and spec.onset == 2.0
    assert spec.awareness == "unknown"
    with pytest.raises(ValueError, match="mode"):
        FaultSpec(mode="explode", count=1)
    with pytest.raises(ValueError, match="exactly one"):
        FaultSpec(mode="static")
    env = SwarmCoverEnv(scenario="small")
    with pytest.raises(ValueError, match="cannot be faulty"):
        env.reset(seed=0, options={"faults": [FaultSpec(agents=(0,))]})  # a boundary agent


# Bad input ----------------------------------------------------------------------------------
def test_bad_actions_name_the_agent():
    env = SwarmCoverEnv(scenario="small")
    _, infos = env.reset(seed=0)
    good = {a: np.zeros(2, np.float32) for a in env.agents}
    ctrl = next(a for a in env.agents if infos[a]["controlled"])
    with pytest.raises(ValueError, match="unknown agent key 'uas_99'"):
        env.step({**good, "uas_99": np.zeros(2)})
    missing = dict(good)
    del missing[ctrl]
    with pytest.raises(ValueError, match=f"missing action for controlled agent '{ctrl}'"):
        env.step(missing)
    with pytest.raises(ValueError, match=f"action of '{ctrl}' is not finite"):
        env.step({**good, ctrl: np.array([np.nan, 0.0])})
    with pytest.raises(ValueError, match=f"action of '{ctrl}' must have shape"):
        env.step({**good, ctrl: np.zeros(3)})
    with pytest.raises(ValueError, match="must be numeric"):
        env.step({**good, ctrl: np.array(["a", "b"])})


def test_in_range_actions_are_not_altered_out_of_range_clipped():
    env = SwarmCoverEnv(scenario="small")
    env.reset(seed=0)
    acts = {a: np.array([0.3, -0.7], np.float32) for a in env.agents}
    env.step(acts)
    ctrl = np.flatnonzero(env.controlled)
    np.testing.assert_array_equal(
        env._last_actions[ctrl],
        np.tile([0.3, -0.7], (len(ctrl), 1)).astype(np.float32).astype(np.float64),
    )
    env.step({a: np.array([5.0, -5.0]) for a in env.agents})
    np.testing.assert_array_equal(env._last_actions[ctrl], np.tile([1.0, -1.0], (len(ctrl), 1)))


def test_bad_config():
    with pytest.raises(ValueError, match="dt"):
        SwarmCoverEnv(dt=-1)
    with pytest.raises(TypeError, match="unexpected keyword"):
        SwarmCoverEnv(colour="red")
    with pytest.raises(ValueError, match="render_mode"):
        SwarmCoverEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="local_mix"):
        EnvConfig(reward=swarm_cover_env.config.RewardConfig(local_mix=2.0))
    with pytest.raises(ValueError, match="mode must be one of"):
        SwarmCoverEnv().reset(options={"faults": ["explode:1"]})
    with pytest.raises(ValueError, match="EnvConfig: cvt_sweeps must be >= 0, got -2"):
        EnvConfig(cvt_sweeps=-2)
    with pytest.raises(ValueError, match=r"EnvConfig: cvt_sweeps must be an int, got 2\.5"):
        EnvConfig(cvt_sweeps=2.5)


# Gymnasium facade ---------------------------------------------------------------------------
def test_gym_make_and_checkers():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make("SwarmCover-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check(env.unwrapped, skip_render_check=True)
        sb3_check(env.unwrapped, warn=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    total = 0.0
    done = False
    while not done:
        obs, reward, term, trunc, info = env.step(info["reference_action"])
        total += reward
        done = term or trunc
    assert info["metrics"]["convergence_rate"] == 1.0
    # The DNN must earn clearly more than hovering in place (zero offsets).
    env.reset(seed=0)
    hover, done = 0.0, False
    while not done:
        _, reward, term, trunc, hover_info = env.step(np.zeros(env.action_space.shape, np.float32))
        hover += reward
        done = term or trunc
    assert hover_info["metrics"]["convergence_rate"] < 0.5
    assert total > hover + 0.05, (total, hover)


def test_pettingzoo_registry():
    import pettingzoo

    spec = pettingzoo.parallel_registry["SwarmCoverPaperS2-v0"]
    assert spec.kwargs == {"scenario": "paper-s2"}
    assert "SwarmCoverPaperS2-v0" in gym.registry
    env = pettingzoo.make("parallel", "SwarmCoverPaperS2-v0", max_cycles=5)
    assert env.n_agents == 100 and env.max_cycles == 5
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, truncs, _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert all(truncs.values()) and not env.agents


def test_registration_skips_a_pettingzoo_without_a_registry():
    import types

    from swarm_cover_env.registration import _register_pettingzoo

    old = types.ModuleType("pettingzoo")  # PettingZoo 1.24-1.26: no register, no registry
    _register_pettingzoo(old)  # nothing to register with, and no AttributeError
    assert not hasattr(old, "parallel_registry")


OLD_PETTINGZOO = "1.26.1"  # the newest release without a registry (AgileRL pins < 1.27)


@pytest.mark.slow
def test_the_package_works_with_an_old_pettingzoo(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--no-deps", f"pettingzoo=={OLD_PETTINGZOO}"],
        check=True,
    )
    script = (
        "import pettingzoo, swarm_cover_env\n"
        f"assert pettingzoo.__version__ == {OLD_PETTINGZOO!r}, pettingzoo.__version__\n"
        "from pettingzoo.test import parallel_api_test\n"
        "from swarm_cover_env import swarm_cover_v0\n"
        "env = swarm_cover_v0.parallel_env(scenario='small', max_cycles=20)\n"
        "env.reset(seed=0, options={'faults': ['crash:1@0.2']})\n"
        "parallel_api_test(swarm_cover_v0.parallel_env(scenario='small', max_cycles=20),"
        " num_cycles=20)\n"
        "print('ok')\n"
    )
    done = subprocess.run(
        [str(python), "-c", script],
        cwd=tmp_path,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root), "HOME": str(tmp_path)},
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().endswith("ok")


def test_env_settings_for_leaders_spread_and_safety():
    env = SwarmCoverEnv(scenario="small", leaders="zone", separation=1.0, safety_distance=1.0)
    _, infos = env.reset(seed=3)
    assert env.network.leader_rule == "zone" and env.network.separation == 1.0
    assert env.sim.config.safety_distance == 1.0
    # The world flies the leaders into the zone; the DNN's actions bring the rest.
    while env.agents:
        _, _, _, _, infos = env.step({a: infos[a]["reference_action"] for a in env.agents})
    assert env.scenario.zone.contains(env.agent_positions(), margin=0.1).all()
    for field, value in (
        ("leaders", "fly"),
        ("separation", -1.0),
        ("safety_distance", float("nan")),
    ):
        with pytest.raises(ValueError, match=field):
            SwarmCoverEnv(scenario="small", **{field: value})


def test_infos_are_numeric_with_stable_keys_and_shapes():
    env = SwarmCoverEnv(scenario="small", faults=("freeze:2@0.5:detected",))
    _, infos = env.reset(seed=4)
    keys = {"role", "controlled", "action_overridden", "reference_action", "fault", "detected"}
    keys |= {"broadcast_age", "saturated_steps"}
    seen_fault = False
    for _ in range(30):
        for name, info in infos.items():
            assert set(info) == keys, name
            assert isinstance(info["role"], np.integer) and 0 <= info["role"] < len(Role)
            assert isinstance(info["fault"], np.integer)
            assert isinstance(info["controlled"], np.bool_)
            assert isinstance(info["detected"], np.bool_)
            assert info["reference_action"].shape == (env.dim,)
            assert info["reference_action"].dtype == np.float32
            assert info["broadcast_age"].shape == (env.dim + 1,)
            assert not info["broadcast_age"].any() and info["saturated_steps"] == 0  # ideal
            if info["fault"] >= 0:
                seen_fault = True
                assert env.fault_names[info["fault"]] == "freeze"
                assert env.role_names[info["role"]] == "uncooperative"
        _, _, _, _, infos = env.step({a: infos[a]["reference_action"] for a in env.agents})
    assert seen_fault
    assert env.fault_names[-1] != "none"  # -1 is "no fault", not an index the code uses
    team = env.team_metrics()
    assert set(team) == {
        "time",
        "convergence_rate",
        "coverage_cost",
        "min_separation",
        "saturated_steps",
    }
    assert team["saturated_steps"] == 0  # no actuator limits in this world


@given(
    seed=st.integers(0, 10_000),
    n_agents=st.integers(2, 12),
    mover=st.integers(0, 11),
    step=st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
)
def test_coverage_credit_is_the_difference_reward_of_the_lloyd_cost(seed, n_agents, mover, step):
    """C_i = H_{−i} − H by brute force, and an agent moving alone earns exactly −ΔH."""
    from swarm_cover_env.core.metrics import coverage_cost
    from swarm_cover_env.core.zones import Disc
    from swarm_cover_env.observations import CoverageTracker, StepFrame, TargetSet, zone_groups

    rng = np.random.default_rng(seed)
    positions = np.zeros((n_agents, 3))
    positions[:, :2] = rng.uniform(-5, 5, size=(n_agents, 2))
    targets = rng.uniform(-6, 6, size=(60, 2))
    zone = Disc(center=np.zeros(2), radius=6.0)
    alive = np.ones(n_agents, dtype=bool)

    target_set = TargetSet([targets])

    def frame(pos: np.ndarray) -> StepFrame:
        coverage = CoverageTracker(target_set, n_agents)
        return StepFrame(pos[None], alive[None], 2, zone_groups([zone]), 0.1, target_set, coverage)

    before = frame(positions)
    credit, cost = before.coverage_credit[0], before.coverage_cost[0]
    for i in range(n_agents):
        without = coverage_cost(np.delete(positions, i, axis=0), targets)
        assert credit[i] == pytest.approx(without - cost, abs=1e-9)
    mover %= n_agents
    moved = positions.copy()
    moved[mover, :2] += step
    after = frame(moved)
    gain = after.coverage_credit[0, mover] - credit[mover]
    assert gain == pytest.approx(cost - after.coverage_cost[0], abs=1e-9)


def test_coverage_credit_reward_is_off_by_default_and_pays_each_agent_its_marginal_gain():
    from swarm_cover_env.core.metrics import coverage_cost

    weight = 2.0
    base = SwarmCoverEnv(scenario="small", max_cycles=40)
    credit = SwarmCoverEnv(
        scenario="small", max_cycles=40, reward=RewardConfig(coverage_credit=weight)
    )
    _, infos = base.reset(seed=7)
    credit.reset(seed=7)
    h0 = base.initial_coverage_cost
    targets = base.scenario.targets

    def marginal(env: SwarmCoverEnv) -> np.ndarray:
        positions = env.agent_positions()
        whole = coverage_cost(positions, targets)
        return np.array(
            [
                coverage_cost(np.delete(positions, i, axis=0), targets) - whole
                for i in range(len(positions))
            ]
        )

    before = marginal(credit)
    while base.agents:
        actions = {a: infos[a]["reference_action"] for a in base.agents}
        _, plain, _, _, infos = base.step(actions)
        _, shaped, _, _, _ = credit.step(actions)
        now = marginal(credit)
        ctrl = credit.controlled
        for name in plain:
            i = base.agent_index[name]
            expected = weight * (now[i] - before[i]) / h0 if ctrl[i] else 0.0
            assert shaped[name] - plain[name] == pytest.approx(expected, abs=1e-9)
        before = now
    with pytest.raises(ValueError, match="coverage_credit"):
        RewardConfig(coverage_credit=-1.0)


@pytest.mark.parametrize(
    "kwargs,error,message",
    [
        ({"seed": True}, TypeError, "seed must be a whole number or None, got True"),
        ({"seed": -1}, ValueError, "seed must be >= 0"),
        (
            {"seed": 0, "options": {"faults": None}},
            TypeError,
            r"options\['faults'\] must be a list",
        ),
        ({"seed": 0, "options": {"faults": "static:2"}}, TypeError, "must be a list of fault"),
        ({"seed": 0, "options": {"faults": ["melt:2"]}}, ValueError, r"options\['faults'\]: "),
        ({"seed": 0, "options": [{}]}, TypeError, "options must be a dict or None, got list"),
    ],
)
def test_reset_arguments_are_checked_whole_before_anything_changes(kwargs, error, message):
    from swarm_cover_env.env import SwarmCoverEnv

    env = SwarmCoverEnv(scenario="small", mission_time=1.0)
    before, _ = env.reset(seed=3)
    with pytest.raises(error, match=message):
        env.reset(**kwargs)
    after, _ = env.reset(seed=3)  # the refused reset left the env as it was
    assert all(np.array_equal(before[a], after[a]) for a in before)
