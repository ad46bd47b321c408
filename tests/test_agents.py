"""Training entry point: runs, checkpoints, resumes; the trained model plugs into eval."""

from __future__ import annotations

import json

import pytest
from conftest import run_cli, small_train_args

from agents.loading import load_policy as make_policy
from agents.train import TrainArgs, train


def test_train_checkpoints_and_resume(tmp_path):
    args = small_train_args(tmp_path, timesteps=1500, checkpoint_every=500)
    summary = train(args)
    run = args.run_dir
    assert (run / "progress.csv").exists() and (run / "args.json").exists()
    assert len(list(run.glob("model_*_steps.zip"))) >= 2
    assert 0.0 <= summary["learned_rate"] <= 1.0 and summary["dnn_rate"] == 1.0
    first = summary["timesteps"]
    resumed = train(
        small_train_args(tmp_path, timesteps=first + 1000, checkpoint_every=500, resume=True)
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
    with pytest.raises(ValueError, match="found nothing there"):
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
        "logger": "tensorboard",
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
    # the TensorBoard events hold the CSV's rows, each step once, across both resumes
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    logged = [e.step for e in events.Scalars("time/fps")]
    assert logged == steps
    saved = json.loads((run / "args.json").read_text())
    assert saved["timesteps"] == 600  # the first run's arguments are kept
    with pytest.raises(ValueError, match="n_envs was 1"):
        train(TrainArgs(timesteps=5000, resume=True, **{**base, "n_envs": 2}))


def test_residual_model_round_trip_and_dnn_preserving_start(tmp_path):
    from baselines.harness import run_episode
    from swarm_cover_env.env import SwarmCoverEnv

    args = small_train_args(
        tmp_path,
        timesteps=256,
        checkpoint_every=128,
        env={"reward": {"coverage": 3.0}, "observation": {"k_neighbors": 2}},
    )
    summary = train(args)
    assert summary["action_mode"] == "residual"
    # The saved archive carries the EnvConfig; evaluation rebuilds that world.
    policy = make_policy(f"sb3:{summary['model']}")
    config = policy.env_config
    assert config.action.mode == "residual" and config.reward.coverage == 3.0
    assert config.observation.k_neighbors == 2
    assert policy.env_overrides["action"].mode == "residual"
    for checkpoint in args.run_dir.glob("model_*_steps.zip"):
        assert make_policy(f"sb3:{checkpoint}").env_config == config
    # A DNN-preserving start: with zero mean actions the policy flies the DNN exactly.
    fresh = small_train_args(tmp_path / "fresh", timesteps=1, checkpoint_every=1)
    from stable_baselines3 import PPO

    from agents.common import dnn_preserving_start
    from swarm_cover_env.vector import SwarmCoverVecEnv

    vec = SwarmCoverVecEnv(n_envs=1, seed=0, config=fresh.env_config())
    model = PPO("MlpPolicy", vec, seed=0, n_steps=8, batch_size=8)
    dnn_preserving_start(model, -2.0)
    path = tmp_path / "untrained.zip"
    model.save(path)
    from agents.train import embed_env_config

    embed_env_config(path, fresh.env_config())
    untrained = make_policy(f"sb3:{path}")
    env = SwarmCoverEnv(scenario="small", **untrained.env_overrides)
    learned = run_episode(env, untrained, 7)
    dnn = run_episode(env, make_policy("dnn"), 7)
    for key in ("rate", "coverage", "min_separation", "path_length"):
        assert learned[key] == dnn[key], key


def test_vecenv_reports_episode_statistics_and_training_logs_them(tmp_path):
    import numpy as np

    from swarm_cover_env.vector import SwarmCoverVecEnv

    vec = SwarmCoverVecEnv(n_envs=2, seed=0, scenario="small", mission_time=1.0)
    vec.reset()
    episodes, total = [], np.zeros(vec.num_envs)
    for _ in range(10):
        _, rewards, dones, infos = vec.step(np.zeros((vec.num_envs, 2)))
        total += rewards
        for slot, (done, info) in enumerate(zip(dones, infos, strict=True)):
            if done:
                episodes.append(info["episode"])
                assert info["episode"]["r"] == pytest.approx(total[slot], abs=1e-5)
                total[slot] = 0.0
    assert len(episodes) == vec.num_envs
    assert all(e["l"] == 10 and 0 <= e["rate"] <= 1 and e["coverage"] > 0 for e in episodes)
    summary = train(
        small_train_args(tmp_path, timesteps=1200, checkpoint_every=600, env={"mission_time": 5.0})
    )
    import csv

    run = TrainArgs(scenario="small", out=str(tmp_path)).run_dir
    rows = list(csv.DictReader((run / "progress.csv").read_text().splitlines()))
    for key in ("rollout/ep_rew_mean", "rollout/ep_rate_mean", "rollout/ep_coverage_mean"):
        assert any(r.get(key) for r in rows), key
    assert summary["learning_curve"] and (run / "learning_curve.png").stat().st_size > 5000


def test_train_cli_env_settings_are_checked(tmp_path):
    proc = run_cli("train", "small", "--env", '{"leaders": "fly"}', "--out", str(tmp_path))
    assert proc.returncode == 2 and "leaders" in proc.stderr
    proc = run_cli("train", "small", "--env", "[1]", "--out", str(tmp_path))
    assert proc.returncode == 2 and "JSON object" in proc.stderr
    proc = run_cli("train", "small", "--env", '{"colour": 1}', "--out", str(tmp_path))
    assert proc.returncode == 2 and "colour" in proc.stderr


def test_observation_normalization_is_fitted_saved_and_restored(tmp_path):
    # SB3 at parity with MAPPO: the statistics are fitted once (on the teacher's round 0, or
    # on DNN episodes without a teacher), frozen, saved in the archive with the weights and
    # restored by sb3: loading through the allow-list; the DNN-preserving start survives.
    import numpy as np
    import torch

    from agents.dagger import teacher_batch
    from agents.sb3_features import NormalizedFeatures
    from baselines.harness import run_episode
    from baselines.policies import make_policy as scripted
    from swarm_cover_env.env import SwarmCoverEnv

    env_fields = {"mission_time": 3.0}
    taught = small_train_args(
        tmp_path / "taught",
        timesteps=64,
        teacher="dnn-lloyd",
        dagger_rounds=1,
        dagger_episodes=2,
        env=env_fields,
    )
    summary = train(taught)
    policy = make_policy(f"sb3:{summary['model']}")
    features = policy.model.policy.features_extractor
    assert isinstance(features, NormalizedFeatures) and bool(features.fitted)
    # the statistics are round 0's teacher episodes (DAgger's formations 5000 and 5001),
    # frozen by PPO
    x, _ = teacher_batch(taught.env_config(), scripted("dnn-lloyd"), None, [5000, 5001])
    np.testing.assert_allclose(features.mean.numpy(), x.mean(axis=0), rtol=1e-5, atol=1e-6)
    spread = np.where(x.std(axis=0, ddof=1) > 1e-8, x.std(axis=0, ddof=1), 1.0)
    np.testing.assert_allclose(features.std.numpy(), spread, rtol=1e-4, atol=1e-7)
    obs = torch.as_tensor(x[:5])
    np.testing.assert_allclose(
        features(obs).numpy(), np.clip((x[:5] - x.mean(axis=0)) / spread, -10, 10), atol=1e-4
    )
    # without a teacher: fitted on DNN episodes; the untrained policy still flies the DNN
    fresh = small_train_args(tmp_path / "fresh", timesteps=1, checkpoint_every=1, env=env_fields)
    summary = train(fresh)
    assert bool(make_policy(f"sb3:{summary['model']}").model.policy.features_extractor.fitted)
    plain = small_train_args(
        tmp_path / "plain", timesteps=1, observation_norm=False, env=env_fields
    )
    summary = train(plain)
    extractor = make_policy(f"sb3:{summary['model']}").model.policy.features_extractor
    assert not isinstance(extractor, NormalizedFeatures)
    # a normalizing policy from the DNN-preserving start flies the DNN exactly, saved and loaded
    from stable_baselines3 import PPO

    from agents.common import dnn_preserving_start
    from agents.sb3_features import fit_observation_statistics
    from agents.train import _algo_kwargs, embed_env_config
    from swarm_cover_env.vector import SwarmCoverVecEnv

    vec = SwarmCoverVecEnv(n_envs=1, seed=0, config=fresh.env_config())
    model = PPO("MlpPolicy", vec, **_algo_kwargs(fresh, vec.num_envs))
    dnn_preserving_start(model, -2.0)
    fit_observation_statistics(model, x)
    path = tmp_path / "normalized.zip"
    model.save(path)
    embed_env_config(path, fresh.env_config())
    loaded = make_policy(f"sb3:{path}")
    torch.testing.assert_close(loaded.model.policy.features_extractor.mean, features.mean)
    env = SwarmCoverEnv(scenario="small", **loaded.env_overrides)
    learned, dnn = run_episode(env, loaded, 3), run_episode(env, scripted("dnn"), 3)
    for key in ("rate", "coverage", "min_separation", "path_length"):
        assert learned[key] == dnn[key], key


def test_sb3_fault_mix_is_cycled_over_swarms_and_dagger_episodes(tmp_path):
    from agents.dagger import DaggerArgs

    args = small_train_args(tmp_path, n_envs=3, fault_mix=("none", "static:1:unknown"))
    assert args.swarm_options() == [
        {"faults": []},
        {"faults": ["static:1:unknown"]},
        {"faults": []},
    ]
    assert small_train_args(tmp_path).swarm_options() is None
    with pytest.raises(ValueError, match=r"fault_mix\[1\]: FaultSpec.mode"):
        small_train_args(tmp_path, fault_mix=("none", "melt:1"))
    with pytest.raises(ValueError, match=r"fault_mix\[0\]"):
        DaggerArgs(fault_mix=("melt:1",))
    for bad, message in [
        ({"n_steps": -1}, "n_steps must be >= 0"),
        ({"hidden": ()}, "hidden must be positive"),
        ({"learning_rate": float("nan")}, "learning_rate must be > 0"),
    ]:
        with pytest.raises(ValueError, match=message):
            small_train_args(tmp_path, **bad)


def test_training_formations_stay_clear_of_every_evaluation_seed(tmp_path, monkeypatch):
    # DAgger flies MAPPO's DAgger formations (5000 + ...), PPO's first episodes 10000 + b
    # (not SB3's seed + slot index), later ones seeds drawn at or above 10^6; the statistics
    # without a teacher come from DNN episodes 20000 + e. Only the final comparison flies the
    # held-out seeds.
    from swarm_cover_env.batch import SwarmBatch

    flown: list[int] = []
    original = SwarmBatch.reset

    def recording(self, seeds=None, options=None):
        flown.extend(int(s) for s in (seeds or []) if s is not None)
        return original(self, seeds, options)

    monkeypatch.setattr(SwarmBatch, "reset", recording)
    env_fields = {"mission_time": 1.0}
    for extra in ({"teacher": "dnn-lloyd", "dagger_rounds": 2, "dagger_episodes": 2}, {}):
        flown.clear()
        args = small_train_args(
            tmp_path / str(len(extra)), n_envs=2, timesteps=700, env=env_fields, **extra
        )
        train(args)
        training = [s for s in flown if s not in args.eval_seeds]
        assert {10_000, 10_001} <= set(training)
        assert any(s >= 1_000_000 for s in training)  # the episodes after the first
        assert min(training) >= 5_000, sorted(training)[:5]
        if extra:
            assert {5_000, 5_001, 5_002, 5_003} <= set(training)
        else:
            assert {20_000, 20_001} <= set(training)


def test_observation_statistics_refuse_bad_samples():
    import gymnasium
    import numpy as np

    from agents.sb3_features import NormalizedFeatures

    features = NormalizedFeatures(gymnasium.spaces.Box(-1, 1, (3,), np.float32))
    for bad, message in [
        (np.zeros((1, 3)), r"needs \(S >= 2, 3\) observations, got \(1, 3\)"),
        (np.zeros((4, 2)), r"got \(4, 2\)"),
        (np.array([[0.0, np.nan, 1.0], [1.0, 2.0, 3.0]]), "NaN or infinity"),
    ]:
        with pytest.raises(ValueError, match=message):
            features.fit(bad)
    assert not bool(features.fitted)  # a refused fit leaves the identity
    with pytest.raises(ValueError, match="1-D Box"):
        NormalizedFeatures(gymnasium.spaces.Box(-1, 1, (2, 3), np.float32))


def test_init_from_starts_a_fresh_sb3_run_from_a_saved_policy(tmp_path):
    import torch

    env_fields = {"mission_time": 2.0}
    first = train(small_train_args(tmp_path / "a", timesteps=64, env=env_fields))
    source = make_policy(f"sb3:{first['model']}").model.policy.state_dict()
    # a learning rate that moves nothing: the fresh run must begin where the source ended
    warm = small_train_args(
        tmp_path / "b",
        timesteps=64,
        init_from=first["model"],
        learning_rate=1e-30,
        env={**env_fields, "rejoin_speed": 4.0},
    )
    summary = train(warm)
    after = make_policy(f"sb3:{summary['model']}").model.policy.state_dict()
    assert set(after) == set(source)
    for name, tensor in source.items():
        torch.testing.assert_close(after[name], tensor, rtol=0, atol=1e-20, msg=name)
    assert bool(after["features_extractor.fitted"])  # statistics kept, not refitted
    with pytest.raises(ValueError, match="other layers than this run's --hidden"):
        train(
            small_train_args(
                tmp_path / "c", timesteps=64, init_from=first["model"], hidden=(8,), env=env_fields
            )
        )
    with pytest.raises(ValueError, match="give teacher or init_from"):
        TrainArgs(teacher="dnn-lloyd", init_from=first["model"])
