"""The fault-injection benchmark: a grid protocol, engines, resumable rows, tables and curves.

A *grid* (TOML, see ``baselines/grids/faults-quick.toml``; shipped grids load by name) names
scenarios, policies, fault modes, numbers (or fractions) of faulty agents, onsets, awarenesses
(``known``, ``unknown``, ``detected``), seeds and optionally named worlds (``[worlds.NAME]``
tables of :func:`~swarm_cover_env.core.world.world_from_settings` settings, so that "10 % drift
faults under 0.1 m noise and 20 % loss" is one cell). :func:`expand` turns it into one
:class:`Task` per episode:

* every policy meets the same formation and the same faulty agents for a given
  (scenario, seed, mode, count, onset): the fault draw depends on the seed only (as in
  :func:`~baselines.harness.evaluate`), not on the policy or the awareness;
* the fault-free cell (count 0) is run once per (scenario, policy, seed) and shared by every
  mode and awareness; a scenario with its own uncooperative agents (paper-s2) runs it once per
  awareness, which then applies to those agents too.

:func:`run_grid` runs the tasks on an engine (``local``: a process pool; ``ray``: Ray Core
tasks on ``ray.init(address)``) and appends one row per finished episode to a
:class:`~swarm_cover_env.results.ResultsFile` keyed by the task: a kill at any moment loses
at most the episodes in flight, and ``resume`` runs only what is missing. A task's row does
not depend on the engine, the number of workers or the order (apart from ``policy_ms``).
:func:`summarize_grid`, :func:`plot_resilience` and :func:`plot_locality` make the tables
and pictures.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from baselines.catalogue import resolve_grid, shipped_models
from baselines.harness import (
    DETECTION_FIELDS,
    METRICS,
    episode_inputs,
    inputs_text,
    mean_interval,
)
from baselines.model_files import check_model_file, model_digest, split_model_name
from swarm_cover_env.config import seed_list
from swarm_cover_env.core.faults import AWARENESS, FAULT_MODES
from swarm_cover_env.core.registry import available_scenarios
from swarm_cover_env.core.workers import set_threads
from swarm_cover_env.results import INPUTS, ResultsFile, write_atomic

__all__ = [
    "ENGINES",
    "GRID_KEYS",
    "LOCALITY_EDGES",
    "ROW_FIELDS",
    "Grid",
    "GridError",
    "Task",
    "check_drawable",
    "chunk_tasks",
    "estimate",
    "expand",
    "grid_inputs",
    "load_grid",
    "plot_locality",
    "plot_resilience",
    "run_chunk",
    "run_grid",
    "run_task",
    "summarize_grid",
    "write_summary",
]

PROTOCOL = 4  # bump when a row's meaning changes; part of the results file's experiment
ENGINES = ("local", "ray")
# Distance from a scored agent's start to the nearest faulty agent's, in formation spacings
# (median nearest-neighbour distance): bin edges of the locality plot.
LOCALITY_EDGES = (0.0, 1.5, 2.5, 3.5, 5.0, 8.0, math.inf)
GRID_KEYS = {
    "name": "a short name (str)",
    "description": "free text (str)",
    "scenarios": "scenario names or .toml paths (list of str)",
    "policies": "policy names, sb3:PATH included (list of str)",
    "modes": f"fault modes, of {FAULT_MODES} (list of str)",
    "faulty": "numbers of faulty agents (ints) or fractions of the eligible ones (floats < 1)",
    "onsets": "fault onsets in s (list of numbers >= 0)",
    "awareness": f"of {AWARENESS} (list of str)",
    "seeds": "seeds: a list of ints or a range text such as '100-119'",
    "speed": "speed scale of drift, random-walk and adversarial faults in m/s (number)",
    "env": "EnvConfig fields for every episode (table)",
    "worlds": "named worlds, an axis of the grid: [worlds.NAME] tables of world settings "
    "such as 'sensing.position_noise' = 0.1 (default: one world, 'default', the [env] one)",
    "trust_models": "load model files with their frameworks' own loaders, which run code "
    "from them (bool, default false)",
}
DEFAULT_WORLD = "default"  # a grid without [worlds]: the [env] table's world
MAX_EPISODES = 1_000_000  # episodes one grid may hold: its tasks are expanded in memory
_REQUIRED = ("scenarios", "policies", "modes", "faulty", "onsets", "awareness", "seeds")


class GridError(ValueError):
    """A grid file that cannot be used; the message names the file, the key and the cause."""


@dataclass(frozen=True)
class Grid:
    """A parsed grid (see the module docstring); build it with :func:`load_grid`."""

    name: str
    scenarios: tuple[str, ...]
    policies: tuple[str, ...]
    modes: tuple[str, ...]
    faulty: tuple[int | float, ...]
    onsets: tuple[float, ...]
    awareness: tuple[str, ...]
    seeds: tuple[int, ...]
    speed: float = 1.0
    env: dict[str, Any] = dataclasses.field(default_factory=dict)
    description: str = ""
    trust_models: bool = False
    worlds: dict[str, dict[str, Any]] = dataclasses.field(
        default_factory=lambda: {DEFAULT_WORLD: {}}
    )


@dataclass(frozen=True)
class Task:
    """One episode of the grid: the row key, and everything it needs to run.

    ``mode`` is ``"none"`` (and ``onset`` 0) for the fault-free cell; ``faulty`` is a count
    (int) or a fraction (float) of the eligible agents; ``world`` names the grid's world, whose
    settings are in ``env`` (as its ``world`` field).
    """

    scenario: str
    policy: str
    mode: str
    faulty: int | float
    onset: float
    awareness: str
    seed: int
    speed: float
    env: tuple[tuple[str, Any], ...]
    world: str = DEFAULT_WORLD

    @property
    def fault(self) -> str | None:
        """The fault spec text, None for the fault-free cell."""
        if self.mode == "none":
            return None
        return f"{self.mode}:{_amount_text(self.faulty)}@{self.onset:g}:{self.awareness}"

    def key(self) -> dict[str, Any]:
        """The row key columns."""
        return {
            "scenario": self.scenario,
            "world": self.world,
            "policy": self.policy,
            "mode": self.mode,
            "faulty": self.faulty,
            "onset": self.onset,
            "awareness": self.awareness,
            "seed": self.seed,
        }


def _amount_text(amount: int | float) -> str:
    """A count or fraction as fault-spec text (a fraction keeps its decimal point)."""
    return repr(float(amount)) if isinstance(amount, float) else str(amount)


KEY_FIELDS = ("scenario", "world", "policy", "mode", "faulty", "onset", "awareness", "seed")
METRIC_FIELDS = tuple(METRICS)  # the harness's metrics, in its order
# "detections": JSON [[agent, time s, [observers]], ...], who was flagged, when, by whom.
ROW_FIELDS = [
    *KEY_FIELDS,
    "n_faulty",
    *METRIC_FIELDS,
    *DETECTION_FIELDS,
    "locality",
    "detections",
    INPUTS,  # content digests of the model and scenario files (ResultsFile.check_inputs)
]


# Grid files ----------------------------------------------------------------------------------
def _fail(path: Path, key: str, message: str) -> GridError:
    return GridError(f"grid {path}: key {key!r}: {message}")


def _list_of(path: Path, data: dict[str, Any], key: str, kind: type | tuple[type, ...]) -> list:
    value = data[key]
    if not isinstance(value, list) or not value:
        raise _fail(path, key, f"must be a non-empty list ({GRID_KEYS[key]}), got {value!r}")
    for item in value:
        if isinstance(item, bool) or not isinstance(item, kind):
            raise _fail(path, key, f"{item!r} is not valid ({GRID_KEYS[key]})")
    if len(set(map(repr, value))) != len(value):
        raise _fail(path, key, f"repeats an entry: {value!r}")
    return value


def load_grid(path: str | Path) -> Grid:
    """Read and check a grid file, or a shipped grid by name (``faults-quick``).

    A path that exists is read; otherwise the name is looked up among the shipped grids
    (:func:`baselines.catalogue.resolve_grid`).

    Raises
    ------
    GridError
        On a missing file (the shipped grids are listed), bad TOML, an unknown or missing key,
        or a value out of range: one line naming the key and what it allows.
    """
    try:
        path = resolve_grid(path)
    except ValueError as exc:
        raise GridError(str(exc)) from None
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise GridError(f"grid {path}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise GridError(f"grid {path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - set(GRID_KEYS))
    if unknown:
        raise _fail(path, unknown[0], f"unknown key; allowed keys are {sorted(GRID_KEYS)}")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise _fail(path, missing[0], f"is required ({GRID_KEYS[missing[0]]})")
    scenarios = _list_of(path, data, "scenarios", str)
    known = available_scenarios()
    for name in scenarios:
        if name not in known and not name.endswith(".toml"):
            raise _fail(path, "scenarios", f"{name!r} is not one of {known} or a .toml path")
    policies = _list_of(path, data, "policies", str)
    for policy in policies:
        _check_policy_name(path, policy)
    modes = _list_of(path, data, "modes", str)
    for mode in modes:
        if mode not in FAULT_MODES:
            raise _fail(path, "modes", f"{mode!r} is not one of {FAULT_MODES}")
    faulty = _list_of(path, data, "faulty", (int, float))
    for amount in faulty:
        if amount < 0 or (isinstance(amount, float) and amount >= 1.0):
            raise _fail(path, "faulty", f"{amount!r}: counts are ints >= 0, fractions in [0, 1)")
    onsets = [float(o) for o in _list_of(path, data, "onsets", (int, float))]
    if any(not math.isfinite(o) or o < 0 for o in onsets):
        raise _fail(path, "onsets", f"must be finite and >= 0 s, got {onsets}")
    awareness = _list_of(path, data, "awareness", str)
    for aware in awareness:
        if aware not in AWARENESS:
            raise _fail(path, "awareness", f"{aware!r} is not one of {AWARENESS}")
    raw_seeds = data["seeds"]
    try:
        seeds = (
            seed_list(raw_seeds)
            if isinstance(raw_seeds, str)
            else [int(s) for s in _list_of(path, data, "seeds", int)]
        )
    except (TypeError, ValueError) as exc:
        raise _fail(path, "seeds", f"{exc} ({GRID_KEYS['seeds']})") from None
    if min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise _fail(path, "seeds", f"must be distinct and >= 0, got {raw_seeds!r}")
    speed = data.get("speed", 1.0)
    if (
        isinstance(speed, bool)
        or not isinstance(speed, int | float)
        or not math.isfinite(speed)
        or speed < 0
    ):
        raise _fail(path, "speed", f"must be a finite number >= 0 m/s, got {speed!r}")
    env = data.get("env", {})
    if not isinstance(env, dict):
        raise _fail(path, "env", f"must be a table of EnvConfig fields, got {env!r}")
    mission_time = _check_env(path, env)
    late = [o for o in onsets if o >= mission_time]
    if late:
        raise _fail(
            path,
            "onsets",
            f"{late[0]:g} s is not within the mission (0 to {mission_time:g} s): "
            "the fault would never fire",
        )
    worlds = _worlds(path, data.get("worlds"), env)
    trust = data.get("trust_models", False)
    if not isinstance(trust, bool):
        raise _fail(path, "trust_models", f"must be true or false, got {trust!r}")
    cells = sum(1 for a in faulty if a != 0) * len(modes) * len(onsets) * len(awareness)
    cells += len(awareness) if any(a == 0 for a in faulty) else 0
    episodes = len(scenarios) * len(worlds) * len(policies) * cells * len(seeds)
    if episodes > MAX_EPISODES:
        raise _fail(
            path, "seeds", f"the grid holds {episodes:,} episodes, more than {MAX_EPISODES:,}"
        )
    return Grid(
        name=str(data.get("name", path.stem)),
        description=str(data.get("description", "")),
        scenarios=tuple(scenarios),
        policies=tuple(policies),
        modes=tuple(modes),
        faulty=tuple(faulty),
        onsets=tuple(onsets),
        awareness=tuple(awareness),
        seeds=tuple(seeds),
        speed=float(speed),
        env=dict(env),
        trust_models=trust,
        worlds=worlds,
    )


def _worlds(path: Path, raw: Any, env: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The grid's ``[worlds]`` axis, each world checked whole (one line naming it)."""
    from swarm_cover_env.core.world import world_from_settings

    if raw is None:
        return {DEFAULT_WORLD: {}}
    if "world" in env:
        raise _fail(path, "worlds", "give the world in [worlds] or in [env.world], not both")
    if not isinstance(raw, dict) or not raw:
        raise _fail(path, "worlds", f"must be a non-empty table ({GRID_KEYS['worlds']})")
    for name, settings in raw.items():
        if not isinstance(settings, dict):
            raise _fail(path, f"worlds.{name}", f"must be a table, got {settings!r}")
        if not name or any(c in name for c in ",\n\r"):
            raise _fail(path, f"worlds.{name}", "a world name must be non-empty, without commas")
        try:
            world_from_settings(settings)
        except (TypeError, ValueError) as exc:
            raise _fail(path, f"worlds.{name}", str(exc)) from None
    return {str(name): dict(settings) for name, settings in raw.items()}


