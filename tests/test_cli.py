"""The ``swarm-cover`` command line, run as a user would and its outputs parsed."""

from __future__ import annotations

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


def test_run_bad_arguments():
    proc = run_cli("run", "small", "--dt", "-1")
    assert proc.returncode != 0 and "dt" in proc.stderr
    proc = run_cli("run", "small", "--seeds", "5-1")
    assert proc.returncode != 0 and "reversed" in proc.stderr
