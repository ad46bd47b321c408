"""The DNN transport and its online detector in an imperfect world: wind, GPS noise, lossy links.

Usage: ``python benchmarks/robustness.py [--out results/robustness] [--seeds 900-909]``

Flies the paper's mission (run_missions: T = 25 s, dt = 0.01 s, exact reference) on held-out
formations (seeds 900-919 by default, which no test uses) of paper-s1 and paper-s2:

* **cells**: the ideal world; 5 m/s mean wind with 1 m/s gusts; 0.1 m GPS noise; 20 % packet
  loss with 0.2 s latency; all of them together;
* **sweeps**: wind speed (gust = speed / 5), white position noise, the position bias's random
  walk, loss and latency, one at a time;
* **the disturbance observer**: the wind cells and the wind sweep again with the agents'
  acceleration-disturbance observer (τ = 1 s, ``SimConfig.disturbance_observer``);
* **detection**: 10 % of the followers drifting (1 m/s) or static from t = 5 s, awareness
  ``detected``, under 0.1 m noise and 20 % loss with 0.2 s latency: precision and recall of the
  flags; and fault-free flights with detection on under the same conditions: false flags.

* **detection curves**: precision, recall and false flags of the detector for 10 % drifting or
  static followers (and fault-free flights) against GPS noise, packet loss, latency and wind;
* **separation**: the ideal world, every model on, and every model on with the observer,
  flown with ``--separation 1.0`` (spread and safety filter at 1 m): the closest pair and
  pairs < 1 m, on ``--separation-seeds`` (900-909);
* **the other controllers**: every cell and sweep point again for ``--policies`` (default
  dnn, dnn-zone-safe, dnn-lloyd-rejoin, assignment and the scenario's shipped learned model,
  ``mappo-SCENARIO``) through :func:`baselines.harness.evaluate` on the env (its
  25 s mission, its evaluation margin), on ``--policy-seeds`` (900-909): rate, H_T/H_0, the
  smallest separation and pairs < 1 m against each axis.

Every (scenario, condition, seed) episode is a row of ``OUT/rows.csv`` (the controllers' of
``OUT/policies.csv``; :class:`~swarm_cover_env.results.ResultsFile`: appended as it ends,
keyed by the experiment, so a killed run resumes where it stopped with ``--resume``); then
``OUT/summary.md``, ``OUT/robustness.png`` (the DNN's rate against each sweep axis) and
``OUT/policies-SCENARIO.png`` are written.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.distance import pdist
from tqdm import tqdm

from swarm_cover_env.config import seed_list
from swarm_cover_env.core.mission import run_missions
from swarm_cover_env.core.sim import SimConfig
from swarm_cover_env.core.world import world_from_settings
from swarm_cover_env.results import ResultsFile, write_atomic

SCENARIOS = ("paper-s1", "paper-s2")
CELLS: dict[str, dict[str, float]] = {
    "ideal": {},
    "wind 5 m/s, gust 1": {"wind.speed": 5.0, "wind.gust": 1.0},
    "GPS noise 0.1 m": {"sensing.position_noise": 0.1},
    "loss 20 %, latency 0.2 s": {"comms.loss": 0.2, "comms.latency": 0.2},
    "all together": {
        "wind.speed": 5.0,
        "wind.gust": 1.0,
        "sensing.position_noise": 0.1,
        "comms.loss": 0.2,
        "comms.latency": 0.2,
    },
}
SWEEPS: dict[str, tuple[str, list[float]]] = {
    "wind speed [m/s] (gust = speed / 5)": ("wind.speed", [0.0, 1.0, 2.0, 3.0, 5.0, 8.0]),
    "GPS noise σ_p [m]": ("sensing.position_noise", [0.0, 0.05, 0.1, 0.2, 0.4]),
    "GPS bias walk σ_b [m/√s]": ("sensing.bias_walk", [0.0, 0.02, 0.05, 0.1, 0.2]),
    "packet loss": ("comms.loss", [0.0, 0.2, 0.4, 0.6, 0.8]),
    "latency [s]": ("comms.latency", [0.0, 0.1, 0.2, 0.5, 1.0]),
}
# the same worlds flown with the agents' disturbance observer (SimConfig.disturbance_observer)
OBSERVER = 1.0  # s
OBSERVED_CELLS = ("wind 5 m/s, gust 1", "all together")
DETECTION_WORLD = {"sensing.position_noise": 0.1, "comms.loss": 0.2, "comms.latency": 0.2}
DETECTION_CASES = {
    "drift 10 % at 5 s": ["drift:0.1@5:detected"],
    "static 10 % at 5 s": ["static:0.1@5:detected"],
    "fault-free": [],
}
# Detection against each axis: a base of 0.1 m noise, 20 % loss and 0.2 s latency with one
# setting swept (the wind on top of it).
DETECT_BASE = dict(DETECTION_WORLD)
DETECT_SWEEPS: dict[str, tuple[str, list[float]]] = {
    "GPS noise σ_p [m]": ("sensing.position_noise", [0.0, 0.05, 0.1, 0.2, 0.4]),
    "packet loss": ("comms.loss", [0.0, 0.2, 0.4, 0.6]),
    "latency [s]": ("comms.latency", [0.0, 0.2, 0.5, 1.0]),
    "wind speed [m/s] (gust = speed / 5)": ("wind.speed", [0.0, 2.0, 5.0]),
}
FIELDS = ["case", "scenario", "seed", "rate", "min_separation", "flags", "true_flags", "faulty"]
POLICIES = ("dnn", "dnn-zone-safe", "dnn-lloyd-rejoin", "assignment", "mappo-{scenario}")
POLICY_FIELDS = ["case", "scenario", "policy", "seed", "rate", "coverage", "min_separation",
                 "collisions"]  # fmt: skip


def _settings(axis: str, value: float) -> dict[str, float]:
    if axis == "wind.speed":
        return {"wind.speed": value, "wind.gust": value / 5.0} if value else {}
    return {axis: value} if value else {}


@contextlib.contextmanager
def _results(
    path: Path, fields: list[str], key: tuple[str, ...], experiment: Any, resume: bool
) -> Iterator[ResultsFile]:
    """A part's results file; one that has rows is only continued with ``--resume``."""
    with ResultsFile(path, fields, key, experiment) as rows:
        if rows.rows and not resume:
            raise SystemExit(f"{path} has rows: pass --resume to continue it")
        yield rows


