"""Results files: atomic rows, validated resume, one experiment per file."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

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


# --- one writer -------------------------------------------------------------------------------


def test_a_second_writer_is_refused_at_once_naming_the_holder(tmp_path):
    import os
    import socket
    import subprocess
    import sys

    path = tmp_path / "run.csv"
    with _file(path) as first:
        first.append({"policy": "dnn", "seed": 0, "rate": 1.0})
        with pytest.raises(ResultsFileError, match=rf"being written by pid {os.getpid()} on "):
            _file(path)
        code = (
            "import sys; from swarm_cover_env.results import ResultsFile\n"
            f"ResultsFile({str(path)!r}, {FIELDS!r}, ('policy', 'seed'), {{'scenario': 'other'}})"
        )
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert proc.returncode != 0 and f"on {socket.gethostname()}" in proc.stderr
    with _file(path) as again:  # released on close
        assert again.done() == {("dnn", "0")}
    assert path.read_text().count("\n") == 2  # the refused writers changed nothing


def test_two_sweeps_on_one_out_do_not_interleave(tmp_path):
    from baselines import faultbench

    grid_path = tmp_path / "grid.toml"
    grid_path.write_text(
        'scenarios = ["small"]\npolicies = ["hover"]\nmodes = ["static"]\nfaulty = [0]\n'
        'onsets = [1.0]\nawareness = ["unknown"]\nseeds = "0-1"\n[env]\nmission_time = 2.0\n'
    )
    grid = faultbench.load_grid(grid_path)
    out = tmp_path / "out"
    seen = []

    def during(row):  # a second sweep starts while the first is writing
        if not seen:
            with pytest.raises(ResultsFileError, match="being written by pid"):
                faultbench.run_grid(grid, out, workers=1, resume=True)
        seen.append(row)

    rows = faultbench.run_grid(grid, out, workers=1, on_row=during)
    assert len(rows) == 2 and len(seen) == 2
    assert (out / "rows.csv").read_text().count("\n") == 3


# --- byte-exact validation -----------------------------------------------------------------------


def test_crlf_file_resumes_without_losing_a_row(tmp_path):
    ref = _reference(tmp_path)
    path = tmp_path / "crlf.csv"
    path.write_bytes(ref.read_bytes().replace(b"\n", b"\r\n"))
    size = path.stat().st_size
    for _ in range(3):  # every resume keeps every row
        with _file(path) as results:
            assert results.done() == {("dnn", str(s)) for s in range(4)}
        assert path.stat().st_size == size
    with _file(path) as results:
        results.append({"policy": "dnn", "seed": 4, "rate": 1.0})
    with _file(path) as results:
        assert len(results.rows) == 5


def test_duplicate_keys_are_refused_with_their_line_numbers(tmp_path):
    ref = _reference(tmp_path)
    lines = ref.read_text().splitlines(keepends=True)
    path = tmp_path / "dup.csv"
    path.write_text("".join([*lines, lines[2]]))  # seed 1 again as line 6
    with pytest.raises(ResultsFileError, match=r"lines 3 and 6 record the same episode"):
        _file(path)


def test_damage_before_the_last_row_is_refused_and_a_line_break_is_never_written(tmp_path):
    ref = _reference(tmp_path)
    lines = ref.read_text().splitlines(keepends=True)
    path = tmp_path / "bad.csv"
    path.write_text("".join([lines[0], "x,y\n", *lines[1:]]))
    with pytest.raises(ResultsFileError, match="line 2 has 2 fields"):
        _file(path)
    path.write_bytes(b"".join([lines[0].encode(), b"\xff\xfe,1,2,3\n", lines[1].encode()]))
    with pytest.raises(ResultsFileError, match="no CSV record"):
        _file(path)
    with (
        _file(tmp_path / "new.csv") as results,
        pytest.raises(ResultsFileError, match="line break"),
    ):
        results.append({"policy": "a\nb", "seed": 0, "rate": 1.0})


def test_short_writes_are_continued_and_a_full_disk_leaves_the_file_as_it_was(
    tmp_path, monkeypatch
):
    import errno
    import os

    from swarm_cover_env import results as module

    path = tmp_path / "run.csv"
    real_write = os.write
    with _file(path) as results:
        results.append({"policy": "dnn", "seed": 0, "rate": 1.0})
        before = path.read_bytes()
        monkeypatch.setattr(module.os, "write", lambda fd, data: real_write(fd, bytes(data)[:3]))
        results.append({"policy": "dnn", "seed": 1, "rate": 0.5})  # 3 bytes at a time
        assert path.read_bytes().startswith(before) and path.read_text().count("\n") == 3
        before = path.read_bytes()
        calls = []

        def full(fd, data):
            calls.append(len(data))
            if len(calls) > 1:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_write(fd, bytes(data)[:5])

        monkeypatch.setattr(module.os, "write", full)
        with pytest.raises(OSError, match=r"row was not recorded.*No space left"):
            results.append({"policy": "dnn", "seed": 2, "rate": 0.25})
        assert path.read_bytes() == before  # the 5 bytes written were cut back off
        assert results.done() == {("dnn", "0"), ("dnn", "1")}


def test_atomic_writes_fsync_the_file_and_its_directory(tmp_path, monkeypatch):
    import os
    import stat

    from swarm_cover_env import results as module

    synced = []
    real = os.fsync

    def record(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        real(fd)

    monkeypatch.setattr(module.os, "fsync", record)
    module.write_atomic(tmp_path / "a.json", "{}")
    assert synced == [False, True] and (tmp_path / "a.json").read_text() == "{}"
    assert not list(tmp_path.glob(".*.tmp"))


# --- inputs by content ---------------------------------------------------------------------------


def test_eval_resume_refuses_another_model_file_of_the_same_name(tmp_path):
    torch = pytest.importorskip("torch")
    shipped = Path(__file__).resolve().parents[1] / "agents" / "models" / "mappo-small.pt"
    data = torch.load(shipped, weights_only=True)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    shutil.copy(shipped, tmp_path / "a" / "policy.pt")
    data["actor"] = {k: v + 0.01 for k, v in data["actor"].items()}
    torch.save(data, tmp_path / "b" / "policy.pt")
    from agents.loading import load_policy

    path = tmp_path / "eval.csv"
    kw = {"env_kwargs": {"mission_time": 2.0}, "csv_path": path}
    evaluate("small", [load_policy(f"torchrl:{tmp_path / 'a' / 'policy.pt'}")], [0], **kw)
    second = load_policy(f"torchrl:{tmp_path / 'b' / 'policy.pt'}")
    assert second.name == "torchrl:policy.pt"  # the same row name: only the content differs
    with pytest.raises(ResultsFileError, match=r"line 2 .*another model file than .*b/policy.pt"):
        evaluate("small", [second], [0, 1], resume=True, **kw)
    rows = evaluate("small", [load_policy(f"torchrl:{tmp_path / 'a' / 'policy.pt'}")], [0, 1],
                    resume=True, **kw)  # fmt: skip
    assert [r["seed"] for r in rows] == [0, 1]


def test_an_edited_scenario_file_invalidates_its_rows_in_eval_and_bench(tmp_path):
    from baselines import faultbench
    from swarm_cover_env.core.scenario_files import example_files

    scenario = tmp_path / "hex.toml"
    shutil.copy(example_files()["hexagon-uncooperative"], scenario)
    path = tmp_path / "eval.csv"
    kw = {"env_kwargs": {"mission_time": 2.0}, "csv_path": path}
    evaluate(str(scenario), ["hover"], [0], **kw)
    grid_path = tmp_path / "grid.toml"
    grid_path.write_text(
        f'scenarios = ["{scenario}"]\npolicies = ["hover"]\nmodes = ["static"]\nfaulty = [0]\n'
        'onsets = [1.0]\nawareness = ["known"]\nseeds = "0"\n[env]\nmission_time = 2.0\n'
    )
    grid = faultbench.load_grid(grid_path)
    faultbench.run_grid(grid, tmp_path / "out", workers=1)
    scenario.write_text(scenario.read_text() + "\n# edited\n")
    with pytest.raises(ResultsFileError, match=r"another scenario file than .*hex.toml"):
        evaluate(str(scenario), ["hover"], [0, 1], resume=True, **kw)
    with pytest.raises(ResultsFileError, match=r"another scenario file than .*hex.toml"):
        faultbench.run_grid(grid, tmp_path / "out", workers=1, resume=True)