def _check_policy_name(path: Path, policy: str) -> None:
    """A scripted policy's name, or a model path of its kind's layout (nothing is read).

    A model path that does not exist yet passes: a script may train the model before it runs
    the grid (benchmarks/learned_vs_analytic.py). :func:`run_grid` and :func:`estimate` refuse
    it before any episode.
    """
    from baselines.policies import POLICIES

    try:
        parsed = split_model_name(policy)
        if parsed is not None:
            if parsed[1].exists():
                check_model_file(policy)
            return
    except ValueError as exc:
        raise _fail(path, "policies", str(exc)) from None
    if policy not in POLICIES:
        raise _fail(
            path,
            "policies",
            f"{policy!r} is not one of {sorted(POLICIES)}, a shipped model "
            f"({', '.join(m.name for m in shipped_models())}) or sb3:PATH, torchrl:PATH, rllib:DIR",
        )


def _check_env(path: Path, env: dict[str, Any]) -> float:
    """Check the grid's EnvConfig fields; returns the mission time they give (s)."""
    from swarm_cover_env.config import EnvConfig

    names = {f.name for f in dataclasses.fields(EnvConfig)}
    reserved = {"scenario", "faults", "uncooperative_awareness"}
    for key in env:
        if key not in names or key in reserved:
            allowed = sorted(names - reserved)
            raise _fail(path, f"env.{key}", f"is not an EnvConfig field a grid may set: {allowed}")
    try:
        return float(EnvConfig(**env).mission_time)
    except (TypeError, ValueError) as exc:
        raise _fail(path, "env", str(exc)) from None


