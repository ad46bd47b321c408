"""agents/loading.py and baselines/model_files.py: model files load without running code.

Each planted payload would create a file when unpickled (the ``trust=True`` runs show that it
does); loading through every entry point (the Python loaders, ``swarm-cover eval``, ``bench
faults --dry-run``) must refuse it with one line and leave no file behind.
"""

from __future__ import annotations

import base64
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from agents.loading import SB3Policy, UnsafeModelError, load_policy
from agents.model_pickles import SB3_ALLOWED, restricted_loads
from baselines.model_files import check_model_file, model_digest
from swarm_cover_env.cli import main


class _Touch:
    """Unpickling this creates ``path``: the stand-in for any code a model file could run."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _payload(marker: Path) -> bytes:
    return pickle.dumps(_Touch(marker))


@pytest.fixture(scope="module")
def sb3_model(tmp_path_factory) -> Path:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from agents.train import embed_env_config
    from swarm_cover_env.config import EnvConfig
    from swarm_cover_env.vector import SwarmCoverVecEnv

    config = EnvConfig(scenario="small", mission_time=2.0)
    path = tmp_path_factory.mktemp("sb3") / "model.zip"
    PPO("MlpPolicy", SwarmCoverVecEnv(n_envs=1, seed=0, config=config), seed=0).save(path)
    embed_env_config(path, config)
    return path


def _plant_sb3(model: Path, out: Path, entry: str, marker: Path) -> Path:
    """A copy of ``model`` whose ``data`` entry ``entry`` is a payload creating ``marker``."""
    with zipfile.ZipFile(model) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                data[entry] = {
                    ":type:": "<class 'object'>",
                    ":serialized:": base64.b64encode(_payload(marker)).decode(),
                }
                content = json.dumps(data).encode()
            dst.writestr(item, content)
    return out


def _plant_rllib(root: Path, marker: Path, which: str = "class_and_ctor_args.pkl") -> Path:
    module = root / "learner_group" / "learner" / "rl_module" / "shared"
    module.mkdir(parents=True)
    (root / "swarm_cover_env_config.json").write_text("{}")
    for name in ("class_and_ctor_args.pkl", "module_state.pkl"):
        payload = _payload(marker) if name == which else pickle.dumps({"w": np.zeros(3)})
        (module / name).write_bytes(payload)
    return root


def _grid(tmp_path: Path, policy: str) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(
        f'scenarios = ["small"]\npolicies = ["dnn", "{policy}"]\nmodes = ["static"]\n'
        'faulty = [0]\nonsets = [1.0]\nawareness = ["unknown"]\nseeds = "0"\n'
        "[env]\nmission_time = 2.0\n"
    )
    return path


def _cli(argv: list[str], capsys) -> tuple[int, str]:
    status = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert not any("Traceback" in line for line in err)
    return status, err[-1] if err else ""


# --- the allow-list ----------------------------------------------------------------------------


def test_allow_list_resolves_arrays_and_spaces_and_refuses_everything_else(tmp_path):
    import gymnasium

    space = gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32)
    space.seed(0)
    back = restricted_loads(pickle.dumps({"space": space, "x": np.arange(4.0)}), SB3_ALLOWED)
    assert back["space"] == space and np.array_equal(back["x"], np.arange(4.0))
    marker = tmp_path / "pwned"
    with pytest.raises(UnsafeModelError, match="not on the allow-list"):
        restricted_loads(_payload(marker), SB3_ALLOWED)
    assert not marker.exists()
    import os

    for target in (os.system, eval, getattr, __import__):
        with pytest.raises(UnsafeModelError):
            restricted_loads(pickle.dumps(target), SB3_ALLOWED)
    with pytest.raises(ValueError, match="not a readable pickle"):
        restricted_loads(pickle.dumps({"a": 1})[:-3], SB3_ALLOWED)


# --- stable-baselines3 -------------------------------------------------------------------------


def test_sb3_model_loads_through_the_allow_list_and_predicts_as_sb3_does(sb3_model):
    from stable_baselines3 import PPO

    ours = SB3Policy(sb3_model).model
    theirs = PPO.load(sb3_model, device="cpu")
    obs = np.random.default_rng(0).normal(size=(5, *theirs.observation_space.shape))
    np.testing.assert_array_equal(
        ours.predict(obs.astype(np.float32), deterministic=True)[0],
        theirs.predict(obs.astype(np.float32), deterministic=True)[0],
    )


@pytest.mark.parametrize("entry", ["observation_space", "policy_class"])
def test_sb3_payload_in_a_needed_entry_is_refused_everywhere(sb3_model, tmp_path, capsys, entry):
    marker = tmp_path / "pwned"
    evil = _plant_sb3(sb3_model, tmp_path / "evil.zip", entry, marker)
    with pytest.raises(UnsafeModelError, match=rf"entry '{entry}'.*--trust-model"):
        load_policy(f"sb3:{evil}")
    with pytest.raises(UnsafeModelError):
        SB3Policy(evil)
    status, line = _cli(["eval", "small", "--policies", f"sb3:{evil}", "--seeds", "0"], capsys)
    assert status == 2 and "refused" in line and entry in line
    grid = _grid(tmp_path, f"sb3:{evil}")
    status, line = _cli(["bench", "faults", "--grid", str(grid), "--out", "x", "--dry-run"], capsys)
    assert status == 2 and "refused" in line
    out = str(tmp_path / "bench")
    status, line = _cli(
        ["bench", "faults", "--grid", str(grid), "--out", out, "--workers", "1"], capsys
    )
    assert status == 2 and "refused" in line
    assert not marker.exists()
    # The payload is real: SB3's own loader (trust) runs it.
    with pytest.raises(Exception):  # noqa: B017 - whatever SB3 makes of the planted object
        load_policy(f"sb3:{evil}", trust=True)
    assert marker.exists()


def test_sb3_payload_in_an_unused_entry_is_never_unpickled(sb3_model, tmp_path):
    marker = tmp_path / "pwned"
    evil = _plant_sb3(sb3_model, tmp_path / "evil.zip", "lr_schedule", marker)
    policy = load_policy(f"sb3:{evil}")  # inference does not need the schedule
    assert not marker.exists() and policy.model_digest == model_digest(f"sb3:{evil}")


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda p: p.write_text("not a zip"), "not a zip archive"),
        (lambda p: zipfile.ZipFile(p, "w").writestr("other", "x"), "no 'data'"),
        (lambda p: _torch_save({"a": 1}, p), "a torch checkpoint \\(use torchrl:\\)"),
    ],
    ids=["text", "zip-without-data", "torch-file"],
)
def test_foreign_files_as_sb3_are_one_line_errors(tmp_path, capsys, make, message):
    path = tmp_path / "model.zip"
    make(path)
    with pytest.raises(ValueError, match=message):
        load_policy(f"sb3:{path}")
    status, line = _cli(["eval", "small", "--policies", f"sb3:{path}", "--seeds", "0"], capsys)
    assert status == 2 and "sb3:" in line


def _torch_save(obj, path):
    torch = pytest.importorskip("torch")
    torch.save(obj, path)


# --- torchrl ----------------------------------------------------------------------------------


def test_torchrl_checkpoints_without_actor_or_with_other_dims_are_one_line(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    shipped = Path(__file__).resolve().parents[1] / "agents" / "models" / "mappo-small.pt"
    data = torch.load(shipped, weights_only=True)
    cases = {
        "no-actor.pt": ({k: v for k, v in data.items() if k != "actor"}, "has no 'actor' entry"),
        "dims.pt": ({**data, "dims": {**data["dims"], "obs": 7}}, "inconsistent"),
        "hidden.pt": ({**data, "args": {**data["args"], "hidden": "x"}}, "inconsistent"),
    }
    for name, (payload, message) in cases.items():
        torch.save(payload, tmp_path / name)
        with pytest.raises(ValueError, match=message):
            load_policy(f"torchrl:{tmp_path / name}")
        status, line = _cli(
            ["eval", "small", "--policies", f"torchrl:{tmp_path / name}", "--seeds", "0"], capsys
        )
        assert status == 2 and message.split()[-1] in line


def test_torchrl_payload_is_refused_by_weights_only(tmp_path):
    torch = pytest.importorskip("torch")
    marker = tmp_path / "pwned"
    torch.save({"format": "swarm-cover-mappo/1", "x": _Touch(marker)}, tmp_path / "evil.pt")
    with pytest.raises(ValueError, match="not a readable torch checkpoint"):
        load_policy(f"torchrl:{tmp_path / 'evil.pt'}")
    assert not marker.exists()


# --- rllib (the layout and the payload checks need no RLlib) ------------------------------------


@pytest.mark.parametrize("which", ["class_and_ctor_args.pkl", "module_state.pkl"])
def test_rllib_payload_is_refused_everywhere(tmp_path, capsys, which):
    marker = tmp_path / "pwned"
    checkpoint = _plant_rllib(tmp_path / "ckpt", marker, which)
    with pytest.raises(UnsafeModelError, match=rf"{which}.*--trust-model"):
        load_policy(f"rllib:{checkpoint}")
    status, line = _cli(
        ["eval", "small", "--policies", f"rllib:{checkpoint}", "--seeds", "0"], capsys
    )
    assert status == 2 and "refused" in line
    grid = _grid(tmp_path, f"rllib:{checkpoint}")
    status, line = _cli(["bench", "faults", "--grid", str(grid), "--out", "x", "--dry-run"], capsys)
    assert status == 2 and "refused" in line
    assert not marker.exists()


def test_rllib_truncated_pickle_and_foreign_directories_are_one_line(tmp_path, capsys):
    checkpoint = _plant_rllib(tmp_path / "ckpt", tmp_path / "unused", which="none")
    state = checkpoint / "learner_group" / "learner" / "rl_module" / "shared" / "module_state.pkl"
    state.write_bytes(state.read_bytes()[:10])
    with pytest.raises((ValueError, ImportError), match=r"pickle|RLlib"):
        load_policy(f"rllib:{checkpoint}")
    venv = tmp_path / "venv"
    (venv / "lib").mkdir(parents=True)
    (venv / "lib" / "big.bin").write_bytes(b"x" * 1000)
    for target, message in (
        (venv, "not a checkpoint of agents.rllib_ppo"),
        (state, "found a file"),
    ):
        with pytest.raises(ValueError, match=message):
            model_digest(f"rllib:{target}")  # refused by layout, before any hashing
        status, line = _cli(["eval", "small", "--policies", f"rllib:{target}"], capsys)
        assert status == 2 and message in line


def test_rllib_without_rllib_installed_is_one_line(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray.rllib", None)  # as with only the .[ray] extra
    checkpoint = _plant_rllib(tmp_path / "ckpt", tmp_path / "unused", which="none")
    with pytest.raises(ImportError, match=r"swarm-cover-env\[rllib\]"):
        load_policy(f"rllib:{checkpoint}")
    status, line = _cli(["eval", "small", "--policies", f"rllib:{checkpoint}"], capsys)
    assert status == 2 and "pip install 'swarm-cover-env[rllib]'" in line


def test_model_names_and_layouts(tmp_path):
    assert check_model_file  # imported for the kinds' layout checks below
    with pytest.raises(ValueError, match="needs a path"):
        load_policy("sb3:")
    with pytest.raises(ValueError, match=r"unknown policy 'nope'.*sb3:PATH\.zip"):
        load_policy("nope")
    (tmp_path / "d").mkdir()
    with pytest.raises(ValueError, match="found a directory"):
        load_policy(f"torchrl:{tmp_path / 'd'}")
    with zipfile.ZipFile(tmp_path / "sb3.zip", "w") as archive:
        archive.writestr("data", "{}")
    with pytest.raises(ValueError, match=r"stable-baselines3 archive \(use sb3:\)"):
        load_policy(f"torchrl:{tmp_path / 'sb3.zip'}")


def test_a_learned_model_is_evaluated_in_the_world_it_is_asked_for():
    """The world belongs to the evaluation, as the faults do: a model's own is not forced."""
    from baselines.harness import evaluate

    policy = load_policy("mappo-small")
    assert "world" not in policy.env_overrides and "faults" not in policy.env_overrides
    noisy = {"sensing": {"position_noise": 0.5}, "comms": {"loss": 0.5, "latency": 0.3}}
    rows = {
        label: evaluate("small", [policy], [905], env_kwargs={"mission_time": 6.0, **extra})[0]
        for label, extra in {"ideal": {}, "noisy": {"world": noisy}}.items()
    }
    assert rows["ideal"]["coverage"] != rows["noisy"]["coverage"]
    assert rows["ideal"]["path_length"] != rows["noisy"]["path_length"]
