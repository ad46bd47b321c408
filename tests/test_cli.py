"""The ``swarm-cover`` command line, run as a user would and its outputs parsed."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from conftest import run_cli
from PIL import Image

from swarm_cover_env.cli import parse_seeds


def test_network_command(tmp_path):
    out_json, out_png = tmp_path / "net.json", tmp_path / "net.png"
    proc = run_cli(
        "network", "paper-s2", "--seed", "1", "--json", str(out_json), "--plot", str(out_png)
    )
    assert proc.returncode == 0, proc.stderr
    assert "N_B (boundary agents)" in proc.stdout
    data = json.loads(out_json.read_text())
    assert data["n_agents"] == 100 and data["n_boundary"] == 14
    assert data["n_uncooperative"] == 5 and data["n_cooperative"] == 80
    assert sum(data["layer_sizes"]) == 100
    mentors = np.array(data["mentors"])
    assert mentors.shape == (100, 3)
    assert (mentors[data["uncooperative"]] == -1).all()
    image = Image.open(out_png)
    assert image.size[0] > 800 and image.size[1] > 400
    assert len(np.unique(np.asarray(image.convert("RGB")).reshape(-1, 3), axis=0)) > 20


def test_network_unknown_scenario():
    proc = run_cli("network", "paper-s9")
    assert proc.returncode != 0
    assert "unknown scenario 'paper-s9'" in proc.stderr and "paper-s1" in proc.stderr


def test_parse_seeds():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("5") == [5]
    assert parse_seeds("0,2,4-5") == [0, 2, 4, 5]
    import argparse

    with pytest.raises(argparse.ArgumentTypeError):
        parse_seeds("3-1")
    with pytest.raises(argparse.ArgumentTypeError):
        parse_seeds("a-b")


def test_run_command(tmp_path):
    out_json, out_png, out_gif = tmp_path / "run.json", tmp_path / "snap.png", tmp_path / "a.gif"
    proc = run_cli(
        "run",
        "small-faulty",
        "--seeds",
        "0-1",
        "--duration",
        "20",
        "--json",
        str(out_json),
        "--plot",
        str(out_png),
        "--gif",
        str(out_gif),
    )
    assert proc.returncode == 0, proc.stderr
    assert "convergence rate over 2 seeds" in proc.stdout
    data = json.loads(out_json.read_text())
    assert [s["seed"] for s in data["seeds"]] == [0, 1]
    for seed in data["seeds"]:
        assert seed["n_cooperative"] == 24 - 8 - 1 - 2
        assert 0.0 <= seed["rate"] <= 1.0
        assert seed["rate"] == pytest.approx(seed["n_converged"] / seed["n_cooperative"])
        assert seed["min_separation_m"] > 0
    assert (
        data["distribution"]["min"] <= data["distribution"]["mean"] <= data["distribution"]["max"]
    )
    snap = Image.open(out_png)
    assert snap.size[0] > 1000
    assert len(np.unique(np.asarray(snap.convert("RGB")).reshape(-1, 3), axis=0)) > 20
    gif = Image.open(out_gif)
    assert gif.n_frames >= 20
    first = np.asarray(gif.convert("RGB"))
    gif.seek(gif.n_frames - 1)
    last = np.asarray(gif.convert("RGB"))
    assert np.abs(first.astype(int) - last.astype(int)).sum() > 0  # the agents moved


def test_run_with_flying_leaders_and_separation(tmp_path):
    out = tmp_path / "run.json"
    args = ["run", "irregular", "--seeds", "3-4", "--dt", "0.05", "--json", str(out)]
    plain = run_cli(*args)
    assert plain.returncode == 0, plain.stderr
    paper = json.loads(out.read_text())
    assert paper["leaders"] == "static" and paper["spread_m"] == 0 and paper["safety_m"] == 0
    proc = run_cli(*args, "--leaders", "zone", "--separation", "1.0")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["leaders"] == "zone" and data["spread_m"] == 1.0 and data["safety_m"] == 1.0
    for seed, before in zip(data["seeds"], paper["seeds"], strict=True):
        assert seed["rate"] == 1.0 and seed["rate"] >= before["rate"]
        assert seed["min_separation_m"] >= 0.95 > before["min_separation_m"]
    # Each half alone: --spread moves only the endpoints, --safety only filters the flight.
    proc = run_cli(*args, "--separation", "1.0", "--safety", "0")
    assert proc.returncode == 0, proc.stderr
    only = json.loads(out.read_text())
    assert only["spread_m"] == 1.0 and only["safety_m"] == 0.0
    proc = run_cli("network", "small", "--leaders", "zone", "--separation", "1")
    assert proc.returncode == 0 and "zone / 1 m" in proc.stdout
    proc = run_cli("run", "small", "--leaders", "fly")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr
    proc = run_cli("run", "small", "--separation", "-1")
    assert proc.returncode == 2 and "must be finite and >= 0" in proc.stderr


def test_run_with_the_safety_filter_kept_in_the_zone(tmp_path):
    out = tmp_path / "run.json"
    # formation 375: a zone of 1.6 m² per agent, too small for the filter's metre
    args = ["run", "irregular", "--seed", "375", "--dt", "0.05", "--json", str(out)]
    args += ["--leaders", "zone", "--separation", "1.0"]
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr
    pushed = json.loads(out.read_text())
    assert pushed["safety_in_zone"] is False and pushed["seeds"][0]["rate"] < 0.9
    proc = run_cli(*args, "--safety-in-zone")
    assert proc.returncode == 0, proc.stderr
    kept = json.loads(out.read_text())
    assert kept["safety_in_zone"] is True and kept["seeds"][0]["rate"] == 1.0
    proc = run_cli("run", "small", "--safety-in-zone")
    assert proc.returncode == 2 and "--safety-in-zone needs the flight-time filter" in proc.stderr


def test_run_with_the_near_look_ahead(tmp_path):
    out = tmp_path / "run.json"
    args = ["run", "small", "--seed", "3", "--dt", "0.05", "--duration", "6", "--json", str(out)]
    proc = run_cli(*args, "--safety", "1.0", "--safety-near-horizon", "0.5")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["safety_near_horizon_s"] == 0.5
    proc = run_cli("run", "small", "--safety-near-horizon", "0.5")
    assert proc.returncode == 2 and "--safety-near-horizon needs the flight-time" in proc.stderr
    proc = run_cli("run", "small", "--safety", "1", "--safety-near-horizon", "-1")
    assert proc.returncode == 2 and "must be finite and >= 0" in proc.stderr


def test_run_with_the_rejoin_rule(tmp_path):
    # paper-s2 with its uncooperative agents unknown to the DNN: formations 0-3 lose agents
    # (about 3 %); with the rule every one of them converges
    out = tmp_path / "run.json"
    args = ["run", "paper-s2", "--seeds", "0-3", "--dt", "0.05", "--uncooperative", "unknown"]
    plain = run_cli(*args, "--json", str(out))
    assert plain.returncode == 0, plain.stderr
    paper = json.loads(out.read_text())
    assert paper["rejoin_m_s"] == 0.0 and paper["distribution"]["min"] < 1.0
    proc = run_cli(*args, "--rejoin", "4", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["rejoin_m_s"] == 4.0
    assert [s["rate"] for s in data["seeds"]] == [1.0] * 4
    assert "convergence rate over 4 seeds: mean 100.00%" in proc.stdout
    proc = run_cli("run", "small", "--rejoin", "-1")
    assert proc.returncode == 2 and "must be finite and >= 0" in proc.stderr


def test_run_bad_arguments():
    proc = run_cli("run", "small", "--dt", "-1")
    assert proc.returncode != 0 and "dt" in proc.stderr
    proc = run_cli("run", "small", "--seeds", "5-1")
    assert proc.returncode != 0 and "reversed" in proc.stderr


BAD_INPUT = [
    (["run", "small", "--seed", "-1"], "--seed: must be >= 0"),
    (["run", "small", "--seeds", "-3"], "bad seed list"),
    (["run", "small", "--duration", "nan"], "--duration: must be finite"),
    (["run", "small", "--tf", "0"], "--tf: must be finite and > 0"),
    (["run", "small", "--dt", "10"], "dt <= 0.5 s"),
    (["run", "small", "--dt", "0.03"], "not a whole number of --dt"),
    (["run", "nope.toml"], "scenario file 'nope.toml' does not exist"),
    (["eval", "small", "--seeds", "0", "--faults", "freeze:100"], "only 11 are eligible"),
    (["eval", "small", "--seeds", "0", "--faults", "melt:1"], "--faults: FaultSpec.mode"),
    (["eval", "small", "--policies", "sb3:/nonexistent.zip"], "found nothing there"),
    (["eval", "small", "--policies", "teleport"], "unknown policy 'teleport'"),
    (["eval", "small", "--policies", "dnn", "--resume"], "--resume continues a --csv"),
    (["train", "small", "--timesteps", "0"], "--timesteps: must be >= 1"),
]


@pytest.mark.parametrize(
    "argv,message", BAD_INPUT, ids=lambda v: " ".join(v) if isinstance(v, list) else ""
)
def test_bad_input_is_one_line_with_status_2(argv, message, capsys):
    from swarm_cover_env.cli import main

    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own argument errors
        status = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert message in err[-1], err
    assert not any("Traceback" in line for line in err)


def test_non_zip_model_and_unwritable_outputs_fail_before_computing(tmp_path, capsys):
    from swarm_cover_env.cli import main

    fake = tmp_path / "model.zip"
    fake.write_text("not a zip")
    assert main(["eval", "small", "--seeds", "0", "--policies", f"sb3:{fake}"]) == 2
    assert "is not PATH.zip, a stable-baselines3 model archive" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("")
    for option in ("--json", "--plot", "--gif"):
        assert main(["run", "small", option, str(blocker / "out")]) == 2
        assert f"{option} " in capsys.readouterr().err
    assert main(["eval", "small", "--seeds", "0", "--csv", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--csv" in err and "is a directory" in err
    assert main(["train", "small", "--out", str(blocker)]) == 2
    assert "--out" in capsys.readouterr().err


def test_eval_json_is_strict_json_without_nan(tmp_path):
    out = tmp_path / "eval.json"
    proc = run_cli("eval", "small", "--policies", "hover", "--seeds", "0", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    data = json.loads(text)
    assert data["episodes"][0]["time_to_90"] is None  # hover never reaches 90 %


def test_scenario_file_errors_name_file_and_key(tmp_path):
    from swarm_cover_env.core.scenario_files import load_scenario_file

    cases = {
        'dim = 2\n[formation]\nkind = "explicit"\npositions = [[0,0],[1,1],[2,2],[3,3]]\n'
        '[zone]\nkind = "disc"\ncenter = [1,1]\nradius = 1\n[uncooperative]\ncount = 1\n': (
            "'formation.positions' are collinear"
        ),
        'dim = 2\n[formation]\nkind = "explicit"\npositions = [[0,0],[1,0],[0,1]]\n'
        '[zone]\nkind = "disc"\ncenter = [0.2,0.2]\nradius = 0.1\n': "at least 4 agents",
        'dim = 2\n[formation]\nkind = "polygon"\nn_agents = 30\nn_boundary = 6\nradius = 20\n'
        '[zone]\nkind = ["disc"]\ncenter = [0,0]\nradius = 5\n': "'zone.kind' must be a string",
        'dim = 2\n[formation]\nkind = "polygon"\nn_agents = 30.7\nn_boundary = 6\nradius = 20\n'
        '[zone]\nkind = "disc"\ncenter = [0,0]\nradius = 5\n': (
            "'formation.n_agents' must be a whole"
        ),
    }
    for number, (text, message) in enumerate(cases.items()):
        path = tmp_path / f"case{number}.toml"
        path.write_text(text)
        with pytest.raises(ValueError, match=message) as info:
            load_scenario_file(path)
        assert str(path) in str(info.value)


@pytest.mark.slow
def test_sigint_at_several_points_then_resume_is_lossless(tmp_path):
    import csv
    import os
    import signal
    import subprocess
    import sys
    import time

    argv = ["eval", "small", "--policies", "dnn,hover", "--seeds", "0-3"]

    def rows(path):
        with path.open() as handle:
            return [
                {k: v for k, v in r.items() if k != "policy_ms"} for r in csv.DictReader(handle)
            ]

    reference = tmp_path / "ref.csv"
    assert run_cli(*argv, "--csv", str(reference)).returncode == 0
    path = tmp_path / "interrupted.csv"
    for after_rows in (0, 2, 5):
        proc = subprocess.Popen(
            [sys.executable, "-m", "swarm_cover_env.cli", *argv, "--csv", str(path), "--resume"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        # Interrupt once the CLI runs (not during Python's imports, whose KeyboardInterrupt is
        # the interpreter's): when the file holds more than `after_rows` episodes.
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if path.exists() and len(path.read_text().splitlines()) > after_rows + 1:
                break
            time.sleep(0.05)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err
    assert run_cli(*argv, "--csv", str(path), "--resume").returncode == 0
    assert rows(path) == rows(reference)


CHECKED_BEFORE_WORK = [
    (["train", "small", "--env", '{"mission_time": 1e308}'], "more than 1,000,000 control"),
    (["eval", "small", "--seeds", "0-999999999"], "holds 1,000,000,000 seeds"),
    (["eval", "small", "--seeds", "0", "--json", "/proc/x.json"], "--json '/proc/x.json' is not"),
    (["train", "small", "--iterations", "-1"], "--iterations: must be >= 1, got -1"),
    (["train", "small", "--iterations", "0"], "--iterations: must be >= 1, got 0"),
]


@pytest.mark.parametrize("argv,message", CHECKED_BEFORE_WORK, ids=lambda v: " ".join(v)[:40])
def test_impossible_values_fail_in_one_line_before_any_episode(argv, message, capsys, monkeypatch):
    from baselines import harness
    from swarm_cover_env.cli import main

    flown = []
    monkeypatch.setattr(harness, "run_episode", lambda *a, **k: flown.append(1))
    try:
        status = main(argv)
    except SystemExit as exc:
        status = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and message in err[-1], err
    assert not flown and not any("Traceback" in line for line in err)


def test_scenario_file_with_a_spacing_that_would_exhaust_memory_is_one_line(tmp_path, capsys):
    from swarm_cover_env.cli import main
    from swarm_cover_env.core.scenario_files import example_files

    text = example_files()["hexagon-uncooperative"].read_text()
    path = tmp_path / "fine.toml"
    path.write_text(text.replace("spacing = 1.0", "spacing = 1e-6"))
    assert main(["run", str(path)]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "spacing" in line and "more than 2,000,000" in line


def test_help_lists_every_registered_choice():
    """Policies, model kinds, fault modes, awareness and scenarios come from the registries."""
    import os
    import subprocess
    import sys

    from baselines.model_files import MODEL_KINDS
    from baselines.policies import POLICIES
    from swarm_cover_env.core.faults import AWARENESS, FAULT_MODES
    from swarm_cover_env.core.registry import available_scenarios

    env = {**os.environ, "COLUMNS": "10000"}  # no wrapping inside hyphenated names
    text = subprocess.run(
        [sys.executable, "-m", "swarm_cover_env.cli", "eval", "--help"],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    ).stdout
    for name in (*POLICIES, *(f"{kind}:" for kind in MODEL_KINDS), *FAULT_MODES, *AWARENESS):
        assert name in text, name
    for name in available_scenarios():
        assert name in text, name
    top = subprocess.run(
        [sys.executable, "-m", "swarm_cover_env.cli", "--help"],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    ).stdout
    assert "MAPPO" in top


def test_train_surfaces_are_generated_from_the_settings_dataclasses():
    """Every trainer field has a flag with the dataclass's default on both command lines."""
    import dataclasses

    from agents.mappo import MappoArgs
    from agents.mappo import build_parser as mappo_parser
    from agents.settings import field_defaults
    from agents.train import TrainArgs
    from swarm_cover_env.cli import build_parser, train_settings

    module = {a.dest: a for a in mappo_parser()._actions}
    for name, default in field_defaults(MappoArgs).items():
        if name == "scenario":
            continue
        assert name in module, name
        want = list(default) if isinstance(default, tuple) else default
        assert module[name].default == want, name
    parser = build_parser()
    train = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[
        "train"
    ]
    flags = {a.dest for a in train._actions}
    for cls in (MappoArgs, TrainArgs):
        missing = {f.name for f in dataclasses.fields(cls)} - flags - {"scenario", "critic", "algo"}
        assert not missing, (cls.__name__, missing)
    # defaults: the same settings as the dataclass (and as python -m agents.mappo)
    assert train_settings(parser.parse_args(["train", "small"])) == MappoArgs(scenario="small")
    module_args = vars(mappo_parser().parse_args(["small"]))
    module_args.pop("no_progress")
    from agents.settings import from_namespace

    assert from_namespace(MappoArgs, module_args) == MappoArgs(scenario="small")
    assert train_settings(parser.parse_args(["train", "small", "--algo", "ppo"])) == TrainArgs(
        scenario="small", algo="ppo"
    )
    given = parser.parse_args(
        ["train", "small", "--lr", "0.001", "--hidden", "64", "64", "--fault-mix", "none",
         "static:0.1:unknown", "--coverage-credit", "2", "--algo", "ippo"]
    )  # fmt: skip
    settings = train_settings(given)
    assert (settings.lr, settings.hidden, settings.critic) == (0.001, (64, 64), "ippo")
    assert settings.fault_mix == ("none", "static:0.1:unknown")
    assert settings.env_config().reward.coverage_credit == 2.0
    with pytest.raises(ValueError, match="--iterations: applies to --algo mappo"):
        train_settings(parser.parse_args(["train", "small", "--algo", "sac", "--iterations", "3"]))


def test_an_interrupt_inside_a_lock_ends_as_an_interrupt(monkeypatch, capsys):
    # Ctrl-C inside threading.Condition.wait surfaces as RuntimeError("cannot release
    # un-acquired lock") raised while handling the KeyboardInterrupt: still an interrupt
    import swarm_cover_env.cli as cli

    def interrupted_in_a_lock(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise RuntimeError("cannot release un-acquired lock") from None

    def plain_failure(args):
        raise RuntimeError("a bug")

    for func, expected in ((interrupted_in_a_lock, 130), (plain_failure, None)):
        parser = argparse.ArgumentParser()
        parser.set_defaults(func=func)
        monkeypatch.setattr(cli, "build_parser", lambda p=parser: p)
        if expected is None:
            with pytest.raises(RuntimeError, match="a bug"):
                cli.main([])
        else:
            assert cli.main([]) == expected
            assert "interrupted" in capsys.readouterr().err
