"""Policies that load from files: their name grammar, what their paths must be, their digests.

A policy name ``KIND:PATH`` (or a shipped model's name, :mod:`baselines.catalogue`) names a
model file: ``sb3:PATH.zip`` (a stable-baselines3
archive), ``torchrl:PATH.pt`` (a MAPPO/IPPO checkpoint of :mod:`agents.mappo`),
``rllib:DIR`` (an RLlib checkpoint directory of :mod:`agents.rllib_ppo`). This module checks
such a path *before* anything reads it in full (a directory that is really a virtual
environment is refused by its layout, not after hashing gigabytes) and gives the content digest
that results files key rows by. It imports no learning framework; :mod:`agents.loading` loads
the models.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from baselines.catalogue import resolve_model
from swarm_cover_env.results import file_digest

__all__ = [
    "MAX_MODEL_BYTES",
    "MODEL_KINDS",
    "check_model_file",
    "model_digest",
    "split_model_name",
]

# kind -> what the path must be (the CLI's help and the error messages say it)
MODEL_KINDS: dict[str, str] = {
    "sb3": "PATH.zip, a stable-baselines3 model archive",
    "torchrl": "PATH.pt, a MAPPO/IPPO checkpoint of agents.mappo",
    "rllib": "DIR, an RLlib checkpoint directory of agents.rllib_ppo",
}
MAX_MODEL_BYTES = 1 << 30  # 1 GiB: far above any model here, far below a virtual environment
# What agents.rllib_ppo writes into every checkpoint directory (the layout it is checked by).
RLLIB_CONFIG_FILE = "swarm_cover_env_config.json"
RLLIB_MODULE_DIR = ("learner_group", "learner", "rl_module", "shared")


def split_model_name(name: str) -> tuple[str, Path] | None:
    """``(kind, path)`` of a file-based policy name, or None for a scripted policy's name.

    A shipped model's name (``mappo-paper-s2``, ``torchrl:mappo-paper-s2``) gives its
    installed file (:func:`baselines.catalogue.resolve_model`).

    Raises
    ------
    ValueError
        If the name has a kind but no path (``"sb3:"``), or names a shipped model of another
        kind.
    """
    kind, sep, path = resolve_model(str(name)).partition(":")
    if not sep or kind not in MODEL_KINDS:
        return None
    if not path:
        raise ValueError(f"policy {name!r}: {kind}: needs a path ({MODEL_KINDS[kind]})")
    return kind, Path(path)


def check_model_file(name: str) -> tuple[str, Path]:
    """``(kind, path)`` of a file-based policy whose path is of its kind's layout.

    Checked without reading the model: ``sb3:`` and ``torchrl:`` must be zip archives (SB3
    and ``torch.save`` both write zips) with the members their format has, ``rllib:`` a
    directory with the EnvConfig file and the shared module that :mod:`agents.rllib_ppo`
    writes.

    Raises
    ------
    ValueError
        If ``name`` is not a file-based policy, or its path is missing or of another layout
        (what was expected and what was found are named).
    """
    parsed = split_model_name(name)
    if parsed is None:
        raise ValueError(f"policy {name!r} is not one of the kinds {sorted(MODEL_KINDS)}")
    kind, path = parsed
    expected = MODEL_KINDS[kind]
    if kind == "rllib":
        if not path.is_dir():
            found = "a file" if path.is_file() else "nothing"
            raise ValueError(f"policy {name!r}: expected {expected}, found {found} there")
        module = path.joinpath(*RLLIB_MODULE_DIR)
        if not (path / RLLIB_CONFIG_FILE).is_file() or not module.is_dir():
            raise ValueError(
                f"policy {name!r}: {str(path)!r} is not a checkpoint of agents.rllib_ppo "
                f"(needs {RLLIB_CONFIG_FILE} and {'/'.join(RLLIB_MODULE_DIR)})"
            )
        return kind, path
    if not path.is_file():
        found = "a directory" if path.is_dir() else "nothing"
        raise ValueError(f"policy {name!r}: expected {expected}, found {found} there")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"policy {name!r}: {str(path)!r} is not {expected} (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.namelist()
    except (OSError, zipfile.BadZipFile, ValueError) as exc:
        raise ValueError(f"policy {name!r}: {str(path)!r} is a damaged archive ({exc})") from None
    if kind == "sb3" and "data" not in members:
        looks = "a torch checkpoint (use torchrl:)" if _is_torch_zip(members) else "no 'data'"
        raise ValueError(f"policy {name!r}: {str(path)!r} is not {expected}: {looks}")
    if kind == "torchrl" and not _is_torch_zip(members):
        looks = "a stable-baselines3 archive (use sb3:)" if "data" in members else "no data.pkl"
        raise ValueError(f"policy {name!r}: {str(path)!r} is not {expected}: {looks}")
    return kind, path


def _is_torch_zip(members: list[str]) -> bool:
    """Whether a zip's members are those of ``torch.save`` (``ARCHIVE/data.pkl``)."""
    return any(m.count("/") == 1 and m.endswith("/data.pkl") for m in members)


def model_digest(name: str) -> str | None:
    """Content digest (16 hex digits) of a file-based policy's model, None for a scripted one.

    ``sb3:``/``torchrl:``: the file's bytes; ``rllib:``: every file below the directory with
    its relative path. The path is checked first (:func:`check_model_file`) and may hold at
    most :data:`MAX_MODEL_BYTES`.

    Raises
    ------
    ValueError
        If the path is missing, of another layout, or too large.
    """
    if split_model_name(name) is None:
        return None
    _, path = check_model_file(name)
    try:
        return file_digest(path, limit=MAX_MODEL_BYTES)
    except ValueError as exc:
        raise ValueError(f"policy {name!r}: {exc}") from None