def _detection_counts(result: Any) -> dict[str, int]:
    """Flags, true flags and faulty agents of one flight (a MissionResult).

    The scenario's own uncooperative agents are known (paper Scenario 2): only the injected
    faults are the detector's to find.
    """
    flagged = {e.agent for e in result.detections}
    hidden = set(result.faulty.tolist()) - {int(a) for a in result.scenario.uncooperative}
    return {"flags": len(flagged), "true_flags": len(flagged & hidden), "faulty": len(hidden)}


def _pooled_detection(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Flags, false flags, precision and recall pooled over rows of :func:`_detection_counts`."""
    flags = sum(int(r["flags"]) for r in rows)
    true = sum(int(r["true_flags"]) for r in rows)
    faulty = sum(int(r["faulty"]) for r in rows)
    return {
        "flags": flags,
        "false_flags": flags - true,
        "precision": true / flags if flags else float("nan"),
        "recall": true / faulty if faulty else float("nan"),
    }


def _jobs() -> list[tuple[str, dict[str, float], list[str]]]:
    jobs = [(f"cell: {name}", settings, []) for name, settings in CELLS.items()]
    jobs += [(f"cell: {name}, observer", CELLS[name], []) for name in OBSERVED_CELLS]
    for label, (axis, values) in SWEEPS.items():
        jobs += [(f"sweep: {label} = {v:g}", _settings(axis, v), []) for v in values]
    wind_label, (wind_axis, wind_values) = next(iter(SWEEPS.items()))
    jobs += [
        (f"observer sweep: {wind_label} = {v:g}", _settings(wind_axis, v), []) for v in wind_values
    ]
    jobs += [(f"detect: {n}", DETECTION_WORLD, f) for n, f in DETECTION_CASES.items()]
    return jobs


def main() -> None:
    """Fly every job, append the rows, write the summary and the picture."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/robustness"))
    parser.add_argument("--seeds", type=seed_list, default=seed_list("900-919"))
    parser.add_argument("--resume", action="store_true")
    parser.add_argument(
        "--policies",
        default=",".join(POLICIES),
        help="controllers of the second part ({scenario} is replaced; empty: skip it)",
    )
    parser.add_argument("--policy-seeds", type=seed_list, default=seed_list("900-909"))
    parser.add_argument("--separation-seeds", type=seed_list, default=seed_list("900-909"))
    args = parser.parse_args()
    jobs = _jobs()
    experiment = {
        "scenarios": list(SCENARIOS),
        "seeds": args.seeds,
        "jobs": [[name, settings, faults] for name, settings, faults in jobs],
    }
    out = args.out
    key = ("case", "scenario", "seed")
    with _results(out / "rows.csv", FIELDS, key, experiment, args.resume) as rows:
        done = rows.done()
        todo = [
            (name, settings, faults, scenario)
            for name, settings, faults in jobs
            for scenario in SCENARIOS
            if any((name, scenario, str(s)) not in done for s in args.seeds)
        ]
        for name, settings, faults, scenario in tqdm(todo, desc="robustness"):
            fault_free_detect = name == "detect: fault-free"
            observer = OBSERVER if "observer" in name else 0.0
            results = run_missions(
                scenario,
                args.seeds,
                duration=25.0,
                config=SimConfig(disturbance_observer=observer),
                world=world_from_settings(settings),
                faults=faults,
                detect=fault_free_detect,
            )
            for r in results:
                if (name, scenario, str(r.seed)) in done:
                    continue
                rows.append(
                    {
                        "case": name,
                        "scenario": scenario,
                        "seed": r.seed,
                        "rate": r.rate,
                        "min_separation": r.min_separation,
                        **_detection_counts(r),
                    }
                )
        records = rows.records()
    summary = _summary(records)
    detection = _detection_table(_fly_detection(out, args.seeds, args.resume))
    separation = _fly_separation(out, args.separation_seeds, args.resume)
    policies = [p for p in args.policies.split(",") if p]
    table = _policy_table(_fly_policies(out, policies, args.policy_seeds, args.resume))
    text = (
        _markdown(summary)
        + _detection_markdown(detection)
        + _separation_markdown(separation)
        + _policy_markdown(table)
    )
    everything = {
        "dnn": summary,
        "detection": detection,
        "separation": separation,
        "policies": table,
    }
    write_atomic(out / "summary.json", json.dumps(everything, indent=2))
    write_atomic(out / "summary.md", text)
    _plot(summary, out / "robustness.png")
    _plot_detection(detection, out / "detection.png")
    for scenario in SCENARIOS:
        _plot_policies(table, scenario, out / f"policies-{scenario}.png")
    print(text)


