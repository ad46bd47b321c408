"""The ``swarm-cover`` command line.

Subcommands:

* ``network SCENARIO``: build the DNN transport, print its summary, write JSON and the
  formation/layer pictures (paper Figs. 1-4 analogues).
* ``run SCENARIO``: build and fly the mission, print the convergence table, write JSON,
  snapshots at t = 10 s and t = T (Figs. 5-8 analogues) and a GIF; ``--seeds 0-19`` flies
  several formations at once and prints the distribution.
* ``eval SCENARIO --policies dnn,lloyd,assignment,hover --seeds 0-19 [--faults SPEC]``:
  every policy on the same seeds and faults; table with 95 % intervals, CSV/JSON, plots.
  ``sb3:PATH.zip`` evaluates a trained SB3 model, ``torchrl:PATH.pt`` a MAPPO/IPPO checkpoint
  of ``python -m agents.mappo``, ``rllib:DIR`` an RLlib checkpoint; array policies fly their
  seeds as one batch of swarms.
* ``train SCENARIO [--algo mappo|ippo|ppo|sac] [--resume]``: train a shared policy, MAPPO on
  TorchRL by default or SB3's PPO/SAC (checkpoints, CSV log, progress bar), then compare it
  with the DNN on held-out seeds.
* ``models``: the shipped models (by name: ``--policies dnn,mappo-paper-s2``) with their card
  figures.
* ``bench faults --grid FILE|NAME --out DIR [--workers K] [--engine local|ray] [--resume]
  [--dry-run]``: the fault-injection benchmark (baselines/faultbench.py): rows as episodes
  end, then summary table (markdown, CSV), resilience curves and the locality plot;
  ``bench faults --list`` lists the shipped grids.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm_cover_env.config import EnvConfig, seed_list
from swarm_cover_env.core.faults import AWARENESS, FAULT_MODES
from swarm_cover_env.core.registry import available_scenarios, make_scenario
from swarm_cover_env.core.rejoin import REJOIN_SPEED
from swarm_cover_env.core.scenarios import Scenario
from swarm_cover_env.core.transport import EMPTY_RULES, LEADER_RULES, build_network
from swarm_cover_env.results import write_atomic

__all__ = ["main", "parse_seeds"]


def parse_seeds(text: str) -> list[int]:
    """Parse ``"0-19"``, ``"3"`` or ``"0,2,5-7"`` (see :func:`~swarm_cover_env.config.seed_list`).

    Raises
    ------
    argparse.ArgumentTypeError
        If a part is not a whole number >= 0 or a range is reversed.
    """
    try:
        return seed_list(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class CLIError(ValueError):
    """A user-facing error: printed as one line, exit status 2."""


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _bounded_float(text: str, *, allow_zero: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (np.isfinite(value) and (value >= 0 if allow_zero else value > 0)):
        bound = ">= 0" if allow_zero else "> 0"
        raise argparse.ArgumentTypeError(f"must be finite and {bound}, got {text}")
    return value


def _nonneg_float(text: str) -> float:
    return _bounded_float(text, allow_zero=True)


def _positive_float(text: str) -> float:
    return _bounded_float(text, allow_zero=False)


def _check_output(path: str | None, option: str, *, directory: bool = False) -> None:
    """Fail before any computation if ``path`` cannot be written."""
    if not path:
        return
    target = Path(path)
    if target.exists() and target.is_dir() != directory:
        kind = "a directory" if target.is_dir() else "a file"
        raise CLIError(f"{option} {path!r} is {kind}")
    parent = target if directory else target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(
            f"{option} {path!r}: cannot create {str(parent)!r}: {exc.strerror}"
        ) from None
    # A probe, not os.access: root passes every access check, and some file systems (/sys,
    # read-only mounts, full disks) refuse only the real write.
    probe = target / f".swarm-cover-probe-{os.getpid()}" if directory else target
    existed = probe.exists()
    try:
        with probe.open("ab"):
            pass
    except OSError as exc:
        raise CLIError(f"{option} {path!r} is not writable: {exc.strerror}") from None
    if not existed:
        probe.unlink(missing_ok=True)


def _console() -> Any:
    from rich.console import Console

    return Console(highlight=False, width=None if sys.stdout.isatty() else 160)


def _scenario(args: argparse.Namespace, seed: int) -> Scenario:
    return make_scenario(args.scenario, seed=seed)


def _check_scenario(args: argparse.Namespace) -> None:
    """Fail early, without building it, on a scenario name or file that cannot exist."""
    name = str(args.scenario)
    if name.endswith(".toml"):
        if not Path(name).is_file():
            raise CLIError(f"scenario file {name!r} does not exist")
    elif name not in available_scenarios():
        raise CLIError(
            f"unknown scenario {name!r}; known: {available_scenarios()} (or a path to a .toml file)"
        )


def _write_json(path: str | None, payload: dict[str, Any]) -> None:
    """Write strict JSON (NaN and inf become null) atomically."""
    if path:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(out, json.dumps(_jsonable(payload), indent=2, allow_nan=False))


def _jsonable(value: Any) -> Any:
    """Plain JSON values: arrays to lists, numpy scalars to numbers, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    return value


