"""The shipped policies in agents/models/: they load, evaluate in the CLI, and match their cards."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

# Evaluating a shipped policy needs torch only (the README's base install), not TorchRL.
pytest.importorskip("torch", reason="the shipped policies need torch: pip install -e '.[rl]'")

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "agents" / "models"
ENTRIES = json.loads((MODELS / "models.json").read_text())
CARDS = json.loads((MODELS / "cards.json").read_text())


def test_every_model_has_a_small_file_a_card_and_figures():
    assert {e["scenario"] for e in ENTRIES} >= {"small", "paper-s1", "paper-s2"}
    for entry in ENTRIES:
        path = MODELS / entry["file"]
        assert path.stat().st_size < 2_000_000, entry["file"]  # a few MB at most
        assert (MODELS / f"{entry['name']}.md").exists()
        assert entry["name"] in CARDS
        for key in ("command", "training_seeds", "wall_time", "eval_seeds"):
            assert entry[key], (entry["name"], key)


def _model_name(entry):
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from model_cards import model_name

    return model_name(entry)


@pytest.mark.parametrize("entry", ENTRIES, ids=lambda e: e["name"])
def test_shipped_model_loads_in_the_world_it_was_trained_in(entry):
    from agents.loading import load_policy
    from swarm_cover_env.batch import SwarmBatch
    from swarm_cover_env.core.registry import make_scenario

    policy = load_policy(_model_name(entry))
    assert load_policy(entry["name"]).model_digest == policy.model_digest  # and by its name
    assert policy.env_config.action.mode == "residual"
    world = SwarmBatch(policy.env_config, 1)
    world.reset([entry["eval_seeds"][0]])
    policy.reset_batch(world, [entry["eval_seeds"][0]])  # raises on other obs/action sizes
    assert world.dim == make_scenario(entry["scenario"]).dim
    # every paper-scenario model observes its DNN set point
    assert policy.env_config.observation.reference == (entry["scenario"] != "small")


# An episode depends on the CPU's arithmetic. The learned policy's float32 MLP most: torch picks
# its matrix and vectorized kernels by CPU, and the last-bit differences of its actions move
# the trajectory by up to 1e-5 relative after 250 steps on the 2D cards and by 1-10 % on the
# 3D ones. The DNN's float64 episodes reproduce to the last digits on the 2D cards; on the 3D
# safety-filtered ones they move by about 2e-4 (both measured on an AMD EPYC with AVX-512
# against the machine the cards were made on). So a fresh episode must match, to the tolerance
# below, either the card's own episode or the one recorded for this machine's arithmetic
# (agents/models/platform-episodes.json, keyed by model_cards.arithmetic_fingerprint, written
# by `python benchmarks/model_cards.py --platform-episodes`). A recorded platform was flown with
# the shipped files (their digests) and its DNN rows stay within 1e-3 of the card's: a
# different model, or a changed world, moves the figures by far more.
TOLERANCE = {"model": 1e-4, "dnn": 1e-6, "dnn_default": 1e-6}
PLATFORMS = json.loads((MODELS / "platform-episodes.json").read_text())
PLATFORM_DNN_DRIFT = 1e-3


def _references(entry, who):
    """``[{seed: episode}]``: the card's episodes, then those of this machine's arithmetic."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from model_cards import arithmetic_fingerprint

    refs = [{e["seed"]: e for e in CARDS[entry["name"]][who]["episodes"]}]
    here = PLATFORMS.get(arithmetic_fingerprint(), {}).get("models", {}).get(entry["name"])
    if here is not None:
        refs.append({e["seed"]: e for e in here[who]})
    return refs


def test_platform_episodes_are_of_the_shipped_models_in_the_cards_world():
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from model_cards import CARD_METRICS, model_name

    from agents.loading import load_policy

    assert PLATFORMS, "agents/models/platform-episodes.json holds no platform"
    digests = {e["name"]: load_policy(model_name(e)).model_digest for e in ENTRIES}
    for fingerprint, platform in PLATFORMS.items():
        assert set(platform["models"]) == set(digests), fingerprint
        for name, rows in platform["models"].items():
            assert rows["digest"] == digests[name], (fingerprint, name)
            for who in ("dnn", "dnn_default"):
                saved = {e["seed"]: e for e in CARDS[name][who]["episodes"]}
                for episode in rows[who]:
                    for metric in CARD_METRICS:
                        then, now = saved[episode["seed"]][metric], episode[metric]
                        assert math.isclose(now, then, rel_tol=PLATFORM_DNN_DRIFT, abs_tol=1e-9), (
                            fingerprint,
                            name,
                            who,
                            metric,
                        )


@pytest.mark.slow
@pytest.mark.parametrize("entry", ENTRIES, ids=lambda e: e["name"])
def test_card_figures_match_a_fresh_evaluation(entry):
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from model_cards import CARD_METRICS, TEST_SEEDS, evaluate_model

    seeds = entry["eval_seeds"][:TEST_SEEDS]  # two held-out episodes a policy: about a minute
    fresh = evaluate_model(entry, seeds, main_only=True)
    card = CARDS[entry["name"]]
    assert {"model", "dnn", "dnn_default"} <= set(card)
    for who in ("model", "dnn", "dnn_default"):
        refs = _references(entry, who)
        for episode in fresh[who]["episodes"]:
            # the whole episode matches one reference, metric by metric
            then = [ref[episode["seed"]] for ref in refs]
            assert any(
                all(
                    math.isclose(episode[m], ref[m], rel_tol=TOLERANCE[who], abs_tol=1e-9)
                    for m in CARD_METRICS
                )
                for ref in then
            ), (who, episode, then)
        # and the card's summary is the summary of its episodes
        for metric in CARD_METRICS:
            values = [e[metric] for e in card[who]["episodes"]]
            assert math.isclose(card[who][metric]["mean"], sum(values) / len(values))


def test_cli_evaluates_a_shipped_model(tmp_path):
    from tests.conftest import run_cli

    entry = next(e for e in ENTRIES if e["scenario"] == "paper-s2")
    seed = entry["eval_seeds"][0]
    out = tmp_path / "eval.json"
    proc = run_cli(
        "eval",
        "paper-s2",
        "--policies",
        f"dnn,torchrl:{MODELS / entry['file']}",
        "--seeds",
        str(seed),
        "--json",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    name = f"torchrl:{entry['file']}"
    assert data["policies"] == ["dnn", name]
    rows = {r["policy"]: r for r in data["episodes"]}
    # The CLI's episode is the card's episode on the same held-out formation.
    card = next(e for e in CARDS[entry["name"]]["model"]["episodes"] if e["seed"] == seed)
    for metric in ("rate", "coverage", "collisions"):
        assert math.isclose(
            rows[name][metric], card[metric], rel_tol=TOLERANCE["model"], abs_tol=1e-9
        ), metric
    assert rows[name]["coverage"] < rows["dnn"]["coverage"]  # it covers better than the DNN