def check_drawable(grid: Grid) -> None:
    """Check, before any episode runs, that every number of faulty agents can be drawn.

    Builds each scenario's formation of the first seed with each count or fraction (the
    eligible agents, interior and non-core, depend on the formation only a little).

    Raises
    ------
    GridError
        Naming the scenario and the count that asks for more agents than are eligible.
    """
    from swarm_cover_env.core.episode import Episode
    from swarm_cover_env.core.registry import make_scenario

    for scenario in grid.scenarios:
        formation = make_scenario(scenario, seed=grid.seeds[0])
        for amount in grid.faulty:
            if amount == 0:
                continue
            try:
                Episode(formation, faults=[f"static:{_amount_text(amount)}:unknown"])
            except ValueError as exc:
                raise GridError(
                    f"grid {grid.name}: key 'faulty': {amount!r} on {scenario!r}: {exc}"
                ) from None


def _has_own_uncooperative(scenario: str) -> bool:
    from swarm_cover_env.core.registry import make_scenario

    return bool(make_scenario(scenario, seed=0).uncooperative)


class _FrozenTable(tuple):
    """A nested ``[env]`` table (``[env.world.sensing]``, ...) as sorted, hashable pairs."""

    __slots__ = ()


def _freeze(value: Any) -> Any:
    if isinstance(value, dict):
        return _FrozenTable(sorted((k, _freeze(v)) for k, v in value.items()))
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    if isinstance(value, _FrozenTable):
        return {k: _thaw(v) for k, v in value}
    return value


