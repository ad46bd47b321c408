"""Property-based fuzzing of every surface that reads a user's input.

Each surface gets generated inputs (random text and values, and mutations of valid inputs) and
must give a result or a one-line ``ValueError``/``TypeError`` (argparse: exit status 2),
never another exception, never a hang. CI runs :data:`EXAMPLES` (10,000) inputs per surface
(``HYPOTHESIS_PROFILE=ci``); a local run fewer.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import tomllib
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

EXAMPLES = int(
    os.environ.get("FUZZ_EXAMPLES", 10_000 if os.environ.get("HYPOTHESIS_PROFILE") == "ci" else 300)
)
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=10_000,  # ms: an input that takes this long is a hang, not a slow machine
    suppress_health_check=list(HealthCheck),
    database=None,  # 10,000 inputs per surface: no example database to write them to
    phases=[Phase.explicit, Phase.generate, Phase.shrink],  # no slow "explain" tracing
)
EXPECTED = (ValueError, TypeError)
WORKDIR = Path(tempfile.mkdtemp(prefix="swarm-cover-fuzz-"))


def _one_line(exc: BaseException) -> None:
    assert str(exc).strip(), f"{type(exc).__name__} without a message"
    assert "\n" not in str(exc).strip(), f"a message of several lines: {exc}"


def _accepts(call: Any) -> Any:
    """Call; an expected error must be one line. Anything else fails the test."""
    try:
        return call()
    except EXPECTED as exc:
        _one_line(exc)
        return None


# --- values ---------------------------------------------------------------------------------------
SCALARS = st.one_of(
    st.integers(-(10**12), 10**12),
    st.integers(-5, 50),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-100, 100),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["", "0", "-1", "0-3", "static:2", "nan", "1e308", "small", "dnn"]),
)
# Flat values: scalars, and short lists of scalars or pairs (drawing nested structures costs
# more than the surfaces under test, and the loaders' type checks are one level deep).
VALUES = st.one_of(
    SCALARS,
    st.lists(SCALARS, max_size=3),
    st.lists(st.lists(st.floats(-50, 50) | st.integers(-3, 3), max_size=3), max_size=3),
)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
        )
    raise TypeError(type(value))


def _toml(data: dict[str, Any]) -> str:
    """TOML text of a dict whose values are scalars, lists or (one level of) tables."""
    top = [
        f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)
    ]
    tables = [
        f"[{json.dumps(k)}]\n"
        + "\n".join(f"{json.dumps(kk)} = {_toml_value(vv)}" for kk, vv in v.items())
        for k, v in data.items()
        if isinstance(v, dict)
    ]
    return "\n".join(top + tables) + "\n"


def _mutate(data: dict[str, Any], draw: Any) -> dict[str, Any]:
    """A copy of ``data`` with one to three entries replaced, removed or added."""
    out = json.loads(json.dumps(data))
    for _ in range(draw(st.integers(1, 3))):
        tables = [k for k, v in out.items() if isinstance(v, dict)]
        target = out
        if tables and draw(st.booleans()):
            target = out[draw(st.sampled_from(tables))]
        keys = [k for k in target if not isinstance(target[k], dict)]
        action = draw(st.sampled_from(["replace", "replace", "remove", "add"]))
        if action == "add" or not keys:
            target[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
        elif action == "remove":
            del target[draw(st.sampled_from(keys))]
        else:
            key = draw(st.sampled_from(keys))
            target[key] = draw(CHEAP.get(key, VALUES))
    return out


# Keys whose valid values make the work itself slow (a Poisson-disk fill takes seconds in 3D):
# drawn from values that reach every check but not the slow valid range.
CHEAP = {
    "min_separation": st.sampled_from([0, 0.0, -1.0, 1e-9, 1e300, math.nan, math.inf, "3", True])
}


def _write(name: str, text: str | bytes) -> Path:
    path = WORKDIR / f"{os.getpid()}-{name}"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


# --- the CLI's parsers ----------------------------------------------------------------------------
_ARGV_WORDS = st.sampled_from(
    [
        "run",
        "eval",
        "train",
        "network",
        "bench",
        "faults",
        "small",
        "paper-s1",
        "x.toml",
        "--seeds",
        "--seed",
        "--policies",
        "--faults",
        "--env",
        "--json",
        "--csv",
        "--dt",
        "--tf",
        "--duration",
        "--iterations",
        "--timesteps",
        "--resume",
        "--grid",
        "--out",
        "--workers",
        "--dry-run",
        "--trust-model",
        "--algo",
        "--coverage-credit",
        "-1",
        "0",
        "nan",
        "inf",
        "1e308",
        "0-999999999",
        "5-1",
        "{}",
        '{"dt": -1}',
        "[1]",
        "static:2",
        "dnn,hover",
        "sb3:",
        "--plot",
        "--gif",
    ]
)


_PARSER: dict[str, Any] = {}


def _build_parser() -> Any:
    from swarm_cover_env.cli import build_parser

    return build_parser()


@FUZZ
@given(st.lists(st.one_of(_ARGV_WORDS, st.text(max_size=10)), max_size=8))
def test_cli_parser_gives_a_namespace_or_a_usage_error(argv):
    parser = _PARSER.setdefault("parser", _build_parser())
    with (
        contextlib.redirect_stderr(io.StringIO()) as err,
        contextlib.redirect_stdout(io.StringIO()),
    ):
        try:
            parser.parse_args(argv)
        except SystemExit as exc:
            assert exc.code in (0, 2), (argv, exc.code)
            if exc.code == 2:
                assert "error:" in err.getvalue()  # argparse's usage error


@FUZZ
@given(st.one_of(st.text(max_size=30), st.from_regex(r"\A[0-9 ,\-]{0,30}\Z"), SCALARS))
def test_seed_lists(text):
    from swarm_cover_env.config import MAX_SEEDS, seed_list

    seeds = _accepts(lambda: seed_list(text))
    if seeds is not None:
        assert seeds == sorted(set(seeds)) and seeds and seeds[0] >= 0 and len(seeds) <= MAX_SEEDS


@FUZZ
@given(st.one_of(st.text(max_size=40), st.dictionaries(st.text(max_size=8), VALUES, max_size=3)))
def test_json_env_options(text):
    """``--env JSON`` as the trainer reads it: an EnvConfig or a one-line error."""
    from agents.common import build_env_config
    from agents.settings import json_object

    def parse():
        data = json_object(text if isinstance(text, str) else json.dumps(text))
        return build_env_config("small", "residual", data)

    import argparse

    try:
        _accepts(parse)
    except argparse.ArgumentTypeError as exc:
        _one_line(exc)


# --- fault specs and reset options ----------------------------------------------------------------
FAULT_TEXT = st.one_of(
    st.text(max_size=24),
    st.builds(
        lambda mode, amount, onset, aware: f"{mode}:{amount}{onset}{aware}",
        st.sampled_from(["static", "freeze", "drift", "crash", "melt", ""]),
        st.one_of(st.integers(-3, 100).map(str), st.floats().map(repr), st.text(max_size=4)),
        st.one_of(
            st.just(""), st.floats().map(lambda f: f"@{f!r}"), st.text(max_size=4).map("@".__add__)
        ),
        st.sampled_from(["", ":unknown", ":detected", ":known", ":maybe", "::"]),
    ),
)


@FUZZ
@given(
    st.one_of(
        FAULT_TEXT,
        st.dictionaries(
            st.sampled_from(["mode", "count", "onset", "awareness", "speed", "x"]),
            SCALARS,
            max_size=5,
        ),
        SCALARS,
    )
)
def test_fault_specs(value):
    from swarm_cover_env.core.faults import parse_fault_spec

    spec = _accepts(lambda: parse_fault_spec(value))
    if spec is not None:
        assert parse_fault_spec(spec) == spec


RESET_OPTIONS = st.one_of(
    st.none(),
    VALUES,
    st.dictionaries(
        st.sampled_from(["faults", "formation_seed", "other"]),
        st.one_of(VALUES, st.lists(FAULT_TEXT, max_size=3)),
        max_size=3,
    ),
)


@FUZZ
@given(st.one_of(st.none(), SCALARS), RESET_OPTIONS)
def test_reset_arguments(seed, options):
    from swarm_cover_env.batch import check_reset_arguments

    _accepts(lambda: check_reset_arguments([seed], [options], 1))


@settings(max_examples=min(EXAMPLES, 200), deadline=None, suppress_health_check=list(HealthCheck))
@given(st.one_of(st.none(), SCALARS), RESET_OPTIONS)
def test_env_reset_with_generated_options(seed, options):
    from swarm_cover_env.env import SwarmCoverEnv

    env = _ENV.setdefault("env", SwarmCoverEnv(scenario="small", mission_time=1.0))
    out = _accepts(lambda: env.reset(seed=seed, options=options))
    if out is not None:
        obs, _ = out
        assert all(np.all(np.isfinite(o)) for o in obs.values())


_ENV: dict[str, Any] = {}


# --- grid and scenario files ----------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]
GRID = tomllib.loads((ROOT / "baselines" / "grids" / "faults-quick.toml").read_text())
GRID_VALUES = st.one_of(
    VALUES,
    st.lists(
        st.sampled_from(["dnn", "hover", "sb3:x.zip", "rllib:.", "small", "static", "unknown"]),
        max_size=3,
    ),
)


@st.composite
def grid_texts(draw):
    if draw(st.integers(0, 9)) == 0:
        return draw(st.text(max_size=60))
    data = _mutate(GRID, draw)
    if draw(st.booleans()):
        data[draw(st.sampled_from(sorted(GRID)))] = draw(GRID_VALUES)
    return _toml(data)


@FUZZ
@given(grid_texts())
def test_grid_files(text):
    from baselines.faultbench import load_grid

    path = _write("grid.toml", text)
    grid = _accepts(lambda: load_grid(path))
    if grid is not None:
        assert grid.seeds and grid.policies and all(math.isfinite(o) for o in grid.onsets)


SCENARIO_FILES = {
    p.stem: tomllib.loads(p.read_text())
    for p in sorted((ROOT / "swarm_cover_env" / "scenario_files").glob("*.toml"))
}
# Uniform interior agents and coarser samples: the Poisson-disk fill is most of a valid file's
# cost (seconds in 3D), and the keys, not the fill, are what is fuzzed.
for _name, _data in SCENARIO_FILES.items():
    if "min_separation" in _data.get("formation", {}):
        _data["formation"]["min_separation"] = 0.0
    if "spacing" in _data.get("samples", {}):
        _data["samples"]["spacing"] = 3.0


@st.composite
def scenario_texts(draw):
    if draw(st.integers(0, 9)) == 0:
        return draw(st.text(max_size=60))
    return _toml(_mutate(SCENARIO_FILES[draw(st.sampled_from(sorted(SCENARIO_FILES)))], draw))


@FUZZ
@given(scenario_texts())
def test_scenario_files(text):
    from swarm_cover_env.core.scenario_files import load_scenario_file

    path = _write("scenario.toml", text)
    scenario = _accepts(lambda: load_scenario_file(path))
    if scenario is not None:
        assert np.all(np.isfinite(scenario.positions)) and np.all(np.isfinite(scenario.targets))


# --- results files --------------------------------------------------------------------------------
FIELDS = ["policy", "seed", "rate"]


def _valid_results(n_rows: int) -> bytes:
    from swarm_cover_env.results import ResultsFile

    path = WORKDIR / f"{os.getpid()}-reference-{n_rows}.csv"
    if not path.exists():
        with ResultsFile(path, FIELDS, ("policy", "seed"), {"s": 1}) as results:
            for seed in range(n_rows):
                results.append({"policy": "dnn", "seed": seed, "rate": seed / 7})
    return (
        path.read_bytes() if path.exists() else ("experiment," + ",".join(FIELDS) + "\n").encode()
    )


@st.composite
def results_bytes(draw):
    valid = _valid_results(draw(st.integers(0, 5)))
    kind = draw(st.sampled_from(["cut", "flip", "insert", "crlf", "random"]))
    if kind == "cut":
        return valid, valid[: draw(st.integers(0, len(valid)))]
    if kind == "crlf":
        return valid, valid.replace(b"\n", b"\r\n")
    if kind == "random":
        return valid, draw(st.binary(max_size=200))
    at = draw(st.integers(0, len(valid)))
    junk = draw(st.binary(min_size=1, max_size=8))
    if kind == "insert":
        return valid, valid[:at] + junk + valid[at:]
    return valid, valid[:at] + junk + valid[at + len(junk) :]


@FUZZ
@given(results_bytes())
def test_results_file_validator(case):
    from swarm_cover_env.results import ResultsFile

    valid, damaged = case
    path = _write("results.csv", damaged)
    (path.parent / (path.name + ".lock")).unlink(missing_ok=True)
    results = _accepts(lambda: ResultsFile(path, FIELDS, ("policy", "seed"), {"s": 1}))
    if results is None:
        assert path.read_bytes() == damaged  # a refused file is left as it was
        return
    with results:
        rows = [tuple(r[k] for k in FIELDS) for r in results.rows]
        expected = [tuple(line.split(",")[1:]) for line in valid.decode().splitlines()[1:]]
        if damaged == valid[: len(damaged)] or damaged == valid.replace(b"\n", b"\r\n"):
            # a cut (a kill mid-write) keeps exactly the rows written whole before it
            assert rows == expected[: len(rows)]
            assert len(rows) == damaged.count(b"\n") - 1 or not damaged.count(b"\n")
        # whatever was accepted can be continued
        results.append({"policy": "fuzz", "seed": len(rows), "rate": 0.5})
    with ResultsFile(path, FIELDS, ("policy", "seed"), {"s": 1}) as again:
        assert len(again.rows) == len(rows) + 1
