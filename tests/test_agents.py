"""Training entry point: runs, checkpoints, resumes; the trained model plugs into eval."""

from __future__ import annotations

import json

import pytest
from conftest import run_cli

from agents.train import TrainArgs, train
from agents.train import load_policy as make_policy


def test_train_checkpoints_and_resume(tmp_path):
    args = TrainArgs(
        scenario="small",
        timesteps=1500,
        n_envs=1,
        checkpoint_every=500,
        out=str(tmp_path),
        eval_seeds=(100,),
    )
    summary = train(args)
    run = args.run_dir
    assert (run / "progress.csv").exists() and (run / "args.json").exists()
    assert len(list(run.glob("model_*_steps.zip"))) >= 2
    assert 0.0 <= summary["learned_rate"] <= 1.0 and summary["dnn_rate"] == 1.0
    first = summary["timesteps"]
    resumed = train(
        TrainArgs(
            scenario="small",
            timesteps=first + 1000,
            n_envs=1,
            checkpoint_every=500,
            out=str(tmp_path),
            resume=True,
            eval_seeds=(100,),
        )
    )
    assert resumed["timesteps"] > first
    saved = json.loads((run / "summary.json").read_text())
    assert saved["timesteps"] == resumed["timesteps"]
    policy = make_policy(f"sb3:{resumed['model']}")
    assert policy.name.startswith("sb3:")


def test_train_errors(tmp_path):
    with pytest.raises(ValueError, match="no checkpoint"):
        train(TrainArgs(out=str(tmp_path), resume=True, timesteps=10))
    with pytest.raises(ValueError, match="algo"):
        TrainArgs(algo="dqn")
    with pytest.raises(ValueError, match="no model file"):
        make_policy("sb3:/nonexistent.zip")
    proc = run_cli("train", "small", "--timesteps", "0", timeout=300)
    assert proc.returncode != 0 and "timesteps" in proc.stderr


def _progress_steps(path):
    import csv

    with path.open() as handle:
        rows = list(csv.DictReader(handle))
    return [int(float(r["time/total_timesteps"])) for r in rows]


def test_resumed_twice_keeps_one_continuous_log_and_refuses_changed_arguments(tmp_path):
    base = {
        "scenario": "small",
        "n_envs": 1,
        "checkpoint_every": 256,
        "out": str(tmp_path),
        "eval_seeds": (100,),
    }
    first = train(TrainArgs(timesteps=600, **base))
    run = TrainArgs(**base).run_dir
    log = run / "progress.csv"
    steps_first = _progress_steps(log)
    assert steps_first, "the first run logged nothing"
    second = train(TrainArgs(timesteps=first["timesteps"] + 500, resume=True, **base))
    third = train(TrainArgs(timesteps=second["timesteps"] + 500, resume=True, **base))
    steps = _progress_steps(log)
    assert steps == sorted(set(steps)), "rows repeated or out of order"
    assert set(steps_first) <= set(steps) and steps[-1] <= third["timesteps"]
    assert len(steps) > len(steps_first)
    saved = json.loads((run / "args.json").read_text())
    assert saved["timesteps"] == 600  # the first run's arguments are kept
    with pytest.raises(ValueError, match="n_envs was 1"):
        train(TrainArgs(timesteps=5000, resume=True, **{**base, "n_envs": 2}))
