"""The fault-injection benchmark (baselines/faultbench.py) and ``swarm-cover bench faults``.

Grid files fail with one line naming the key; the same grid gives the same rows with any
engine and worker count; a sweep killed by SIGINT or SIGKILL resumes to exactly the rows of
an uninterrupted one; the CLI writes the summary, the curves and the locality plot.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from baselines import faultbench
from swarm_cover_env.cli import main

TINY = """
name = "tiny"
scenarios = ["small"]
policies = ["dnn", "hover"]
modes = ["drift", "crash"]
faulty = [0, 2]
onsets = [3.0]
awareness = ["unknown", "detected"]
seeds = "900-901"
[env]
mission_time = 8.0
"""
TIMING = {"policy_ms"}  # the only columns that may differ between runs


def _grid(tmp_path: Path, text: str = TINY, name: str = "grid.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _rows(out: Path) -> dict[tuple[str, ...], dict[str, str]]:
    with (out / "rows.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    keyed = {tuple(r[k] for k in faultbench.KEY_FIELDS): r for r in rows}
    assert len(keyed) == len(rows), "a row is recorded twice"
    return {k: {c: v for c, v in r.items() if c not in TIMING} for k, r in keyed.items()}


@pytest.mark.parametrize(
    "patch,key,message",
    [
        ('modes = ["drfit"]', "modes", "'drfit' is not one of"),
        ('awareness = ["maybe"]', "awareness", "is not one of"),
        ("faulty = [-1]", "faulty", "counts are ints >= 0"),
        ("faulty = [1.5]", "faulty", "fractions in"),
        ('seeds = "9-1"', "seeds", "seeds"),
        ("onsets = []", "onsets", "non-empty list"),
        ('scenarios = ["nowhere"]', "scenarios", "is not one of"),
        ('policies = "dnn"', "policies", "non-empty list"),
        ("colour = 3", "colour", "unknown key"),
    ],
)
def test_bad_grid_files_fail_with_one_line_naming_the_key(tmp_path, patch, key, message):
    name = patch.split("=")[0].strip()
    lines = [line for line in TINY.splitlines() if not line.startswith(f"{name} =")]
    text = "\n".join([patch, *lines])
    with pytest.raises(faultbench.GridError, match=message) as info:
        faultbench.load_grid(_grid(tmp_path, text))
    assert f"key {key!r}" in str(info.value) and "\n" not in str(info.value)


def test_bad_env_and_missing_keys_are_named(tmp_path):
    with pytest.raises(faultbench.GridError, match=r"env\.colour"):
        faultbench.load_grid(_grid(tmp_path, TINY + "colour = 1\n"))
    with pytest.raises(faultbench.GridError, match=r"key 'modes': is required"):
        faultbench.load_grid(_grid(tmp_path, TINY.replace('modes = ["drift", "crash"]', "")))
    with pytest.raises(faultbench.GridError, match="not valid TOML"):
        faultbench.load_grid(_grid(tmp_path, "name = "))
    assert main(["bench", "faults", "--grid", str(tmp_path / "no.toml"), "--out", "x"]) == 2


def test_a_count_that_cannot_be_drawn_fails_before_any_episode(tmp_path):
    grid = faultbench.load_grid(_grid(tmp_path, TINY.replace("faulty = [0, 2]", "faulty = [500]")))
    with pytest.raises(faultbench.GridError, match=r"key 'faulty': 500 on 'small'.*eligible"):
        faultbench.run_grid(grid, tmp_path / "out", workers=1)
    assert not (tmp_path / "out" / "rows.csv").exists()
    code = main(
        ["bench", "faults", "--grid", str(tmp_path / "grid.toml"), "--out", "o", "--dry-run"]
    )
    assert code == 2


def test_expansion_matches_formations_and_faults_across_policies(tmp_path):
    grid = faultbench.load_grid(_grid(tmp_path))
    tasks = faultbench.expand(grid)
    # fault-free once per policy and seed, then 2 modes x 1 count x 1 onset x 2 awareness
    assert len(tasks) == 2 * 2 + 2 * 2 * 2 * 2
    free = [t for t in tasks if t.mode == "none"]
    assert {t.fault for t in free} == {None} and len(free) == 4
    assert {t.fault for t in tasks if t.mode == "drift"} == {
        "drift:2@3:unknown",
        "drift:2@3:detected",
    }
    rows = [faultbench.run_task(t) for t in tasks if t.mode == "crash" and t.seed == 900]
    faulty = {r["n_faulty"] for r in rows}
    assert faulty == {2}


def test_the_same_grid_gives_the_same_rows_with_1_and_2_workers(tmp_path):
    grid = faultbench.load_grid(_grid(tmp_path))
    faultbench.run_grid(grid, tmp_path / "one", workers=1)
    faultbench.run_grid(grid, tmp_path / "two", workers=2)
    one, two = _rows(tmp_path / "one"), _rows(tmp_path / "two")
    assert len(one) == len(faultbench.expand(grid))
    assert one == two
    detected = [r for r in one.values() if r["awareness"] == "detected"]
    assert all(int(r["false_flags"]) == 0 for r in detected)
    assert sum(int(r["true_flags"]) for r in detected) > 0
    for row in detected:  # who was flagged, when, by whom
        events = json.loads(row["detections"])
        assert len(events) == int(row["flags"])
        assert all(
            float(row["onset"]) < time <= 25.0 and observers for _, time, observers in events
        )
    with pytest.raises(ValueError, match="resume"):
        faultbench.run_grid(grid, tmp_path / "one", workers=1)
    again = faultbench.run_grid(grid, tmp_path / "one", workers=1, resume=True)
    assert len(again) == len(one)  # nothing left to run, every row read back


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed")
def test_ray_engine_gives_the_rows_of_the_local_engine(tmp_path):
    grid = faultbench.load_grid(_grid(tmp_path))
    faultbench.run_grid(grid, tmp_path / "local", workers=1)
    faultbench.run_grid(grid, tmp_path / "ray", workers=2, engine="ray")
    assert _rows(tmp_path / "ray") == _rows(tmp_path / "local")


@pytest.mark.slow
@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_a_killed_sweep_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path, how):
    grid_path = _grid(tmp_path)
    grid = faultbench.load_grid(grid_path)
    faultbench.run_grid(grid, tmp_path / "whole", workers=1)
    out = tmp_path / "killed"
    command = [
        sys.executable,
        "-m",
        "swarm_cover_env.cli",
        "bench",
        "faults",
        "--grid",
        str(grid_path),
        "--out",
        str(out),
        "--workers",
        "2",
    ]
    log = tmp_path / "stderr.txt"
    with log.open("wb") as err_file:
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=err_file)
    rows_file = out / "rows.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if rows_file.exists() and rows_file.read_bytes().count(b"\n") >= 4:  # header + 3 rows
            break
        time.sleep(0.05)
    process.send_signal(how)
    process.wait(timeout=60)
    err = log.read_bytes()
    if how == signal.SIGINT:
        assert process.returncode == 130, err.decode()
        assert b"interrupted" in err
    partial = _rows(out)
    assert 3 <= len(partial) < len(faultbench.expand(grid))
    resumed = subprocess.run([*command, "--resume"], capture_output=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr.decode()
    assert _rows(out) == _rows(tmp_path / "whole")


def test_cli_writes_summary_curves_and_locality_and_dry_run_estimates(tmp_path, capsys):
    grid = _grid(tmp_path)
    assert main(["bench", "faults", "--grid", str(grid), "--out", "o", "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "20 episodes" in text and "CPU-hours" in text and "probe small/dnn" in text
    out = tmp_path / "out"
    assert main(["bench", "faults", "--grid", str(grid), "--out", str(out), "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    assert "Gap recovered" in printed or "| small |" in printed
    for name in ("rows.csv", "summary.csv", "summary.md", "resilience-small.png", "locality.png"):
        assert (out / name).stat().st_size > 0, name
    with (out / "summary.csv").open() as handle:
        summary = list(csv.DictReader(handle))
    cells = {(r["mode"], r["awareness"], r["policy"]) for r in summary}
    assert ("drift", "detected", "dnn") in cells and ("none", "none", "hover") in cells
    for row in summary:
        assert 0.0 <= float(row["rate"]) <= 1.0 and int(row["n"]) == 2
    locality = [json.loads(r["locality"]) for r in csv.DictReader((out / "rows.csv").open())]
    for counts in locality:
        assert len(counts["agents"]) == len(faultbench.LOCALITY_EDGES) - 1
        assert all(0 <= m <= a for m, a in zip(counts["misses"], counts["agents"], strict=True))
    assert main(["bench", "faults", "--grid", str(grid), "--out", str(out)]) == 2  # no --resume


def test_shipped_grids_parse_and_the_full_grid_is_large():
    root = Path(__file__).resolve().parents[1] / "baselines" / "grids"
    quick = faultbench.load_grid(root / "faults-quick.toml")
    full = faultbench.load_grid(root / "faults-full.toml")
    assert faultbench.estimate(quick, probe=False)["episodes"] < 300
    assert faultbench.estimate(full, probe=False)["episodes"] > 20 * len(faultbench.expand(quick))
    assert max(full.faulty) >= 0.2 and set(full.awareness) == {"known", "unknown", "detected"}
    assert os.path.basename(quick.name) == "faults-quick"


def test_model_digest_of_files_directories_and_names(tmp_path):
    import zipfile

    from baselines.model_files import model_digest

    model = tmp_path / "m.zip"
    with zipfile.ZipFile(model, "w") as archive:
        archive.writestr("data", "{}")
    first = model_digest(f"sb3:{model}")
    assert first is not None and len(first) == 16
    with zipfile.ZipFile(model, "a") as archive:
        archive.writestr("policy.pth", b"other weights")
    assert model_digest(f"sb3:{model}") != first
    checkpoint = tmp_path / "ckpt"
    module = checkpoint / "learner_group" / "learner" / "rl_module" / "shared"
    module.mkdir(parents=True)
    (checkpoint / "swarm_cover_env_config.json").write_text("{}")
    (module / "w.bin").write_bytes(b"a")
    before = model_digest(f"rllib:{checkpoint}")
    (module / "w.bin").write_bytes(b"b")
    assert model_digest(f"rllib:{checkpoint}") != before
    assert model_digest("dnn") is None
    with pytest.raises(ValueError, match="found nothing"):
        model_digest(f"sb3:{tmp_path / 'missing.zip'}")


def test_resume_refuses_rows_of_a_model_file_that_changed(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from agents.train import embed_env_config, load_policy
    from swarm_cover_env.config import EnvConfig
    from swarm_cover_env.vector import SwarmCoverVecEnv

    config = EnvConfig(scenario="small", mission_time=2.0)

    def save(seed: int) -> Path:
        path = tmp_path / "model.zip"
        model = PPO("MlpPolicy", SwarmCoverVecEnv(n_envs=1, seed=0, config=config), seed=seed)
        model.save(path)
        embed_env_config(path, config)
        return path

    path = save(0)
    text = TINY.replace('policies = ["dnn", "hover"]', f'policies = ["dnn", "sb3:{path}"]')
    text = text.replace('modes = ["drift", "crash"]', 'modes = ["crash"]')
    text = text.replace("faulty = [0, 2]", "faulty = [0]")
    text = text.replace('seeds = "900-901"', 'seeds = "900"')
    text = text.replace("mission_time = 8.0", "mission_time = 2.0")
    text = text.replace("onsets = [3.0]", "onsets = [1.0]")
    grid = faultbench.load_grid(_grid(tmp_path, text))
    out = tmp_path / "out"
    run = {"workers": 1, "policy_factory": load_policy}
    rows = faultbench.run_grid(grid, out, **run)
    assert {r["policy"] for r in rows} == {"dnn", f"sb3:{path}"}
    again = faultbench.run_grid(grid, out, resume=True, **run)  # same file: fine
    assert [r["coverage"] for r in again] == [r["coverage"] for r in rows]
    save(1)  # another model under the same path
    with pytest.raises(ValueError, match=r"another model file than .*model.zip.*changed since"):
        faultbench.run_grid(grid, out, resume=True, **run)


@pytest.mark.parametrize(
    "patch,key,message",
    [
        ('seeds = "0-999999999"', "seeds", "1,000,000,000 seeds"),
        ("speed = inf", "speed", "finite number"),
        ("onsets = [1e300]", "onsets", "not within the mission"),
        ('policies = ["rllib:."]', "policies", "not a checkpoint of agents.rllib_ppo"),
        ('policies = ["dnnn"]', "policies", "'dnnn' is not one of"),
        ('trust_models = "yes"', "trust_models", "true or false"),
        (
            'seeds = "0-200000"\nmodes = ["drift", "crash", "static"]',
            "seeds",
            "episodes, more than",
        ),
    ],
)
def test_grid_values_that_would_fail_later_are_refused_by_the_loader(
    tmp_path, capsys, patch, key, message
):
    lines = [line for line in TINY.splitlines() if line.split(" = ")[0] not in patch]
    text = "\n".join([*lines[:1], patch, *lines[1:]])
    if "[env]" in patch:
        text = TINY + patch
    with pytest.raises(faultbench.GridError, match=rf"key '{key}'.*{message}"):
        faultbench.load_grid(_grid(tmp_path, text))
    status = main(["bench", "faults", "--grid", str(tmp_path / "grid.toml"), "--out", "o",
                   "--dry-run"])  # fmt: skip
    assert status == 2 and message in capsys.readouterr().err


def test_a_model_file_that_does_not_exist_yet_is_refused_before_any_episode(tmp_path, capsys):
    text = TINY.replace('policies = ["dnn", "hover"]', 'policies = ["dnn", "torchrl:later.pt"]')
    grid = faultbench.load_grid(_grid(tmp_path, text))  # a script may train it first
    for argv in (["--dry-run"], ["--workers", "1"]):
        status = main(["bench", "faults", "--grid", str(tmp_path / "grid.toml"), "--out",
                       str(tmp_path / "out"), *argv])  # fmt: skip
        assert status == 2 and "later.pt" in capsys.readouterr().err
    with pytest.raises(ValueError, match="found nothing there"):
        faultbench.run_grid(grid, tmp_path / "out", workers=1)
    assert not (tmp_path / "out" / "rows.csv").exists()


def test_a_chunk_of_matched_episodes_gives_the_rows_of_its_tasks_alone(tmp_path):
    """Fault cases and seeds of one world fly as one batch; each row is the task's alone."""
    grid = faultbench.load_grid(_grid(tmp_path))
    tasks = faultbench.expand(grid)
    chunks = faultbench.chunk_tasks(tasks, size=5)
    assert sorted(tuple(t.key().items()) for c in chunks for t in c) == sorted(
        tuple(t.key().items()) for t in tasks
    )
    for chunk in chunks:
        worlds = {(t.scenario, t.policy, t.env, t.awareness if t.awareness != "none" else "known")
                  for t in chunk}  # fmt: skip
        assert len(worlds) == 1 and len(chunk) <= 5
    mixed = max(chunks, key=lambda c: len({t.fault for t in c}))
    assert len({t.fault for t in mixed}) > 1  # several fault cases in one batch
    together = faultbench.run_chunk(mixed)
    alone = [faultbench.run_task(t) for t in mixed]
    for a, b in zip(alone, together, strict=True):
        assert a.keys() == b.keys()
        for key in set(a) - {"policy_ms"}:  # wall time, not a result
            if isinstance(a[key], float):
                assert (np.isnan(a[key]) and np.isnan(b[key])) or abs(a[key] - b[key]) <= 1e-9
            else:
                assert a[key] == b[key], key
    with pytest.raises(ValueError, match="share a world"):
        faultbench.run_chunk([chunks[0][0], chunks[-1][-1]])


