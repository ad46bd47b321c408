"""The ``swarm-cover`` command line, run as a user would and its outputs parsed."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from swarm_cover_env.cli import parse_seeds


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "swarm_cover_env.cli", *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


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
