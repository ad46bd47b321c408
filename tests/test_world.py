"""core/world.py: wind, sensing and communication models against their closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_cover_env.core.registry import make_scenario
from swarm_cover_env.core.sim import SimConfig, Simulator
from swarm_cover_env.core.transport import build_network
from swarm_cover_env.core.world import (
    CommsChannel,
    CommsConfig,
    DrydenFilter,
    SensingConfig,
    WindConfig,
    WorldConfig,
    dryden_autocorrelation,
    mil_low_altitude_scales,
)

EVERYTHING = WorldConfig(
    wind=WindConfig(speed=4.0, direction=30.0, gust=1.5),
    sensing=SensingConfig(position_noise=0.1, velocity_noise=0.05, bias_walk=0.02),
    comms=CommsConfig(latency=0.2, loss=0.2, burst=3.0),
)


def _network(seed: int = 0, name: str = "small"):
    scenario = make_scenario(name, seed=seed)
    return build_network(scenario.positions, scenario.targets, scenario.uncooperative)


# Dryden turbulence ---------------------------------------------------------------------
@pytest.mark.parametrize("order", [1, 2])
def test_dryden_samples_have_the_closed_form_variance_and_autocorrelation(order):
    sigma, length, speed, dt = 1.7, 40.0, 5.0, 0.1
    dryden = DrydenFilter(sigma, length, speed, order, dt)
    rng = np.random.default_rng(0)
    n_proc, n_steps = 4000, 300
    states = dryden.start(rng.standard_normal((n_proc, order)))
    series = np.empty((n_steps, n_proc))
    for k in range(n_steps):
        series[k] = dryden.value(states)
        states = dryden.advance(states, rng.standard_normal((n_proc, order)))
    lags = np.array([0, 1, 5, 10, 20, 40, 80])
    empirical = np.array([np.mean(series[: n_steps - lag] * series[lag:]) for lag in lags])
    expected = dryden_autocorrelation(lags * dt, sigma, length, speed, order)
    # 4000 × (300 − lag) correlated samples: a few percent of σ² at most
    np.testing.assert_allclose(empirical, expected, atol=0.03 * sigma**2)
    assert abs(series.var() / sigma**2 - 1) < 0.03


def test_dryden_second_order_correlation_crosses_zero_where_the_closed_form_does():
    # R(τ) = σ²(1 − τ/2T)e^{−τ/T} is negative beyond τ = 2T: the filter must realise it
    dryden = DrydenFilter(1.0, 10.0, 1.0, 2, 1.0)  # T = 10 s
    assert dryden_autocorrelation(np.array([30.0]), 1.0, 10.0, 1.0, 2)[0] < 0
    # the exact discrete transition reproduces R at every lag: C Φ^k P Cᵀ
    from scipy import linalg

    a = np.array([[0.0, 1.0], [-0.01, -0.2]])
    stationary = linalg.solve_continuous_lyapunov(a, -np.array([[0.0, 0.0], [0.0, 1.0]]))
    for lag in (1, 7, 30):
        value = dryden.output @ np.linalg.matrix_power(dryden.transition, lag) @ stationary
        value = value @ dryden.output / (dryden.output @ stationary @ dryden.output)
        assert value == pytest.approx(dryden_autocorrelation(lag, 1.0, 10.0, 1.0, 2), abs=1e-9)


def test_mil_low_altitude_scales_at_the_standard_check_point():
    lengths, ratios = mil_low_altitude_scales(10.0)
    base = 0.177 + 0.000823 * 10.0
    np.testing.assert_allclose(lengths, [10.0 / base**1.2, 10.0 / base**1.2, 10.0])
    np.testing.assert_allclose(ratios, [1.0, 1.0, base**0.4])
    assert ratios[2] < 1  # vertical gusts are weaker near the ground


def test_a_steady_wind_offsets_a_hovering_source_by_the_closed_form():
    """No integral action: the steady error is (k2/k4) k_d w, along the wind."""
    net = _network()
    config = SimConfig(dt=0.02)
    wind = WindConfig(speed=3.0, direction=90.0, gust=0.0, drag=0.3)
    sim = Simulator([net], config, world=WorldConfig(wind=wind))
    sim.run(40.0)
    leader = int(net.boundary[0])
    offset = sim.positions[0, leader] - np.array([*net.final_positions[leader], 10.0])
    gains = config.gains
    expected = gains.k2 / gains.k4 * wind.drag * wind.mean
    np.testing.assert_allclose(offset, expected, atol=2e-3)


# Sensing ---------------------------------------------------------------------------------
def test_measurement_errors_have_their_stated_statistics_and_broadcasts_carry_them():
    net = _network()
    sensing = SensingConfig(position_noise=0.2, bias_walk=0.05)
    rngs = [np.random.default_rng(s) for s in range(40)]
    sim = Simulator(
        [net] * 40, SimConfig(dt=0.05), world=WorldConfig(sensing=sensing), world_rngs=rngs
    )
    errors = []
    for _ in range(200):
        errors.append(sim.measurement_error())
        np.testing.assert_allclose(
            sim.broadcast()[..., :2] - sim.positions[..., :2], errors[-1][..., :2], atol=1e-12
        )
        sim.step()
    errors = np.stack(errors)  # (steps, B, N, 3)
    # variance at step k: σ_p² + σ_b² k Δt (white noise plus a random walk)
    for k in (0, 100, 199):
        expected = 0.2**2 + 0.05**2 * k * 0.05
        assert errors[k].var() == pytest.approx(expected, rel=0.08)


# Communication -----------------------------------------------------------------------------
def test_a_late_channel_delivers_what_was_sent_latency_periods_ago():
    channel = CommsChannel(
        CommsConfig(latency=0.3), [np.random.default_rng(0)], 4, 3, np.zeros((2, 4))
    )
    for k in range(1, 8):
        held = channel.deliver(np.full((2, 4), float(k)))
        assert np.all(held == (k - 3 if k > 3 else 0.0))
        assert np.all(channel.age() == (3 if k > 3 else k))


def test_lost_broadcasts_are_held_and_age():
    config = CommsConfig(loss=0.5)
    channel = CommsChannel(config, [np.random.default_rng(1)], 1000, 0, np.zeros((1, 1000)))
    held = channel.deliver(np.ones((1, 1000)))
    delivered = held[0] == 1
    assert 0.45 < delivered.mean() < 0.55
    assert np.all(channel.age()[delivered] == 0) and np.all(channel.age()[~delivered] == 1)
    again = channel.deliver(np.full((1, 1000), 2.0))[0]
    assert set(np.unique(again)) <= {0.0, 1.0, 2.0}


def test_gilbert_elliott_losses_come_in_bursts_of_the_stated_mean_length():
    config = CommsConfig(loss=0.2, burst=5.0)
    links = 2000
    channel = CommsChannel(config, [np.random.default_rng(2)], links, 0, np.zeros((1, links)))
    lost = np.stack([channel._losses() for _ in range(400)])
    assert lost.mean() == pytest.approx(0.2, abs=0.01)
    starts = (lost[1:] & ~lost[:-1]).sum()
    assert lost[1:].sum() / starts == pytest.approx(5.0, rel=0.08)


def test_a_broadcast_lost_forever_is_held_with_no_nan():
    net = _network()
    never = WorldConfig(comms=CommsConfig(loss=0.999, burst=1e6))
    sim = Simulator([net], SimConfig(dt=0.05, control_period=0.1), world=never)
    traj = sim.run(5.0)
    assert np.all(np.isfinite(traj.positions))
    assert sim.broadcast_age().max() > 0


def test_an_instant_lossless_channel_equals_the_ideal_one_in_hold_mode():
    net = _network(2)
    config = SimConfig(dt=0.05, control_period=0.1, reference="hold")
    ideal = Simulator([net], config).run(6.0)
    # loss so small it never happens: the channel's code path, the ideal channel's values
    channel = WorldConfig(comms=CommsConfig(loss=1e-300))
    late = Simulator([net], config, world=channel).run(6.0)
    np.testing.assert_array_equal(late.positions, ideal.positions)


# The world as a whole ------------------------------------------------------------------------
def test_an_ideal_world_is_the_ideal_simulator_bit_for_bit():
    net = _network(1)
    config = SimConfig(dt=0.02)
    plain = Simulator([net], config).run(5.0)
    for world in (None, WorldConfig(), WorldConfig(sensing=SensingConfig())):
        again = Simulator([net], config, world=world).run(5.0)
        np.testing.assert_array_equal(again.positions, plain.positions)


def test_every_model_on_is_deterministic_and_a_batch_equals_its_swarms_alone():
    nets = [_network(3), _network(4)]
    config = SimConfig(dt=0.05, control_period=0.1)

    def fly(networks, seeds):
        rngs = [np.random.default_rng(s) for s in seeds]
        return Simulator(networks, config, world=EVERYTHING, world_rngs=rngs).run(4.0)

    both = fly(nets, [10, 11])
    np.testing.assert_array_equal(both.positions, fly(nets, [10, 11]).positions)
    for b in range(2):
        alone = fly([nets[b]], [10 + b])
        np.testing.assert_array_equal(both.positions[:, b], alone.positions[:, 0])
    assert not np.array_equal(both.positions, fly(nets, [12, 13]).positions)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: WindConfig(speed=-1.0), "WindConfig.speed must be finite"),
        (lambda: WindConfig(gust=float("nan")), "WindConfig.gust must be finite"),
        (lambda: WindConfig(speed=True), "must be a number"),
        (lambda: SensingConfig(position_noise=-0.1), "SensingConfig.position_noise"),
        (lambda: CommsConfig(loss=1.0), r"CommsConfig.loss must be finite and in \[0, 0.999\]"),
        (lambda: CommsConfig(burst=0.5), "CommsConfig.burst"),
    ],
)
def test_impossible_values_are_refused_with_the_field_named(make, message):
    with pytest.raises((ValueError, TypeError), match=message):
        make()


def test_a_latency_that_is_not_whole_periods_is_refused():
    with pytest.raises(ValueError, match=r"not a whole number of control periods of 0\.1 s"):
        Simulator(
            [_network()],
            SimConfig(dt=0.05, control_period=0.1),
            world=WorldConfig(comms=CommsConfig(latency=0.15)),
        )


# Through the env, the CLI and saved configurations ---------------------------------------------
def test_env_config_carries_the_world_and_round_trips_it():
    from swarm_cover_env.config import EnvConfig, env_config_from_dict, env_config_to_dict

    config = EnvConfig(scenario="small", world={"wind": {"speed": 3.0}, "comms": {"loss": 0.1}})
    assert config.world.wind.speed == 3.0 and config.world.comms.loss == 0.1
    data = env_config_to_dict(config)
    assert env_config_from_dict(data) == config
    # the ideal world is left out, so configurations saved before it existed stay the same
    assert "world" not in env_config_to_dict(EnvConfig(scenario="small"))
    with pytest.raises(ValueError, match=r"unknown world setting 'wind\.speeed'"):
        EnvConfig(world={"wind": {"speeed": 3.0}})


def test_the_pettingzoo_env_under_every_model_is_deterministic_and_batched_equals_single():
    from swarm_cover_env.batch import SwarmCoverBatchEnv
    from swarm_cover_env.env import SwarmCoverEnv

    kwargs = {"scenario": "small", "mission_time": 3.0, "world": EVERYTHING}

    def single(seed):
        env = SwarmCoverEnv(**kwargs)
        env.reset(seed=seed)
        frames = []
        while env.agents:
            actions = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
            env.step(actions)
            frames.append(env.agent_positions())
        return np.stack(frames)

    first = single(5)
    np.testing.assert_array_equal(first, single(5))
    batch = SwarmCoverBatchEnv(2, **kwargs)
    batch.reset(seed=[5, 6])
    frames = []
    for _ in range(len(first)):
        batch.step(np.zeros(batch.action_space.shape, dtype=np.float32))
        frames.append(batch.batch.positions()[0])
    np.testing.assert_array_equal(np.stack(frames)[:-1], first[:-1])


def test_the_cli_flies_an_imperfect_world_and_refuses_impossible_values():
    from conftest import run_cli

    proc = run_cli(
        "run",
        "small",
        "--duration",
        "3",
        "--wind",
        "4",
        "--gust",
        "1",
        "--gps-noise",
        "0.1",
        "--packet-loss",
        "0.2",
        "--latency",
        "0.05",
    )
    assert proc.returncode == 0, proc.stderr
    assert "convergence" in proc.stdout.lower() or "rate" in proc.stdout
    for flags, message in (
        (["--packet-loss", "1.5"], "--packet-loss must be finite and in [0, 0.999], got 1.5"),
        (["--latency", "0.015"], "--latency=0.015 s is not a whole number of control periods"),
        (["--gust", "nan"], "--gust must be finite"),
    ):
        proc = run_cli("run", "small", "--duration", "1", *flags)
        assert proc.returncode == 2
        assert message in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr


# Actuator limits -------------------------------------------------------------------------------
def test_wide_actuator_limits_change_nothing_and_tight_ones_saturate_and_hold():
    from swarm_cover_env.core.dynamics import EULER
    from swarm_cover_env.core.world import ActuatorConfig

    net = _network(6)
    config = SimConfig(dt=0.02)
    ideal = Simulator([net], config)
    free = ideal.run(8.0)
    wide = Simulator([net], config, world=WorldConfig(actuators=ActuatorConfig(0.01, 50.0, 79.0)))
    np.testing.assert_array_equal(wide.run(8.0).positions, free.positions)
    assert wide.saturated_steps.sum() == 0
    tight = Simulator([net], config, world=WorldConfig(actuators=ActuatorConfig(max_tilt=1.0)))
    worst = 0.0
    for _ in range(300):
        tight.step()
        worst = max(worst, float(np.abs(tight.state[..., EULER][..., :2]).max()))
    assert tight.saturated_steps.sum() > 0
    assert np.degrees(worst) < 1.02  # unlimited, this flight tilts 1.11°; the wall holds 1°
    assert np.all(np.isfinite(tight.positions))


# The disturbance observer ----------------------------------------------------------------------
def test_the_disturbance_observer_removes_the_steady_wind_error_and_changes_nothing_in_still_air():
    net = _network()
    wind = WorldConfig(wind=WindConfig(speed=3.0, direction=90.0, drag=0.3))
    leader = int(net.boundary[0])
    target = np.array([*net.final_positions[leader], 10.0])
    plain = Simulator([net], SimConfig(dt=0.02), world=wind)
    plain.run(40.0)
    observed = Simulator([net], SimConfig(dt=0.02, disturbance_observer=1.0), world=wind)
    observed.run(40.0)
    assert np.linalg.norm(plain.positions[0, leader] - target) > 1.0  # (k2/k4) k_d w = 1.35 m
    assert np.linalg.norm(observed.positions[0, leader] - target) < 0.02
    np.testing.assert_allclose(
        observed.disturbance_estimate()[0, leader], 0.3 * wind.wind.mean, atol=0.01
    )
    # no disturbance: the estimate stays at rounding level and the flight is the paper's
    still = Simulator([net], SimConfig(dt=0.02, disturbance_observer=1.0)).run(6.0)
    ideal = Simulator([net], SimConfig(dt=0.02)).run(6.0)
    np.testing.assert_allclose(still.positions, ideal.positions, atol=1e-9)
    with pytest.raises(ValueError, match="shorter than the control period"):
        SimConfig(dt=0.05, control_period=0.1, disturbance_observer=0.05)


def test_agents_observe_and_act_on_measured_positions_and_infos_carry_the_world():
    from swarm_cover_env.core.world import ActuatorConfig
    from swarm_cover_env.env import SwarmCoverEnv

    noisy = WorldConfig(
        sensing=SensingConfig(position_noise=0.5),
        comms=CommsConfig(latency=0.2, loss=0.5),
        actuators=ActuatorConfig(thrust_max=1.05, max_tilt=3.0),
    )
    env = SwarmCoverEnv(scenario="small", mission_time=3.0, world=noisy)
    exact = SwarmCoverEnv(scenario="small", mission_time=3.0)
    _, infos = env.reset(seed=2)
    exact.reset(seed=2)
    batch, sim = env._batch, env._batch.running().sim
    error = sim.measurement_error()[0, :, :2]
    assert np.abs(error).max() > 0.1  # the noise is there to be seen
    # the observation's position block is the measured position (scaled), not the true one
    obs = batch.observe()[0]
    center, scale = batch.observer.center[0, 0], batch.scale[0]
    measured = (batch.positions()[0] + error - center) / scale
    np.testing.assert_allclose(obs[:, :2], measured, atol=1e-6)
    truth = (batch.positions()[0] - center) / scale
    assert np.abs(obs[:, :2] - truth).max() > 0.1 / scale
    # an absolute desired position survives the action round trip with a noisy fix
    want = batch.reference()[..., :2] + 0.05  # well inside the action bounds
    acts = batch.action_for_desired(want)
    commanded = batch.action_map.desired(acts, batch.measured_positions(), want)
    np.testing.assert_allclose(commanded, want, atol=1e-4)  # float32 actions; noise 0.5 m
    ages, saturated = set(), 0
    for k in range(25):
        step = env.step({a: infos[a]["reference_action"] for a in env.agents})
        infos = step[4]
        for info in infos.values():
            assert info["broadcast_age"].shape == (3,) and info["broadcast_age"].min() >= 0
            if k >= 3:  # past the first deliveries (the initial formation is held until then)
                ages.update(info["broadcast_age"].tolist())
        saturated = sum(int(info["saturated_steps"]) for info in infos.values())
    # two periods late when delivered, older when lost (0: no mentor on that slot)
    assert 1 not in ages and 2 in ages and max(ages) >= 3
    assert saturated == int(env.team_metrics()["saturated_steps"]) > 0


def test_frozen_turbulence_reaches_a_downwind_agent_s_over_v_later():
    from swarm_cover_env.core.world import WindField

    config = WindConfig(speed=5.0, direction=90.0, gust=1.0)  # blowing toward +y
    period, n = 0.1, 4
    # agents 0 and 1 side by side (across the wind), 2 one period's advection downwind,
    # 3 ten periods downwind
    positions = np.array([[0.0, 0.0, 10.0], [7.0, 0.0, 10.0], [0.0, 0.5, 10.0], [0.0, 5.0, 10.0]]).T
    field = WindField(config, [np.random.default_rng(1)], n, period, positions)
    seen = []
    for _ in range(60):
        seen.append(field.velocity(positions) - config.mean[:, None])
        field.advance()
    gust = np.stack(seen)  # (T, 3, N)
    np.testing.assert_array_equal(gust[:, :, 0], gust[:, :, 1])  # side by side: the same gust
    np.testing.assert_allclose(gust[1:, :, 2], gust[:-1, :, 0], atol=1e-12)  # 0.5 m / 5 m/s
    np.testing.assert_allclose(gust[10:, :, 3], gust[:-10, :, 0], atol=1e-12)  # 5 m / 5 m/s
    assert np.abs(gust[:, :, 0]).max() > 0.05  # there is turbulence to see
    # the independent field gives neighbours their own gusts
    loose = WindField(
        WindConfig(speed=5.0, direction=90.0, gust=1.0, field="independent"),
        [np.random.default_rng(1)],
        n,
        period,
    )
    first = loose.velocity()
    assert not np.allclose(first[:, 0], first[:, 1])
    with pytest.raises(ValueError, match=r"WindConfig\.field must be one of"):
        WindConfig(field="swirl")
    with pytest.raises(ValueError, match="needs the agents' initial positions"):
        WindField(config, [np.random.default_rng(1)], n, period)


def test_every_agent_of_a_frozen_field_sees_the_dryden_variance():
    from swarm_cover_env.core.world import WindField

    config = WindConfig(speed=5.0, gust=1.0)
    rngs = [np.random.default_rng(s) for s in range(40)]
    positions = np.tile(np.array([[0.0, 0.0, 10.0], [30.0, 0.0, 10.0]]).T, (1, 40))
    field = WindField(config, rngs, 2, 0.1, positions)
    samples = []
    for _ in range(400):
        samples.append(field.velocity(positions) - config.mean[:, None])
        for _ in range(5):
            field.advance()
    gust = np.stack(samples).reshape(400, 3, 40, 2)
    sigma = config.sigmas
    for agent in range(2):
        measured = gust[:, :, :, agent].std(axis=(0, 2))
        np.testing.assert_allclose(measured, sigma, rtol=0.12)


def test_a_reset_world_option_is_checked_whole_and_shared_by_the_batch():
    from swarm_cover_env.batch import SwarmCoverBatchEnv

    env = SwarmCoverBatchEnv(2, scenario="small", mission_time=2.0)
    env.reset(seed=[1, 2], options=[{"world": "sensing.position_noise=0.3"}] * 2)
    assert env.batch.running().config.world.sensing.position_noise == 0.3
    env.reset(seed=[1, 2])  # no option: the configured (ideal) world again
    assert env.batch.running().config.world.ideal
    cases = [
        ([{"world": "ideal"}, {"world": "comms.loss=0.2"}], ValueError, "swarm 1 differs"),
        ([{"world": "comms.los=0.2"}] * 2, ValueError, r"options\['world'\] of swarm 0: unknown"),
        ([{"world": "comms.loss=nan"}] * 2, ValueError, "CommsConfig.loss must be finite"),
        ([{"world": 3}] * 2, TypeError, "a world must be a WorldConfig"),
    ]
    for options, error, message in cases:
        with pytest.raises(error, match=message):
            env.reset(seed=[1, 2], options=options)