SEPARATION_CASES = {
    "ideal world": ({}, 0.0),
    "every model on": (CELLS["all together"], 0.0),
    "every model on, observer": (CELLS["all together"], OBSERVER),
}


def _fly_separation(out: Path, seeds: list[int], resume: bool) -> dict[str, Any]:
    """The separation cases with spread and safety filter at 1 m; the table by scenario."""
    experiment = {"scenarios": list(SCENARIOS), "cases": SEPARATION_CASES, "separation": 1.0}
    fields = ["case", "scenario", "seed", "rate", "min_separation", "pairs"]
    key = ("case", "scenario", "seed")
    with _results(out / "separation.csv", fields, key, experiment, resume) as rows:
        done = rows.done()
        todo = [
            (case, scenario)
            for case in SEPARATION_CASES
            for scenario in SCENARIOS
            if any((case, scenario, str(s)) not in done for s in seeds)
        ]
        for case, scenario in tqdm(todo, desc="separation"):
            settings, observer = SEPARATION_CASES[case]
            results = run_missions(
                scenario,
                seeds,
                duration=25.0,
                config=SimConfig(safety_distance=1.0, disturbance_observer=observer),
                separation=1.0,
                world=world_from_settings(settings),
            )
            for r in results:
                if (case, scenario, str(r.seed)) not in done:
                    rows.append(
                        {
                            "case": case,
                            "scenario": scenario,
                            "seed": r.seed,
                            "rate": r.rate,
                            "min_separation": r.min_separation,
                            "pairs": int((pdist(r.positions[-1]) < 1.0).sum()),
                        }
                    )
        records = rows.records()
    table: dict[str, Any] = {}
    for case in SEPARATION_CASES:
        for scenario in SCENARIOS:
            mine = [r for r in records if r["case"] == case and r["scenario"] == scenario]
            if mine:
                seps = [float(r["min_separation"]) for r in mine]
                pairs = [int(r["pairs"]) for r in mine]
                table.setdefault(case, {})[scenario] = {
                    "min_separation_min": min(seps),
                    "min_separation_max": max(seps),
                    "pairs_total": sum(pairs),
                    "rate_mean": float(np.mean([float(r["rate"]) for r in mine])),
                    "episodes": len(mine),
                }
    return table