def test_a_grid_flies_in_the_world_its_env_table_names(tmp_path):
    """``[env.world.*]`` tables (nested, so not hashable as they come) reach every episode."""
    from baselines import faultbench

    path = tmp_path / "noisy.toml"
    path.write_text(
        'name = "noisy"\nscenarios = ["small"]\npolicies = ["dnn"]\nmodes = ["drift"]\n'
        'faulty = [0.1]\nonsets = [1.0]\nawareness = ["detected"]\nseeds = "3"\n'
        "[env]\nmission_time = 6.0\n[env.world.sensing]\nposition_noise = 0.1\n"
        "[env.world.comms]\nloss = 0.2\n"
    )
    grid = faultbench.load_grid(path)
    (task,) = faultbench.expand(grid)
    config, _ = faultbench._world(task, None)
    assert config.world.sensing.position_noise == 0.1 and config.world.comms.loss == 0.2
    row = faultbench.run_task(task)
    assert row["true_flags"] >= 1 and row["false_flags"] == 0


WORLDS = """
name = "worlds"
scenarios = ["small"]
policies = ["dnn"]
modes = ["drift"]
faulty = [0, 0.1]
onsets = [1.0]
awareness = ["detected"]
seeds = "905-906"
[env]
mission_time = 6.0
[worlds.ideal]
[worlds.noisy-lossy]
"sensing.position_noise" = 0.1
comms = { loss = 0.2, latency = 0.2 }
"""