def _frozen_env(grid: Grid, world: str = DEFAULT_WORLD) -> tuple[tuple[str, Any], ...]:
    """The grid's ``[env]`` settings with ``world``'s, hashable (tasks are keyed by them)."""
    env = dict(grid.env)
    if grid.worlds.get(world):
        env["world"] = grid.worlds[world]
    return tuple(sorted((k, _freeze(v)) for k, v in env.items()))


def expand(grid: Grid) -> list[Task]:
    """Every episode of the grid, fault-free cells once per (scenario, policy, seed).

    Order: scenario, fault cell, policy, seed; the rows do not depend on it.
    """
    tasks: list[Task] = []
    for scenario, world in ((s, w) for s in grid.scenarios for w in grid.worlds):
        env = _frozen_env(grid, world)
        own = _has_own_uncooperative(scenario)
        cells: list[tuple[str, int | float, float, str]] = []
        if any(a == 0 for a in grid.faulty):
            for aware in grid.awareness if own else ("none",):
                cells.append(("none", 0, 0.0, aware))
        for mode in grid.modes:
            for amount in grid.faulty:
                if amount == 0:
                    continue
                for onset in grid.onsets:
                    for aware in grid.awareness:
                        cells.append((mode, amount, onset, aware))
        for mode, amount, onset, aware in cells:
            for policy in grid.policies:
                for seed in grid.seeds:
                    tasks.append(
                        Task(
                            scenario,
                            policy,
                            mode,
                            amount,
                            onset,
                            aware,
                            seed,
                            grid.speed,
                            env,
                            world,
                        )
                    )
    return tasks


# Running one task --------------------------------------------------------------------------
_WORLDS: dict[Any, Any] = {}  # per process: env and policy reused across tasks of one kind


PolicyFactory = Callable[[str], Any]


def _world(task: Task, factory: PolicyFactory | None) -> tuple[Any, Any]:
    """The task's world ``(EnvConfig, policy)``, built once per process and kind of task."""
    from baselines.policies import make_policy
    from swarm_cover_env.config import config_from_kwargs

    aware = task.awareness if task.awareness in AWARENESS else "known"
    key = (task.scenario, task.policy, task.env, aware)
    if key not in _WORLDS:
        policy = (factory or make_policy)(task.policy)
        overrides = dict(getattr(policy, "env_overrides", None) or {})
        settings = {
            **{k: _thaw(v) for k, v in task.env},
            **overrides,
            "uncooperative_awareness": aware,
        }
        _WORLDS[key] = (config_from_kwargs(None, {"scenario": task.scenario, **settings}), policy)
    return _WORLDS[key]


CHUNK = 16  # matched episodes of one world flown as one batch (rows land per chunk)


def chunk_tasks(tasks: Sequence[Task], size: int = CHUNK) -> list[list[Task]]:
    """The tasks in chunks of at most ``size`` that share a world: one batch of swarms each.

    A world is (scenario, policy, env settings, awareness); the fault cases and seeds of a
    chunk may differ. Chunks keep the tasks' order within a world; the worlds come in the
    order of their first task.
    """
    groups: dict[tuple[Any, ...], list[Task]] = {}
    for task in tasks:
        aware = task.awareness if task.awareness in AWARENESS else "known"
        groups.setdefault((task.scenario, task.policy, task.env, aware), []).append(task)
    return [
        group[first : first + size]
        for group in groups.values()
        for first in range(0, len(group), size)
    ]


def _bin_locality(nearest: Sequence[float], missed_agents: Sequence[int], scored: Any) -> str:
    """JSON counts of scored agents and misses per :data:`LOCALITY_EDGES` bin."""
    edges = np.array(LOCALITY_EDGES)
    where = np.clip(
        np.searchsorted(edges, np.asarray(nearest), side="right") - 1, 0, len(edges) - 2
    )
    agents = np.bincount(where, minlength=len(edges) - 1)
    miss = np.isin(np.asarray(scored), np.asarray(missed_agents, dtype=np.int64))
    misses = np.bincount(where[miss], minlength=len(edges) - 1)
    return json.dumps({"agents": agents.tolist(), "misses": misses.tolist()})


def run_task(task: Task, factory: PolicyFactory | None = None) -> dict[str, Any]:
    """Run one episode of the grid and return its row (every :data:`ROW_FIELDS` column).

    ``factory`` makes a policy from its name (default
    :func:`~baselines.policies.make_policy`; the CLI passes ``agents.loading.load_policy``,
    which also loads ``sb3:``, ``torchrl:`` and ``rllib:`` models); it must be picklable (a
    module-level function, or a :func:`functools.partial` of one) so that worker processes can
    receive it.

    Raises
    ------
    ValueError
        If the fault cannot be drawn (too many faulty agents asked) or a policy is unknown.
    """
    return run_chunk([task], factory)[0]


