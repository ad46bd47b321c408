"""The rejoin rule (core.rejoin): the equation, who it moves, and the world option."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from baselines.harness import evaluate
from swarm_cover_env.batch import SwarmBatch
from swarm_cover_env.config import EnvConfig
from swarm_cover_env.core.episode import Episode, EpisodeConfig
from swarm_cover_env.core.registry import make_scenario
from swarm_cover_env.core.rejoin import REJOIN_SPEED, RejoinRule
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.sim import SimConfig
from swarm_cover_env.core.zones import Disc

DISC = Disc(center=np.zeros(2), radius=1.0)
SAMPLES = DISC.sample(spacing=0.2)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-20, 20),
    y=st.floats(-20, 20),
    late=st.floats(0.01, 30),
    speed=st.floats(0.1, 10),
)
def test_set_point_moves_toward_the_nearest_sample_and_stops_there(x, y, late, speed):
    rule = RejoinRule([DISC], [SAMPLES], speed)
    ref = np.array([[[x, y]]])
    stranded = rule.stranded(ref, np.ones((1, 1), bool), np.array([late]))
    assert stranded[0, 0] == (not DISC.contains(ref[0])[0])
    moved = rule.set_points(ref, stranded, np.array([late]))
    if not stranded[0, 0]:
        np.testing.assert_array_equal(moved, ref)
        return
    distance = np.linalg.norm(SAMPLES - ref[0, 0], axis=1)
    gap = distance.min()
    step = moved[0, 0] - ref[0, 0]
    # along the line to a nearest sample (any of several at the same distance), min(gap,
    # v·(t − t_f)) long
    assert np.linalg.norm(step) == pytest.approx(min(gap, speed * late), rel=1e-9, abs=1e-12)
    nearest = SAMPLES[distance <= gap * (1 + 1e-12)] - ref[0, 0]
    cross = step[0] * nearest[:, 1] - step[1] * nearest[:, 0]
    assert np.abs(cross).min() <= 1e-9 * max(1.0, gap**2)


def test_only_candidates_outside_after_tf_are_stranded():
    rule = RejoinRule([DISC, DISC], [SAMPLES, SAMPLES])
    ref = np.array([[[5.0, 0.0], [0.2, 0.1]], [[5.0, 0.0], [5.0, 5.0]]])
    candidates = np.array([[True, True], [False, True]])
    assert not rule.stranded(ref, candidates, np.array([0.0, -1.0])).any()  # before t_f
    got = rule.stranded(ref, candidates, np.array([1.0, 0.0]))  # swarm 1 exactly at t_f
    np.testing.assert_array_equal(got, [[True, False], [False, False]])
    got = rule.stranded(ref, candidates, np.array([1.0, 2.0]))
    np.testing.assert_array_equal(got, [[True, False], [False, True]])


def test_bad_rules_are_refused():
    with pytest.raises(ValueError, match="equally many"):
        RejoinRule([DISC], [SAMPLES, SAMPLES])
    with pytest.raises(ValueError, match=r"targets\[0\] must be a non-empty \(M, 2\)"):
        RejoinRule([DISC], [np.zeros((4, 3))])
    with pytest.raises(ValueError, match="rejoin speed must be finite and > 0"):
        RejoinRule([DISC], [SAMPLES], 0.0)
    with pytest.raises(ValueError, match="rejoin_speed must be finite and >= 0"):
        EnvConfig(rejoin_speed=-1.0)
    with pytest.raises(ValueError, match="rejoin_speed must be a number"):
        EpisodeConfig(rejoin_speed="fast")  # type: ignore[arg-type]


def _flight(rejoin_speed: float, faults: list[str]) -> np.ndarray:
    scen = make_scenario("small", seed=3)
    # the env's physics: the reference held over each 0.1 s period, as the rule holds it
    sim = SimConfig(control_period=0.1, reference="hold")
    config = EpisodeConfig(sim=sim, rejoin_speed=rejoin_speed, uncooperative_awareness="unknown")
    episode = Episode([scen], config, faults=faults, rngs=[np.random.default_rng(3)])
    return episode.run(25.0).positions


def test_without_faults_the_world_rule_changes_nothing_bit_for_bit():
    np.testing.assert_array_equal(_flight(0.0, []), _flight(REJOIN_SPEED, []))


def test_the_world_rule_brings_stranded_agents_into_the_zone():
    # small, formations 0-7, 20 % static faults the DNN is not told of: the DNN strands
    # agents of three formations; with the rule in the world every scored agent converges
    seeds = range(8)
    plain, rejoin = (
        evaluate(
            "small",
            ["dnn"],
            seeds,
            faults=["static:0.2:unknown"],
            env_kwargs={"rejoin_speed": speed},
        )
        for speed in (0.0, REJOIN_SPEED)
    )
    assert min(r["rate"] for r in plain) < 0.9
    assert all(r["rate"] == 1.0 for r in rejoin)
    # agents brought back also cover: the Lloyd cost is no worse on any formation
    for a, b in zip(plain, rejoin, strict=True):
        assert b["coverage"] <= a["coverage"] + 1e-9


def test_batch_reference_is_the_rule_applied_to_the_dnn_reference():
    config = EnvConfig(scenario="small", rejoin_speed=REJOIN_SPEED, tf=2.0, mission_time=6.0)
    batch = SwarmBatch(config, 2)
    batch.reset(
        [4, 5],
        [{"faults": ["static:0.3@0.5:unknown"], "formation_seed": s} for s in (4, 5)],
    )
    episode, moved = batch.running(), 0
    rule = RejoinRule([s.zone for s in batch.scenarios], [s.targets for s in batch.scenarios])
    while batch.step_count < batch.max_cycles:
        dnn, world = batch.dnn_reference(), batch.reference()
        late = batch.time - np.array([net.tf for net in episode.networks])
        stranded = rule.stranded(dnn[..., :2], episode.roles() == Role.COOPERATIVE, late)
        np.testing.assert_array_equal(world[..., :2], rule.set_points(dnn, stranded, late))
        np.testing.assert_array_equal(world[..., 2], dnn[..., 2])
        moved += int(stranded.sum())
        batch.step(np.zeros((2, batch.n_agents, 2)))
    assert moved > 0


def test_the_teacher_asks_the_same_in_a_world_that_rejoins():
    rows = [
        evaluate(
            "small",
            ["dnn-lloyd-rejoin"],
            [2, 6],
            faults=["static:0.2:unknown"],
            env_kwargs={"rejoin_speed": speed},
        )
        for speed in (0.0, REJOIN_SPEED)
    ]
    for a, b in zip(*rows, strict=True):
        assert (a["rate"], a["coverage"], a["w2"]) == (b["rate"], b["coverage"], b["w2"])
