"""benchmarks/learned_vs_analytic.py: its tables and the guard on the SB3 rows' settings."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import learned_vs_analytic as lva  # noqa: E402 - a script of benchmarks/, not a package


def _cell(policy: str, mode: str, faulty: float, awareness: str, rate: float) -> dict:
    row = {"scenario": "paper-s1", "policy": policy, "mode": mode, "faulty": faulty}
    row["awareness"] = awareness
    for key, value in {"rate": rate, "coverage": 0.5, "w2": 6.0, "collisions": 20.0}.items():
        row[key], row[f"{key}_ci"] = value, 0.1
    row["min_separation"], row["min_separation_ci"] = 0.2, float("nan")
    return row


def test_tables_place_each_case_and_shorten_model_paths():
    summary = [
        _cell("dnn", "none", 0.0, "none", 1.0),
        _cell("dnn", "static", 0.05, "unknown", 0.93),
        _cell("torchrl:agents/models/mappo-paper-s1.pt", "static", 0.05, "unknown", 0.97),
    ]
    compact = lva.table(summary).splitlines()
    assert compact[0].startswith("| paper-s1 | no fault | 5 % static, known | 5 % static, unknown")
    dnn = next(line for line in compact if line.startswith("| dnn |")).split(" | ")
    assert dnn[1] == "1.00 ± 0.10 / 0.50 ± 0.10 / 20 ± 0" and dnn[2] == "–"
    assert dnn[3].startswith("0.93 ± 0.10")
    assert any(line.startswith("| mappo-paper-s1 | – | – | 0.97") for line in compact)
    full = lva.full_table(summary)
    assert "| paper-s1, 5 % static, unknown | rate | H_T/H_0 | W2 [m] |" in full
    # a one-seed interval (NaN half-width) prints the mean alone
    assert "| mappo-paper-s1 | 0.97 ± 0.10 | 0.50 ± 0.10 | 6.0 ± 0.1 | 20 ± 0 | 0.20 |" in full


def test_case_plot_draws_one_bar_per_policy_and_case(tmp_path):
    import matplotlib.image

    summary = [
        _cell(policy, mode, faulty, aware or "none", rate)
        for policy in ("dnn", "torchrl:agents/models/mappo-paper-s1.pt")
        for (mode, faulty, aware, _), rate in zip(
            lva.CASES, (1.0, 0.99, 0.95, 0.96, 0.97), strict=True
        )
    ]
    path = lva.plot_cases(summary, tmp_path / "cases.png", "paper-s1")
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 500 and image.shape[1] > 1000
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_sb3_row_refuses_a_model_trained_with_other_settings(tmp_path):
    record = tmp_path / "sb3-ppo.json"
    spec = {**lva._sb3_spec("sb3-ppo"), "ppo_timesteps": 1}
    record.write_text(json.dumps({"spec": spec}))
    (tmp_path / "sb3-ppo.zip").write_bytes(b"")
    with pytest.raises(ValueError, match="trained with other settings"):
        lva.train_sb3_row("sb3-ppo", tmp_path)
    record.write_text(json.dumps({"spec": lva._sb3_spec("sb3-ppo")}))
    assert lva.train_sb3_row("sb3-ppo", tmp_path) == tmp_path / "sb3-ppo.zip"  # found, kept


def test_grid_lists_every_sb3_row():
    from baselines import faultbench

    grid = faultbench.load_grid(lva.GRID)
    for name in lva.SB3_ROWS:
        assert f"sb3:results/learned-vs-analytic/models/{name}.zip" in grid.policies


def test_paired_rate_gain_pairs_the_same_episodes_under_unknown_faults():
    def row(policy, seed, rate, awareness="unknown", mode="static", faulty="0.05"):
        return {
            "policy": policy, "scenario": "paper-s1", "mode": mode, "faulty": faulty,
            "awareness": awareness, "seed": seed, "rate": str(rate),
        }  # fmt: skip

    learned = "torchrl:agents/models/mappo-paper-s1.pt"
    rows = [
        row("dnn", "400", 0.90), row(learned, "400", 0.95),
        row("dnn", "401", 1.00), row(learned, "401", 1.00),
        row("dnn", "402", 0.96), row(learned, "402", 0.94),
        # known faults and fault-free episodes are not paired
        row("dnn", "400", 0.5, awareness="known"), row(learned, "400", 1.0, awareness="known"),
        row("dnn", "400", 0.5, mode="none", faulty="0"),
        row(learned, "400", 1.0, mode="none", faulty="0"),
    ]  # fmt: skip
    text = lva.paired_rate_gain(rows)
    line = next(x for x in text.splitlines() if x.startswith("| mappo-paper-s1 |"))
    assert "+0.0100 ±" in line and "(n = 3)" in line and line.endswith("| 1 / 1 / 1 |")
    assert "| dnn |" not in text  # the DNN is the reference, not a row
