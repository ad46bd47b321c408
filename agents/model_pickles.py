"""The pickles inside model files, read through an allow-list: nothing in a model file runs.

Model files are what users share, so :mod:`agents.loading` treats them as untrusted by
default:

* ``torchrl:`` checkpoints are read with ``torch.load(weights_only=True)`` (tensors and plain
  data only; torch's own restricted unpickler);
* ``sb3:`` archives: stable-baselines3 keeps some entries of the archive's ``data`` as
  cloudpickle payloads (``:serialized:``), which its loader unpickles. Here each payload is
  read by an allow-list unpickler (:class:`AllowListUnpickler`) that resolves only the classes
  a model needs (SB3 policy, buffer and schedule classes, this project's observation
  normalization :class:`agents.sb3_features.NormalizedFeatures`, gymnasium spaces, torch
  activations and optimizers, numpy arrays); the result reaches SB3 as ``custom_objects``, so
  SB3 unpickles nothing. Entries that inference does not use (learning-rate and clip
  schedules, buffer classes, the last observation) are replaced by neutral values when their
  payload is refused; a refused entry that inference needs (policy class, spaces, policy
  arguments) refuses the model, naming the entry and the global it asked for. The weights
  (``policy.pth``) SB3 reads with ``weights_only=True``;
* ``rllib:`` checkpoints: the shared module's ``class_and_ctor_args.pkl`` and
  ``module_state.pkl`` are read by the allow-list unpickler (RLlib module and catalog classes,
  gymnasium spaces, numpy), the module is built from the constructor they name (an RLModule
  subclass) and its state set from them; RLlib's own loader, which unpickles whatever the files
  say, is not used.

``trust=True`` (the CLI's ``--trust-model``, a grid's ``trust_models = true``) loads with the
frameworks' own loaders instead, for models from people you trust that use classes outside
the allow-list.
"""

from __future__ import annotations

import base64
import importlib
import io
import json
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from baselines.model_files import RLLIB_MODULE_DIR, check_model_file

__all__ = [
    "RLLIB_ALLOWED",
    "SB3_ALLOWED",
    "AllowListUnpickler",
    "UnsafeModelError",
    "load_rllib_module",
    "load_sb3_model",
    "restricted_loads",
    "sb3_custom_objects",
]


class UnsafeModelError(ValueError):
    """A model file asks to run code outside the allow-list; the message names what it asked."""


# --- the allow-list unpickler -----------------------------------------------------------------

# Exact (module, name) globals: numpy's array, dtype and generator reconstruction, and the
# containers pickle itself needs.
_EXACT = frozenset(
    {
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy.random._pickle", "__generator_ctor"),
        ("numpy.random._pickle", "__bit_generator_ctor"),
        ("numpy.random._pickle", "__randomstate_ctor"),
        ("numpy.random._pcg64", "PCG64"),
        ("numpy.random._mt19937", "MT19937"),
        ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
        ("numpy.random.bit_generator", "SeedSequence"),
        ("collections", "OrderedDict"),
        ("builtins", "set"),
        ("builtins", "frozenset"),
        ("builtins", "slice"),
        ("builtins", "complex"),
        ("builtins", "range"),
        ("builtins", "bytearray"),
        ("copyreg", "_reconstructor"),
        ("builtins", "object"),
    }
)


def _subclass_of(bases: Callable[[], tuple[type, ...]]) -> Callable[[Any], bool]:
    def test(obj: Any) -> bool:
        return isinstance(obj, type) and issubclass(obj, bases())

    return test


def _sb3_classes() -> tuple[type, ...]:
    from stable_baselines3.common.buffers import BaseBuffer
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    return (BasePolicy, BaseBuffer, BaseFeaturesExtractor)


def _sb3_values(obj: Any) -> bool:
    """SB3's schedule and train-frequency classes (plain values with a __call__ or fields)."""
    from stable_baselines3.common import type_aliases, utils

    names = ("FloatSchedule", "ConstantSchedule", "LinearSchedule")
    allowed = [getattr(utils, n) for n in names if hasattr(utils, n)]
    allowed += [type_aliases.TrainFreq, type_aliases.TrainFrequencyUnit]
    return any(obj is a for a in allowed)


