"""What the package ships, by name: the trained models and the fault-injection grids.

Both travel inside the installed package (package data), so they are found from any
directory, in a clone or a wheel:

* models: ``agents/models/`` with the catalogue ``models.json`` (name, scenario, file,
  description, command, seeds, wall time) and the card figures ``cards.json`` that
  ``tests/test_shipped_models.py`` re-runs. A shipped model is addressed by its name
  (``mappo-paper-s2``), by ``KIND:NAME`` (``torchrl:mappo-paper-s2``), or by its path;
* grids: ``baselines/grids/*.toml``, addressed by their stem (``faults-quick``) or a path.

Paths keep their meaning: a name is looked up in the catalogue only when no file of that
name exists where the user is. This module reads only the project's own JSON files and
imports no learning framework.
"""

from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

__all__ = [
    "ShippedModel",
    "grids_dir",
    "models_dir",
    "resolve_grid",
    "resolve_model",
    "shipped_grids",
    "shipped_models",
]

_KIND_OF_SUFFIX = {".pt": "torchrl", ".zip": "sb3"}  # a directory is an rllib checkpoint


def _package_dir(package: str) -> Path:
    """The directory of a top-level package of this project, found without importing it."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise ValueError(f"package {package!r} is not installed")
    return Path(next(iter(spec.submodule_search_locations)))


def models_dir() -> Path:
    """The directory of the shipped models (``agents/models`` in the installed package)."""
    return _package_dir("agents") / "models"


def grids_dir() -> Path:
    """The directory of the shipped fault grids (``baselines/grids``)."""
    return _package_dir("baselines") / "grids"


@dataclass(frozen=True)
class ShippedModel:
    """One entry of the model catalogue.

    Attributes
    ----------
    name
        Its name (``mappo-paper-s2``), the stem of its file.
    kind
        ``torchrl``, ``sb3`` or ``rllib`` (from the file: ``.pt``, ``.zip``, a directory).
    path
        Where the installed file is.
    scenario
        The scenario it was trained on.
    description, command, wall_time
        What it is, the command that trained it, how long that took.
    figures
        The card's held-out means ``{metric: (model, dnn)}`` (empty without a card).
    """

    name: str
    kind: str
    path: Path
    scenario: str
    description: str
    command: str
    wall_time: str
    figures: dict[str, tuple[float, float]]

    @property
    def policy_name(self) -> str:
        """The ``KIND:PATH`` policy name that loads it."""
        return f"{self.kind}:{self.path}"


@cache
def _catalogue(folder: str) -> tuple[ShippedModel, ...]:
    root = Path(folder)
    try:
        entries = json.loads((root / "models.json").read_text())
        card_file = root / "cards.json"
        cards = json.loads(card_file.read_text()) if card_file.is_file() else {}
    except (OSError, ValueError) as exc:
        raise ValueError(f"the model catalogue in {root} is unreadable ({exc})") from None
    out = []
    for entry in entries:
        if not isinstance(entry, dict) or not all(
            isinstance(entry.get(k), str) for k in ("name", "file", "scenario")
        ):
            raise ValueError(f"the model catalogue in {root} has a malformed entry: {entry!r}")
        path = root / entry["file"]
        kind = "rllib" if path.is_dir() else _KIND_OF_SUFFIX.get(path.suffix)
        if kind is None:
            raise ValueError(f"shipped model {entry['name']!r}: unknown file kind {path.name!r}")
        card: Any = cards.get(entry["name"], {})
        figures = {
            metric: (float(card["model"][metric]["mean"]), float(card["dnn"][metric]["mean"]))
            for metric in ("rate", "coverage", "collisions")
            if metric in card.get("model", {}) and metric in card.get("dnn", {})
        }
        out.append(
            ShippedModel(
                name=entry["name"],
                kind=kind,
                path=path,
                scenario=entry["scenario"],
                description=str(entry.get("description", "")),
                command=str(entry.get("command", "")),
                wall_time=str(entry.get("wall_time", "")),
                figures=figures,
            )
        )
    return tuple(out)


def shipped_models() -> tuple[ShippedModel, ...]:
    """Every shipped model, in catalogue order.

    Raises
    ------
    ValueError
        If the catalogue is unreadable or malformed.
    """
    return _catalogue(str(models_dir()))


def shipped_grids() -> dict[str, Path]:
    """``{name: path}`` of the shipped fault grids, by name."""
    folder = grids_dir()
    return {p.stem: p for p in sorted(folder.glob("*.toml"))} if folder.is_dir() else {}


def resolve_model(name: str) -> str:
    """The ``KIND:PATH`` policy name for a shipped model's name; any other name unchanged.

    ``mappo-paper-s2`` and ``torchrl:mappo-paper-s2`` give the installed file's path;
    ``torchrl:agents/models/mappo-paper-s2.pt`` (the repository path of a shipped file) does
    too when no such file exists where the user is. A path that exists, and every name that
    is no shipped model, come back as they are (the caller checks them).

    Raises
    ------
    ValueError
        If ``KIND:NAME`` names a shipped model of another kind.
    """
    text = str(name)
    kind, sep, rest = text.partition(":")
    if not sep:
        kind, rest = "", text
    if sep and Path(rest).exists():
        return text
    in_repository = sep and Path(rest).parts[:2] == ("agents", "models")
    candidates = {rest, Path(rest).stem} if in_repository else {rest}
    for model in shipped_models():
        if model.name in candidates or (sep and rest == model.path.name):
            if sep and kind != model.kind:
                raise ValueError(f"policy {text!r}: shipped model {model.name!r} is {model.kind}:")
            return model.policy_name
    return text


def resolve_grid(name: str | Path) -> Path:
    """The path of a fault grid: the file itself when it exists, else a shipped grid's name.

    Raises
    ------
    ValueError
        If neither exists (the shipped grids are listed).
    """
    path = Path(name)
    if path.is_file():
        return path
    grids = shipped_grids()
    stem = path.stem if path.suffix == ".toml" else path.name
    if stem in grids and (path.parent == Path(".") or path.parent.name in ("benchmarks", "grids")):
        return grids[stem]
    raise ValueError(
        f"grid {str(name)!r}: no such file, and no shipped grid of that name; shipped: "
        f"{', '.join(grids) or 'none'}"
    )
