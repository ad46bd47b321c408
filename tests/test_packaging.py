"""The package as users install it: a wheel with the shipped models and grids, found by name."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from baselines import catalogue, faultbench
from baselines.model_files import split_model_name
from baselines.policies import POLICIES
from swarm_cover_env.cli import main

ROOT = Path(__file__).resolve().parents[1]
VIEWER = "results/paper-s2.html"


def test_shipped_models_resolve_by_name_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no agents/models here
    models = catalogue.shipped_models()
    assert {m.name for m in models} >= {"mappo-small", "mappo-paper-s1", "mappo-paper-s2"}
    assert not {m.name for m in models} & set(POLICIES)  # a name means one thing
    assert {m.kind for m in models} <= {"torchrl", "sb3"}
    for model in models:
        kind = {".pt": "torchrl", ".zip": "sb3"}[model.path.suffix]
        assert model.path.is_file() and model.kind == kind
        for name in (
            model.name,
            f"{kind}:{model.name}",
            f"{kind}:{model.path.name}",
            f"{kind}:agents/models/{model.path.name}",  # the repository path, from elsewhere
        ):
            assert split_model_name(name) == (kind, model.path), name
    with pytest.raises(ValueError, match="shipped model 'mappo-small' is torchrl:"):
        split_model_name("sb3:mappo-small")
    assert split_model_name("dnn") is None
    assert split_model_name("torchrl:missing.pt") == ("torchrl", Path("missing.pt"))


def test_an_existing_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mappo-small").write_bytes(b"not a model")
    assert split_model_name("torchrl:mappo-small") == ("torchrl", Path("mappo-small"))


def test_shipped_grids_load_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    grids = catalogue.shipped_grids()
    assert set(grids) == {
        "faults-quick",
        "faults-full",
        "faults-recovery",
        "faults-world",
        "learned-vs-analytic",
        "shipped-vs-analytic",
        "shipped-vs-analytic-3d",
    }
    for name, path in grids.items():
        assert faultbench.load_grid(name).name == faultbench.load_grid(path).name
    # the path the README used before the grids became package data
    assert faultbench.load_grid("benchmarks/faults-quick.toml").name == "faults-quick"
    with pytest.raises(faultbench.GridError, match="shipped: faults-full, faults-quick"):
        faultbench.load_grid("faults-nope")


def test_cli_lists_models_and_grids_and_says_its_version(capsys):
    assert main(["models"]) == 0
    out = capsys.readouterr().out
    for model in catalogue.shipped_models():
        assert model.name in out and f"--policies {model.name}" in out
    assert main(["bench", "faults", "--list"]) == 0
    out = capsys.readouterr().out
    quick = faultbench.load_grid("faults-quick")
    row = next(line for line in out.splitlines() if "faults-quick" in line)
    assert str(len(faultbench.expand(quick))) in row
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith("swarm-cover 0.")
    assert main(["bench", "faults", "--out", "x"]) == 2
    assert "needs --grid" in capsys.readouterr().err


@pytest.mark.slow
def test_the_wheel_installs_and_runs_from_an_empty_directory(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation"]
        + ["-w", str(dist), str(ROOT)],
        check=True,
        cwd=tmp_path,
    )
    (wheel,) = dist.glob("swarm_cover_env-*.whl")
    members = zipfile.ZipFile(wheel).namelist()
    for model in catalogue.shipped_models():
        assert f"agents/models/{model.path.name}" in members
    assert "agents/models/models.json" in members and "agents/models/cards.json" in members
    for name in catalogue.shipped_grids():
        assert f"baselines/grids/{name}.toml" in members
    for asset in ("viewer.min.js", "page.html", "THREE-LICENSE"):
        assert f"swarm_cover_env/viewer_assets/{asset}" in members

    venv = tmp_path / "venv"
    # the venv sees this machine's packages (torch, numba ...) but gets the package itself
    # from the wheel, not from the source tree's editable install
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    bin_dir = venv / "bin"
    subprocess.run(
        [str(bin_dir / "python"), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True
    )
    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        done = subprocess.run(
            list(args), cwd=work, env=env, capture_output=True, text=True, check=False
        )
        assert done.returncode == 0, f"{args}: {done.stderr[-3000:]}"
        return done

    where = run(
        "python",
        "-c",
        "import swarm_cover_env, agents, baselines; "
        "print(swarm_cover_env.__file__, agents.__file__, baselines.__file__)",
    ).stdout.split()
    assert all(Path(p).is_relative_to(venv) for p in where), where

    run("swarm-cover", "--version")
    # the README's main job
    main_job = "run paper-s2 --seed 0 --json results/paper-s2.json --plot results/paper-s2.png"
    run("swarm-cover", *main_job.split(), "--gif", "results/paper-s2.gif", "--html", VIEWER)
    for picture in ("paper-s2.png", "paper-s2.gif"):
        assert (work / "results" / picture).stat().st_size > 10_000
    # the viewer's bundle comes from the wheel's package data
    assert "bundles three.js" in (work / VIEWER).read_text()
    assert json.loads((work / "results" / "paper-s2.json").read_text())
    # a shipped model by name, and a shipped grid by name
    run(
        "swarm-cover",
        "eval",
        "paper-s2",
        "--policies",
        "dnn,mappo-paper-s2",
        "--seeds",
        "0-1",
        "--json",
        "eval.json",
    )
    rows = json.loads((work / "eval.json").read_text())["episodes"]
    assert [r["policy"] for r in rows] == ["dnn", "dnn", "torchrl:mappo-paper-s2.pt"] + [
        "torchrl:mappo-paper-s2.pt"
    ]
    assert all(r["rate"] > 0.9 for r in rows)
    listing = run("swarm-cover", "bench", "faults", "--list").stdout
    assert "faults-quick" in listing
    run("swarm-cover", "bench", "faults", "--grid", "faults-quick", "--out", "fq", "--dry-run")