def _spaces() -> tuple[type, ...]:
    from gymnasium.spaces import Space

    return (Space,)


def _torch_layers() -> tuple[type, ...]:
    import torch

    return (torch.nn.Module, torch.optim.Optimizer)


def _rllib_classes() -> tuple[type, ...]:
    from ray.rllib.core.models.catalog import Catalog
    from ray.rllib.core.rl_module.rl_module import RLModule

    return (RLModule, Catalog)


def _is_rllib_config(obj: Any) -> bool:
    import dataclasses

    return isinstance(obj, type) and dataclasses.is_dataclass(obj)


def _is_normalized_features(obj: Any) -> bool:
    """Whether ``obj`` is the observation normalization of :mod:`agents.sb3_features`."""
    from agents.sb3_features import NormalizedFeatures

    return obj is NormalizedFeatures


# module prefix -> test of the object found there
SB3_ALLOWED: tuple[tuple[str, Callable[[Any], bool]], ...] = (
    ("stable_baselines3.", _subclass_of(_sb3_classes)),
    ("agents.sb3_features", _is_normalized_features),
    ("stable_baselines3.", _sb3_values),
    ("gymnasium.spaces.", _subclass_of(_spaces)),
    ("torch.nn.modules.", _subclass_of(_torch_layers)),
    ("torch.optim.", _subclass_of(_torch_layers)),
)
RLLIB_ALLOWED: tuple[tuple[str, Callable[[Any], bool]], ...] = (
    ("ray.rllib.", _subclass_of(_rllib_classes)),
    ("ray.rllib.core.", _is_rllib_config),
    ("gymnasium.spaces.", _subclass_of(_spaces)),
)


class AllowListUnpickler(pickle.Unpickler):
    """A :class:`pickle.Unpickler` that resolves only allow-listed globals.

    A pickle can call any global it names (``os.system``, ``builtins.eval``); here a global
    resolves only if it is one of numpy's and pickle's reconstruction helpers, or if its
    module starts with an allowed prefix *and* the object found there passes that prefix's
    test (e.g. "a subclass of gymnasium's Space"). The module is imported only after its
    prefix matched, so a payload cannot import arbitrary modules either.

    Raises
    ------
    UnsafeModelError
        From :meth:`find_class`, naming the refused global.
    """

    def __init__(
        self, file: io.BytesIO, allowed: tuple[tuple[str, Callable[[Any], bool]], ...]
    ) -> None:
        super().__init__(file)
        self.allowed = allowed

    def find_class(self, module: str, name: str) -> Any:
        """The global ``module.name`` if it is allowed."""
        if (module, name) in _EXACT:
            return super().find_class(module, name)
        for prefix, test in self.allowed:
            if module.startswith(prefix) and "." not in name:
                try:
                    obj = getattr(importlib.import_module(module), name)
                except (ImportError, AttributeError):
                    continue
                if test(obj):
                    return obj
        raise UnsafeModelError(f"it asks for the global {module}.{name}, not on the allow-list")


def restricted_loads(
    payload: bytes, allowed: tuple[tuple[str, Callable[[Any], bool]], ...] = ()
) -> Any:
    """Unpickle ``payload`` resolving only allow-listed globals (:class:`AllowListUnpickler`).

    Raises
    ------
    UnsafeModelError
        If the pickle asks for a global outside the allow-list.
    ValueError
        If the bytes are not a complete pickle.
    """
    try:
        return AllowListUnpickler(io.BytesIO(payload), allowed).load()
    except UnsafeModelError:
        raise
    except Exception as exc:  # a damaged pickle raises many types (EOFError, KeyError, ...)
        raise ValueError(f"not a readable pickle ({type(exc).__name__}: {exc})") from None


# --- stable-baselines3 -----------------------------------------------------------------------

# Entries of SB3's ``data`` that inference never reads: replaced when their payload is refused.
_SB3_UNUSED: dict[str, Callable[[], Any]] = {
    "lr_schedule": lambda: _constant_schedule(0.0),
    "clip_range": lambda: 0.2,
    "clip_range_vf": lambda: None,
    "learning_rate": lambda: 0.0,
    "rollout_buffer_class": lambda: None,
    "replay_buffer_class": lambda: None,
    "rollout_buffer_kwargs": dict,
    "replay_buffer_kwargs": dict,
    "action_noise": lambda: None,
    "_last_obs": lambda: None,
    "_last_original_obs": lambda: None,
    "_last_episode_starts": lambda: None,
    "ep_info_buffer": lambda: None,
    "ep_success_buffer": lambda: None,
}


