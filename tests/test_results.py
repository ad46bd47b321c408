"""Results files: atomic rows, validated resume, one experiment per file."""

from __future__ import annotations

import csv

import pytest

from baselines.harness import evaluate
from swarm_cover_env.results import ResultsFile, ResultsFileError

FIELDS = ["policy", "seed", "rate"]
TIMING = {"policy_ms"}  # wall-clock columns differ between runs


def _rows(path):
    with path.open() as handle:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(handle)]


def _file(path, experiment=None):
    return ResultsFile(path, FIELDS, ("policy", "seed"), experiment or {"scenario": "small"})


def _reference(tmp_path):
    ref = tmp_path / "ref.csv"
    results = _file(ref)
    for seed in range(4):
        results.append({"policy": "dnn", "seed": seed, "rate": seed / 4})
    return ref


@pytest.mark.parametrize(
    "damage",
    [
        lambda text: text[: text.rstrip("\n").rfind("\n") + 1] + text.splitlines()[-1][:5],
        lambda text: text.rstrip("\n"),  # a complete last row without its newline
        lambda text: "",  # 0-byte file
        lambda text: text.splitlines()[0][:7],  # header cut off
    ],
    ids=["cut-off-row", "no-newline", "empty", "cut-header"],
)
def test_resume_after_damage_gives_the_uninterrupted_rows(tmp_path, damage):
    ref = _reference(tmp_path)
    path = tmp_path / "run.csv"
    path.write_text(damage(ref.read_text()))
    results = _file(path)
    for seed in range(4):
        row = {"policy": "dnn", "seed": seed, "rate": seed / 4}
        if not results.has(row):
            results.append(row)
    assert path.read_text() == ref.read_text()


def test_bad_header_and_other_experiment_are_refused(tmp_path):
    path = tmp_path / "run.csv"
    path.write_text("experiment,policy,seed,colour\n")
    with pytest.raises(ResultsFileError, match="columns"):
        _file(path)
    other = tmp_path / "other.csv"
    _file(other, {"scenario": "small"}).append({"policy": "dnn", "seed": 0, "rate": 1.0})
    with pytest.raises(ResultsFileError, match=r"another experiment.*scenario"):
        _file(other, {"scenario": "paper-s1"})
    with pytest.raises(ResultsFileError, match="already recorded"):
        _file(other).append({"policy": "dnn", "seed": 0, "rate": 1.0})


def test_evaluate_appends_refuses_duplicates_and_other_faults(tmp_path):
    path = tmp_path / "eval.csv"
    evaluate("small", ["hover"], [0], csv_path=path)
    evaluate("small", ["hover"], [1], csv_path=path)  # appends, never deletes
    assert [r["seed"] for r in _rows(path)] == ["0", "1"]
    with pytest.raises(ValueError, match="already records hover seed 1"):
        evaluate("small", ["hover"], [1], csv_path=path)
    rows = evaluate("small", ["hover"], [0, 1, 2], csv_path=path, resume=True)
    assert [r["seed"] for r in rows] == [0, 1, 2]
    with pytest.raises(ValueError, match=r"another experiment.*faults"):
        evaluate("small", ["hover"], [3], csv_path=path, resume=True, faults=["static:1"])
    with pytest.raises(ValueError, match=r"another experiment.*scenario"):
        evaluate("small-faulty", ["hover"], [3], csv_path=path, resume=True)
