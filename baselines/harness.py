"""Evaluation harness: every policy on the same seeds, formations and faults.

For each seed the env is reset with ``seed`` and ``formation_seed = seed`` and the same fault
specs, so every policy meets the identical formation and the identical faulty agents (fault
draws happen in ``reset``, before any policy acts). Results go to a
:class:`~swarm_cover_env.results.ResultsFile` as they come: one atomic row per episode, keyed
by (policy, seed) within one experiment (scenario, faults, env settings); ``resume=True``
skips the episodes already there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from scipy.spatial import cKDTree

from baselines.policies import Policy, is_array_policy, make_policy
from swarm_cover_env.batch import SwarmBatch, batch_infos
from swarm_cover_env.config import EnvConfig
from swarm_cover_env.core import metrics
from swarm_cover_env.core.faults import parse_fault_spec
from swarm_cover_env.core.workers import available_cores
from swarm_cover_env.env import SwarmCoverEnv
from swarm_cover_env.results import INPUTS, ResultsFile, file_digest
from swarm_cover_env.viewer import Flight, FlightRecorder

__all__ = [
    "METRICS",
    "ROW_FIELDS",
    "episode_inputs",
    "evaluate",
    "experiment_definition",
    "mean_interval",
    "record_flight",
    "run_batch",
    "run_episode",
    "summarize",
]

# name -> (column header, better when higher?)
METRICS: dict[str, tuple[str, bool]] = {
    "rate": ("convergence rate", True),
    "time_to_90": ("time to 90 % [s]", False),
    "coverage": ("coverage cost H_T/H_0", False),
    "w2": ("W2 to targets [m]", False),
    "min_separation": ("min separation [m]", True),
    "collisions": ("colliding pairs", False),
    "path_length": ("mean path [m]", False),
    "policy_ms": ("policy time / step [ms]", False),
}


# Evaluation settings, fixed whatever the env's reward says, so that a metric means the same
# in every table: the paper's 10 % convergence margin and a 1 m safety distance.
EVAL_MARGIN = metrics.DEFAULT_MARGIN
EVAL_SAFETY_DISTANCE = 1.0


def _rate(env: SwarmCoverEnv) -> float:
    """Share of the Nominal DNN's cooperative, non-faulty agents inside the zone ⊕ 10 %."""
    return float(
        metrics.convergence_rate(
            env.agent_positions(), env.scenario.zone, env.scored_agents(), EVAL_MARGIN
        )
    )