def _task_faults(task: Task) -> list[Any]:
    from swarm_cover_env.core.faults import parse_fault_spec

    if task.fault is None:
        return []
    return [dataclasses.replace(parse_fault_spec(task.fault), speed=task.speed)]


def run_chunk(tasks: Sequence[Task], factory: PolicyFactory | None = None) -> list[dict[str, Any]]:
    """Rows of tasks that share a world (:func:`chunk_tasks`), flown as one batch of swarms.

    Each row equals :func:`run_task`'s for that task alone: the swarms of a batch do not
    interact. Array policies fly together (:func:`~baselines.harness.run_batch`); a policy
    that speaks only the per-agent protocol flies its tasks one after the other.

    Raises
    ------
    ValueError
        As :func:`run_task`, or if the tasks do not share a world.
    """
    from baselines.harness import run_batch, run_episode
    from baselines.policies import is_array_policy
    from swarm_cover_env.env import SwarmCoverEnv

    worlds = {id(_world(task, factory)[1]) for task in tasks}
    if len(worlds) != 1:
        raise ValueError("run_chunk: the tasks must share a world (see chunk_tasks)")
    config, policy = _world(tasks[0], factory)
    if is_array_policy(policy):
        runs = run_batch(
            config,
            policy,
            [task.seed for task in tasks],
            swarm_faults=[_task_faults(task) for task in tasks],
        )
    else:
        env = SwarmCoverEnv(config=config)
        runs = [run_episode(env, policy, task.seed, _task_faults(task)) for task in tasks]
    inputs = inputs_text(episode_inputs(tasks[0].scenario, policy))
    return [
        {
            **task.key(),
            "n_faulty": len(row["faulty"]),
            **{k: row[k] for k in METRIC_FIELDS},
            **{k: row[k] for k in DETECTION_FIELDS},
            "locality": _bin_locality(
                row["nearest_faulty"], row["missed_agents"], row["scored_agents"]
            ),
            "detections": json.dumps(
                [[e["agent"], round(e["time"], 6), list(e["observers"])] for e in row["detections"]]
            ),
            INPUTS: inputs,
        }
        for task, row in zip(tasks, runs, strict=True)
    ]


# Running the grid --------------------------------------------------------------------------
def experiment_of(grid: Grid) -> dict[str, Any]:
    """What every row of a grid's results file shares: protocol, speed, env settings, worlds."""
    return {
        "protocol": PROTOCOL,
        "speed": grid.speed,
        "env": dict(sorted(grid.env.items())),
        "worlds": {name: grid.worlds[name] for name in sorted(grid.worlds)},
    }


def _results(grid: Grid, out: Path) -> ResultsFile:
    return ResultsFile(out / "rows.csv", ROW_FIELDS, KEY_FIELDS, experiment_of(grid))


def grid_inputs(grid: Grid) -> dict[tuple[str, str], dict[str, tuple[str, str]]]:
    """The files each (scenario, policy) of the grid is made from, by content.

    As :func:`~baselines.harness.episode_inputs`, computed from the names (a model path is
    checked for its kind's layout before it is hashed).

    Raises
    ------
    ValueError
        If a model path is missing, of another layout or too large, or a scenario file cannot
        be read.
    """
    models = {p: model_digest(p) for p in grid.policies}
    out = {}
    for scenario in grid.scenarios:
        for policy in grid.policies:
            inputs = episode_inputs(scenario, None)
            if models[policy] is not None:
                inputs["model"] = (str(split_model_name(policy)[1]), models[policy])  # type: ignore[index]
            out[(scenario, policy)] = inputs
    return out


def _key_text(row: dict[str, Any]) -> tuple[str, ...]:
    return tuple(repr(float(row[k])) if k == "onset" else str(row[k]) for k in KEY_FIELDS)


