"""DAgger (agents.dagger): distilling a teacher into the shared policy actually learns."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import small_train_args

from agents.dagger import DaggerArgs, dagger, teacher_dataset
from agents.train import SB3Policy, TrainArgs, embed_env_config, train
from baselines.harness import evaluate, summarize
from baselines.policies import make_policy
from swarm_cover_env.env import SwarmCoverEnv

HELD_OUT = list(range(200, 206))  # formations no training round flies


def _scored(model, args, tmp_path, name):
    path = tmp_path / f"{name}.zip"
    model.save(path)
    embed_env_config(path, args.env_config())
    policy = SB3Policy(path)
    rows = evaluate("small", ["dnn", policy], HELD_OUT, env_kwargs=policy.env_overrides)
    return policy, summarize(rows)


@pytest.mark.slow
def test_dagger_of_the_dnn_in_offset_mode_reaches_its_rate_and_starts_agents_at_rest(tmp_path):
    args = DaggerArgs(teacher="dnn", action_mode="offset", rounds=3, episodes_per_round=4)
    model, history = dagger(args)
    assert [h["round"] for h in history] == [0, 1, 2]
    assert history[-1]["samples"] > history[0]["samples"]  # the dataset aggregates
    policy, stats = _scored(model, args, tmp_path, "dagger_dnn")
    assert stats[policy.name]["rate"]["mean"] >= stats["dnn"]["rate"]["mean"] - 0.05
    # Behaviour cloning's failure mode: agents at rest must still be told to move. Over the
    # first 5 s the learned policy moves them about as far as the DNN does (a "keep doing what
    # you do" policy would leave them at rest).
    env = SwarmCoverEnv(**policy.env_overrides, scenario="small")

    def moved_by(actor) -> float:
        obs, infos = env.reset(seed=HELD_OUT[0], options={"formation_seed": HELD_OUT[0]})
        start = env.agent_positions()
        actor.reset(env, HELD_OUT[0])
        for _ in range(50):
            obs, _, _, _, infos = env.step(actor.act(obs, infos))
        return float(
            np.median(np.linalg.norm(env.agent_positions() - start, axis=1)[env.controlled])
        )

    learned, reference = moved_by(policy), moved_by(make_policy("dnn"))
    assert reference > 0.2 and learned > 0.7 * reference, (learned, reference)


@pytest.mark.slow
def test_dagger_of_a_local_teacher_lowers_the_coverage_cost(tmp_path):
    args = DaggerArgs(teacher="dnn-lloyd", action_mode="residual", rounds=3, episodes_per_round=4)
    model, _ = dagger(args)
    policy, stats = _scored(model, args, tmp_path, "dagger_lloyd")
    learned, dnn = stats[policy.name], stats["dnn"]
    assert learned["rate"]["mean"] >= dnn["rate"]["mean"] - 0.05
    assert learned["coverage"]["mean"] < 0.95 * dnn["coverage"]["mean"]


def test_teacher_dataset_labels_every_controlled_agent():
    env = SwarmCoverEnv(scenario="small", mission_time=2.0)
    x, y = teacher_dataset(env, make_policy("dnn"), None, seed=3)
    steps = round(2.0 / env.config.control_period)
    assert x.shape == (steps * int(env.controlled.sum()), env.obs_dim)
    assert y.shape == (len(x), env.dim) and np.all(np.abs(y) <= 1.0)
    teacher_dataset(env, make_policy("dnn"), None, seed=3, faults=["static:2"])
    assert len(env.faults.agents) == 2  # the episode flew the faults asked for
    teacher_dataset(env, make_policy("dnn"), None, seed=3)
    assert len(env.faults.agents) == 0  # and the env's own (none) otherwise
    with pytest.raises(ValueError, match="teacher"):
        DaggerArgs(teacher="oracle")
    with pytest.raises(ValueError, match="rounds"):
        DaggerArgs(rounds=0)


def test_train_with_a_teacher_distils_then_fine_tunes(tmp_path):
    args = small_train_args(
        tmp_path,
        timesteps=256,
        checkpoint_every=128,
        teacher="dnn-lloyd",
        dagger_rounds=1,
        dagger_episodes=1,
        env={"mission_time": 5.0},
    )
    summary = train(args)
    history = json.loads((args.run_dir / "dagger.json").read_text())
    assert history[0]["samples"] > 0 and summary["timesteps"] >= 256
    with pytest.raises(ValueError, match="teacher"):
        TrainArgs(teacher="oracle")
