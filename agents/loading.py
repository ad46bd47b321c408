"""Every policy by name, in one place: scripted baselines and model files.

:func:`load_policy` is what the CLI, the harness, the fault benchmark and the benchmarks
call: ``sb3:PATH.zip``, ``torchrl:PATH.pt``, ``rllib:DIR``, or the name of a scripted policy
of :data:`baselines.policies.POLICIES`. Model files are untrusted by default and nothing in
them runs (:mod:`agents.model_pickles`: ``torch.load(weights_only=True)`` for ``torchrl:``, an
allow-list unpickler for the pickled entries of ``sb3:`` archives and ``rllib:`` checkpoints);
``trust=True`` (the CLI's ``--trust-model``, a grid's ``trust_models = true``) loads with the
frameworks' own loaders instead, for models from people you trust that use classes outside
the allow-list.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.common import model_env_overrides
from agents.model_pickles import UnsafeModelError, load_sb3_model
from baselines.catalogue import shipped_models
from baselines.model_files import MAX_MODEL_BYTES, MODEL_KINDS, check_model_file, split_model_name
from baselines.policies import PerAgentFront
from swarm_cover_env.results import file_digest

__all__ = [
    "CONFIG_MEMBER",
    "SB3Policy",
    "UnsafeModelError",
    "load_policy",
    "saved_env_config",
]

CONFIG_MEMBER = "swarm_cover_env_config.json"  # the EnvConfig inside a saved SB3 archive
TRUST_HINT = "pass --trust-model (a grid: trust_models = true) if you trust who made it"


def saved_env_config(path: str | Path) -> Any | None:
    """The EnvConfig saved in an SB3 model archive, or None for a model saved without one.

    Raises
    ------
    ValueError
        If the saved EnvConfig is not readable.
    """
    from swarm_cover_env.config import env_config_from_dict

    with zipfile.ZipFile(path) as archive:
        if CONFIG_MEMBER not in archive.namelist():
            return None
        try:
            data = json.loads(archive.read(CONFIG_MEMBER))
        except ValueError as exc:
            raise ValueError(f"its {CONFIG_MEMBER} is not JSON ({exc})") from None
    try:
        return env_config_from_dict(data)
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise ValueError(f"its {CONFIG_MEMBER} is not an EnvConfig ({exc})") from None


class SB3Policy(PerAgentFront):
    """A saved SB3 model as an :class:`baselines.policies.ArrayPolicy` (shared by the agents).

    Loaded through the allow-list unless ``trust`` (module docstring).

    Raises
    ------
    UnsafeModelError
        If the archive asks for code outside the allow-list.
    ValueError
        If the file does not exist or is not a stable-baselines3 model archive.
    """

    name = "sb3"
    description = "a stable-baselines3 policy shared by every controlled agent"

    def __init__(self, path: str | Path, *, trust: bool = False) -> None:
        self.model = load_sb3_model(path, trust=trust)
        self.name = f"sb3:{Path(path).name}"
        self.model_path = str(path)
        self.model_digest = file_digest(path, limit=MAX_MODEL_BYTES)
        # The world the model was trained in (action mode, observation, rewards, DNN options):
        # the harness builds the env with these, so a residual model is scored as residual.
        self.env_config = saved_env_config(path)
        self.env_overrides = model_env_overrides(self.env_config)

    def reset_batch(self, batch: Any, seeds: Sequence[int]) -> None:
        """Check the engine's observation and action sizes against the model's spaces."""
        want = (self.model.observation_space.shape, self.model.action_space.shape)
        got = ((batch.obs_dim,), (batch.dim,))
        if got != want:
            raise ValueError(f"{self.name}: env spaces {got} differ from the model's {want}")

    def act_batch(self, observations: np.ndarray, infos: dict[str, np.ndarray]) -> np.ndarray:
        """``(B, N, n)`` deterministic actions (rows of agents not controlled are ignored).

        One prediction per swarm, so that a swarm's actions do not depend on its batch.
        """
        blocks = [self.model.predict(block, deterministic=True)[0] for block in observations]
        return np.asarray(blocks, dtype=np.float32)


# --- every policy by name ---------------------------------------------------------------------


def load_policy(name: str, *, trust: bool = False) -> Any:
    """A policy by name: a trained model or a scripted baseline.

    A shipped model's name (``"mappo-paper-s2"``, ``"torchrl:mappo-paper-s2"``; see
    :mod:`baselines.catalogue`) loads the installed file.
    ``"sb3:PATH.zip"`` loads a stable-baselines3 model (:class:`SB3Policy`),
    ``"torchrl:PATH.pt"`` a MAPPO/IPPO checkpoint of :mod:`agents.mappo`
    (:class:`agents.mappo.TorchRLPolicy`), ``"rllib:DIR"`` an RLlib checkpoint of
    :mod:`agents.rllib_ppo` (:class:`agents.rllib_ppo.RLlibPolicy`); any other name is a
    scripted policy of :data:`baselines.policies.POLICIES`. A loaded model has
    ``model_path`` and ``model_digest``, the content digest of its file(s) (results files
    key rows by it).

    Parameters
    ----------
    name
        The policy's name.
    trust
        Load model files with their frameworks' own loaders (module docstring).

    Raises
    ------
    UnsafeModelError
        If a model file asks for code outside the allow-list (and ``trust`` is False).
    ValueError
        If the name is unknown, or the model file is missing, of another kind, or damaged
        (one line naming the policy and the cause).
    ImportError
        If the framework a model needs is not installed (the extra to install is named).
    """
    parsed = split_model_name(name)
    if parsed is None:
        from baselines.policies import make_policy

        try:
            return make_policy(name)
        except ValueError as exc:
            kinds = ", ".join(f"{k}:{what.split(',')[0]}" for k, what in MODEL_KINDS.items())
            models = ", ".join(m.name for m in shipped_models())
            raise ValueError(f"{exc}, a shipped model ({models}), {kinds}") from None
    kind, path = parsed
    try:
        check_model_file(name)
        if kind == "sb3":
            policy: Any = SB3Policy(path, trust=trust)
        elif kind == "rllib":
            from agents.rllib_ppo import RLlibPolicy

            policy = RLlibPolicy(path, trust=trust)
        else:
            from agents.mappo import TorchRLPolicy

            policy = TorchRLPolicy(path)
    except UnsafeModelError as exc:
        raise UnsafeModelError(f"policy {name!r}: refused: {exc}; {TRUST_HINT}") from None
    except ValueError as exc:
        text = str(exc)
        raise ValueError(
            text if text.startswith("policy ") else f"policy {name!r}: {text}"
        ) from None
    except ImportError as exc:
        raise ImportError(f"policy {name!r}: {exc}") from None
    return policy
