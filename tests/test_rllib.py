"""agents/rllib_ppo.py: RLlib PPO with parameter sharing over RLlib's PettingZoo wrapper.

Needs ``pip install -e ".[rllib]"`` (ray[rllib] pins gymnasium 1.2.2). CI runs this file in a
second step after installing it, so the main suite runs on the newest gymnasium.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray.rllib", reason="RLlib is not installed: pip install -e '.[rllib]'")

from agents.loading import load_policy
from agents.rllib_ppo import RLlibPolicy, train_rllib
from tests.conftest import run_cli

TINY = {
    "env": {"mission_time": 2.0},  # 20 steps of 20 agents: one episode per 400 agent steps
    "train_batch_size": 400,
    "minibatch_size": 100,
    "num_epochs": 1,
}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One iteration, then a resumed second one in the same directory."""
    import ray

    out = tmp_path_factory.mktemp("rllib")
    try:
        first = train_rllib(out, iterations=1, logger="tensorboard", **TINY)
        second = train_rllib(out, iterations=2, logger="tensorboard", **TINY)
    finally:
        ray.shutdown()
    return out, first, second


def test_training_saves_a_checkpoint_with_its_env_config_and_resumes(trained):
    out, first, second = trained
    checkpoint = Path(second["checkpoint"])
    config = json.loads((checkpoint / "swarm_cover_env_config.json").read_text())
    assert config["action"]["mode"] == "residual" and config["mission_time"] == 2.0
    rows = [json.loads(line) for line in (out / "progress.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]  # one continuous log over the resume
    assert first["agent_steps"] == 400 and second["agent_steps"] == 800
    assert [r["agent_steps"] for r in rows] == [400, 800]
    assert all(isinstance(r["episode_return_mean"], float) for r in rows)
    # the TensorBoard events hold the same rows, each iteration once across the resume
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    points = events.Scalars("agent_steps")
    assert [(e.step, e.value) for e in points] == [(1, 400.0), (2, 800.0)]


def test_resume_refuses_a_different_env(trained):
    out, _, _ = trained
    with pytest.raises(ValueError, match=r"EnvConfig .* differs"):
        train_rllib(out, iterations=3, **{**TINY, "env": {"mission_time": 3.0}})


def test_checkpoint_evaluates_in_the_cli(trained, tmp_path):
    _, _, second = trained
    report = tmp_path / "eval.json"
    proc = run_cli(
        "eval",
        "small",
        "--policies",
        f"dnn,rllib:{second['checkpoint']}",
        "--seeds",
        "5",
        "--json",
        str(report),
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(report.read_text())
    assert data["policies"] == ["dnn", "rllib:checkpoint"]
    row = next(r for r in data["episodes"] if r["policy"] == "rllib:checkpoint")
    assert 0.0 <= row["rate"] <= 1.0


def test_safe_loading_builds_the_module_rllib_would_and_refuses_a_planted_payload(
    trained, tmp_path
):
    import pickle
    import shutil

    import numpy as np
    import torch

    from agents.model_pickles import UnsafeModelError, load_rllib_module

    _, _, second = trained
    checkpoint = Path(second["checkpoint"])
    safe = load_rllib_module(checkpoint)
    trusted = load_rllib_module(checkpoint, trust=True)  # RLlib's own from_checkpoint
    obs = torch.as_tensor(
        np.random.default_rng(0).normal(size=(6, safe.observation_space.shape[0])),
        dtype=torch.float32,
    )
    with torch.no_grad():
        ours = safe.forward_inference({"obs": obs})["action_dist_inputs"]
        theirs = trusted.forward_inference({"obs": obs})["action_dist_inputs"]
    assert torch.equal(ours, theirs)

    class Touch:
        def __reduce__(self):
            return (open, (str(tmp_path / "pwned"), "w"))

    copy = tmp_path / "copy"
    shutil.copytree(checkpoint, copy)
    module = copy / "learner_group" / "learner" / "rl_module" / "shared"
    info = pickle.loads((module / "class_and_ctor_args.pkl").read_bytes())
    info["ctor_args_and_kwargs"][1]["model_config"] = Touch()  # deep inside legitimate data
    (module / "class_and_ctor_args.pkl").write_bytes(pickle.dumps(info))
    with pytest.raises(UnsafeModelError, match="not on the allow-list"):
        load_policy(f"rllib:{copy}")
    assert not (tmp_path / "pwned").exists()


def test_policy_refuses_a_directory_that_is_not_a_checkpoint(tmp_path):
    with pytest.raises(ValueError, match=r"not a checkpoint of agents\.rllib_ppo"):
        RLlibPolicy(tmp_path)
    with pytest.raises(ValueError, match="policy 'rllib:"):
        load_policy(f"rllib:{tmp_path}")


def test_documented_rllib_block_runs(tmp_path):
    page = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", page, flags=re.S) if "rllib" in b]
    assert blocks, "the training page shows the RLlib example"
    for block in blocks:
        proc = subprocess.run(
            [sys.executable, "-c", block],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=600,
            check=False,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]


def test_training_runs_with_crash_faults_and_the_crashed_agents_leave(tmp_path):
    """RLlib's multi-agent episodes take agents that terminate mid-episode (crashes)."""
    import ray

    crash = {**TINY, "env": {"mission_time": 2.0, "faults": ["crash:3@0.5"]}}
    try:
        result = train_rllib(tmp_path / "crash", iterations=2, **crash)
    finally:
        ray.shutdown()
    rows = [
        json.loads(line)
        for line in (tmp_path / "crash" / "progress.jsonl").read_text().splitlines()
    ]
    assert [r["iteration"] for r in rows] == [1, 2]
    # the crashed agents leave their episodes: fewer agent steps than 20 per env step
    assert 0 < rows[-1]["agent_steps"] < 20 * rows[-1]["env_steps"]
    policy = load_policy(f"rllib:{result['checkpoint']}")
    assert policy.name.startswith("rllib:")