def _separation_markdown(table: dict[str, Any]) -> str:
    lines = [
        "",
        "With --separation 1.0: closest pair over the flight (range over formations), pairs "
        "< 1 m at the end (total), mean rate",
        "",
        "| case | " + " | ".join(f"{s} min sep [m] | pairs | rate" for s in SCENARIOS) + " |",
        "|---|" + "---|---|---|" * len(SCENARIOS),
    ]
    for case, cells in table.items():
        parts = []
        for s in SCENARIOS:
            c = cells.get(s)
            parts += (
                [
                    f"{c['min_separation_min']:.2f}-{c['min_separation_max']:.2f}",
                    str(c["pairs_total"]),
                    f"{c['rate_mean']:.3f}",
                ]
                if c
                else ["-", "-", "-"]
            )
        lines.append(f"| {case} | " + " | ".join(parts) + " |")
    return "\n".join(lines) + "\n"


def _detection_jobs() -> list[tuple[str, str, dict[str, float], list[str]]]:
    """(axis label, case, world settings, faults) of every detection point."""
    jobs = []
    for label, (axis, values) in DETECT_SWEEPS.items():
        for v in values:
            settings = {**DETECT_BASE, **_settings(axis, v)}
            if not v:
                settings.pop(axis, None)
            for name, faults in DETECTION_CASES.items():
                jobs.append((f"{label} = {v:g}", name, settings, faults))
    return jobs


def _fly_detection(out: Path, seeds: list[int], resume: bool) -> list[dict[str, Any]]:
    """Every detection point on ``seeds`` (run_missions, the paper's mission)."""
    jobs = _detection_jobs()
    experiment = {"scenarios": list(SCENARIOS), "jobs": [list(j) for j in jobs]}
    fields = ["point", "case", "scenario", "seed", "rate", "flags", "true_flags", "faulty"]
    key = ("point", "case", "scenario", "seed")
    with _results(out / "detection.csv", fields, key, experiment, resume) as rows:
        done = rows.done()
        todo = [
            (point, case, settings, faults, scenario)
            for point, case, settings, faults in jobs
            for scenario in SCENARIOS
            if any((point, case, scenario, str(s)) not in done for s in seeds)
        ]
        for point, case, settings, faults, scenario in tqdm(todo, desc="detection"):
            results = run_missions(
                scenario,
                seeds,
                duration=25.0,
                world=world_from_settings(settings),
                faults=faults,
                detect=not faults,
            )
            for r in results:
                if (point, case, scenario, str(r.seed)) in done:
                    continue
                rows.append(
                    {
                        "point": point,
                        "case": case,
                        "scenario": scenario,
                        "seed": r.seed,
                        "rate": r.rate,
                        **_detection_counts(r),
                    }
                )
        return rows.records()