def _constant_schedule(value: float) -> Any:
    from stable_baselines3.common import utils

    if hasattr(utils, "ConstantSchedule"):
        return utils.ConstantSchedule(value)
    return utils.get_schedule_fn(value)  # pragma: no cover - SB3 < 2.6


def sb3_custom_objects(path: Path) -> dict[str, Any]:
    """Every ``:serialized:`` entry of the archive's ``data``, read by the allow-list.

    Raises
    ------
    UnsafeModelError
        If an entry that inference needs asks for a global outside the allow-list.
    ValueError
        If ``data`` is missing or not JSON.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except KeyError:
        raise ValueError("no 'data' member: not a stable-baselines3 archive") from None
    except (OSError, zipfile.BadZipFile, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"its 'data' member is not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError("its 'data' member is not a JSON object")
    custom: dict[str, Any] = {}
    for key, item in data.items():
        if not (isinstance(item, dict) and ":serialized:" in item):
            continue
        try:
            payload = base64.b64decode(str(item[":serialized:"]).encode(), validate=True)
            custom[key] = restricted_loads(payload, SB3_ALLOWED)
        except (UnsafeModelError, ValueError) as exc:
            if key not in _SB3_UNUSED:
                if isinstance(exc, UnsafeModelError):
                    raise UnsafeModelError(f"its entry {key!r}: {exc}") from None
                raise ValueError(f"its entry {key!r} is not readable: {exc}") from None
            custom[key] = _SB3_UNUSED[key]()  # never unpickled; inference does not read it
    if "policy_class" not in custom:
        raise ValueError("its 'data' has no policy class")
    return custom


def load_sb3_model(path: str | Path, *, trust: bool = False) -> Any:
    """A stable-baselines3 PPO or SAC model from an archive, on the CPU.

    Parameters
    ----------
    path
        The ``.zip`` archive.
    trust
        Load with SB3's own loader (which unpickles the archive's payloads) instead of the
        allow-list (module docstring).

    Raises
    ------
    UnsafeModelError
        If the archive asks for code outside the allow-list (and ``trust`` is False).
    ValueError
        If the file is not a loadable SB3 archive.
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy

    path = Path(path)
    check_model_file(f"sb3:{path}")
    custom = None if trust else sb3_custom_objects(path)
    if custom is None:
        from stable_baselines3.common.save_util import load_from_zip_file

        try:
            data, _, _ = load_from_zip_file(str(path))
        except Exception as exc:  # SB3 raises many types on a foreign archive
            raise ValueError(f"not a loadable stable-baselines3 model: {exc}") from None
        policy_class = (data or {}).get("policy_class")
    else:
        policy_class = custom["policy_class"]
    if isinstance(policy_class, type) and issubclass(policy_class, SACPolicy):
        algo: Any = SAC
    elif isinstance(policy_class, type) and issubclass(policy_class, ActorCriticPolicy):
        algo = PPO
    else:
        raise ValueError(f"its policy class {policy_class!r} is neither PPO's nor SAC's")
    try:
        return algo.load(str(path), device="cpu", custom_objects=custom)
    except Exception as exc:  # SB3 raises many types on a damaged archive
        raise ValueError(f"not a loadable stable-baselines3 model: {exc}") from None


# --- RLlib ------------------------------------------------------------------------------------