def _cmd_network(args: argparse.Namespace) -> int:
    from rich.table import Table

    _check_scenario(args)
    _check_output(args.json, "--json")
    _check_output(args.plot, "--plot")
    scenario = _scenario(args, args.seed)
    started = time.perf_counter()
    net = build_network(
        scenario.positions,
        scenario.targets,
        scenario.uncooperative,
        mode=args.mode,
        empty=args.empty,
        tf=args.tf,
        leaders=args.leaders,
        separation=_spread_of(args),
        cvt_sweeps=args.cvt_sweeps,
    )
    elapsed = time.perf_counter() - started
    summary = {
        "scenario": scenario.name,
        "seed": args.seed,
        **net.summary(),
        "build_seconds": elapsed,
    }
    table = Table(title=f"DNN transport network: {scenario.name} (seed {args.seed})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("N (agents)", summary["n_agents"]),
        ("dimension n", summary["dim"]),
        ("N_B (boundary agents)", summary["n_boundary"]),
        ("core leader", summary["core"]),
        ("uncooperative |V_u|", summary["n_uncooperative"]),
        ("cooperative |V_c|", summary["n_cooperative"]),
        ("initial simplices N_L", summary["n_initial_simplices"]),
        ("depth M", summary["depth"]),
        ("layer sizes", " ".join(map(str, summary["layer_sizes"]))),
        ("target samples |D|", summary["n_targets"]),
        ("empty D_i", f"{summary['n_empty_targets']} {summary['empty_target_agents']}"),
        ("guarded p_i", summary["n_guarded"]),
        ("mode / empty rule", f"{summary['mode']} / {summary['empty']}"),
        ("leaders / spread d_min", f"{summary['leaders']} / {summary['separation']:g} m"),
        ("CVT sweeps (most)", summary["cvt_sweeps"]),
        ("build time", f"{elapsed * 1e3:.1f} ms"),
    ]
    for name, value in rows:
        table.add_row(name, str(value))
    _console().print(table)
    payload = {
        **summary,
        "boundary": net.boundary,
        "uncooperative": net.uncooperative,
        "layer": net.layer,
        "mentors": net.mentors,
        "initial_positions": net.positions,
        "final_positions": net.final_positions,
        "initial_weights": net.initial_weights,
        "final_weights": net.final_weights,
        "target_counts": net.target_counts,
    }
    _write_json(args.json, payload)
    if args.plot:
        from swarm_cover_env.render import plot_network

        plot_network(net, args.plot, zone=scenario.zone, title=scenario.name)
        _console().print(f"wrote {args.plot}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from rich.table import Table

    from swarm_cover_env.core.mission import run_missions
    from swarm_cover_env.core.sim import SimConfig

    seeds = args.seeds if args.seeds is not None else [args.seed]
    for flag in ("safety_in_zone", "safety_near_horizon"):
        if getattr(args, flag) and _safety_of(args) == 0:
            raise CLIError(
                f"--{flag.replace('_', '-')} needs the flight-time filter: --separation D or"
                " --safety D"
            )
    try:
        config = SimConfig(
            dt=args.dt,
            reference=args.reference,
            safety_distance=_safety_of(args),
            safety_in_zone=args.safety_in_zone,
            safety_near_horizon=args.safety_near_horizon,
            disturbance_observer=args.disturbance_observer,
        )
    except ValueError as exc:
        raise CLIError(str(exc).replace("SimConfig.", "--").replace("_", "-")) from None
    steps = args.duration / config.period
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise CLIError(
            f"--duration {args.duration:g} s is not a whole number of --dt {args.dt:g} s steps"
        )
    _check_scenario(args)
    world = _world_of(args)
    if world.comms.active:
        try:
            world.comms.latency_periods(config.period)
        except ValueError as exc:
            raise CLIError(str(exc).replace("CommsConfig.latency", "--latency")) from None
    for path, option in (
        (args.json, "--json"),
        (args.plot, "--plot"),
        (args.gif, "--gif"),
        (args.html, "--html"),
    ):
        _check_output(path, option)
    started = time.perf_counter()
    results = run_missions(
        args.scenario,
        seeds,
        duration=args.duration,
        config=config,
        mode=args.mode,
        empty=args.empty,
        tf=args.tf,
        leaders=args.leaders,
        separation=_spread_of(args),
        cvt_sweeps=args.cvt_sweeps,
        rejoin_speed=args.rejoin,
        detect=args.detect,
        uncooperative_awareness=args.uncooperative,
        world=world,
    )
    wall = time.perf_counter() - started
    first = results[0]
    table = Table(
        title=f"DNN transport: {first.scenario.name}, T = {args.duration:g} s, "
        f"dt = {args.dt:g} s, {args.reference} reference"
    )
    for column in (
        "seed",
        "rate",
        "converged",
        "not converged (E = empty D_i)",
        "empty D_i",
        "min sep [m]",
        "t90 [s]",
        "max |r-p| [m]",
    ):
        table.add_column(column, justify="right")
    for res in results:
        info = res.summary()
        missed = (
            " ".join(
                f"{m['agent']}{'E' if m['empty_target_set'] else ''}" for m in info["not_converged"]
            )
            or "-"
        )
        t90 = "-" if info["time_to_90_s"] is None else f"{info['time_to_90_s']:.1f}"
        table.add_row(
            str(res.seed),
            f"{res.rate:.2%}",
            f"{info['n_converged']}/{info['n_cooperative']}",
            missed,
            str(info["n_empty_targets"]),
            f"{res.min_separation:.2f}",
            t90,
            f"{res.max_final_error:.3f}",
        )
    console = _console()
    console.print(table)
    rates = np.array([r.rate for r in results])
    distribution = {
        "mean": float(rates.mean()),
        "min": float(rates.min()),
        "max": float(rates.max()),
        "n_seeds": len(rates),
    }
    if len(results) > 1:
        console.print(
            f"convergence rate over {len(rates)} seeds: mean {rates.mean():.2%}, "
            f"min {rates.min():.2%}, max {rates.max():.2%}"
        )
    console.print(f"wall time {wall:.2f} s for {len(results)} seed(s) (build + simulate)")
    payload = {
        "scenario": first.scenario.name,
        "duration": args.duration,
        "dt": args.dt,
        "reference": args.reference,
        "mode": args.mode,
        "empty": args.empty,
        "leaders": args.leaders,
        "spread_m": _spread_of(args),
        "safety_m": _safety_of(args),
        "safety_in_zone": bool(args.safety_in_zone),
        "safety_near_horizon_s": args.safety_near_horizon,
        "rejoin_m_s": args.rejoin,
        "wall_seconds": wall,
        "distribution": distribution,
        "seeds": [r.summary() for r in results],
    }
    _write_json(args.json, payload)
    if args.plot or args.gif:
        from swarm_cover_env.core.metrics import converged
        from swarm_cover_env.render import plot_snapshots, save_gif

        zone = first.scenario.zone
        if args.plot:
            frames, times, conv = [], [], []
            for when in (10.0, args.duration):
                k = int(np.argmin(np.abs(first.times - when)))
                frames.append(first.positions[k])
                times.append(first.times[k])
                inside = converged(first.positions[k], zone)
                conv.append(inside | ~np.isin(np.arange(len(inside)), first.network.cooperative))
            plot_snapshots(
                first.network,
                times,
                frames,
                args.plot,
                zone=zone,
                converged=conv,
                title=first.scenario.name,
            )
            console.print(f"wrote {args.plot}")
        if args.gif:
            stride = max(1, len(first.times) // 60)
            save_gif(
                first.network,
                first.times[::stride],
                first.positions[::stride],
                args.gif,
                zone=zone,
                rate=first.rate_over_time[::stride],
                title=first.scenario.name,
            )
            console.print(f"wrote {args.gif}")
    if args.html:
        from swarm_cover_env.viewer import Flight, write_html

        write_html(Flight.from_mission(first), args.html)
        console.print(f"wrote {args.html}")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from rich.progress import Progress
    from rich.table import Table

    from agents.loading import load_policy
    from baselines.harness import METRICS, evaluate, summarize
    from swarm_cover_env.core.faults import parse_fault_spec

    names = [p.strip() for p in args.policies.split(",") if p.strip()]
    if not names:
        raise CLIError("--policies names no policy")
    _check_scenario(args)
    for path, option in (
        (args.json, "--json"),
        (args.plot, "--plot"),
        (args.csv, "--csv"),
        (args.html, "--html"),
    ):
        _check_output(path, option)
    policies = [load_policy(name, trust=args.trust_model) for name in names]
    try:
        faults = [parse_fault_spec(f) for f in (args.faults or [])]
    except (TypeError, ValueError) as exc:
        raise CLIError(f"--faults: {exc}") from None
    if args.resume and not args.csv:
        raise CLIError("--resume continues a --csv file: give --csv FILE")
    world = _world_of(args)
    if not world.ideal:
        try:
            EnvConfig(scenario=args.scenario, world=world)
        except ValueError as exc:
            raise CLIError(str(exc).replace("CommsConfig.latency", "--latency")) from None
    _check_faults(args, faults)
    total = len(policies) * len(args.seeds)
    flights: list[Any] | None = [] if args.html else None
    with Progress(console=_console(), transient=True) as progress:
        task = progress.add_task("evaluating", total=total)

        def advance(row: dict[str, Any]) -> None:
            progress.update(task, advance=1, description=f"{row['policy']} seed {row['seed']}")

        rows = evaluate(
            args.scenario,
            policies,
            args.seeds,
            faults=faults,
            csv_path=args.csv,
            resume=args.resume,
            on_result=advance,
            batch_size=args.batch_size,
            flights=flights,
            env_kwargs={
                **({} if world.ideal else {"world": world}),
                **(
                    {"disturbance_observer": args.disturbance_observer}
                    if args.disturbance_observer
                    else {}
                ),
            },
        )
    summary = summarize(rows)
    title = (
        f"{args.scenario}: {len(args.seeds)} seeds, faults "
        f"{', '.join(args.faults) if args.faults else 'none'}; mean ± 95 % CI half-width"
    )
    table = Table(title=title)
    table.add_column("policy")
    for name in METRICS:
        table.add_column(METRICS[name][0], justify="right")
    for policy, stats in summary.items():
        cells = []
        for name in METRICS:
            s = stats[name]
            cells.append(
                "-" if s["n"] == 0 else f"{s['mean']:.3g} ± {(s['high'] - s['low']) / 2:.2g}"
            )
        table.add_row(policy, *cells)
    _console().print(table)
    payload = {
        "scenario": args.scenario,
        "seeds": args.seeds,
        "policies": [p.name for p in policies],
        "faults": args.faults or [],
        "summary": summary,
        "episodes": [{k: v for k, v in r.items()} for r in rows],
    }
    _write_json(args.json, payload)
    if args.plot and rows and all("times" in r for r in rows):
        from swarm_cover_env.render import plot_evaluation

        plot_evaluation(rows, summary, args.plot, title=title)
        _console().print(f"wrote {args.plot}")
    if args.html:
        from swarm_cover_env.viewer import write_html

        if not flights:
            raise CLIError("--html: no policy here flies as an array policy, nothing to draw")
        write_html(flights, args.html)
        _console().print(f"wrote {args.html} ({len(flights)} flights, seed {args.seeds[0]})")
    return 0


def _check_faults(args: argparse.Namespace, faults: list[Any]) -> None:
    """Resolve the faults on the first seed's formation, so an impossible spec fails now."""
    from swarm_cover_env.core.episode import Episode

    seed = args.seeds[0]
    Episode(_scenario(args, seed), faults=faults, rngs=[np.random.default_rng(seed)])


MAPPO_ALGOS = ("mappo", "ippo")  # agents.mappo on TorchRL; "ppo" and "sac" are SB3's
TRAIN_ALGOS = (*MAPPO_ALGOS, "ppo", "sac")


def _train_classes() -> tuple[type, type]:
    from agents.mappo import MappoArgs
    from agents.train import TrainArgs

    return MappoArgs, TrainArgs


def train_settings(args: argparse.Namespace) -> Any:
    """The trainer's settings dataclass from ``swarm-cover train``'s options.

    ``--algo mappo|ippo`` gives :class:`agents.mappo.MappoArgs` (``critic``), ``ppo|sac``
    :class:`agents.train.TrainArgs` (``algo``); options not given take the dataclass's
    defaults, so the command trains exactly as ``python -m agents.mappo`` does.

    Raises
    ------
    ValueError, TypeError
        On an option of the other family of trainers, or as the dataclass's checks.
    """
    import dataclasses

    mappo_args, sb3_args = _train_classes()
    cls, other, owner = (
        (mappo_args, sb3_args, "ppo|sac")
        if args.algo in MAPPO_ALGOS
        else (sb3_args, mappo_args, "mappo|ippo")
    )
    ours = {f.name for f in dataclasses.fields(cls)}
    for f in dataclasses.fields(other):
        foreign = f.name not in ours and f.name not in ("algo", "critic")
        given = getattr(args, f.name, None)
        if foreign and given is not None:  # 0 and --no-X (False) are given, None is not
            raise ValueError(f"--{f.name.replace('_', '-')}: applies to --algo {owner}")
    from agents.settings import from_namespace

    values = {k: v for k, v in vars(args).items() if k in ours and k not in ("algo", "critic")}
    values["scenario"] = args.scenario
    values["critic" if cls is mappo_args else "algo"] = args.algo
    return from_namespace(cls, values)


def _cmd_train(args: argparse.Namespace) -> int:
    _check_scenario(args)
    _check_output(args.out or "runs", "--out", directory=True)
    settings = train_settings(args)
    if args.algo in MAPPO_ALGOS:
        from agents.mappo import train_mappo

        summary = train_mappo(settings, progress=not args.no_progress)
        steps = f"{summary['iterations']} iterations ({summary['agent_transitions']} transitions)"
        model = str(Path(summary["run_dir"]) / summary["policy"])
    else:
        from agents.train import train

        summary = train(settings)
        steps, model = f"{summary['timesteps']} timesteps", summary["model"]
    _console().print(
        f"trained {steps} -> {model}\n"
        f"on held-out seeds {summary['eval_seeds']}: learned rate "
        f"{summary['learned_rate']:.1%}, DNN transport {summary['dnn_rate']:.1%}"
        + (
            f"; H_T/H_0 learned {summary['learned_coverage']:.3f}, "
            f"DNN {summary['dnn_coverage']:.3f}"
            if "learned_coverage" in summary
            else ""
        )
    )
    return 0


def _add_train_options(parser: argparse.ArgumentParser) -> None:
    """``swarm-cover train``'s flags, generated from the trainers' settings dataclasses."""
    import dataclasses

    from agents.settings import add_options, field_defaults

    mappo_args, sb3_args = _train_classes()
    mappo_fields = {f.name for f in dataclasses.fields(mappo_args)}
    sb3_defaults = field_defaults(sb3_args)
    shared_differ = {
        name: f"SB3: default {value}"
        for name, value in sb3_defaults.items()
        if name in mappo_fields and field_defaults(mappo_args)[name] != value
    }
    only_mappo = {name: "MAPPO/IPPO only" for name in mappo_fields - set(sb3_defaults) - {"critic"}}
    # counts and weights checked as they are parsed (the dataclasses check them again)
    checked = {
        **dict.fromkeys(
            ("iterations", "timesteps", "n_envs", "checkpoint_every", "epochs"), _positive_int
        ),
        **dict.fromkeys(("minibatch_size", "dagger_rounds", "dagger_episodes"), _positive_int),
        "seed": _nonneg_int,
        "coverage_credit": _nonneg_float,
    }
    add_options(
        parser,
        mappo_args,
        skip=("scenario", "critic"),
        none_defaults=True,
        note={**shared_differ, **only_mappo},
        types_of=checked,
    )
    add_options(
        parser,
        sb3_args,
        skip=("scenario", "algo", *mappo_fields),
        none_defaults=True,
        note=dict.fromkeys(set(sb3_defaults) - mappo_fields, "SB3 only"),
        types_of=checked,
    )


def _add_dnn_options(parser: argparse.ArgumentParser) -> None:
    """The DNN construction options shared by ``network`` and ``run``."""
    parser.add_argument(
        "--mode",
        choices=("prune", "clamp-first"),
        default="prune",
        help="reading of Algorithm 2 for uncooperative agents",
    )
    parser.add_argument(
        "--empty", choices=EMPTY_RULES, default="nearest", help="rule for an empty D_i"
    )
    parser.add_argument(
        "--tf", type=_positive_float, default=15.0, help="end of the weight schedule (s)"
    )
    parser.add_argument(
        "--leaders",
        choices=LEADER_RULES,
        default="static",
        help="static: the paper's leaders hold; zone: they fly into the zone",
    )
    parser.add_argument(
        "--separation",
        type=_nonneg_float,
        default=0.0,
        metavar="D",
        help="keep agents D m apart: spread final positions and filter the flight (0: off)",
    )
    parser.add_argument(
        "--cvt-sweeps",
        type=_nonneg_int,
        default=0,
        metavar="K",
        help="refine the final positions toward a centroidal Voronoi tessellation of D with at"
        " most K constrained Lloyd sweeps, the graph kept (0: the paper's abstraction)",
    )
    parser.add_argument(
        "--spread",
        type=_nonneg_float,
        default=None,
        metavar="D",
        help="spread final positions to D m only (overrides --separation for the endpoints)",
    )
    parser.add_argument(
        "--safety",
        type=_nonneg_float,
        default=None,
        metavar="D",
        help="flight-time safety filter at D m only (overrides --separation for the flight)",
    )
    parser.add_argument(
        "--safety-in-zone",
        action="store_true",
        help="the safety filter never pushes a set point in the zone out of it (a crowded zone"
        " keeps its agents, closer than the safety distance)",
    )
    parser.add_argument(
        "--safety-near-horizon",
        type=_nonneg_float,
        default=0.0,
        metavar="S",
        help="one more, shorter look-ahead of the safety filter (s), for agents that swap"
        " sides within a second (0: the standard 1-3 s look-ahead)",
    )


# flag -> world setting (core/world.py); help and defaults come from the config dataclasses
WORLD_FLAGS = {
    "--wind": "wind.speed",
    "--wind-direction": "wind.direction",
    "--gust": "wind.gust",
    "--drag": "wind.drag",
    "--gps-noise": "sensing.position_noise",
    "--velocity-noise": "sensing.velocity_noise",
    "--gps-bias": "sensing.bias_walk",
    "--latency": "comms.latency",
    "--packet-loss": "comms.loss",
    "--burst": "comms.burst",
    "--thrust-max": "actuators.thrust_max",
    "--tilt-limit": "actuators.max_tilt",
}


def _add_world_options(parser: argparse.ArgumentParser) -> None:
    """The world models' flags (off by default: the ideal world)."""
    from agents.settings import field_defaults, field_help
    from swarm_cover_env.core.world import GUST_FIELDS, WORLD_FIELDS

    group = parser.add_argument_group("the world (wind, sensing, broadcasts; all off by default)")
    for flag, setting in WORLD_FLAGS.items():
        model, name = setting.split(".")
        cls = WORLD_FIELDS[model]
        default = field_defaults(cls)[name]
        shown = "" if default in (None, 0.0) else f" (default {default:g} once {model} is on)"
        group.add_argument(
            flag,
            type=float,
            default=None,
            metavar="X",
            help=f"{field_help(cls)[name]}{shown}",
        )
    group.add_argument(
        "--gust-field",
        choices=GUST_FIELDS,
        default=None,
        help=f"{field_help(WORLD_FIELDS['wind'])['field']} (default frozen once wind is on)",
    )
    group.add_argument(
        "--disturbance-observer",
        type=_nonneg_float,
        default=0.0,
        metavar="TAU",
        help="time constant (s) of the agents' acceleration-disturbance observer, which "
        "cancels the steady error of a steady wind (0: the paper's controller)",
    )


def _world_of(args: argparse.Namespace) -> Any:
    """The :class:`~swarm_cover_env.core.world.WorldConfig` the flags ask for."""
    from swarm_cover_env.core.world import world_from_settings

    settings = {s: getattr(args, f[2:].replace("-", "_")) for f, s in WORLD_FLAGS.items()}
    if any(v is not None for k, v in settings.items() if k.startswith("wind.")):
        # the field alone does not turn the wind (and its drag) on
        settings["wind.field"] = getattr(args, "gust_field", None)
    try:
        return world_from_settings(settings)
    except (TypeError, ValueError) as exc:
        flags = {s.split(".")[1]: f for f, s in WORLD_FLAGS.items()}
        text = str(exc)
        for name, flag in flags.items():
            text = re.sub(rf"\b\w+Config\.{name}\b", flag, text)
        raise CLIError(text) from None


def _spread_of(args: argparse.Namespace) -> float:
    return float(args.separation if args.spread is None else args.spread)


def _safety_of(args: argparse.Namespace) -> float:
    return float(args.separation if args.safety is None else args.safety)


TRUST_HELP = (
    "load model files with their frameworks' own loaders, which can run code from the file "
    "(default: an allow-list loader that runs none; see agents/loading.py)"
)


EVAL_BATCH = 32  # seeds per batch in eval: the engine's step cost per swarm levels off near it
FAULT_HELP = (
    "fault spec mode:count[@onset][:awareness], repeatable; modes "
    + ", ".join(FAULT_MODES)
    + "; awareness "
    + ", ".join(AWARENESS)
    + f" (default {AWARENESS[0]}); a count with a decimal point is a fraction of the eligible "
    "agents, e.g. static:5, drift:0.1@5:detected"
)


def build_parser() -> argparse.ArgumentParser:
    """The ``swarm-cover`` argument parser with its subcommands."""
    from baselines.catalogue import shipped_grids, shipped_models
    from baselines.model_files import MODEL_KINDS
    from baselines.policies import POLICIES

    parser = argparse.ArgumentParser(
        prog="swarm-cover",
        description="DNN transport of UAS teams with cooperative and uncooperative agents.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    model_names = ", ".join(m.name for m in shipped_models())
    grid_names = ", ".join(shipped_grids())
    scen_help = f"scenario name ({', '.join(available_scenarios())}) or a .toml file"

    net = sub.add_parser("network", help="build the DNN and draw it (paper Figs. 1-4)")
    net.add_argument("scenario", help=scen_help)
    net.add_argument("--seed", type=_nonneg_int, default=0, help="formation seed (default 0)")
    _add_dnn_options(net)
    net.add_argument("--plot", metavar="FILE", help="write the formation and layer picture")
    net.add_argument("--json", metavar="FILE", help="write the network as JSON")
    net.set_defaults(func=_cmd_network)

    run = sub.add_parser("run", help="fly the mission with the DNN transport (paper Sec. VII)")
    run.add_argument("scenario", help=scen_help)
    run.add_argument("--seed", type=_nonneg_int, default=0, help="formation seed (default 0)")
    run.add_argument(
        "--seeds",
        type=parse_seeds,
        default=None,
        help="several seeds, e.g. 0-19, flown together; prints the distribution",
    )
    run.add_argument("--duration", type=_positive_float, default=25.0, help="mission length T (s)")
    run.add_argument("--dt", type=_positive_float, default=0.01, help="physics step (s)")
    run.add_argument(
        "--reference",
        choices=("exact", "hold"),
        default="exact",
        help="DNN reference at every RK stage (exact) or per step (hold)",
    )
    _add_dnn_options(run)
    run.add_argument(
        "--uncooperative",
        choices=AWARENESS,
        default="known",
        help="awareness of the scenario's own uncooperative agents (known: paper Scenario 2)",
    )
    run.add_argument(
        "--detect",
        action="store_true",
        help="run the mentees' online detection (on anyway with --uncooperative detected)",
    )
    run.add_argument(
        "--rejoin",
        type=_nonneg_float,
        default=0.0,
        metavar="V",
        help="after tf, set points the DNN leaves outside the zone return to D at V m/s "
        f"(the rejoin rule; {REJOIN_SPEED:g} is the teacher's; default 0: the paper)",
    )
    _add_world_options(run)
    run.add_argument("--json", metavar="FILE", help="write the results as JSON")
    run.add_argument("--plot", metavar="FILE", help="snapshots at t = 10 s and t = T")
    run.add_argument("--gif", metavar="FILE", help="animated GIF of the first seed")
    run.add_argument(
        "--html",
        metavar="FILE",
        help="the first seed's flight in a self-contained HTML viewer (zone, roles, faults, "
        "DNN edges, time slider; opens offline in a browser)",
    )
    run.set_defaults(func=_cmd_run)

    ev = sub.add_parser("eval", help="compare policies on matched seeds and faults")
    ev.add_argument("scenario", help=scen_help)
    ev.add_argument(
        "--policies",
        default="dnn,lloyd,assignment,hover",
        help=f"comma-separated policies: {', '.join(sorted(POLICIES))}; a shipped model "
        f"({model_names}; see swarm-cover models); or a model file, "
        + "; ".join(f"{kind}:{what}" for kind, what in MODEL_KINDS.items()),
    )
    ev.add_argument(
        "--seeds",
        type=parse_seeds,
        default=parse_seeds("0-9"),
        help="seeds, e.g. 0-19 (formation and faults)",
    )
    ev.add_argument(
        "--faults",
        action="append",
        metavar="SPEC",
        help=FAULT_HELP,
    )
    _add_world_options(ev)
    ev.add_argument("--json", metavar="FILE", help="write summary and episodes as JSON")
    ev.add_argument(
        "--csv", metavar="FILE", help="results file: one row per episode as it ends (appended)"
    )
    ev.add_argument(
        "--resume", action="store_true", help="continue --csv: skip the episodes already in it"
    )
    ev.add_argument("--plot", metavar="FILE", help="rate over time and final metrics")
    ev.add_argument(
        "--html",
        metavar="FILE",
        help="each policy's flight on the first seed in one self-contained HTML viewer "
        "(a chooser; zone, roles, faults, DNN edges, time slider; opens offline)",
    )
    ev.add_argument(
        "--batch-size",
        type=_positive_int,
        default=EVAL_BATCH,
        help=f"seeds of one policy flown together as one batch (default {EVAL_BATCH}); rows "
        "land per batch, the same whatever its size",
    )
    ev.add_argument("--trust-model", action="store_true", help=TRUST_HELP)
    ev.set_defaults(func=_cmd_eval)

    tr = sub.add_parser(
        "train", help="train a shared policy: MAPPO on TorchRL (default) or SB3 PPO/SAC"
    )
    tr.add_argument("scenario", help=scen_help)
    tr.add_argument(
        "--algo",
        choices=TRAIN_ALGOS,
        default="mappo",
        help="mappo (default; centralized critic), ippo (local critic), or SB3's ppo, sac",
    )
    _add_train_options(tr)
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.set_defaults(func=_cmd_train)

    models = sub.add_parser("models", help="list the shipped models with their card figures")
    models.set_defaults(func=_cmd_models)

    bench = sub.add_parser("bench", help="benchmark protocols (fault injection)")
    bench_sub = bench.add_subparsers(dest="protocol", required=True)
    fb = bench_sub.add_parser(
        "faults", help="run a fault-injection grid: rows, summary, resilience curves"
    )
    fb.add_argument(
        "--grid",
        metavar="FILE|NAME",
        help=f"grid TOML file, or a shipped grid by name ({grid_names}; see --list)",
    )
    fb.add_argument("--out", metavar="DIR", help="output directory")
    fb.add_argument(
        "--list", action="store_true", help="list the shipped grids with their size and exit"
    )
    fb.add_argument(
        "--workers", type=_positive_int, default=None, help="parallel episodes (default: cores)"
    )
    fb.add_argument("--engine", choices=("local", "ray"), default="local")
    fb.add_argument(
        "--address", default=None, help="Ray cluster address (engine ray; default: local Ray)"
    )
    fb.add_argument("--resume", action="store_true", help="run only the missing episodes")
    fb.add_argument(
        "--dry-run", action="store_true", help="print the episodes and estimated CPU time only"
    )
    fb.add_argument("--trust-model", action="store_true", help=TRUST_HELP)
    fb.set_defaults(func=_cmd_bench_faults)

    return parser


def _cmd_bench_faults(args: argparse.Namespace) -> int:
    from functools import partial

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from agents.loading import load_policy
    from baselines import faultbench

    console = _console()
    if args.list:
        return _list_grids(console)
    if args.grid is None or (args.out is None and not args.dry_run):
        raise ValueError("bench faults needs --grid FILE|NAME and --out DIR (or --list)")
    grid = faultbench.load_grid(args.grid)
    load_policy = partial(load_policy, trust=grid.trust_models or args.trust_model)
    if args.dry_run:
        workers = args.workers or os.cpu_count() or 1
        info = faultbench.estimate(grid, policy_factory=load_policy)
        hours = info["cpu_seconds"] / 3600.0
        console.print(
            f"grid {grid.name}: {info['episodes']} episodes in {info['cells']} cells; "
            f"estimated {hours:.2f} CPU-hours ({info['cpu_seconds'] / workers / 60:.1f} min "
            f"wall with {workers} workers)"
        )
        for pair, seconds in info["probe_seconds"].items():
            console.print(f"  probe {pair}: {seconds:.2f} s per episode")
        return 0
    if args.engine == "local" and args.address:
        raise CLIError("--address is for --engine ray")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out} exists and is not a directory")
    total = len(faultbench.expand(grid))
    started = time.perf_counter()
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        auto_refresh=False,  # redraw per finished episode: the workers keep both cores
    ) as progress:
        task = progress.add_task("episodes", total=total)

        def advance(row: dict[str, Any]) -> None:
            label = "skipped" if row.get("skipped") else f"rate {row['rate']:.2f}"
            progress.update(
                task,
                advance=1,
                description=f"{row['policy']} {row['mode']}:{row['faulty']} {row['awareness']} "
                f"seed {row['seed']} ({label})",
            )
            progress.refresh()

        rows = faultbench.run_grid(
            grid,
            out,
            workers=args.workers,
            engine=args.engine,
            address=args.address,
            resume=args.resume,
            on_row=advance,
            policy_factory=load_policy,
        )
    wall = time.perf_counter() - started
    written = faultbench.write_summary(rows, out)
    pictures = [
        faultbench.plot_resilience(rows, out / f"resilience-{Path(s).stem}.png", s)
        for s in grid.scenarios
    ]
    pictures.append(faultbench.plot_locality(rows, out / "locality.png"))
    console.print(written["markdown"].read_text(), markup=False, highlight=False)
    console.print(
        f"{len(rows)} episodes ({total} in the grid) in {wall:.1f} s; wrote {out / 'rows.csv'}, "
        f"{written['markdown']}, {written['csv']}, " + ", ".join(str(p) for p in pictures)
    )
    return 0


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarm-cover-env")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def _versus(figures: dict[str, tuple[float, float]], metric: str) -> str:
    """``"model vs dnn"`` of a card figure, ``-`` where the card has none."""
    if metric not in figures:
        return "-"
    mine, dnn = figures[metric]
    return f"{mine:.3g} vs {dnn:.3g}"


def _cmd_models(args: argparse.Namespace) -> int:
    from rich.table import Table

    from baselines.catalogue import models_dir, shipped_models

    models = shipped_models()
    table = Table(title="shipped models (held-out card figures: model vs the DNN)")
    table.add_column("name", no_wrap=True, min_width=max(len(m.name) for m in models))
    for column in ("scenario", "rate", "H_T/H_0", "pairs < 1 m", "trained in"):
        table.add_column(column)
    for model in models:
        table.add_row(
            model.name,
            model.scenario,
            *(_versus(model.figures, m) for m in ("rate", "coverage", "collisions")),
            re.split(r" \(|, | of ", model.wall_time)[0],
        )
    console = _console()
    console.print(table)
    # one line each, never wrapped, so that it can be copied
    for model in models:
        console.print(f"swarm-cover eval {model.scenario} --policies {model.name}", soft_wrap=True)
    console.print(f"cards: agents/models/<name>.md in the source tree; files in {models_dir()}")
    return 0


def _list_grids(console: Any) -> int:
    from rich.table import Table

    from baselines import faultbench
    from baselines.catalogue import shipped_grids

    table = Table(title="shipped fault grids (--grid NAME)")
    for column in ("name", "episodes", "scenarios", "policies", "description"):
        table.add_column(column)
    for name, path in shipped_grids().items():
        grid = faultbench.load_grid(path)
        table.add_row(
            name,
            str(len(faultbench.expand(grid))),
            ", ".join(grid.scenarios),
            str(len(grid.policies)),
            grid.description,
        )
    console.print(table)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``swarm-cover`` console script.

    Bad input (arguments, files, scenario or fault specs) ends with one line
    ``swarm-cover: error: ...`` on stderr and exit status 2; an interrupt with status 130
    (results files keep every finished episode: continue with ``--resume``).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, TypeError, OSError) as exc:
        message = (
            str(exc)
            if not isinstance(exc, OSError) or not exc.filename
            else (f"{exc.filename}: {exc.strerror}")
        )
        print(f"swarm-cover: error: {message}", file=sys.stderr)
        return 2
    except ImportError as exc:  # an optional framework a policy or engine needs
        print(f"swarm-cover: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarm-cover: interrupted (finished episodes are kept)", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        # A Ctrl-C that lands inside threading.Condition.wait (the main thread waiting for a
        # batch's metrics) leaves the condition's lock released, and leaving the ``with``
        # block then raises "cannot release un-acquired lock" from the KeyboardInterrupt.
        if not _from_interrupt(exc):
            raise
        print("swarm-cover: interrupted (finished episodes are kept)", file=sys.stderr)
        return 130


def _from_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` was raised while a KeyboardInterrupt was being handled."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__context__ or cause.__cause__
    return False


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