def detection_stats(
    env: SwarmCoverEnv, events: Sequence[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """Online detection of the finished episode against the truth.

    ``events`` are ``env.detections()`` when the caller already has them.

    Returns
    -------
    dict
        ``flags`` (agents flagged), ``true_flags`` (of them, faulty), ``false_flags``,
        ``watched_faulty`` (faulty agents some healthy mentee watched, the ones a
        decentralized test can see), ``missed_faulty`` (of those, never flagged) and
        ``detection_delay`` (mean seconds from onset to flag over the true flags, NaN if none).
    """
    sched = env.faults
    onset = {int(a): float(o) for a, o in zip(sched.agents, sched.onsets, strict=True)}
    events = env.detections() if events is None else events
    flagged = {int(e["agent"]): float(e["time"]) for e in events}
    true = [a for a in flagged if a in onset]
    observed = env.watched_faulty()
    delays = [flagged[a] - onset[a] for a in true]
    return {
        "flags": len(flagged),
        "true_flags": len(true),
        "false_flags": len(flagged) - len(true),
        "watched_faulty": len(observed),
        "missed_faulty": len(set(observed) - set(flagged)),
        "detection_delay": float(np.mean(delays)) if delays else float("nan"),
    }


def run_episode(
    env: SwarmCoverEnv, policy: Policy, seed: int, faults: Sequence[Any] = ()
) -> dict[str, Any]:
    """One episode of ``policy``; returns its metrics and its convergence curve.

    Returns
    -------
    dict
        ``policy``, ``seed``, every key of :data:`METRICS` and of :func:`detection_stats`,
        plus ``times`` and ``rates`` (per step), ``faulty`` (the faulty agents), ``detections``
        (online detection's flags: agent, time, observers, residual, bound), ``scored_agents``
        (the agents the rate counts at the end), ``missed_agents`` (of them, outside the
        zone) and ``nearest_faulty`` (per scored agent, its initial distance to the nearest
        faulty agent in formation spacings, inf without faults).
    """
    obs, infos = env.reset(seed=seed, options={"formation_seed": seed, "faults": list(faults)})
    policy.reset(env, seed)
    controlled = np.flatnonzero(env.controlled)
    frames = [env.agent_positions()]
    times, rates = [env.time], [_rate(env)]
    coverage0 = env.team_metrics()["coverage_cost"]
    spent = 0.0
    steps = 0
    while env.agents:
        start = time.perf_counter()
        actions = policy.act(obs, infos)
        spent += time.perf_counter() - start
        obs, _, _, _, infos = env.step(actions)
        steps += 1
        frames.append(env.agent_positions())
        times.append(env.time)
        rates.append(_rate(env))
    traj = np.stack(frames)
    final = traj[-1]
    alive_coop = controlled[env.alive[controlled]]
    w2 = (
        metrics.wasserstein2(final[alive_coop], env.scenario.targets, np.random.default_rng(seed))
        if len(alive_coop)
        else float("nan")
    )
    return {
        "policy": policy.name,
        "seed": seed,
        "rate": rates[-1],
        "time_to_90": float(metrics.time_to_rate(np.array(times), np.array(rates), 0.9)),
        "coverage": metrics.coverage_cost(final[env.alive], env.scenario.targets) / coverage0,
        "w2": w2,
        "min_separation": float(metrics.min_separation(traj).min()),
        "collisions": metrics.collision_pairs(traj, EVAL_SAFETY_DISTANCE),
        "path_length": float(metrics.path_length(traj)[controlled].mean())
        if len(controlled)
        else 0.0,
        "policy_ms": 1e3 * spent / max(steps, 1),
        "times": times,
        "rates": rates,
        "faulty": env.faults.agents.tolist(),
        "detections": (events := env.detections()),
        **detection_stats(env, events),
        **_locality(env, final),
    }


class _SwarmView:
    """Swarm b of a batch, with the per-episode API :func:`run_episode` reads at the end."""

    def __init__(self, batch: SwarmBatch, b: int) -> None:
        self._episode, self._b = batch.running(), b
        self.scenario = batch.scenarios[b]
        self.alive = batch.alive[b].copy()
        self.faults = self._episode.schedules[b]

    def detections(self) -> list[dict[str, Any]]:
        return [
            {k: v for k, v in e.as_dict().items() if k != "env"}
            for e in self._episode.detections
            if e.env == self._b
        ]

    def watched_faulty(self) -> list[int]:
        return self._episode.watched_faulty(self._b).tolist()

    def scored_agents(self) -> np.ndarray:
        return self._episode.scored_agents(self._b)


def _batch_rates(batch: SwarmBatch) -> np.ndarray:
    """``(B,)`` :func:`_rate` of every swarm: scored agents inside the zone ⊕ 10 %."""
    scored = batch.running().scored_mask()
    positions = batch.positions()
    rates = np.empty(batch.n_envs)
    for zone, swarms in batch.zone_groups:  # distinct zones, usually one
        rates[swarms] = metrics.convergence_rate(
            positions[swarms], zone, scored[swarms], EVAL_MARGIN
        )
    return rates


def run_batch(
    config: EnvConfig,
    policy: Any,
    seeds: Sequence[int],
    faults: Sequence[Any] = (),
    *,
    swarm_faults: Sequence[Sequence[Any]] | None = None,
) -> list[dict[str, Any]]:
    """Episodes of an array policy on every seed at once, as one batch of swarms.

    Swarm b is reset with ``seeds[b]`` (formation seed too) and the same ``faults``; the
    engine flies all of them in one call per step, and each swarm's row is what
    :func:`run_episode` gives for its seed on a single env (its curves stop where that
    episode ends, when its agents are all gone). ``policy_ms`` is the policy's wall time per
    step divided among the swarms.

    Parameters
    ----------
    config
        The env's configuration (with the policy's ``env_overrides`` applied).
    policy
        An :class:`~baselines.policies.ArrayPolicy`.
    seeds
        One seed per swarm, >= 0.
    faults
        Fault specs of every episode.
    swarm_faults
        Instead of ``faults``: one list of fault specs per seed (matched episodes of several
        fault cases in one batch).

    Returns
    -------
    list of dict
        One row per seed, in order, with the keys of :func:`run_episode`.

    Raises
    ------
    ValueError
        If the policy returns actions of another shape, or non-finite ones for live agents.
    """
    row_of = _fly(config, policy, seeds, faults, swarm_faults)
    # The end-of-episode metrics (W2's optimal matching above all) release the GIL: the
    # swarms' rows are computed on the cores this process may use, each from its own data
    # and seed.
    with ThreadPoolExecutor(max_workers=min(len(seeds), available_cores())) as pool:
        return list(pool.map(row_of, range(len(seeds))))


def _fly(
    config: EnvConfig,
    policy: Any,
    seeds: Sequence[int],
    faults: Sequence[Any],
    swarm_faults: Sequence[Sequence[Any]] | None,
    watch: Callable[[SwarmBatch, np.ndarray], None] | None = None,
) -> Callable[[int], dict[str, Any]]:
    """Fly :func:`run_batch`'s episodes; returns ``row_of(b)``, swarm b's row.

    ``row_of`` reads only what the flight left behind, so it may run in other threads
    while the caller flies the next batch. ``watch(batch, rates)``, if given, sees the batch
    after the reset and after every step, with the ``(B,)`` convergence rates.
    """
    seeds = [int(s) for s in seeds]
    cases = [list(faults)] * len(seeds) if swarm_faults is None else [list(f) for f in swarm_faults]
    if len(cases) != len(seeds):
        raise ValueError(f"swarm_faults has {len(cases)} entries for {len(seeds)} seeds")
    batch = SwarmBatch(config, len(seeds))
    options = [{"formation_seed": s, "faults": f} for s, f in zip(seeds, cases, strict=True)]
    obs = batch.reset(seeds, options)
    infos = batch_infos(batch)
    policy.reset_batch(batch, seeds)
    controlled = batch.controlled.copy()
    frames, times, rates = [batch.positions()], [batch.time], [_batch_rates(batch)]
    if watch is not None:
        watch(batch, rates[-1])
    coverage0 = batch.coverage_costs().copy()
    running = batch.alive.any(axis=1)
    steps = np.zeros(len(seeds), dtype=np.int64)
    shape = (batch.n_envs, batch.n_agents, batch.dim)
    spent = 0.0
    while running.any():
        start = time.perf_counter()
        actions = np.asarray(policy.act_batch(obs, infos))
        spent += time.perf_counter() - start
        if actions.shape != shape:
            raise ValueError(f"{policy.name}: actions must have shape {shape}, got {actions.shape}")
        # as the single env: only live agents' actions are read, then clipped to [-1, 1]
        actions = np.where(batch.alive[..., None], actions.astype(np.float64), 0.0)
        if not np.all(np.isfinite(actions)):
            b, i = np.argwhere(~np.isfinite(actions).all(axis=2))[0]
            raise ValueError(f"{policy.name}: action of agent {i} of seed {seeds[b]} is not finite")
        obs, _, _, done = batch.step(np.clip(actions, -1.0, 1.0))
        steps[running] += 1
        frames.append(batch.positions())
        times.append(batch.time)
        rates.append(_batch_rates(batch))
        if watch is not None:
            watch(batch, rates[-1])
        running &= batch.alive.any(axis=1) & (not done)
        infos = batch_infos(batch)
    all_frames, all_rates = np.stack(frames), np.stack(rates)
    share = 1e3 * spent / max(int(steps.max()), 1) / len(seeds)

    def row_of(b: int) -> dict[str, Any]:
        seed = seeds[b]
        end = int(steps[b]) + 1
        view = _SwarmView(batch, b)
        traj = all_frames[:end, b]
        final = traj[-1]
        ctrl = np.flatnonzero(controlled[b])
        alive_coop = ctrl[view.alive[ctrl]]
        targets = view.scenario.targets
        w2 = (
            metrics.wasserstein2(final[alive_coop], targets, np.random.default_rng(seed))
            if len(alive_coop)
            else float("nan")
        )
        curve_times, curve_rates = times[:end], all_rates[:end, b].tolist()
        return {
            "policy": policy.name,
            "seed": seed,
            "rate": curve_rates[-1],
            "time_to_90": float(
                metrics.time_to_rate(np.array(curve_times), np.array(curve_rates), 0.9)
            ),
            "coverage": metrics.coverage_cost(final[view.alive], targets) / float(coverage0[b]),
            "w2": w2,
            "min_separation": float(metrics.min_separation(traj).min()),
            "collisions": metrics.collision_pairs(traj, EVAL_SAFETY_DISTANCE),
            "path_length": float(metrics.path_length(traj)[ctrl].mean()) if len(ctrl) else 0.0,
            "policy_ms": share,
            "times": curve_times,
            "rates": curve_rates,
            "faulty": view.faults.agents.tolist(),
            "detections": (events := view.detections()),
            **detection_stats(view, events),  # type: ignore[arg-type]
            **_locality(view, final),  # type: ignore[arg-type]
        }

    return row_of


def record_flight(
    config: EnvConfig,
    policy: Any,
    seed: int,
    faults: Sequence[Any] = (),
    *,
    title: str | None = None,
) -> tuple[Flight, dict[str, Any]]:
    """One episode of an array policy, recorded for the browser viewer.

    The episode is :func:`run_batch`'s for ``seed`` (a batch of one swarm, so its row is the
    one :func:`evaluate` gives for that seed), recorded after the reset and after every step.

    Returns
    -------
    (Flight, dict)
        The :class:`~swarm_cover_env.viewer.Flight` (for
        :func:`~swarm_cover_env.viewer.write_html`) and the episode's row.
    """
    recorders: list[FlightRecorder] = []

    def watch(batch: SwarmBatch, rates: np.ndarray) -> None:
        if not recorders:
            name = title or f"{batch.scenarios[0].name}, seed {seed}: {policy.name}"
            recorders.append(FlightRecorder(batch, 0, name))
        recorders[0].record(float(rates[0]))

    row = _fly(config, policy, [seed], faults, None, watch)(0)
    return recorders[0].flight(), row


def _locality(env: SwarmCoverEnv, final: np.ndarray) -> dict[str, Any]:
    """Which scored agents missed, and how far (in formation spacings) each began from a fault."""
    scored = env.scored_agents()
    inside = metrics.converged(final, env.scenario.zone, EVAL_MARGIN)
    start = env.scenario.positions
    spacing = float(np.median(cKDTree(start).query(start, k=2)[0][:, 1]))
    faulty = env.faults.agents
    nearest = (
        cKDTree(start[faulty]).query(start[scored])[0] / spacing
        if len(faulty)
        else np.full(len(scored), np.inf)
    )
    return {
        "scored_agents": scored.tolist(),
        "missed_agents": scored[~inside[scored]].tolist(),
        "nearest_faulty": nearest.tolist(),
    }


def experiment_definition(
    scenario: str, faults: Sequence[Any], env: SwarmCoverEnv
) -> dict[str, Any]:
    """Everything that defines an episode except its policy and seed (the results file key)."""
    config = dataclasses.asdict(
        dataclasses.replace(env.config, faults=())  # faults are listed on their own
    )
    return {
        "scenario": str(scenario),
        "faults": [dataclasses.asdict(parse_fault_spec(f)) for f in faults],
        "env": config,
    }


DETECTION_FIELDS = [
    "flags",
    "true_flags",
    "false_flags",
    "watched_faulty",
    "missed_faulty",
    "detection_delay",
]
ROW_FIELDS = ["scenario", "faults", "policy", "seed", *METRICS, *DETECTION_FIELDS, INPUTS]


def episode_inputs(scenario: str, policy: Any) -> dict[str, tuple[str, str]]:
    """The files an episode is made from, by content: ``{role: (file, digest)}``.

    ``"model"``: a loaded model's file (its ``model_digest`` and ``model_path``);
    ``"scenario"``: a scenario ``.toml`` file. Results files key rows by these
    (:meth:`~swarm_cover_env.results.ResultsFile.check_inputs`), so a changed file is a
    different experiment.

    Raises
    ------
    ValueError
        If the scenario file cannot be read.
    """
    inputs: dict[str, tuple[str, str]] = {}
    digest = getattr(policy, "model_digest", None)
    if digest is not None:
        inputs["model"] = (str(getattr(policy, "model_path", policy.name)), str(digest))
    if str(scenario).endswith(".toml"):
        try:
            inputs["scenario"] = (str(scenario), file_digest(scenario))
        except (OSError, ValueError) as exc:
            raise ValueError(f"scenario file {str(scenario)!r}: {exc}") from None
    return inputs


def inputs_text(inputs: dict[str, tuple[str, str]]) -> str:
    """The ``inputs`` column of a row: JSON ``{role: digest}``."""
    return json.dumps({role: digest for role, (_, digest) in sorted(inputs.items())})


def evaluate(
    scenario: str,
    policies: Sequence[str | Policy],
    seeds: Sequence[int],
    *,
    faults: Sequence[Any] = (),
    env_kwargs: dict[str, Any] | None = None,
    csv_path: str | Path | None = None,
    resume: bool = False,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    batch_size: int = 32,
    flights: list[Flight] | None = None,
) -> list[dict[str, Any]]:
    """Run every policy on every seed of ``scenario`` with the same faults.

    Array policies (:class:`~baselines.policies.ArrayPolicy`: every scripted and learned
    policy of the project) fly their seeds ``batch_size`` at a time as one batch of swarms
    (:func:`run_batch`); policies that only speak the per-agent protocol fly one seed at a
    time on the PettingZoo env (:func:`run_episode`). The rows are the same either way.

    Parameters
    ----------
    scenario
        Scenario name or ``.toml`` path.
    policies
        Policies, or names of scripted ones (see :data:`baselines.policies.POLICIES`).
    seeds
        Seeds (formation and faults), >= 0.
    faults
        Fault specs applied in every episode.
    env_kwargs
        Extra :class:`~swarm_cover_env.config.EnvConfig` fields.
    csv_path
        Results file (:class:`~swarm_cover_env.results.ResultsFile`): one row per finished
        episode, appended atomically as it ends; an existing file is continued, never deleted.
    resume
        Skip the (policy, seed) episodes already in ``csv_path``; without it, finding one of
        them there is an error (it would be run twice).
    on_result
        Called after each episode (progress bars); skipped episodes are reported with
        ``"skipped": True``.
    batch_size
        Seeds per batch of an array policy (>= 1). A batch's end-of-episode metrics are
        computed while the next batch flies, and its rows are written when they are ready,
        so a killed run loses at most two batches.
    flights
        If a list, each array policy's episode on the first seed is recorded
        (:func:`record_flight`, flown again so that resumed runs have it too) and appended,
        for :func:`~swarm_cover_env.viewer.write_html`.

    Returns
    -------
    list of dict
        The rows of every requested episode in (policy, seed) order: run now, or read back
        from ``csv_path`` when resumed (without the per-step curves).

    Raises
    ------
    ValueError
        On an unknown policy, two policies of one name, empty or negative seeds, an episode
        already recorded without ``resume``, a results file of another experiment, held by
        another writer, or whose rows were made from another version of a model or scenario
        file (:func:`episode_inputs`; the file is named).
    """
    if not seeds:
        raise ValueError("seeds must not be empty")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a whole number >= 1, got {batch_size!r}")
    if min(int(s) for s in seeds) < 0:
        raise ValueError(f"seeds must be >= 0, got {min(int(s) for s in seeds)}")
    chosen = [make_policy(p) if isinstance(p, str) else p for p in policies]
    names = [p.name for p in chosen]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(
            f"two policies are named {twice[0]!r} (rows are keyed by policy name): give each "
            "model file its own name"
        )
    base_kwargs = dict(env_kwargs or {})
    env = SwarmCoverEnv(scenario=scenario, **base_kwargs)
    worlds: dict[str, SwarmCoverEnv] = {}

    def world_of(policy: Policy) -> SwarmCoverEnv:
        """The env the policy acts in: the base one, or with its ``env_overrides`` applied."""
        overrides = dict(getattr(policy, "env_overrides", None) or {})
        if not overrides:
            return env
        key = repr(sorted(overrides.items()))
        if key not in worlds:
            worlds[key] = SwarmCoverEnv(scenario=scenario, **{**base_kwargs, **overrides})
        return worlds[key]

    fault_text = ";".join(str(f) for f in faults)
    inputs = {p.name: episode_inputs(scenario, p) for p in chosen}
    with contextlib.ExitStack() as stack:
        results = (
            stack.enter_context(
                ResultsFile(
                    csv_path,
                    ROW_FIELDS,
                    ("policy", "seed"),
                    experiment_definition(scenario, faults, env),
                )
            )
            if csv_path
            else None
        )
        recorded = {}
        if results:
            results.check_inputs(lambda row: inputs.get(row["policy"]))
            recorded = {(r["policy"], int(r["seed"])): r for r in results.records()}
        if results and not resume:
            clash = [
                (p.name, int(s)) for p in chosen for s in seeds if (p.name, int(s)) in recorded
            ]
            if clash:
                raise ValueError(
                    f"{csv_path} already records {clash[0][0]} seed {clash[0][1]}: pass resume "
                    "(--resume) to continue it, or choose another file"
                )
        done: dict[tuple[str, int], dict[str, Any]] = {}

        def finish(policy: Any, row: dict[str, Any]) -> None:
            row.update(
                scenario=str(scenario), faults=fault_text, inputs=inputs_text(inputs[policy.name])
            )
            if results:
                results.append({k: row[k] for k in ROW_FIELDS})
            done[(policy.name, int(row["seed"]))] = row
            if on_result:
                on_result(row)

        pool = stack.enter_context(ThreadPoolExecutor(max_workers=available_cores()))
        pending: list[tuple[Any, Any]] = []  # the last batch's rows, being computed
        for policy in chosen:
            todo = []
            for seed in seeds:
                if (policy.name, int(seed)) in recorded:
                    done[(policy.name, int(seed))] = recorded[(policy.name, int(seed))]
                    if on_result:
                        on_result({"policy": policy.name, "seed": seed, "skipped": True})
                else:
                    todo.append(int(seed))
            if not is_array_policy(policy):
                for owner, future in pending:  # rows keep the (policy, seed) order
                    finish(owner, future.result())
                pending = []
                for seed in todo:
                    finish(policy, run_episode(world_of(policy), policy, seed, faults))
                continue
            config = world_of(policy).config
            for first in range(0, len(todo), batch_size):
                row_of = _fly(config, policy, todo[first : first + batch_size], faults, None)
                # this batch's metrics on the other cores while the next batch flies
                previous, pending = (
                    pending,
                    [
                        (policy, pool.submit(row_of, b))
                        for b in range(len(todo[first : first + batch_size]))
                    ],
                )
                for owner, future in previous:
                    finish(owner, future.result())
        for owner, future in pending:
            finish(owner, future.result())
    if flights is not None:
        for policy in chosen:
            if is_array_policy(policy):
                flight, _ = record_flight(world_of(policy).config, policy, int(seeds[0]), faults)
                flights.append(flight)
    return [done[(p.name, int(s))] for p in chosen for s in seeds]


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per policy and metric: mean and a 95 % t-interval over seeds (NaNs dropped).

    Returns
    -------
    dict
        ``{policy: {metric: {"mean", "low", "high", "n"}}}``.
    """
    out: dict[str, dict[str, dict[str, float]]] = {}
    for policy in dict.fromkeys(r["policy"] for r in rows):
        sub = [r for r in rows if r["policy"] == policy]
        out[policy] = {}
        for name in METRICS:
            mean, half, n = mean_interval(r[name] for r in sub)
            out[policy][name] = {"mean": mean, "low": mean - half, "high": mean + half, "n": n}
    return out


def mean_interval(values: Iterable[Any]) -> tuple[float, float, int]:
    """Mean, half-width of the 95 % t-interval, and count of the finite ``values``.

    NaN mean and half-width when none is finite; half-width 0 for a single value.
    """
    arr = np.array([float(v) for v in values], dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    if len(arr) == 0:
        return float("nan"), float("nan"), 0
    half = (
        float(stats.t.ppf(0.975, len(arr) - 1) * arr.std(ddof=1) / np.sqrt(len(arr)))
        if len(arr) > 1 and np.ptp(arr) > 0  # equal values: 0, not a rounding residue
        else 0.0
    )
    return float(arr.mean()), half, len(arr)