def load_rllib_module(path: str | Path, *, trust: bool = False) -> Any:
    """The shared RLModule of an :mod:`agents.rllib_ppo` checkpoint directory.

    Without ``trust`` the module's two pickles are read by the allow-list (module
    docstring) and the module is built from them here; with it, by RLlib's
    ``RLModule.from_checkpoint``.

    Raises
    ------
    UnsafeModelError
        If a pickle asks for a global outside the allow-list.
    ValueError
        If the directory is not such a checkpoint or a pickle is damaged.
    ImportError
        If RLlib is not installed (``pip install 'swarm-cover-env[rllib]'``).
    """
    path = Path(path)
    check_model_file(f"rllib:{path}")
    module_dir = path.joinpath(*RLLIB_MODULE_DIR)
    if trust:
        _import_rllib()
        from ray.rllib.core.rl_module.rl_module import RLModule

        return RLModule.from_checkpoint(str(module_dir.resolve()))
    # Read both files before RLlib is imported: a refused payload needs no RLlib to refuse.
    files = {}
    for name in ("class_and_ctor_args.pkl", "module_state.pkl"):
        try:
            files[name] = (module_dir / name).read_bytes()
        except OSError as exc:
            raise ValueError(f"cannot read {name} ({exc.strerror})") from None
    _scan_globals(files)
    _import_rllib()
    from ray.rllib.core.rl_module.rl_module import RLModule

    try:
        info = restricted_loads(files["class_and_ctor_args.pkl"], RLLIB_ALLOWED)
        ctor = info["class"]
        args, kwargs = info["ctor_args_and_kwargs"]
    except UnsafeModelError as exc:
        raise UnsafeModelError(f"class_and_ctor_args.pkl: {exc}") from None
    except (TypeError, KeyError, ValueError) as exc:
        raise ValueError(f"class_and_ctor_args.pkl is not RLlib's ({exc})") from None
    if not (isinstance(ctor, type) and issubclass(ctor, RLModule)):
        raise ValueError(f"class_and_ctor_args.pkl names {ctor!r}, not an RLModule")
    try:
        state = restricted_loads(files["module_state.pkl"])  # numpy arrays only
    except UnsafeModelError as exc:
        raise UnsafeModelError(f"module_state.pkl: {exc}") from None
    args = list(args) if isinstance(args, list | tuple) else [args]
    try:
        module = ctor(*args, **dict(kwargs))
        module.set_state(state)
    except Exception as exc:  # RLlib raises many types on mismatched state
        raise ValueError(f"its module cannot be rebuilt from the checkpoint ({exc})") from None
    return module


def _scan_globals(files: dict[str, bytes]) -> None:
    """Refuse, without importing anything, globals whose module is outside every allow-list.

    :class:`AllowListUnpickler` is the real check; this first pass lets a planted payload be
    refused on a machine where RLlib is not installed.
    """
    import pickletools

    prefixes = ("ray.rllib.", "gymnasium.spaces.", "numpy", "collections", "builtins", "copyreg")
    for name, payload in files.items():
        # The strings a pickle pushes, as far as STACK_GLOBAL needs them: pushed directly
        # or fetched back from the memo (a module name used twice is memoized).
        pushed: list[Any] = []
        memo: dict[int, Any] = {}
        try:
            for op, arg, _ in pickletools.genops(payload):
                module = None
                if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE"):
                    pushed.append(arg)
                elif op.name == "MEMOIZE":
                    memo[len(memo)] = pushed[-1] if pushed else None
                elif op.name in ("BINPUT", "LONG_BINPUT", "PUT"):
                    memo[int(arg)] = pushed[-1] if pushed else None
                elif op.name in ("BINGET", "LONG_BINGET", "GET"):
                    pushed.append(memo.get(int(arg)))
                elif op.name in ("GLOBAL", "INST"):
                    module = str(arg).split(" ", 1)[0]
                elif op.name == "STACK_GLOBAL":
                    module = str(pushed[-2]) if len(pushed) >= 2 else "?"
                    pushed.append(None)  # the global itself, memoized next
                else:
                    pushed.append(None)
                if module is not None and not module.startswith(prefixes):
                    raise UnsafeModelError(
                        f"{name}: it asks for a global of module {module}, not on the allow-list"
                    )
        except UnsafeModelError:
            raise
        except Exception as exc:  # a damaged pickle
            raise ValueError(f"{name} is not a readable pickle ({exc})") from None


def _import_rllib() -> None:
    try:
        import ray.rllib  # noqa: F401
    except ImportError as exc:
        raise ImportError(
            f"rllib: policies need RLlib: pip install 'swarm-cover-env[rllib]' ({exc})"
        ) from None
