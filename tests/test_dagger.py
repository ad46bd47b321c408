"""DAgger (agents.dagger): distilling a teacher into the shared policy actually learns."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import small_train_args

from agents.dagger import DaggerArgs, dagger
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


def test_teacher_batch_labels_every_controlled_agent_as_episodes_one_by_one():
    from agents.dagger import teacher_batch
    from swarm_cover_env.config import EnvConfig

    config = EnvConfig(scenario="small", mission_time=2.0)
    env = SwarmCoverEnv(config=config)
    env.reset(seed=3, options={"formation_seed": 3})
    x, y = teacher_batch(config, make_policy("dnn"), None, [3])
    steps = round(2.0 / config.control_period)
    assert x.shape == (steps * int(env.controlled.sum()), env.obs_dim)
    assert y.shape == (len(x), env.dim) and np.all(np.abs(y) <= 1.0)
    # one batch of three episodes (different faults) equals the three flown one after another
    faults = [["static:2"], None, ["crash:1@0.5"]]
    seeds = [3, 4, 5]
    for teacher in ("dnn", "dnn-lloyd-rejoin"):
        together = teacher_batch(config, make_policy(teacher), None, seeds, faults)
        alone = [teacher_batch(config, make_policy(teacher), None, [s], [f])
                 for s, f in zip(seeds, faults, strict=True)]  # fmt: skip
        np.testing.assert_array_equal(together[0], np.concatenate([a[0] for a in alone]))
        np.testing.assert_array_equal(together[1], np.concatenate([a[1] for a in alone]))
    # a learner flies the controlled agents (here: hold still), the teacher still labels
    held = teacher_batch(config, make_policy("dnn"), lambda o: np.zeros((len(o), 2)), [3])
    assert held[0].shape == x.shape and not np.array_equal(held[0], x)
    first = int(env.controlled.sum())  # the first step starts from the same state
    np.testing.assert_array_equal(held[1][:first], y[:first])
    with pytest.raises(ValueError, match="faults has 1 entries for 2 seeds"):
        teacher_batch(config, make_policy("dnn"), None, [1, 2], [None])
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
