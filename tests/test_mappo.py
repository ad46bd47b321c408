"""agents/mappo.py: MAPPO/IPPO on TorchRL over the batched env, its checkpoints and its policy."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("torchrl", reason="torchrl is not installed: pip install -e '.[torchrl]'")

import torch

from agents.loading import load_policy
from agents.mappo import (
    MappoArgs,
    TorchRLPolicy,
    _build_critic,
    _checkpoint,
    _save,
    _split_critic,
    build_actor,
    load_checkpoint,
    parse_scenario_entry,
    train_mappo,
)
from baselines.harness import run_episode
from swarm_cover_env.env import SwarmCoverEnv
from tests.conftest import run_cli

# Short episodes keep a run to seconds: 2 swarms × 20 steps per iteration.
TINY = {"n_envs": 2, "env": {"mission_time": 2.0}, "minibatch_size": 64, "eval_seeds": (7,)}


def _rows(path):
    return list(csv.DictReader(path.read_text().splitlines()))


def test_args_refuse_bad_values():
    with pytest.raises(ValueError, match="critic must be 'mappo' or 'ippo'"):
        MappoArgs(critic="qmix")
    with pytest.raises(ValueError, match="n_envs must be >= 1"):
        MappoArgs(n_envs=0)
    with pytest.raises(ValueError, match="gamma"):
        MappoArgs(gamma=1.5)
    with pytest.raises(ValueError, match="lr=nan"):
        MappoArgs(lr=float("nan"))
    with pytest.raises(ValueError, match="clip_epsilon must be > 0"):
        MappoArgs(clip_epsilon=float("nan"))
    with pytest.raises(ValueError, match="finite log_std_init"):
        MappoArgs(log_std_init=float("inf"))
    with pytest.raises(TypeError, match=r"unknown EnvConfig field\(s\) \['warp_speed'\]"):
        MappoArgs(env={"warp_speed": 9})


def test_formation_seeds_are_disjoint_across_iterations_and_from_evaluation():
    args = MappoArgs(n_envs=4)
    seen = [s for k in range(50) for s in args.formation_seeds(k)]
    assert len(set(seen)) == len(seen)
    assert min(seen) >= 10_000  # evaluation seeds (0-999) are never trained on
    assert not set(seen) & set(MappoArgs(n_envs=4, seed=1).formation_seeds(0))


def test_untrained_actor_is_exactly_the_dnn_in_residual_mode(tmp_path):
    actor = build_actor(40, 2, (16, 16), -2.0)
    loc, scale = actor(torch.randn(5, 40) * 100)
    assert torch.equal(loc, torch.zeros(5, 2))
    assert torch.allclose(scale, torch.full((5, 2), float(np.exp(-2.0))))
    args = MappoArgs(scenario="small", hidden=(16, 16), out=str(tmp_path))
    critic = torch.nn.Linear(1, 1)
    nets = {"actor": actor, "critic": critic, "optimizer": torch.optim.Adam(critic.parameters())}
    path = tmp_path / "untrained.pt"
    dims = {"obs": 40, "act": 2, "state": 162}
    _save(path, _checkpoint(args, args.env_config(), dims, nets, 0))
    policy = load_policy(f"torchrl:{path}")
    assert isinstance(policy, TorchRLPolicy) and policy.name == "torchrl:untrained.pt"
    assert policy.env_config.action.mode == "residual"
    env = SwarmCoverEnv(scenario="small", **policy.env_overrides)
    learned = run_episode(env, policy, 7)
    dnn = run_episode(env, load_policy("dnn"), 7)
    for key in ("rate", "coverage", "min_separation", "path_length"):
        assert learned[key] == dnn[key], key


@pytest.mark.parametrize("critic", ["mappo", "ippo"])
def test_training_writes_log_checkpoints_curve_and_summary(tmp_path, critic):
    args = MappoArgs(critic=critic, iterations=2, out=str(tmp_path), **TINY)
    summary = train_mappo(args, progress=False)
    run = args.run_dir
    assert run.name == f"small__{critic}__s0"
    rows = _rows(run / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    # 11 controlled agents × 2 swarms × 20 steps per iteration
    assert [int(r["agent_transitions"]) for r in rows] == [440, 880]
    for row in rows:
        assert 0.0 <= float(row["ep_rate_mean"]) <= 1.0
        assert np.isfinite(float(row["loss_critic"]))
    assert (run / "learning_curve.png").stat().st_size > 0
    assert sorted(p.name for p in run.glob("*.pt")) == ["checkpoint_00002.pt", "policy.pt"]
    data = load_checkpoint(run / "policy.pt")
    assert data["iteration"] == 2 and data["args"]["critic"] == critic
    assert json.loads((run / "summary.json").read_text()) == summary
    assert 0.0 <= summary["learned_rate"] <= 1.0 and 0.0 <= summary["dnn_rate"] <= 1.0
    # The normalizer was fitted on the first rollout (not the identity any more).
    actor = build_actor(data["dims"]["obs"], data["dims"]["act"], args.hidden, -2.0)
    actor.load_state_dict(data["actor"])
    assert not torch.equal(actor.normalize.std, torch.ones_like(actor.normalize.std))


def test_resume_repeats_the_uninterrupted_run_exactly(tmp_path):
    whole = MappoArgs(iterations=3, checkpoint_every=1, out=str(tmp_path / "a"), **TINY)
    train_mappo(whole, progress=False)
    first = MappoArgs(iterations=2, checkpoint_every=1, out=str(tmp_path / "b"), **TINY)
    train_mappo(first, progress=False)
    resumed = MappoArgs(
        iterations=3, checkpoint_every=1, resume=True, out=str(tmp_path / "b"), **TINY
    )
    train_mappo(resumed, progress=False)
    a = load_checkpoint(whole.run_dir / "policy.pt")
    b = load_checkpoint(resumed.run_dir / "policy.pt")
    for name, tensor in a["actor"].items():
        assert torch.equal(tensor, b["actor"][name]), name
    rows_a, rows_b = _rows(whole.run_dir / "progress.csv"), _rows(resumed.run_dir / "progress.csv")
    assert len(rows_b) == 3  # one continuous log
    for ra, rb in zip(rows_a, rows_b, strict=True):
        assert {k: v for k, v in ra.items() if k != "wall_s"} == {
            k: v for k, v in rb.items() if k != "wall_s"
        }


def test_two_runs_of_one_command_give_the_same_networks_bit_for_bit(tmp_path):
    # Full-length episodes and a large minibatch: big enough that torch splits the critic's
    # backward reductions over its two threads, which made runs differ before the trainer
    # asked for deterministic kernels (TINY's passes are too small to show it).
    runs = []
    for name in ("a", "b"):
        args = MappoArgs(
            n_envs=4, iterations=1, threads=2, eval_seeds=(7,), out=str(tmp_path / name)
        )
        train_mappo(args, progress=False)
        runs.append(torch.load(args.run_dir / "checkpoint_00001.pt", weights_only=True))
    for net in ("actor", "critic"):
        for name, tensor in runs[0][net].items():
            assert torch.equal(tensor, runs[1][net][name]), (net, name)
    assert not torch.are_deterministic_algorithms_enabled()  # the caller's setting restored


def test_resume_refuses_changed_arguments_and_missing_checkpoints(tmp_path):
    with pytest.raises(ValueError, match="no readable checkpoint"):
        train_mappo(MappoArgs(resume=True, out=str(tmp_path), **TINY), progress=False)
    train_mappo(MappoArgs(iterations=1, out=str(tmp_path), **TINY), progress=False)
    changed = {**TINY, "minibatch_size": 32}
    with pytest.raises(ValueError, match="minibatch_size was 64"):
        train_mappo(
            MappoArgs(iterations=2, resume=True, out=str(tmp_path), **changed), progress=False
        )


def test_policy_refuses_foreign_files_and_mismatched_envs(tmp_path):
    with pytest.raises(ValueError, match="found nothing there"):
        load_policy(f"torchrl:{tmp_path / 'missing.pt'}")
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="not a zip archive"):
        load_policy(f"torchrl:{junk}")
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(ValueError, match="not a swarm-cover-mappo/1 checkpoint"):
        load_policy(f"torchrl:{other}")
    args = MappoArgs(iterations=1, out=str(tmp_path), **TINY)
    train_mappo(args, progress=False)
    policy = load_policy(f"torchrl:{args.run_dir / 'policy.pt'}")
    env_3d = SwarmCoverEnv(scenario="irregular-3d", **policy.env_overrides)
    env_3d.reset(seed=0)
    with pytest.raises(ValueError, match="observation/action sizes"):
        policy.reset(env_3d, 0)


def test_eval_cli_loads_a_trained_checkpoint(tmp_path):
    args = MappoArgs(iterations=1, out=str(tmp_path), **TINY)
    train_mappo(args, progress=False)
    out = tmp_path / "eval.json"
    path = args.run_dir / "policy.pt"
    proc = run_cli(
        "eval", "small", "--policies", f"dnn,torchrl:{path}", "--seeds", "3", "--json", str(out)
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["policies"] == ["dnn", "torchrl:policy.pt"]
    by_policy = {row["policy"]: row for row in data["episodes"]}
    assert 0.0 <= by_policy["torchrl:policy.pt"]["rate"] <= 1.0
    assert "torchrl" in proc.stdout  # the table has a row for it (rich may shorten the name)


@pytest.mark.slow
def test_mappo_learns_to_cover_better_than_the_dnn_on_held_out_formations(tmp_path):
    # Residual MAPPO from the DNN-preserving start with the per-agent coverage credit: in
    # 25 iterations (about 1.5 min on 2 cores) the learned policy keeps the DNN's rate and
    # lowers the coverage cost H_T/H_0 on formations it never saw.
    args = MappoArgs(
        iterations=25,
        env={"reward": {"coverage_credit": 5.0}},
        eval_seeds=(200, 201, 202, 203),
        checkpoint_every=25,
        out=str(tmp_path),
    )
    summary = train_mappo(args, progress=False)
    assert summary["learned_rate"] >= summary["dnn_rate"] - 0.05, summary
    assert summary["learned_coverage"] < 0.95 * summary["dnn_coverage"], summary
    rows = _rows(args.run_dir / "progress.csv")
    early = np.mean([float(r["ep_coverage_mean"]) for r in rows[:5]])
    late = np.mean([float(r["ep_coverage_mean"]) for r in rows[-5:]])
    assert late < early  # the training episodes themselves cover better


def test_warm_start_keeps_the_actor_and_its_statistics(tmp_path):
    first = MappoArgs(iterations=1, out=str(tmp_path / "a"), **TINY)
    train_mappo(first, progress=False)
    policy = first.run_dir / "policy.pt"
    slim = load_checkpoint(policy)
    assert "critic" not in slim and "optimizer" not in slim  # the exported policy alone
    assert policy.stat().st_size < (first.run_dir / "checkpoint_00001.pt").stat().st_size / 2
    warm = MappoArgs(iterations=1, lr=1e-30, init_from=str(policy), out=str(tmp_path / "b"), **TINY)
    train_mappo(warm, progress=False)
    after = load_checkpoint(warm.run_dir / "policy.pt")["actor"]
    for name in ("normalize.mean", "normalize.std"):
        assert torch.equal(after[name], slim["actor"][name]), name  # kept, not refitted
    for name, tensor in slim["actor"].items():
        assert torch.allclose(after[name], tensor, atol=1e-20), name
    with pytest.raises(ValueError, match=r"init_from: .* observation/action sizes"):
        train_mappo(
            MappoArgs(
                scenario="irregular-3d",
                iterations=1,
                init_from=str(policy),
                out=str(tmp_path / "c"),
                **TINY,
            ),
            progress=False,
        )


def test_plain_torch_actor_computes_what_the_torchrl_actor_computes():
    trained = build_actor(40, 2, (32, 16), -1.0)
    for parameter in trained.body.parameters():  # not the zero start: a generic network
        torch.nn.init.normal_(parameter)
    plain = build_actor(40, 2, (32, 16), -1.0, use_torchrl=False)
    plain.load_state_dict(trained.state_dict())  # same parameter names
    x = torch.randn(64, 40)
    assert torch.equal(plain(x)[0], trained(x)[0])


def test_train_cli_defaults_to_mappo_with_the_coverage_credit(tmp_path):
    proc = run_cli(
        "train", "small", "--iterations", "1", "--n-envs", "2", "--no-progress",
        "--env", '{"mission_time": 2.0}', "--out", str(tmp_path),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    run_dir = tmp_path / "small__mappo__s0"
    saved = json.loads((run_dir / "args.json").read_text())
    assert saved["critic"] == "mappo"
    assert saved["coverage_credit"] == 5.0  # the recipe's default credit, a field of MappoArgs
    assert saved["env"]["mission_time"] == 2.0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["iterations"] == 1
    assert (run_dir / "policy.pt").exists()
    # The printed line carries the summary's figures.
    assert f"DNN transport {summary['dnn_rate']:.1%}" in proc.stdout
    assert f"learned {summary['learned_coverage']:.3f}" in proc.stdout


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--teacher", "dnn-lloyd", "--init-from", "x.pt"], "give teacher or init_from"),
        (["--teacher", "teleport"], "teacher must be one of"),
        (["--timesteps", "100"], "--timesteps: applies to --algo ppo|sac"),
        (["--algo", "ppo", "--iterations", "3"], "--iterations: applies to --algo mappo|ippo"),
        (["--algo", "ppo", "--world-mix", "ideal"], "--world-mix: applies to --algo mappo|ippo"),
        (["--algo", "ppo", "--scenario-mix", "small"], "--scenario-mix: applies to --algo"),
        (["--no-observation-norm"], "--observation-norm: applies to --algo ppo|sac"),
        (["--fault-mix", "melt:1"], "fault_mix[0]: FaultSpec.mode"),
        (
            ["--coverage-credit", "1", "--env", '{"reward": {"coverage_credit": 2}}'],
            "coverage_credit is 1 but env's reward sets 2: give it once",
        ),
    ],
)
def test_train_cli_refuses_options_of_the_other_algorithm(tmp_path, argv, message, capsys):
    from swarm_cover_env.cli import main

    assert main(["train", "small", "--out", str(tmp_path), *argv]) == 2
    assert message in capsys.readouterr().err


def test_fault_mix_is_cycled_over_the_training_swarms():
    from swarm_cover_env.batch import NO_FAULT, SwarmCoverBatchEnv

    args = MappoArgs(n_envs=3, fault_mix=("none", "static:2:unknown"))
    assert args.reset_options() == [
        {"faults": []},
        {"faults": ["static:2:unknown"]},
        {"faults": []},
    ]
    env = SwarmCoverBatchEnv(3, config=args.env_config())
    _, infos = env.reset(seed=args.formation_seeds(0), options=args.reset_options())
    faulty = (infos["fault"] != NO_FAULT).sum(axis=1)
    assert faulty.tolist() == [0, 2, 0]
    # the DAgger warm start's episodes cycle the same cases
    assert [args.episode_faults(e) for e in range(3)] == [[], ["static:2:unknown"], []]
    assert MappoArgs().episode_faults(0) is None  # no mix: the env's own faults
    with pytest.raises(TypeError, match=r"fault_mix\[1\] must be a string"):
        MappoArgs(fault_mix=("none", 3))


def test_world_mix_is_cycled_over_the_training_iterations_and_dagger_rounds(tmp_path):
    from swarm_cover_env.batch import SwarmCoverBatchEnv

    mix = ("ideal", "sensing.position_noise=0.2,comms.loss=0.3")
    args = MappoArgs(n_envs=2, world_mix=mix, fault_mix=("none", "static:1:unknown"))
    assert args.world_of(0).ideal and args.world_of(2).ideal
    noisy = args.world_of(1)
    assert noisy.sensing.position_noise == 0.2 and noisy.comms.loss == 0.3
    options = args.reset_options(1)
    assert [o["faults"] for o in options] == [[], ["static:1:unknown"]]
    assert all(o["world"] == noisy for o in options)
    env = SwarmCoverBatchEnv(2, config=args.env_config())
    env.reset(seed=args.formation_seeds(1), options=options)
    assert env.batch.running().config.world == noisy
    env.reset(seed=args.formation_seeds(2), options=args.reset_options(2))
    assert env.batch.running().config.world.ideal
    assert MappoArgs(n_envs=2).reset_options(1) is None
    cases = [
        (("comms.loss=2",), r"world_mix\[0\]: CommsConfig.loss"),
        (("ideal", "wind"), r"world_mix\[1\]: world text item 'wind'"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            MappoArgs(world_mix=bad)
    # a short run under the mix trains and is reproducible
    run = MappoArgs(
        n_envs=2,
        iterations=2,
        epochs=1,
        minibatch_size=256,
        hidden=(16,),
        checkpoint_every=1,
        world_mix=mix,
        teacher="dnn-lloyd",
        dagger_rounds=2,
        dagger_episodes=2,
        out=str(tmp_path / "runs"),
        eval_seeds=(900,),
        env={"mission_time": 3.0},
    )
    rerun = dataclasses.replace(run, out=str(tmp_path / "again"))
    first, again = train_mappo(run, progress=False), train_mappo(rerun, progress=False)
    assert first["learned_coverage"] == again["learned_coverage"]
    weights = [load_checkpoint(a.run_dir / "policy.pt")["actor"] for a in (run, rerun)]
    for name, value in weights[0].items():
        assert torch.equal(value, weights[1][name]), name
    # the mix is saved with the run
    assert load_checkpoint(run.run_dir / "policy.pt")["args"]["world_mix"] == list(mix)


def test_dagger_warm_start_distils_the_teacher_then_mappo_trains_on(tmp_path):
    # DAgger(dnn-lloyd) before the first iteration: the actor is no longer the DNN (its mean
    # action moves toward the teacher's), its statistics come from the teacher's episodes and
    # are kept by iteration 0, and the run stays exactly reproducible.
    args = MappoArgs(
        iterations=1,
        out=str(tmp_path / "a"),
        teacher="dnn-lloyd",
        dagger_rounds=2,
        dagger_episodes=1,
        **TINY,
    )
    summary = train_mappo(args, progress=False)
    history = json.loads((args.run_dir / "dagger.json").read_text())
    assert [h["round"] for h in history] == [0, 1]
    assert history[1]["samples"] > history[0]["samples"] > 0
    assert all(np.isfinite(h["loss"]) for h in history)
    saved = load_checkpoint(args.run_dir / "policy.pt")
    std = saved["actor"]["normalize.std"]
    assert not torch.equal(std, torch.ones_like(std))  # fitted on the teacher's states
    again = dataclasses.replace(args, out=str(tmp_path / "b"))
    train_mappo(again, progress=False)
    twin = load_checkpoint(again.run_dir / "policy.pt")
    assert all(torch.equal(saved["actor"][k], twin["actor"][k]) for k in saved["actor"])
    # the distilled actor acts: its mean action differs from the DNN's zero residual
    actor = build_actor(saved["dims"]["obs"], saved["dims"]["act"], args.hidden, -2.0)
    actor.load_state_dict(saved["actor"])
    env = SwarmCoverEnv(config=args.env_config())
    obs, _ = env.reset(seed=7, options={"formation_seed": 7})
    with torch.no_grad():
        loc, _ = actor(torch.as_tensor(np.stack(list(obs.values()))))
    assert float(loc.abs().max()) > 1e-3
    assert 0.0 <= summary["learned_rate"] <= 1.0


def test_resume_falls_back_past_a_damaged_checkpoint_moves_and_refuses_fewer_iterations(
    tmp_path, capsys
):
    import shutil

    args = MappoArgs(iterations=2, checkpoint_every=1, out=str(tmp_path / "a"), **TINY)
    train_mappo(args, progress=False)
    newest = args.run_dir / "checkpoint_00002.pt"
    newest.write_bytes(newest.read_bytes()[:100])  # a damaged newest checkpoint
    shutil.move(tmp_path / "a", tmp_path / "b")  # and the whole run moved elsewhere
    moved = MappoArgs(iterations=2, checkpoint_every=1, out=str(tmp_path / "b"), resume=True,
                      **TINY)  # fmt: skip
    summary = train_mappo(moved, progress=False)
    assert "skipped the damaged checkpoint_00002.pt" in capsys.readouterr().err
    assert summary["iterations"] == 2 and summary["policy"] == "policy.pt"
    assert load_checkpoint(moved.run_dir / "checkpoint_00002.pt")["iteration"] == 2  # redone
    with pytest.raises(ValueError, match="has done 2 iterations; iterations 1 is fewer"):
        train_mappo(
            MappoArgs(
                iterations=1, checkpoint_every=1, out=str(tmp_path / "b"), resume=True, **TINY
            ),
            progress=False,
        )
    for path in moved.run_dir.glob("checkpoint_*.pt"):
        path.write_bytes(b"junk")
    with pytest.raises(ValueError, match=r"no readable checkpoint .*2 damaged"):
        train_mappo(moved, progress=False)


def _board(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "tensorboard"))
    events.Reload()
    tags = events.Tags()["scalars"]
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in tags}


def test_tensorboard_log_matches_the_csv_also_after_a_resume(tmp_path):
    pytest.importorskip("tensorboard")
    first = MappoArgs(
        iterations=2, checkpoint_every=1, logger="tensorboard", out=str(tmp_path), **TINY
    )
    train_mappo(first, progress=False)
    # resumed from iteration 2 to 3: the board is rebuilt from the kept rows, nothing twice
    resumed = MappoArgs(
        iterations=3,
        checkpoint_every=1,
        resume=True,
        logger="tensorboard",
        out=str(tmp_path),
        **TINY,
    )
    train_mappo(resumed, progress=False)
    rows = _rows(resumed.run_dir / "progress.csv")
    board = _board(resumed.run_dir)
    assert set(board) == set(rows[0]) - {"iteration"}
    for tag, points in board.items():
        # one point per iteration, no step twice, the CSV's value (float32 in the events)
        assert [step for step, _ in points] == [1, 2, 3], tag
        expected = [float(r[tag]) for r in rows]
        np.testing.assert_allclose([v for _, v in points], expected, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="logger must be one of csv, tensorboard"):
        MappoArgs(logger="wandb", **TINY)


def test_training_env_may_set_the_world_and_the_disturbance_observer():
    """Fields the saved form leaves out at their defaults are still training settings."""
    args = MappoArgs(env={"disturbance_observer": 1.0, "world": {"comms": {"loss": 0.2}}})
    config = args.env_config()
    assert config.disturbance_observer == 1.0 and config.world.comms.loss == 0.2
    with pytest.raises(TypeError, match=r"unknown EnvConfig field\(s\) \['wrld'\]"):
        MappoArgs(env={"wrld": {}})


def test_scenario_entries_parse_names_and_overrides():
    assert parse_scenario_entry("small") == ("small", {})
    assert parse_scenario_entry("paper-s1:n_agents=120, zone_center=[8, 5]") == (
        "paper-s1",
        {"n_agents": 120, "zone_center": [8, 5]},
    )
    assert parse_scenario_entry("irregular:n_agents=40,n_uncooperative=2")[1] == {
        "n_agents": 40,
        "n_uncooperative": 2,
    }
    for bad, message in [
        (":n_agents=3", "has no scenario name"),
        ("small:n_agents", "is not setting=value"),
        ("small:=3", "is not setting=value"),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_scenario_entry(bad)
    for mix, error, message in [
        (("small", 3), TypeError, r"scenario_mix\[1\] must be a string"),
        (("small", "paper-s1:bogus=1"), ValueError, r"scenario_mix\[1\] .*no parameter"),
        (("atlantis",), ValueError, r"scenario_mix\[0\] 'atlantis': unknown scenario"),
        (("small:n_agents=-4",), ValueError, r"scenario_mix\[0\]"),
    ]:
        with pytest.raises(error, match=message):
            MappoArgs(scenario_mix=mix)


def test_scenario_mix_trains_one_actor_over_team_sizes(tmp_path):
    # Iteration k flies entry k mod 2; DAgger episodes alternate between the entries. The
    # transitions per iteration follow each entry's number of controlled agents.
    from swarm_cover_env.batch import SwarmBatch

    mix = ("small", "small:n_agents=30,n_boundary=10")
    args = MappoArgs(
        critic="ippo",
        iterations=3,
        epochs=1,
        hidden=(16,),
        scenario_mix=mix,
        teacher="dnn-lloyd",
        dagger_rounds=1,
        dagger_episodes=3,
        out=str(tmp_path / "runs"),
        **TINY,
    )
    assert args.mix_config(1).scenario_overrides == {"n_agents": 30, "n_boundary": 10}
    assert args.mix_config(2) == args.mix_config(0)
    summary = train_mappo(args, progress=False)
    steps = round(2.0 / 0.1)
    controlled = []
    for k in range(2):
        batch = SwarmBatch(args.mix_config(k), args.n_envs)
        batch.reset(args.formation_seeds(k))
        controlled.append(int(batch.controlled.sum()))
    assert controlled[0] != controlled[1]
    done = [int(r["agent_transitions"]) for r in _rows(args.run_dir / "progress.csv")]
    per_iteration = np.diff([0, *done])
    assert list(per_iteration) == [steps * controlled[k % 2] for k in range(3)]
    history = json.loads((args.run_dir / "dagger.json").read_text())
    # round 0: episodes 0 and 2 on small (11 controlled), episode 1 on the 30-agent team
    per_swarm = [c // args.n_envs for c in controlled]
    assert history[0]["samples"] == steps * (2 * per_swarm[0] + per_swarm[1])
    assert np.isfinite(summary["learned_coverage"])
    # the policy flies a team size it never saw (the observation does not depend on N)
    policy = TorchRLPolicy(args.run_dir / "policy.pt")
    overrides = {"n_agents": 40}
    env = SwarmCoverEnv(scenario="small", scenario_overrides=overrides, **policy.env_overrides)
    assert len(run_episode(env, policy, 900)["scored_agents"]) > 20


def test_scenario_mix_refuses_sizes_one_network_cannot_take(tmp_path):
    centralized = MappoArgs(
        scenario_mix=("small", "small:n_agents=30"), out=str(tmp_path / "a"), **TINY
    )
    with pytest.raises(ValueError, match=r"global state .* use critic='ippo'"):
        train_mappo(centralized, progress=False)
    assert not centralized.run_dir.exists()  # refused before the run directory
    mixed_dims = MappoArgs(
        critic="ippo", scenario_mix=("small", "paper-3d"), out=str(tmp_path / "b"), **TINY
    )
    with pytest.raises(ValueError, match=r"scenario_mix\[1\] 'paper-3d' has observation"):
        train_mappo(mixed_dims, progress=False)


def test_split_critic_computes_what_the_concatenated_critic_computes():
    # the centralized critic's first layer split into the state's part, computed once per
    # (step, swarm) group, and the agent's: the same function of the same parameters
    torch.manual_seed(0)
    state_dim, obs_dim = 30, 7
    critic = _build_critic(state_dim + obs_dim, (16, 16))
    critic[0].fit(torch.randn(500, state_dim + obs_dim) * 3.0 + 1.0)
    states = torch.randn(5, state_dim) * 4.0
    group = torch.tensor([0, 0, 3, 1, 4, 4, 4, 2, 0])
    obs = torch.randn(len(group), obs_dim)
    want = critic(torch.cat([states[group], obs], dim=-1))
    split = _split_critic(critic, state_dim)
    split.states = states
    torch.testing.assert_close(split(group, obs), want, rtol=1e-5, atol=1e-6)
    assert {id(p) for p in split.parameters()} == {id(p) for p in critic.parameters()}
