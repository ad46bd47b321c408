"""Every Python code block of the README and of the documentation pages runs as it stands.

Each block runs in a fresh interpreter, in an empty directory.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
PAGES = {p.name: p.read_text() for p in sorted((ROOT / "docs").glob("*.md"))}


def _blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


BLOCKS = [("README.md", b) for b in _blocks(README)] + [
    (f"docs/{name}", b) for name, text in PAGES.items() for b in _blocks(text)
]


def test_readme_has_the_api_snippets_and_the_docs_the_rest():
    here = "\n".join(_blocks(README))
    for name in ("swarm_cover_v0", "gym.make", "PPO", "SwarmCoverBatchEnv"):
        assert name in here, name
    documented = "\n".join(block for _, block in BLOCKS)
    for name in ("SwarmCoverVecEnv", "Simulator", "PettingZooWrapper", "train_mappo", "evaluate"):
        assert name in documented, name
    assert len(BLOCKS) >= 12


def test_readme_links_every_documentation_page_and_each_link_resolves():
    linked = set(re.findall(r"\]\(docs/([\w.-]+\.md)\)", README))
    pages = set(PAGES) - {"index.md", "api-constants.md"}
    assert pages <= linked, f"not linked from the README: {sorted(pages - linked)}"
    for text in (README, *PAGES.values()):
        for target in re.findall(r"\]\((?!https?:|#)([^)#\s]+)", text):
            base = ROOT if text is README else ROOT / "docs"
            assert (base / target).exists(), target


def test_readme_names_no_file_outside_the_repository():
    docs = README + "".join(PAGES.values())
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
@pytest.mark.parametrize(
    "index", range(len(BLOCKS)), ids=[f"{p}-{k}" for k, (p, _) in enumerate(BLOCKS)]
)
def test_documented_block_runs(index, tmp_path):
    where, block = BLOCKS[index]
    if "torchrl" in block:
        pytest.importorskip("torchrl", reason="the TorchRL block needs pip install -e '.[torchrl]'")
    if "rllib" in block:
        pytest.importorskip("ray.rllib", reason="the RLlib block needs pip install -e '.[rllib]'")
    if "supersuit" in block:
        pytest.importorskip("supersuit", reason="the SuperSuit block needs the clients extra")
    proc = subprocess.run(
        [sys.executable, "-c", block],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, f"{where} block failed:\n{block}\n{proc.stderr[-2000:]}"