def _detection_table(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Per (scenario, point, case): flags, false flags, precision, recall, episodes."""
    table: dict[str, Any] = {}
    for r in records:
        cell = table.setdefault(r["scenario"], {}).setdefault(r["point"], {})
        cell.setdefault(r["case"], []).append(r)
    for points in table.values():
        for cases in points.values():
            for case, mine in cases.items():
                cases[case] = {**_pooled_detection(mine), "episodes": len(mine)}
    return table


def _detection_markdown(table: dict[str, Any]) -> str:
    lines = [
        "",
        "Detection (10 % of the followers faulty from 5 s): precision / recall; false flags in "
        "fault-free flights",
        "",
        "| point | scenario | drift P / R | static P / R | fault-free false flags |",
        "|---|---|---|---|---|",
    ]
    for scenario, points in table.items():
        for point, cases in points.items():
            cells = []
            for case in ("drift 10 % at 5 s", "static 10 % at 5 s"):
                c = cases.get(case)
                cells.append(f"{c['precision']:.3f} / {c['recall']:.3f}" if c else "-")
            free = cases.get("fault-free")
            cells.append(str(free["false_flags"]) if free else "-")
            lines.append(f"| {point} | {scenario} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot_detection(table: dict[str, Any], path: Path) -> None:
    """Precision and recall against each swept axis, both scenarios, drift and static."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not table:
        return
    fig, axes = plt.subplots(
        2, len(DETECT_SWEEPS), figsize=(3.6 * len(DETECT_SWEEPS), 5.6), sharey=True, squeeze=False
    )
    styles = {"drift 10 % at 5 s": "o-", "static 10 % at 5 s": "s--"}
    for col, (label, (_, values)) in enumerate(DETECT_SWEEPS.items()):
        for scenario, points in table.items():
            for case, style in styles.items():
                for row, metric in enumerate(("precision", "recall")):
                    xs, ys = [], []
                    for v in values:
                        c = points.get(f"{label} = {v:g}", {}).get(case)
                        if c:
                            xs.append(v)
                            ys.append(c[metric])
                    axes[row, col].plot(xs, ys, style, ms=3, label=f"{scenario}, {case[:6]}")
        axes[1, col].set_xlabel(label)
        for row, metric in enumerate(("precision", "recall")):
            axes[row, col].axhline(0.95, color="0.6", lw=0.8, ls=":")
            axes[row, col].grid(alpha=0.3)
            if col == 0:
                axes[row, col].set_ylabel(metric)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("online detection; base: 0.1 m noise, 20 % loss, 0.2 s latency")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _conditions() -> list[tuple[str, dict[str, float]]]:
    """The controllers' conditions: every cell, then every sweep point (ideal ones once)."""
    jobs = [(f"cell: {name}", settings) for name, settings in CELLS.items()]
    for label, (axis, values) in SWEEPS.items():
        jobs += [(f"sweep: {label} = {v:g}", _settings(axis, v)) for v in values if v]
    return jobs


def _fly_policies(
    out: Path, policies: list[str], seeds: list[int], resume: bool
) -> list[dict[str, Any]]:
    """Every (condition, scenario, policy) on ``seeds``; rows appended as each call ends."""
    from agents.loading import load_policy
    from baselines.catalogue import shipped_models
    from baselines.harness import evaluate
    from baselines.policies import POLICIES as SCRIPTED

    conditions = _conditions()
    known = set(SCRIPTED) | {m.name for m in shipped_models()}
    experiment = {
        "scenarios": list(SCENARIOS),
        "conditions": [[n, s] for n, s in conditions],
        "mission_time": 25.0,
    }
    # rows are keyed by policy and seed: more of either continues the same file
    key = ("case", "scenario", "policy", "seed")
    with _results(out / "policies.csv", POLICY_FIELDS, key, experiment, resume) as rows:
        done = rows.done()
        flown = [(s, t) for s in SCENARIOS for t in policies]
        for scenario, template in flown:
            if template.format(scenario=scenario) not in known and ":" not in template:
                print(f"skipped on {scenario}: {template.format(scenario=scenario)} is neither "
                      "a scripted policy nor a shipped model")  # fmt: skip
        todo = [
            (name, settings, scenario, template.format(scenario=scenario))
            for name, settings in conditions
            for scenario in SCENARIOS
            for template in policies
            if (template.format(scenario=scenario) in known or ":" in template)
            and any(
                (name, scenario, template.format(scenario=scenario), str(s)) not in done
                for s in seeds
            )
        ]
        for name, settings, scenario, policy in tqdm(todo, desc="controllers"):
            world = world_from_settings(settings)
            env = {"mission_time": 25.0, **({} if world.ideal else {"world": world})}
            results = evaluate(scenario, [load_policy(policy)], seeds, env_kwargs=env)
            for r in results:
                if (name, scenario, policy, str(r["seed"])) in done:
                    continue
                rows.append(
                    {"case": name, "scenario": scenario, "policy": policy}
                    | {k: r[k] for k in ("seed", "rate", "coverage", "min_separation")}
                    | {"collisions": r["collisions"]}
                )
        return rows.records()


def _policy_table(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Means per (scenario, case, policy): rate, H_T/H_0, min separation, pairs < 1 m."""
    table: dict[str, Any] = {}
    for r in records:
        cell = table.setdefault(r["scenario"], {}).setdefault(r["case"], {})
        cell.setdefault(r["policy"], []).append(r)
    for cases in table.values():
        for case, by_policy in cases.items():
            for policy, mine in by_policy.items():
                by_policy[policy] = {
                    "rate": float(np.mean([float(r["rate"]) for r in mine])),
                    "coverage": float(np.mean([float(r["coverage"]) for r in mine])),
                    "min_separation": float(min(float(r["min_separation"]) for r in mine)),
                    "pairs": float(np.mean([float(r["collisions"]) for r in mine])),
                    "episodes": len(mine),
                }
            cases[case] = by_policy
    return table


def _policy_markdown(table: dict[str, Any]) -> str:
    lines = []
    for scenario, cases in table.items():
        policies = list(next(iter(cases.values())))
        lines += [
            "",
            f"{scenario}: rate / H_T/H_0 / pairs < 1 m (mean over seeds)",
            "",
            "| case | " + " | ".join(policies) + " |",
            "|---|" + "---|" * len(policies),
        ]
        for case, by_policy in cases.items():
            if not case.startswith("cell"):
                continue
            parts = [
                f"{c['rate']:.3f} / {c['coverage']:.3f} / {c['pairs']:.1f}"
                if (c := by_policy.get(p))
                else "-"
                for p in policies
            ]
            lines.append(f"| {case[6:]} | " + " | ".join(parts) + " |")
    return "\n".join(lines) + "\n"


def _plot_policies(table: dict[str, Any], scenario: str, path: Path) -> None:
    """Rate, H_T/H_0 and min separation against each sweep axis, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = table.get(scenario)
    if not cases:
        return
    policies = list(next(iter(cases.values())))
    metrics = (("rate", "convergence rate"), ("coverage", "H_T / H_0"),
               ("min_separation", "min separation [m]"))  # fmt: skip
    fig, axes = plt.subplots(
        len(metrics), len(SWEEPS), figsize=(3.6 * len(SWEEPS), 8.4), sharex="col", squeeze=False
    )
    ideal = cases.get("cell: ideal", {})
    for col, (label, (_, values)) in enumerate(SWEEPS.items()):
        for policy in policies:
            xs, ys = [], {m: [] for m, _ in metrics}
            for v in values:
                cell = ideal if not v else cases.get(f"sweep: {label} = {v:g}", {})
                if policy in cell:
                    xs.append(v)
                    for m, _ in metrics:
                        ys[m].append(cell[policy][m])
            for row, (m, _) in enumerate(metrics):
                axes[row, col].plot(xs, ys[m], "o-", ms=3, label=policy)
        for row, (_, name) in enumerate(metrics):
            axes[row, col].grid(alpha=0.3)
            if col == 0:
                axes[row, col].set_ylabel(name)
        axes[-1, col].set_xlabel(label)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{scenario}: the controllers in an imperfect world")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    table: dict[str, Any] = {}
    for scenario in SCENARIOS:
        for name, _, _ in _jobs():
            mine = [r for r in records if r["case"] == name and r["scenario"] == scenario]
            if not mine:
                continue
            rates = np.array([float(r["rate"]) for r in mine])
            table.setdefault(name, {})[scenario] = {
                "rate_mean": float(rates.mean()),
                "rate_min": float(rates.min()),
                "min_separation": float(min(float(r["min_separation"]) for r in mine)),
                **_pooled_detection(mine),
                "episodes": len(mine),
            }
    return table


def _markdown(summary: dict[str, Any]) -> str:
    lines = [
        "| case | " + " | ".join(f"{s} rate (min) | {s} min sep [m]" for s in SCENARIOS) + " |",
        "|---|" + "---|---|" * len(SCENARIOS),
    ]
    for name, cells in summary.items():
        if name.startswith("detect"):
            continue
        parts = []
        for s in SCENARIOS:
            c = cells.get(s)
            parts += (
                [f"{c['rate_mean']:.3f} ({c['rate_min']:.3f})", f"{c['min_separation']:.2f}"]
                if c
                else ["-", "-"]
            )
        lines.append(f"| {name} | " + " | ".join(parts) + " |")
    lines += ["", "| detection case | scenario | rate | flags | false flags | precision | recall |"]
    lines.append("|---|---|---|---|---|---|---|")
    for name, cells in summary.items():
        if not name.startswith("detect"):
            continue
        for s, c in cells.items():
            lines.append(
                f"| {name[8:]} | {s} | {c['rate_mean']:.3f} | {c['flags']} | {c['false_flags']} "
                f"| {c['precision']:.3f} | {c['recall']:.3f} |"
            )
    return "\n".join(lines) + "\n"


def _plot(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SWEEPS), figsize=(4.2 * len(SWEEPS), 3.6), sharey=True)
    colors = dict(zip(SCENARIOS, ("tab:blue", "tab:orange"), strict=True))
    for ax, (label, (_, values)) in zip(axes, SWEEPS.items(), strict=True):
        for scenario in SCENARIOS:
            color = colors[scenario]
            points = [
                (v, summary[name][scenario])
                for v in values
                if (name := f"sweep: {label} = {v:g}") in summary and scenario in summary[name]
            ]
            observed = [
                (v, summary[name][scenario])
                for v in values
                if (name := f"observer sweep: {label} = {v:g}") in summary
                and scenario in summary[name]
            ]
            if observed:
                ax.plot(
                    [p[0] for p in observed],
                    [p[1]["rate_mean"] for p in observed],
                    "s-.",
                    color=color,
                    label=f"{scenario} mean, observer τ = {OBSERVER:g} s",
                )
            if points:
                xs = [p[0] for p in points]
                ax.plot(
                    xs,
                    [p[1]["rate_mean"] for p in points],
                    "o-",
                    color=color,
                    label=f"{scenario} mean",
                )
                ax.plot(
                    xs,
                    [p[1]["rate_min"] for p in points],
                    "x--",
                    color=color,
                    alpha=0.6,
                    label=f"{scenario} worst",
                )
        ax.axhline(0.95, color="0.6", lw=0.8, ls=":")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("convergence rate (DNN)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
