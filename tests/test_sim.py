"""The batched simulator and the paper's scenarios in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_cover_env import build_network, make_scenario
from swarm_cover_env.core.control import SingularControlError
from swarm_cover_env.core.mission import run_missions
from swarm_cover_env.core.sim import SimConfig, Simulator


@pytest.fixture(scope="module")
def small_net():
    s = make_scenario("small", seed=0)
    return s, build_network(s.positions, s.targets)


def test_exact_mode_tracks_the_linear_chain_of_the_setpoints(small_net):
    """In exact mode every agent is the chain r⁗ = v driven by its mentors' actual positions:
    compare against the same network integrated as linear chains (no quadcopter)."""
    s, net = small_net
    sim = Simulator(net, SimConfig(dt=0.01))
    dt, n = 0.01, net.n_agents
    gains = sim.config.gains
    # Linear chain of all agents, desired = DNN reference from chain positions, RK4 at dt/4.
    z = np.zeros((4, n, 3))
    z[0, :, :2] = s.positions
    z[0, :, 2] = 10.0

    def chain_rates(z, t):
        r = z[0]
        desired = sim.reference(r.T.copy(), t).T
        v = -gains.k1 * z[3] - gains.k2 * z[2] - gains.k3 * z[1] + gains.k4 * (desired - r)
        return np.stack([z[1], z[2], z[3], v])

    h = dt / 4
    err = 0.0
    for k in range(2000):
        t = k * h * 4
        for sub in range(4):
            tt = t + sub * h
            k1 = chain_rates(z, tt)
            k2 = chain_rates(z + h / 2 * k1, tt + h / 2)
            k3 = chain_rates(z + h / 2 * k2, tt + h / 2)
            k4 = chain_rates(z + h * k3, tt + h)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        sim.step()
        err = max(err, np.abs(sim.positions[0] - z[0]).max())
    assert err < 1e-6


def test_batched_equals_single():
    nets = [
        build_network(
            *(lambda s: (s.positions, s.targets, s.uncooperative))(
                make_scenario("small-faulty", seed=k)
            )
        )
        for k in range(4)
    ]
    batched = Simulator(nets)
    singles = [Simulator(net) for net in nets]
    for _ in range(150):
        batched.step()
        for sim in singles:
            sim.step()
    for k, sim in enumerate(singles):
        np.testing.assert_array_equal(batched.state[k], sim.state[0])


def test_theorem_2_final_error():
    s = make_scenario("paper-s1", seed=0)
    net = build_network(s.positions, s.targets)
    sim = Simulator(net, SimConfig(dt=0.02))
    sim.run(40.0, record_every=40.0)
    err = np.linalg.norm(sim.positions[0, :, :2] - net.final_positions, axis=1)
    assert err.max() < 1e-3


def test_leaders_and_uncooperative_agents_hold():
    s = make_scenario("small-faulty", seed=0)
    net = build_network(s.positions, s.targets, s.uncooperative)
    sim = Simulator(net)
    sim.run(10.0, record_every=10.0)
    sources = net.graph.sources
    np.testing.assert_allclose(sim.positions[0, sources, :2], s.positions[sources], atol=1e-9)
    np.testing.assert_allclose(sim.positions[0, :, 2], 10.0, atol=1e-9)


def test_hold_mode_and_external_desired(small_net):
    _, net = small_net
    sim = Simulator(net, SimConfig(dt=0.01, control_period=0.05, reference="hold"))
    sim.run(25.0, record_every=25.0)
    assert np.linalg.norm(sim.positions[0, :, :2] - net.final_positions, axis=1).max() < 0.05
    ext = Simulator(net, SimConfig(dt=0.01, control_period=0.1))
    target = ext.positions + np.array([1.0, 0.0, 0.0])
    for _ in range(150):
        ext.step(target)
    np.testing.assert_allclose(ext.positions, target, atol=1e-3)
    with pytest.raises(ValueError, match="desired must be"):
        ext.step(target[:, :-1])
    bad = target.copy()
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match=r"\(0, 3, 1\)"):
        ext.step(bad)


def test_singular_state_is_flagged_not_nan(small_net):
    _, net = small_net
    init = Simulator(net).state.copy()
    init[0, 5, 12] = 0.0  # agent 5 loses all thrust
    sim = Simulator(net, initial_state=init)
    sim.step()
    assert sim.singular[0, 5] and sim.singular.sum() == 1
    assert np.all(np.isfinite(sim.state))
    raising = Simulator(net, SimConfig(singular="raise"), initial_state=init)
    with pytest.raises(SingularControlError):
        raising.step()


def test_config_errors(small_net):
    _, net = small_net
    with pytest.raises(ValueError, match="dt"):
        SimConfig(dt=0)
    with pytest.raises(ValueError, match="multiple"):
        SimConfig(dt=0.01, control_period=0.015)
    with pytest.raises(ValueError, match="reference"):
        SimConfig(reference="magic")
    with pytest.raises(ValueError, match="initial_state"):
        Simulator(net, initial_state=np.zeros((1, 3, 14)))


@pytest.mark.slow
def test_paper_s1_full_convergence_seeds_0_to_9():
    results = run_missions("paper-s1", range(10))
    assert [r.rate for r in results] == [1.0] * 10


@pytest.mark.slow
def test_paper_s2_mean_convergence_seeds_0_to_19():
    results = run_missions("paper-s2", range(20))
    rates = np.array([r.rate for r in results])
    assert rates.mean() >= 0.90
    for r in results:
        summary = r.summary()
        assert summary["n_cooperative"] == 80
        assert len(summary["not_converged"]) == 80 - summary["n_converged"]
        for miss in summary["not_converged"]:
            assert miss["empty_target_set"] == (miss["agent"] in r.network.empty_target_agents)


def test_3d_scenario_converges():
    results = run_missions("paper-3d", [0])
    r = results[0]
    assert r.rate == 1.0
    assert r.positions.shape[-1] == 3
    moved = np.abs(r.positions[-1] - r.positions[0]).max(axis=0)
    assert np.all(moved > 1.0)  # all three axes tracked


def test_desired_positions_follow_every_change_of_the_simulator(small_net):
    # desired_positions() is kept between changes; each change must show at once, as in a
    # simulator that never asked before
    other = make_scenario("small", seed=1)
    nets = [small_net[1], build_network(other.positions, other.targets)]
    asked, fresh = Simulator(nets), Simulator(nets)
    n = asked.n_agents
    mask = np.zeros((2, n), bool)
    mask[0, 1] = mask[1, 3] = True
    moved = asked.positions + 2.0
    changes = [
        lambda sim: sim.step(),
        lambda sim: sim.set_overrides(mask, moved),
        lambda sim: sim.step(),
        lambda sim: sim.set_broadcast(mask, moved),
        lambda sim: sim.set_overrides(np.zeros_like(mask)),
        lambda sim: sim.blend_from(mask, moved, 1.0),
        lambda sim: sim.step(),
        lambda sim: sim.cut_thrust(mask),
        lambda sim: sim.step(),
        lambda sim: sim.retire(mask),
        lambda sim: sim.set_networks(nets[::-1]),
        lambda sim: sim.step(),
    ]
    for k, change in enumerate(changes):
        before = asked.desired_positions()
        change(asked)
        change(fresh)
        np.testing.assert_array_equal(asked.desired_positions(), fresh.desired_positions())
        if k in (1, 3, 10):  # these change the reference itself
            assert not np.array_equal(asked.desired_positions(), before)
    with pytest.raises(ValueError, match="read-only"):
        asked.state[0, 0, 0] = 1.0