def run_grid(
    grid: Grid,
    out: str | Path,
    *,
    workers: int | None = None,
    engine: str = "local",
    address: str | None = None,
    resume: bool = False,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    policy_factory: PolicyFactory | None = None,
) -> list[dict[str, Any]]:
    """Run every missing episode of ``grid`` and append its row to ``OUT/rows.csv``.

    Parameters
    ----------
    grid
        From :func:`load_grid`.
    out
        Output directory (created).
    workers
        Parallel episodes (default: the machine's cores); 1 runs in this process.
    engine
        ``"local"`` (a process pool) or ``"ray"`` (Ray Core tasks; ``address`` of a running
        cluster, or a local one started for the run).
    resume
        Continue a results file, running only the missing episodes; without it a file that
        already records one of the grid's episodes is an error. Either way, the rows of a
        file-based policy (``sb3:``, ``torchrl:``, ``rllib:``) or of a scenario file are only
        continued with the same file content (:func:`grid_inputs`, the rows' ``inputs``).
    on_row
        Called with each row as it is written (progress bars); skipped episodes are reported
        as ``{"skipped": True, ...}``.
    policy_factory
        Policy from name, see :func:`run_task`.

    Returns
    -------
    list of dict
        The rows of every task of the grid, read back from the file (parsed numbers).

    Raises
    ------
    ValueError
        On an unknown engine, a bad worker count, episodes already recorded without
        ``resume``, a model or scenario file changed under recorded rows (or during the
        run), a results file held by another writer, or (:class:`GridError`) a number of
        faulty agents that cannot be drawn.
    ImportError
        For ``engine="ray"`` when ray is not installed (``pip install 'swarm-cover-env[ray]'``).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a whole number >= 1, got {workers!r}")
    check_drawable(grid)
    expected = grid_inputs(grid)
    expected_text = {cell: inputs_text(inputs) for cell, inputs in expected.items()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _results(grid, out) as results:
        results.check_inputs(lambda row: expected.get((row["scenario"], row["policy"])))
        tasks = expand(grid)
        done = {_key_text(r) for r in results.records()}
        wanted = {_key_text(t.key()) for t in tasks}
        if done & wanted and not resume:
            raise ValueError(
                f"{results.path} already records {len(done & wanted)} of this grid's episodes: "
                "pass resume (--resume) to continue it, or choose another --out"
            )
        todo = [t for t in tasks if _key_text(t.key()) not in done]
        for task in tasks:
            if _key_text(task.key()) in done and on_row:
                on_row({**task.key(), "skipped": True})
        runner = {"local": _run_local, "ray": _run_ray}[engine]

        def record(row: dict[str, Any]) -> None:
            if row[INPUTS] != expected_text[(row["scenario"], row["policy"])]:
                raise ValueError(
                    f"policy {row['policy']!r} on {row['scenario']!r}: a model or scenario file "
                    f"changed during the run (inputs {row[INPUTS]}, at the start "
                    f"{expected_text[(row['scenario'], row['policy'])]}); its rows so far are "
                    "kept, rerun with --resume once the files are final"
                )
            results.append(row)
            if on_row:
                on_row(row)

        runner(todo, workers, record, address, policy_factory)
        rows = {_key_text(r): r for r in results.records()}
    return [rows[_key_text(t.key())] for t in tasks if _key_text(t.key()) in rows]


def _run_local(
    tasks: Sequence[Task],
    workers: int,
    record: Callable[[dict[str, Any]], None],
    _: Any,
    factory: PolicyFactory | None,
) -> None:
    chunks = chunk_tasks(tasks)
    if workers == 1 or len(chunks) <= 1:
        for chunk in chunks:
            for row in run_chunk(chunk, factory):
                record(row)
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # "spawn": no fork of a process with live threads (progress bars, BLAS pools).
    context = multiprocessing.get_context("spawn")
    slots = context.Value("i", 0)
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_start_worker,
        initargs=(os.getpid(), slots),
    )
    try:
        # Keep a few tasks per worker queued: rows stream back as they finish and an
        # interrupt leaves little queued work behind.
        pending: set[Any] = set()
        queue = iter(chunks)
        for chunk in queue:
            pending.add(pool.submit(run_chunk, chunk, factory))
            if len(pending) >= 2 * workers:
                break
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                for row in future.result():
                    record(row)
                nxt = next(queue, None)
                if nxt is not None:
                    pending.add(pool.submit(run_chunk, nxt, factory))
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _start_worker(parent: int, slots: Any) -> None:
    """Pool-worker start: pin to a core, and exit when the parent is gone.

    One core per worker where the OS allows it (no migrations between episodes); the watch
    thread means a SIGKILL of the parent leaves no orphan worker behind.
    """
    import threading

    with slots.get_lock():
        slot = slots.value
        slots.value += 1
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cores) > 1:
        os.sched_setaffinity(0, {cores[slot % len(cores)]})
        # one core: a helper thread would only take turns with this one (and its waits spin)
        set_threads(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _run_ray(
    tasks: Sequence[Task],
    workers: int,
    record: Callable[[dict[str, Any]], None],
    address: str | None,
    factory: PolicyFactory | None,
) -> None:
    try:
        import ray
    except ImportError:
        raise ImportError("engine 'ray' needs ray: pip install 'swarm-cover-env[ray]'") from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_chunk)
    pending: list[Any] = []
    try:
        pending = [remote.remote(chunk, factory) for chunk in chunk_tasks(tasks)]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for ref in finished:
                for row in ray.get(ref):
                    record(row)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def estimate(
    grid: Grid, *, probe: bool = True, policy_factory: PolicyFactory | None = None
) -> dict[str, Any]:
    """Episodes of the grid and their estimated CPU time.

    With ``probe`` one fault-free episode per (scenario, policy) is timed here and multiplied
    by that pair's episodes; without it, only the counts are returned.

    Returns
    -------
    dict
        ``episodes``, ``cells`` (fault cells × policies), and with ``probe``
        ``cpu_seconds`` and ``probe_seconds`` (per "scenario/policy").
    """
    check_drawable(grid)
    grid_inputs(grid)  # every model file exists and is of its kind, before any probe
    tasks = expand(grid)
    out: dict[str, Any] = {
        "episodes": len(tasks),
        "cells": len(
            {(t.scenario, t.world, t.mode, t.faulty, t.onset, t.awareness, t.policy) for t in tasks}
        ),
    }
    if not probe:
        return out
    seconds: dict[str, float] = {}
    for scenario in grid.scenarios:
        for policy in grid.policies:
            world = next(iter(grid.worlds))
            task = Task(scenario, policy, "none", 0, 0.0, "known", grid.seeds[0], grid.speed,
                        _frozen_env(grid, world), world)  # fmt: skip
            _world(task, policy_factory)  # build outside the timing, as a worker does once
            start = time.perf_counter()
            run_task(task, policy_factory)
            seconds[f"{scenario}/{policy}"] = time.perf_counter() - start
    out["probe_seconds"] = seconds
    out["cpu_seconds"] = float(sum(seconds[f"{t.scenario}/{t.policy}"] for t in tasks))
    return out


# Tables and pictures -----------------------------------------------------------------------
CELL_FIELDS = ("scenario", "world", "mode", "faulty", "onset", "awareness", "policy")


def summarize_grid(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary row per cell (scenario, world, mode, faulty, onset, awareness, policy).

    Each has ``n`` (seeds), mean and 95 % t-interval half-width (``*_ci``) of rate, coverage,
    time_to_90, w2, min_separation and collisions, mean ``n_faulty``, and detection ``precision``
    (true flags / flags), ``recall`` (true flags / watched faulty agents) and mean
    ``detection_delay`` (s), pooled over seeds (NaN where undefined).
    """
    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        cells.setdefault(tuple(row[k] for k in CELL_FIELDS), []).append(row)
    out = []
    for key, members in cells.items():
        summary: dict[str, Any] = dict(zip(CELL_FIELDS, key, strict=True))
        summary["n"] = len(members)
        summary["n_faulty"] = float(np.mean([float(r["n_faulty"]) for r in members]))
        for name in ("rate", "coverage", "time_to_90", "w2", "min_separation", "collisions"):
            mean, half, _ = mean_interval(r[name] for r in members)
            summary[name], summary[f"{name}_ci"] = mean, half
        flags = sum(int(r["flags"]) for r in members)
        true = sum(int(r["true_flags"]) for r in members)
        watched = sum(int(r["watched_faulty"]) for r in members)
        summary["precision"] = true / flags if flags else float("nan")
        summary["recall"] = true / watched if watched else float("nan")
        summary["detection_delay"] = mean_interval(r["detection_delay"] for r in members)[0]
        out.append(summary)
    return out


