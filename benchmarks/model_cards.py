"""Model cards of the shipped policies in agents/models/: held-out figures against the DNN.

For every model in ``agents/models/models.json`` (name, scenario, file, the command that
trains it, its training seeds and wall time), this evaluates the model and the DNN on the
model's held-out formation seeds. The DNN runs in the model's world. It then writes

* ``agents/models/cards.json``: the figures (mean, 95 % half-width, n per metric);
* ``agents/models/<name>.md``: one card per model;
* ``agents/models/README.md``: the summary table.

``tests/test_shipped_models.py`` re-runs the first held-out episodes and checks them against
``cards.json``, episode by episode. Run: ``python benchmarks/model_cards.py`` (a few minutes
on 2 cores), or ``--only NAME``.

An episode depends on the CPU's arithmetic: the learned policy's float32 torch kernels are
picked by CPU (:func:`arithmetic_fingerprint`), and on the 3D safety-filtered cards even the
DNN's float64 episodes move in their fourth digit between an AVX2 and an AVX-512 machine.
``--platform-episodes`` records, for this machine's arithmetic, the cards' rows on the test's
seeds in ``agents/models/platform-episodes.json`` (the cards stay as they are); the test
accepts a fresh episode that matches either the card's or its platform's.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "agents" / "models"
CARD_METRICS = ("rate", "coverage", "w2", "collisions", "min_separation")
LABELS = {
    "rate": "convergence rate",
    "coverage": "H_T/H_0",
    "w2": "W2 (m)",
    "collisions": "pairs < 1 m",
    "min_separation": "min separation (m)",
}


def evaluate_model(
    entry: dict[str, Any], seeds: list[int] | None = None, *, main_only: bool = False
) -> dict[str, Any]:
    """The model's and the DNN's episodes and figures on held-out seeds.

    Parameters
    ----------
    entry
        A ``models.json`` entry.
    seeds
        Formation seeds (default ``entry["eval_seeds"]``).
    main_only
        Only the model, the DNN in its world and the paper's DNN on the entry's scenario (no
        worlds, other scenarios or comparisons): what the tests re-run.

    Returns
    -------
    dict
        ``{"model" | "dnn" | "dnn_default": {"episodes": [{"seed", metric...}], metric:
        {"mean", "half", "n"}}}``: ``dnn`` flies in the model's world (its action mode,
        leaders, safety filter), ``dnn_default`` in the env's defaults (the paper's DNN).

    Raises
    ------
    ValueError
        If the model file is missing or not a policy (as :func:`agents.loading.load_policy`).
    """
    from agents.loading import load_policy
    from agents.mappo import parse_scenario_entry
    from baselines.harness import evaluate, mean_interval
    from swarm_cover_env.core.world import world_from_text

    policy = load_policy(model_name(entry))
    seeds = list(entry["eval_seeds"] if seeds is None else seeds)
    rows = {
        "model": evaluate(entry["scenario"], [policy], seeds),
        "dnn": evaluate(entry["scenario"], ["dnn"], seeds, env_kwargs=policy.env_overrides),
        "dnn_default": evaluate(entry["scenario"], ["dnn"], seeds),
    }
    # an entry's "scenarios" ({label: scenario entry}): zero-shot flights on other scenarios
    # and team sizes; its "compare" (scripted policies): beside the model everywhere
    if main_only:
        entry = {k: v for k, v in entry.items() if k not in ("scenarios", "compare", "worlds")}
    places = {
        "": entry["scenario"],
        **{f" on {k}": v for k, v in entry.get("scenarios", {}).items()},
    }
    for suffix, text in places.items():
        scenario, overrides = parse_scenario_entry(text)
        env = {"scenario_overrides": overrides} if overrides else {}
        if suffix:
            rows[f"model{suffix}"] = evaluate(scenario, [policy], seeds, env_kwargs=env)
            rows[f"dnn{suffix}"] = evaluate(
                scenario, ["dnn"], seeds, env_kwargs={**policy.env_overrides, **env}
            )
            rows[f"dnn_default{suffix}"] = evaluate(scenario, ["dnn"], seeds, env_kwargs=env)
        for name in entry.get("compare", []):
            rows[f"{name}{suffix}"] = evaluate(scenario, [name], seeds, env_kwargs=env)
    # an entry's "worlds" ({label: world text}): the model and the DNN in each of them too
    for label, text in entry.get("worlds", {}).items():
        world = {"world": world_from_text(text)}
        rows[f"model @ {label}"] = evaluate(entry["scenario"], [policy], seeds, env_kwargs=world)
        rows[f"dnn @ {label}"] = evaluate(
            entry["scenario"], ["dnn"], seeds, env_kwargs={**policy.env_overrides, **world}
        )
    out: dict[str, Any] = {}
    for who, episodes in rows.items():
        out[who] = {"episodes": [_episode(r) for r in episodes]}
        for metric in CARD_METRICS:
            mean, half, n = mean_interval(r[metric] for r in episodes)
            out[who][metric] = {"mean": mean, "half": half, "n": n}
    return out


def _episode(row: dict[str, Any]) -> dict[str, Any]:
    """A card's record of one episode: its seed and the card's metrics."""
    return {"seed": int(row["seed"]), **{m: float(row[m]) for m in CARD_METRICS}}


KIND_OF_SUFFIX = {".pt": "torchrl", ".zip": "sb3"}


PLATFORM_EPISODES = MODELS / "platform-episodes.json"
TEST_SEEDS = 2  # held-out episodes per model that tests/test_shipped_models.py re-runs


@functools.cache  # a property of the process: its torch and its CPU
def arithmetic_fingerprint() -> str:
    """A digest of how this machine's torch computes a float32 MLP: its CPU arithmetic.

    The learned policies are float32 torch MLPs, and torch picks its matrix and vectorized
    kernels by CPU: two machines whose kernels sum in another order give actions that differ in
    the last bits, and the episodes then drift apart (by up to a few per cent on the 3D cards).
    This runs fixed layers of the actors' sizes, on fixed inputs, at the batch sizes a step
    uses, and hashes the outputs bit for bit; equal digests mean equal policy arithmetic.
    """
    import hashlib

    import torch

    digest = hashlib.sha256(torch.__version__.encode())
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for width in (40, 57, 64, 128, 256):
            layer = torch.randn(width, 64, generator=generator) / width**0.5
            for rows in (1, 20, 95, 100, 400, 1280):
                inputs = torch.randn(rows, width, generator=generator)
                digest.update(torch.tanh(inputs @ layer).numpy().tobytes())
    return digest.hexdigest()[:16]


def platform_episodes(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """The cards' episodes on the test's seeds, as this machine's arithmetic flies them.

    Returns ``{"torch", "cpu_capability", "models": {name: {"digest", "model", "dnn",
    "dnn_default"}}}`` (each row a list of episodes, as in a card; ``digest`` the model file's),
    what ``--platform-episodes`` stores under :func:`arithmetic_fingerprint` in
    ``agents/models/platform-episodes.json``.
    """
    import torch

    from agents.loading import load_policy

    models = {}
    for entry in entries:
        print(f"evaluating {entry['name']} on this machine's arithmetic ...", file=sys.stderr)
        fresh = evaluate_model(entry, entry["eval_seeds"][:TEST_SEEDS], main_only=True)
        models[entry["name"]] = {
            "digest": load_policy(model_name(entry)).model_digest,
            **{who: fresh[who]["episodes"] for who in ("model", "dnn", "dnn_default")},
        }
    return {
        "torch": torch.__version__,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "models": models,
    }


def model_name(entry: dict[str, Any]) -> str:
    """``KIND:PATH`` of an entry's file: ``torchrl:`` for ``.pt``, ``sb3:`` for ``.zip``."""
    kind = KIND_OF_SUFFIX[Path(entry["file"]).suffix]
    return f"{kind}:{MODELS / entry['file']}"


def _cell(stat: dict[str, float]) -> str:
    return f"{stat['mean']:.3g} ± {stat['half']:.2g}"


def _world_matters(figures: dict[str, Any]) -> bool:
    """Whether the DNN flies differently in the model's world than in the env's defaults."""
    default = figures.get("dnn_default")
    if default is None:
        return False
    # Offset and residual actions round the same set point differently (about 1e-9 m).
    return any(
        not math.isclose(a[m], b[m], rel_tol=1e-6, abs_tol=1e-6)
        for a, b in zip(default["episodes"], figures["dnn"]["episodes"], strict=True)
        for m in CARD_METRICS
    )


def _card(entry: dict[str, Any], figures: dict[str, Any]) -> str:
    seeds = entry["eval_seeds"]
    lines = [
        f"# {entry['name']}: {entry.get('method', 'MAPPO')} on `{entry['scenario']}`",
        "",
        entry["description"],
        "",
        f"- File: `agents/models/{entry['file']}`. Evaluate it with `swarm-cover eval "
        f"{entry['scenario']} --policies dnn,{entry['name']}`.",
        f"- Reproduce: `{entry['command']}`.",
        f"- Training formations: {entry['training_seeds']}. Wall time: {entry['wall_time']}, "
        "on 2 CPU cores.",
        f"- Held-out formations: seeds {seeds[0]}-{seeds[-1]} (n = {len(seeds)}). No fault. "
        "The DNN runs in the model's world (same action mode, leaders, safety filter and "
        "disturbance observer)"
        + (
            "; the last column is the DNN in the env's defaults (no safety filter)."
            if _world_matters(figures)
            else ", which for this model flies it as the env's defaults do (to 1e-6)."
        ),
        "",
    ]
    columns = ["model", "dnn"] + (["dnn_default"] if _world_matters(figures) else [])
    titles = {"model": "model", "dnn": "DNN", "dnn_default": "DNN, env defaults"}
    lines += [
        "| metric | " + " | ".join(titles[c] for c in columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for metric in CARD_METRICS:
        lines.append(
            f"| {LABELS[metric]} | "
            + " | ".join(_cell(figures[c][metric]) for c in columns if c in figures)
            + " |"
        )
    compare = entry.get("compare", [])
    if compare:
        lines += ["", "Beside it on the same formations: " + ", ".join(f"`{c}`" for c in compare)]
        lines += [""] + _comparison_rows(compare, figures, "")
    lines += ["", "Mean ± 95 % t-interval half-width over the held-out formations.", ""]
    scenarios = entry.get("scenarios", {})
    if scenarios:
        lines += [
            "Zero-shot on other scenarios and team sizes (same formation seeds, no fault; "
            "`DNN` is the paper's DNN, `DNN, model's world` the DNN with the model's leaders "
            "and safety filter):",
            "",
            "| scenario | policy | rate | H_T/H_0 | pairs < 1 m | H_T/H_0 / DNN's |",
            "|---|---|---|---|---|---|",
        ]
        for label, text in scenarios.items():
            suffix = f" on {label}"
            paper = figures[f"dnn_default{suffix}"]["coverage"]["mean"]
            for who, title in [
                ("model", "model"),
                ("dnn_default", "DNN"),
                ("dnn", "DNN, model's world"),
                *((c, c) for c in compare),
            ]:
                stat = figures[f"{who}{suffix}"]
                ratio = stat["coverage"]["mean"] / paper if paper > 0 else float("nan")
                lines.append(
                    f"| {label} (`{text}`) | {title} | {_cell(stat['rate'])} | "
                    f"{_cell(stat['coverage'])} | {_cell(stat['collisions'])} | {ratio:.2f} |"
                )
        lines.append("")
    worlds = entry.get("worlds", {})
    if worlds:
        lines += [
            "In the imperfect world (same formations, no fault; the DNN in the model's world):",
            "",
            "| world | rate (model / DNN) | H_T/H_0 (model / DNN) | pairs < 1 m (model / DNN) |",
            "|---|---|---|---|",
        ]
        for label, text in worlds.items():
            cells = [
                f"{_cell(figures[f'model @ {label}'][m])} / {_cell(figures[f'dnn @ {label}'][m])}"
                for m in ("rate", "coverage", "collisions")
            ]
            lines.append(f"| {label} (`{text}`) | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _comparison_rows(names: list[str], figures: dict[str, Any], suffix: str) -> list[str]:
    """Rows of the scripted policies flown beside the model on its own scenario."""
    rows = ["| policy | rate | H_T/H_0 | pairs < 1 m |", "|---|---|---|---|"]
    for name in names:
        stat = figures[f"{name}{suffix}"]
        rows.append(
            f"| {name} | {_cell(stat['rate'])} | {_cell(stat['coverage'])} | "
            f"{_cell(stat['collisions'])} |"
        )
    return rows


def _summary(entries: list[dict[str, Any]], cards: dict[str, Any]) -> str:
    lines = [
        "# Shipped policies",
        "",
        "Each `.pt` file is a policy checkpoint of `agents/mappo.py` (the actor alone, its",
        "observation statistics and the EnvConfig it was trained in); each `.zip` a",
        "stable-baselines3 archive of `agents/train.py` (its observation statistics inside",
        "the policy, the EnvConfig as a member). `swarm-cover eval SCENARIO --policies",
        "dnn,NAME` runs one by name without training.",
        "`benchmarks/model_cards.py` writes this table and the cards from `models.json`;",
        "`tests/test_shipped_models.py` checks the figures against a fresh evaluation.",
        "",
        "The DNN beside each model flies in the model's world (its leaders, safety filter and",
        "observer); the paper's DNN is the env's defaults.",
        "",
        "| model | scenario | rate (model / DNN) | H_T/H_0 (model / DNN / paper's DNN) | "
        "pairs < 1 m (model / DNN) | training |",
        "|---|---|---|---|---|---|",
    ]
    for entry in entries:
        fig = cards[entry["name"]]
        cells = [
            f"{fig['model'][m]['mean']:.3g} / {fig['dnn'][m]['mean']:.3g}"
            + (f" / {fig['dnn_default'][m]['mean']:.3g}" if m == "coverage" else "")
            for m in ("rate", "coverage", "collisions")
        ]
        lines.append(
            f"| [{entry['name']}]({entry['name']}.md) | {entry['scenario']} | "
            + " | ".join(cells)
            + f" | {entry['wall_time']} |"
        )
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Evaluate the models of ``models.json`` (or ``--only`` one) and write the cards."""
    from agents.common import write_atomic

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", default=None, help="re-evaluate one model by name")
    parser.add_argument(
        "--render", action="store_true", help="evaluate nothing; rewrite the cards from cards.json"
    )
    parser.add_argument(
        "--platform-episodes",
        action="store_true",
        help=(
            "evaluate the models on the test's seeds only and store their episodes for this "
            "machine's arithmetic (agents/models/platform-episodes.json); the cards stay"
        ),
    )
    ns = parser.parse_args(argv)
    entries = json.loads((MODELS / "models.json").read_text())
    if ns.platform_episodes:
        if ns.only is not None or ns.render:
            # a platform's record covers every model (the test checks it), from fresh flights
            parser.error("--platform-episodes evaluates every model: drop --only and --render")
        stored = json.loads(PLATFORM_EPISODES.read_text()) if PLATFORM_EPISODES.exists() else {}
        fingerprint = arithmetic_fingerprint()
        stored[fingerprint] = platform_episodes(entries)
        write_atomic(PLATFORM_EPISODES, json.dumps(stored, indent=2) + "\n")
        print(f"stored under {fingerprint} in {PLATFORM_EPISODES}")
        return 0
    cards_path = MODELS / "cards.json"
    cards = json.loads(cards_path.read_text()) if cards_path.exists() else {}
    names = [e["name"] for e in entries]
    if ns.only is not None and ns.only not in names:
        parser.error(f"--only: unknown model {ns.only!r}; known: {names}")
    for entry in entries:
        if not ns.render and (ns.only is None or entry["name"] == ns.only):
            print(f"evaluating {entry['name']} on {entry['scenario']} ...", file=sys.stderr)
            cards[entry["name"]] = evaluate_model(entry)
            write_atomic(cards_path, json.dumps(cards, indent=2) + "\n")
    for entry in entries:
        if entry["name"] in cards:
            write_atomic(MODELS / f"{entry['name']}.md", _card(entry, cards[entry["name"]]))
    write_atomic(MODELS / "README.md", _summary([e for e in entries if e["name"] in cards], cards))
    print(_summary([e for e in entries if e["name"] in cards], cards))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
