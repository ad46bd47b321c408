"""Online detection of uncooperative agents and mid-flight re-planning (core/detection.py).

The residual test's equations are checked against an independent integration of the chain;
detection is checked per fault mode at a known onset (delay, precision, recall), against
false alarms over fault-free flights, and the re-planned network against the paper's
guarantees (non-negative weights, mentees in their mentors' hull, continuous set points).
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from swarm_cover_env.core.control import Gains
from swarm_cover_env.core.detection import (
    DETECTION_FLOOR,
    DETECTION_WINDOW,
    ResidualDetector,
    chain_discretization,
)
from swarm_cover_env.core.episode import Episode, EpisodeConfig
from swarm_cover_env.core.faults import parse_fault_spec
from swarm_cover_env.core.mission import run_missions
from swarm_cover_env.core.registry import make_scenario
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.sim import SimConfig
from swarm_cover_env.core.transport import build_network

HOLD = SimConfig(dt=0.05, control_period=0.1, reference="hold")  # the environment's settings
# Stated detection delay after a mid-flight onset (docs/design.md): the window of 3 periods
# plus the time the fault needs to move its broadcast a few millimetres off the prediction.
MID_FLIGHT_DELAY = 1.0  # s


def _chain_matrix(gains: Gains) -> np.ndarray:
    a = np.zeros((4, 4))
    a[0:3, 1:4] = np.eye(3)
    a[3] = [-gains.k4, -gains.k3, -gains.k2, -gains.k1]
    return a


def test_discretization_is_the_exact_hold_response_of_the_chain():
    gains = Gains.from_poles(2.0)
    phi, gamma = chain_discretization(gains, 0.1)
    z0, d = np.array([0.3, -0.2, 0.1, 0.05]), 1.7
    a = _chain_matrix(gains)
    b = np.array([0.0, 0.0, 0.0, gains.k4])
    exact = solve_ivp(lambda t, z: a @ z + b * d, (0, 0.1), z0, rtol=1e-12, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(phi @ z0 + gamma * d, exact, atol=1e-10)
    assert abs(gamma[0] + phi[0, 0] - 1.0) < 1e-12  # unit DC gain: a held d is reached
    with pytest.raises(ValueError, match="period"):
        chain_discretization(gains, 0.0)


@given(
    amplitudes=st.lists(st.floats(0.0, 3.0), min_size=3, max_size=3),
    frequencies=st.lists(st.floats(0.05, 1.5), min_size=3, max_size=3),
    phases=st.lists(st.floats(0.0, 6.3), min_size=3, max_size=3),
)
def test_residual_of_a_healthy_chain_stays_below_the_bound(amplitudes, frequencies, phases):
    """A chain tracking a continuously moving d (what "exact" mode does) is predicted from
    the held samples within the bound the detector integrates: no false alarm."""
    gains, period, substeps = Gains.from_poles(2.0), 0.1, 20

    def desired(t: float) -> np.ndarray:
        return np.array(
            [
                amp * np.sin(freq * t + ph) - amp * np.sin(ph)
                for amp, freq, ph in zip(amplitudes, frequencies, phases, strict=True)
            ]
        )

    z = np.zeros((4, 3))  # the true chain, per axis, integrated finely with d(t)
    detector = ResidualDetector(np.zeros((1, 1, 4, 3)), gains, period, held=False)
    fine_phi, fine_gamma = chain_discretization(gains, period / substeps)
    worst = 0.0
    for k in range(120):
        t = k * period
        for j in range(substeps):
            z = fine_phi @ z + np.outer(fine_gamma, desired(t + (j + 0.5) * period / substeps))
        detector.update(
            desired(t)[None, None],
            z[0][None, None],
            np.ones((1, 1), dtype=bool),
            desired(t + period)[None, None],
        )
        worst = max(worst, float(detector.residual[0, 0] / (detector.bound[0, 0] + 1e-9)))
    assert worst <= 1.0


def test_detector_validates_its_inputs():
    gains = Gains.from_poles(2.0)
    with pytest.raises(ValueError, match="chain must be"):
        ResidualDetector(np.zeros((2, 4, 3)), gains, 0.1, held=True)
    with pytest.raises(ValueError, match="window"):
        ResidualDetector(np.zeros((1, 2, 4, 3)), gains, 0.1, held=True, window=0)
    with pytest.raises(ValueError, match="floor"):
        ResidualDetector(np.zeros((1, 2, 4, 3)), gains, 0.1, held=True, floor=-1.0)
    detector = ResidualDetector(np.zeros((1, 2, 4, 3)), gains, 0.1, held=False)
    with pytest.raises(ValueError, match="next_intent"):
        detector.update(np.zeros((1, 2, 3)), np.zeros((1, 2, 3)), np.ones((1, 2), bool))
    with pytest.raises(ValueError, match="observed must be"):
        detector.update(np.zeros((1, 2, 3)), np.zeros((2, 3)), np.ones((1, 2), bool))


def test_one_sample_above_the_threshold_never_flags():
    gains = Gains.from_poles(2.0)
    detector = ResidualDetector(np.zeros((1, 1, 4, 3)), gains, 0.1, held=True)
    watched, still = np.ones((1, 1), dtype=bool), np.zeros((1, 1, 3))
    flags = [
        detector.update(still, np.full((1, 1, 3), 0.0 if k % 2 else 0.05), watched)[0, 0]
        for k in range(10)
    ]
    assert not any(flags)
    for k in range(DETECTION_WINDOW):
        flag = detector.update(still, np.full((1, 1, 3), 0.05), watched)[0, 0]
        assert flag == (k == DETECTION_WINDOW - 1)


def _fly(spec: str, seeds: list[int], scenario: str = "paper-s1", config=HOLD) -> Episode:
    episode = Episode(
        [make_scenario(scenario, seed=s) for s in seeds],
        EpisodeConfig(sim=config),
        faults=[spec],
        rngs=[np.random.default_rng(s) for s in seeds],
    )
    episode.run(25.0, record_every=1.0)
    return episode


@pytest.mark.parametrize("mode", ["freeze", "drift", "adversarial", "silent", "crash"])
def test_mid_flight_faults_are_found_within_the_stated_delay_and_nothing_else(mode):
    seeds, onset = [410, 411, 412], 5.0
    episode = _fly(f"{mode}:5@{onset}:detected", seeds)
    found = 0
    for k in range(len(seeds)):
        events = [e for e in episode.detections if e.env == k]
        faulty = set(episode.schedules[k].agents.tolist())
        flagged = {e.agent for e in events}
        assert flagged <= faulty, f"false alarm in swarm {k}: {flagged - faulty}"
        assert flagged == faulty  # every faulty agent: recall 1
        assert set(episode.watched_faulty(k).tolist()) == faulty
        for event in events:
            assert onset < event.time <= onset + MID_FLIGHT_DELAY
            assert event.residual > event.bound + DETECTION_FLOOR
            assert event.observers, "a flag names the mentees that raised it"
            roles = episode.networks[k].graph.roles
            assert roles[event.agent] == Role.UNCOOPERATIVE  # re-planned as a clamped source
        found += len(events)
    assert found == 5 * len(seeds)


def test_static_faults_from_the_start_are_found_before_the_swarm_has_moved_far():
    episode = _fly("static:5:detected", [420, 421])
    assert episode.detections
    assert max(e.time for e in episode.detections) < 3.0  # s, of a 15 s schedule
    for k in range(2):
        assert {e.agent for e in episode.detections if e.env == k} == set(
            episode.watched_faulty(k).tolist()
        )


def test_a_fifth_of_the_swarm_faulty_is_found_whole_and_last_layer_agents_by_their_mentors():
    episode = _fly("static:0.2:detected", [430])
    nominal = build_network(episode.scenarios[0].positions, episode.scenarios[0].targets)
    followers = nominal.graph.roles == Role.COOPERATIVE
    faulty = episode.schedules[0].agents
    assert {e.agent for e in episode.detections} == set(faulty.tolist())
    for event in episode.detections:
        mentees = followers & np.any(nominal.mentors == event.agent, axis=1)
        if not mentees.any():  # nobody follows it: its own mentors raised the flag
            assert set(event.observers) <= set(nominal.mentors[event.agent].tolist())


@pytest.mark.parametrize("config", [HOLD, SimConfig()], ids=["hold", "exact"])
def test_replanning_keeps_the_paper_guarantees_and_continuous_set_points(config):
    episode = Episode(
        [make_scenario("paper-s1", seed=440)],
        EpisodeConfig(sim=config),
        faults=["drift:5@5:detected"],
        rngs=[np.random.default_rng(440)],
    )
    period = config.period
    before = episode.sim.network_desired()
    largest_jump, rebuild_seen = 0.0, False
    while episode.t < 12.0 - 1e-9:
        flags = len(episode.detections)
        network = episode.networks[0]
        episode.step()
        now = episode.sim.network_desired()
        scored = episode.scored_agents(0)
        jump = float(np.linalg.norm(now[0, scored] - before[0, scored], axis=-1).max())
        largest_jump = max(largest_jump, jump)
        if len(episode.detections) > flags:
            rebuild_seen = True
            assert episode.networks[0] is not network
        before = now
    assert rebuild_seen
    # No jump: the desired positions move at most as fast as a flight's set points plus the
    # blend's 1.875 J / T_b for re-plans of J < 5 m (an instant rebuild jumps metres at once).
    assert largest_jump <= period * (2.5 + 1.875 * 5.0 / episode.config.replan_blend)
    net = episode.networks[0]
    coop = net.cooperative
    for t in np.linspace(0.0, 20.0, 41):
        w = net.weights(t)[coop]
        assert np.all(w >= 0) and np.allclose(w.sum(axis=1), 1.0)
    # After the blend every mentee's desired position is a convex combination of its mentors.
    while episode.t < 20.0:
        episode.step()
    desired = episode.sim.network_desired()[0, :, : net.dim]
    seen = episode.sim.broadcast()[0, :, : net.dim]
    w = net.weights(episode.t)
    np.testing.assert_allclose(
        desired[coop], np.einsum("ij,ijk->ik", w[coop], seen[net.mentors[coop]]), atol=1e-9
    )


def test_blend_anchor_makes_the_desired_position_continuous_at_the_rebuild():
    episode = Episode(
        [make_scenario("paper-s1", seed=450)],
        EpisodeConfig(sim=HOLD),
        faults=["freeze:5@4:detected"],
        rngs=[np.random.default_rng(450)],
    )
    while not episode.detections:
        episode.step()
        last = episode.sim.network_desired()
    # _detect computed the anchor and re-planned at this same instant: equal positions.
    np.testing.assert_array_equal(episode.sim.network_desired(), last)
    with pytest.raises(ValueError, match="duration"):
        episode.sim.blend_from(np.zeros((1, episode.n_agents), bool), last, 0.0)


@pytest.mark.slow
def test_detected_recovers_the_known_rate_on_paper_s1():
    seeds = [460, 461, 462, 463]
    rates = {
        aware: np.mean([r.rate for r in run_missions("paper-s1", seeds, faults=[spec])])
        for aware, spec in (
            ("known", "drift:5@5:known"),
            ("unknown", "drift:5@5:unknown"),
            ("detected", "drift:5@5:detected"),
        )
    }
    gap = rates["known"] - rates["unknown"]
    assert gap > 0
    assert rates["detected"] - rates["unknown"] >= 0.8 * gap


def test_batched_detection_equals_single_runs_bit_for_bit():
    seeds = [470, 471, 472]
    batched = _fly("adversarial:4@3:detected", seeds)
    for k, seed in enumerate(seeds):
        single = _fly("adversarial:4@3:detected", [seed])
        np.testing.assert_array_equal(single.sim.state[0], batched.sim.state[k])
        assert [(e.agent, e.time, e.observers) for e in single.detections] == [
            (e.agent, e.time, e.observers) for e in batched.detections if e.env == k
        ]


def test_detected_awareness_parses_and_reaches_the_env():
    from swarm_cover_env.env import SwarmCoverEnv

    spec = parse_fault_spec("silent:2@1:detected")
    assert spec.awareness == "detected"
    env = SwarmCoverEnv(scenario="small", faults=(spec,))
    _, infos = env.reset(seed=3)
    while env.agents:
        _, _, _, _, infos = env.step({a: infos[a]["reference_action"] for a in env.agents})
    flagged = {e["agent"] for e in env.detections()}
    assert flagged == set(env.watched_faulty()) == set(env.faults.agents.tolist())
    assert all(bool(infos[env.possible_agents[a]]["detected"]) for a in flagged) or not flagged
    with pytest.raises(ValueError, match="detect"):
        SwarmCoverEnv(scenario="small", detect="yes")


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario,config",
    [
        ("paper-s1", SimConfig()),
        ("paper-s2", SimConfig()),
        ("irregular-3d", SimConfig()),
        ("paper-s1", HOLD),
    ],
    ids=["paper-s1-exact", "paper-s2-exact", "irregular-3d-exact", "paper-s1-hold"],
)
def test_no_false_alarm_over_fault_free_flights_of_20_formations(scenario, config):
    results = run_missions(scenario, list(range(500, 520)), config=config, detect=True)
    alarms = [(r.seed, e.agent, e.time) for r in results for e in r.detections]
    assert alarms == []


def test_eval_cli_takes_detected_faults(tmp_path, capsys):
    from swarm_cover_env.cli import main

    rows = tmp_path / "rows.csv"
    code = main(
        [
            "eval",
            "small",
            "--policies",
            "dnn",
            "--seeds",
            "3",
            "--faults",
            "drift:2@3:detected",
            "--csv",
            str(rows),
        ]
    )
    assert code == 0
    (row,) = list(csv.DictReader(rows.open()))
    assert int(row["true_flags"]) == int(row["watched_faulty"]) == 2
    assert int(row["false_flags"]) == 0 and float(row["detection_delay"]) <= MID_FLIGHT_DELAY
    assert main(["eval", "small", "--seeds", "3", "--faults", "drift:2@3:guessed"]) == 2
    assert "awareness" in capsys.readouterr().err