def recovery(summary: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Share of the known-vs-unknown rate gap that "detected" recovers, per fault cell.

    ``(rate_detected − rate_unknown) / (rate_known − rate_unknown)`` for every (scenario,
    mode, faulty, onset, policy) with all three awarenesses; ``gap`` is known − unknown
    (the recovery is NaN when the gap is below 0.005, nothing to recover).
    """
    by: dict[tuple[Any, ...], dict[str, float]] = {}
    for s in summary:
        if s["mode"] == "none":
            continue
        key = (s["scenario"], s["world"], s["mode"], s["faulty"], s["onset"], s["policy"])
        by.setdefault(key, {})[s["awareness"]] = s["rate"]
    out = []
    for key, rates in by.items():
        if not {"known", "unknown", "detected"} <= set(rates):
            continue
        gap = rates["known"] - rates["unknown"]
        share = (rates["detected"] - rates["unknown"]) / gap if gap >= 0.005 else float("nan")
        out.append(
            {
                **dict(
                    zip(
                        ("scenario", "world", "mode", "faulty", "onset", "policy"), key, strict=True
                    )
                ),
                "known": rates["known"],
                "unknown": rates["unknown"],
                "detected": rates["detected"],
                "gap": gap,
                "recovered": share,
            }
        )
    return out


def _fmt(value: Any, digits: int = 3) -> str:
    if isinstance(value, float):
        return "–" if not math.isfinite(value) else f"{value:.{digits}g}"
    return str(value)


def write_summary(rows: Sequence[dict[str, Any]], out: str | Path) -> dict[str, Path]:
    """Write ``summary.csv``, ``summary.md`` (cells and gap recovery) into ``out``.

    Returns
    -------
    dict
        Paths written, by kind.
    """
    out = Path(out)
    summary = summarize_grid(rows)
    fields = list(summary[0]) if summary else list(CELL_FIELDS)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(summary)
    csv_path = out / "summary.csv"
    write_atomic(csv_path, buffer.getvalue())
    lines = [
        "| scenario | world | mode | faulty | onset | awareness | policy | n | rate | H_T/H_0 | "
        "t90 [s] | pairs < 1 m | precision | recall | delay [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(
            f"| {s['scenario']} | {s['world']} | {s['mode']} | {_fmt(s['faulty'])} | "
            f"{_fmt(s['onset'])} | "
            f"{s['awareness']} | {s['policy']} | {s['n']} | "
            f"{s['rate']:.3f} ± {s['rate_ci']:.3f} | {_fmt(s['coverage'])} | "
            f"{_fmt(s['time_to_90'])} | {_fmt(s['collisions'])} | {_fmt(s['precision'])} | "
            f"{_fmt(s['recall'])} | {_fmt(s['detection_delay'], 2)} |"
        )
    gaps = recovery(summary)
    if gaps:
        lines += [
            "",
            "Gap recovered by online detection: (detected − unknown) / (known − unknown).",
            "",
            "| scenario | world | mode | faulty | onset | policy | known | unknown | detected "
            "| recovered |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for g in gaps:
            lines.append(
                f"| {g['scenario']} | {g['world']} | {g['mode']} | {_fmt(g['faulty'])} | "
                f"{_fmt(g['onset'])} | "
                f"{g['policy']} | {g['known']:.3f} | {g['unknown']:.3f} | {g['detected']:.3f} | "
                f"{_fmt(g['recovered'], 2)} |"
            )
    md_path = out / "summary.md"
    write_atomic(md_path, "\n".join(lines) + "\n")
    return {"csv": csv_path, "markdown": md_path}


def _by_world(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows whose policy names the world too when there are several (one line per pair)."""
    if len({r["world"] for r in rows}) < 2:
        return list(rows)
    return [{**r, "policy": f"{r['policy']} @ {r['world']}"} for r in rows]


def _label(policy: str, awareness: str) -> str:
    return policy if awareness == "none" else f"{policy} ({awareness})"


def plot_resilience(rows: Sequence[dict[str, Any]], path: str | Path, scenario: str) -> Path:
    """Resilience curves of one scenario, written to ``path``.

    Rate, coverage cost and time-to-90 % (panel rows) against the number of faulty agents, one
    panel column per mode, one line per policy × awareness, with 95 % intervals over seeds;
    the fault-free cell is every line's first point.
    """
    from swarm_cover_env.render import _pyplot

    plt = _pyplot()
    summary = _by_world([s for s in summarize_grid(rows) if s["scenario"] == scenario])
    modes = sorted({s["mode"] for s in summary} - {"none"}, key=FAULT_MODES.index)
    metrics = (("rate", "convergence rate"), ("coverage", "H_T / H_0"), ("time_to_90", "t90 [s]"))
    fig, axes = plt.subplots(
        len(metrics), max(1, len(modes)), figsize=(3.6 * max(1, len(modes)), 8.5), squeeze=False
    )
    lines = sorted({(s["policy"], s["awareness"]) for s in summary if s["mode"] != "none"})
    colors = plt.get_cmap("tab20")
    for col, mode in enumerate(modes):
        for index, (policy, aware) in enumerate(lines):
            base = [
                s
                for s in summary
                if s["mode"] == "none"
                and s["policy"] == policy
                and s["awareness"] in ("none", aware)
            ]
            cell = sorted(
                [
                    s
                    for s in summary
                    if s["mode"] == mode and s["policy"] == policy and s["awareness"] == aware
                ],
                key=lambda s: float(s["n_faulty"]),
            )
            points = base[:1] + cell
            x = [float(s["n_faulty"]) for s in points]  # with a scenario's own faulty agents
            style = {"known": "-", "unknown": ":", "detected": "--"}.get(aware, "-")
            for row, (name, _) in enumerate(metrics):
                y = np.array([s[name] for s in points], dtype=float)
                ci = np.array([s[f"{name}_ci"] for s in points], dtype=float)
                ax = axes[row, col]
                ax.plot(x, y, style, marker="o", ms=3, color=colors(index % 20),
                        label=_label(policy, aware))  # fmt: skip
                low, high = y - ci, y + ci
                if name == "rate":  # an interval of a share stays within [0, 1]
                    low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
                elif name == "coverage":
                    low = np.maximum(low, 0.0)
                ax.fill_between(x, low, high, color=colors(index % 20), alpha=0.15)
        for row, (_, label) in enumerate(metrics):
            axes[row, col].set_ylabel(label)
            axes[row, col].grid(alpha=0.3)
        axes[0, col].set_title(mode)
        axes[-1, col].set_xlabel("faulty agents")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    # as many legend columns as the figure's width holds (a long label is about 3.4 inches)
    ncol = max(1, min(4, len(labels), int(fig.get_figwidth() // 3.4)))
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8)
    fig.suptitle(f"{scenario}: resilience (mean, 95 % CI over seeds)")
    fig.tight_layout(rect=(0, 0.04 + 0.025 * math.ceil(len(labels) / ncol), 1, 0.97))
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")  # the legend is never cut off
    plt.close(fig)
    return path


def plot_locality(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """The locality plot, written to ``path``.

    Miss rate against the start distance to the nearest faulty agent (formation spacings),
    pooled over the faulty cells, one line per policy × awareness: the paper observes that
    the agents that miss sit next to uncooperative ones.
    """
    from swarm_cover_env.render import _pyplot

    plt = _pyplot()
    pooled: dict[tuple[str, str], np.ndarray] = {}
    for row in _by_world(rows):
        if row["mode"] == "none":
            continue
        counts = json.loads(row["locality"])
        key = (row["policy"], row["awareness"])
        add = np.array([counts["agents"], counts["misses"]], dtype=float)
        pooled[key] = pooled.get(key, np.zeros_like(add)) + add
    fig, ax = plt.subplots(figsize=(7, 4.2))
    edges = LOCALITY_EDGES
    names = [f"{edges[i]:g}–{edges[i + 1]:g}" for i in range(len(edges) - 1)]
    names[-1] = f"> {edges[-2]:g}"
    for (policy, aware), (agents, misses) in sorted(pooled.items()):
        rate = np.where(agents > 0, misses / np.maximum(agents, 1), np.nan)
        style = {"known": "-", "unknown": ":", "detected": "--"}.get(aware, "-")
        ax.plot(range(len(names)), rate, style, marker="o", label=_label(policy, aware))
    ax.set_xticks(range(len(names)), names)
    ax.set_xlabel("start distance to the nearest faulty agent [formation spacings]")
    ax.set_ylabel("miss rate (outside zone ⊕ 10 %)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
