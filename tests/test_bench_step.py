"""benchmarks/bench_step.py: the step budget's pieces, share and ceiling, as printed and written."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_step  # noqa: E402 - a script of benchmarks/, not a package


def test_budget_reports_every_piece_and_the_share_from_its_medians(tmp_path, capsys):
    out = tmp_path / "budget.json"
    results = bench_step.main(
        ["--scenarios", "small", "--envs", "2", "--rounds", "2", "--steps", "2", "--json", str(out)]
    )
    assert json.loads(out.read_text()) == results
    case = results["cases"]["small"]
    assert (case["B"], case["N"]) == (2, 20)
    assert set(case["ms"]) == set(bench_step.PIECES)
    for name, values in case["ms_per_round"].items():
        assert len(values) == 2
        assert all(math.isfinite(v) and v > 0 for v in values), name
        assert case["ms"][name] == pytest.approx(sorted(values)[0] / 2 + sorted(values)[1] / 2)
    ms = case["ms"]
    assert case["share"] == pytest.approx(ms["simulator"] / ms["env"])
    pieces = ms["lloyd"] + ms["neighbours"] + ms["observe"]
    assert case["ceiling"] == pytest.approx(ms["simulator"] / (ms["simulator"] + pieces / 2))
    printed = capsys.readouterr().out
    assert "small (B = 2, N = 20)" in printed
    assert f"ceiling {case['ceiling']:.0%}" in printed


def test_a_new_frame_computes_what_the_env_frame_computed():
    from swarm_cover_env.batch import SwarmCoverBatchEnv

    env = SwarmCoverBatchEnv(3, scenario="small")
    env.reset(seed=5)
    env.step(env.action_space.sample())
    frame = env.batch.new_frame()
    assert frame.coverage_cost.tolist() == env.batch.frame.coverage_cost.tolist()
    k = env.batch.config.observation.k_neighbors
    assert frame.neighbours_k(k)[1].tolist() == env.batch.frame.neighbours_k(k)[1].tolist()
