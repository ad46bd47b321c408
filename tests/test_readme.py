"""Every Python code block of the README runs as it stands, each in a fresh interpreter."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_readme_has_the_api_snippets():
    assert len(BLOCKS) >= 5
    joined = "\n".join(BLOCKS)
    for name in ("swarm_cover_v0", "gym.make", "PPO", "SwarmCoverVecEnv", "Simulator"):
        assert name in joined


def test_readme_names_no_file_outside_the_repository():
    docs = README + "".join(p.read_text() for p in (ROOT / "docs").glob("*.md"))
    # The names of the steering notes users never get, spelt in pieces so that this guard
    # is not itself a reference to them.
    outside = [
        "shared" + "/docs",
        r"\.\./" + "shared",
        "paper" + "-decisions",
        "quadcopter" + "-math",
    ]
    assert not re.search("|".join(outside), docs)


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_block_runs(index, tmp_path):
    if "torchrl" in BLOCKS[index]:
        pytest.importorskip("torchrl", reason="the TorchRL block needs pip install -e '.[torchrl]'")
    if "rllib" in BLOCKS[index]:
        pytest.importorskip("ray.rllib", reason="the RLlib block needs pip install -e '.[rllib]'")
    proc = subprocess.run(
        [sys.executable, "-c", BLOCKS[index]],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, f"block {index} failed:\n{BLOCKS[index]}\n{proc.stderr[-2000:]}"