def test_worlds_are_an_axis_of_the_grid_and_of_its_summary(tmp_path, capsys):
    """'10 % drift under 0.1 m noise and 20 % loss' is one cell, beside the ideal world's."""
    grid = faultbench.load_grid(_grid(tmp_path, WORLDS))
    assert list(grid.worlds) == ["ideal", "noisy-lossy"]
    tasks = faultbench.expand(grid)
    assert len(tasks) == 2 * 2 * 2  # worlds × (fault-free, drift) × seeds
    by_world = {w: [t for t in tasks if t.world == w] for w in grid.worlds}
    # the same formations and faulty agents in both worlds; only the world differs
    assert [t.key() | {"world": ""} for t in by_world["ideal"]] == [
        t.key() | {"world": ""} for t in by_world["noisy-lossy"]
    ]
    noisy = faultbench._world(by_world["noisy-lossy"][0], None)[0].world
    assert noisy.sensing.position_noise == 0.1 and noisy.comms.loss == 0.2
    assert faultbench._world(by_world["ideal"][0], None)[0].world.ideal
    out = tmp_path / "out"
    assert main(["bench", "faults", "--grid", str(tmp_path / "grid.toml"), "--out", str(out),
                 "--workers", "1"]) == 0  # fmt: skip
    capsys.readouterr()
    rows = _rows(out)
    assert {k[1] for k in rows} == {"ideal", "noisy-lossy"}
    summary = {(s["world"], s["mode"]): s for s in faultbench.summarize_grid(list(rows.values()))}
    assert set(summary) == {(w, m) for w in grid.worlds for m in ("none", "drift")}
    cell = summary[("noisy-lossy", "drift")]
    assert cell["precision"] == 1.0 and cell["recall"] == 1.0  # the detector under noise
    text = (out / "summary.md").read_text()
    assert "| small | noisy-lossy | drift |" in text
    # a rerun of the same grid with another world is another experiment
    other = WORLDS.replace('position_noise" = 0.1', 'position_noise" = 0.2')
    with pytest.raises(ValueError, match="experiment"):
        faultbench.run_grid(faultbench.load_grid(_grid(tmp_path, other, "o.toml")), out,
                            workers=1, resume=True)  # fmt: skip


@pytest.mark.parametrize(
    "old,new,message",
    [
        ('"sensing.position_noise"', '"sensing.position_nois"', "unknown world setting"),
        ('"sensing.position_noise" = 0.1', '"sensing.position_noise" = -1', "must be finite"),
        (
            "mission_time = 6.0",
            "mission_time = 6.0\nworld = { comms = { loss = 0.1 } }",
            "not both",
        ),
        ("[worlds.ideal]", "[worlds.ideal]\nwind = 3", "unknown world setting 'wind'"),
    ],
)
def test_bad_worlds_are_named(tmp_path, old, new, message):
    with pytest.raises(faultbench.GridError, match=message) as info:
        faultbench.load_grid(_grid(tmp_path, WORLDS.replace(old, new)))
    assert "\n" not in str(info.value) and "worlds" in str(info.value)
