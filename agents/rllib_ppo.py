"""PPO with parameter sharing on RLlib, over RLlib's own PettingZoo wrapper: the scale-out path.

This is the route for training that outgrows one machine. RLlib's env runners sample on a Ray
cluster (``--num-env-runners K``, and ``--address`` for an existing cluster); nothing here
distributes work by hand. The env is ``swarm_cover_v0.parallel_env`` wrapped in
``ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv``. Every agent maps to one
RLModule, ``"shared"`` (parameter sharing), on RLlib's new API stack.

Agents the world drives (leaders, uncooperative agents) are in RLlib's batches too: RLlib's
wrapper exposes every agent. Their actions have no effect (``infos[agent]["controlled"]`` is
False), so they only add samples whose actions do not matter. :mod:`agents.mappo` leaves them
out. Here they are the price of using RLlib's wrapper as it stands.

The EnvConfig is an argument, as in the other scripts: the action mode (residual by default)
and any further field. It is written next to each checkpoint (``swarm_cover_env_config.json``).
:class:`RLlibPolicy` reads it back, so ``swarm-cover eval SCENARIO --policies
dnn,rllib:CHECKPOINT_DIR`` scores the policy in the world it learned in, through its mean
action.

Usage (``pip install -e ".[rllib]"``; ray[rllib] pins gymnasium 1.2.2):
``python -m agents.rllib_ppo small --iterations 20 --num-env-runners 2``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.common import build_env_config, write_atomic
from agents.tblog import LOGGERS, TensorBoardLog, check_logger
from baselines.policies import PerAgentFront

__all__ = ["ENV_NAME", "RLlibPolicy", "build_config", "main", "train_rllib"]

ENV_NAME = "swarm_cover_pz"  # the name registered with Ray Tune's env registry
CONFIG_FILE = "swarm_cover_env_config.json"  # written into every checkpoint directory
MODULE_ID = "shared"  # the one RLModule every agent maps to


def _make_env(env_config: dict[str, Any]) -> Any:
    """RLlib's env creator: the PettingZoo parallel env from EnvConfig data, RLlib-wrapped."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from swarm_cover_env import swarm_cover_v0
    from swarm_cover_env.config import env_config_from_dict

    return ParallelPettingZooEnv(
        swarm_cover_v0.parallel_env(config=env_config_from_dict(dict(env_config)))
    )


def build_config(
    scenario: str = "small",
    action_mode: str = "residual",
    env: dict[str, Any] | None = None,
    num_env_runners: int = 0,
    train_batch_size: int = 4000,
    minibatch_size: int = 500,
    num_epochs: int = 5,
    lr: float = 3e-4,
    seed: int = 0,
) -> Any:
    """The ``PPOConfig`` of a run: env, parameter sharing, batch sizes.

    Parameters
    ----------
    scenario, action_mode, env
        The env's :class:`~swarm_cover_env.config.EnvConfig` (see
        :func:`agents.common.build_env_config`).
    num_env_runners
        RLlib env runners (Ray actors). 0 samples in the driver process.
    train_batch_size, minibatch_size, num_epochs, lr
        PPO's batch of agent steps per iteration, its minibatch, the passes and the rate.
    seed
        RLlib's seed (networks, sampling, env resets).

    Raises
    ------
    TypeError, ValueError
        On a bad EnvConfig field (named) or action mode.
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    from swarm_cover_env.config import env_config_to_dict

    config = build_env_config(scenario, action_mode, env or {})
    register_env(ENV_NAME, _make_env)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config_to_dict(config))
        .env_runners(num_env_runners=num_env_runners)
        .multi_agent(
            policies={MODULE_ID},
            policy_mapping_fn=lambda agent_id, episode, **kwargs: MODULE_ID,
            count_steps_by="agent_steps",
        )
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE_ID: RLModuleSpec()}))
        .training(
            train_batch_size_per_learner=train_batch_size,
            minibatch_size=minibatch_size,
            num_epochs=num_epochs,
            lr=lr,
        )
        .debugging(seed=seed)
    )


def train_rllib(
    out: str | Path,
    iterations: int = 20,
    address: str | None = None,
    logger: str = "csv",
    **config: Any,
) -> dict[str, Any]:
    """Train for ``iterations``, saving a checkpoint after each one; resume from ``out``.

    Parameters
    ----------
    out
        Run directory. It holds ``checkpoint/`` (RLlib's, with ``swarm_cover_env_config.json``
        in it) and ``progress.jsonl`` (one line per iteration: env and agent steps sampled
        so far, mean episode return, wall time). An existing checkpoint there is continued.
    iterations
        Total iterations, counting those of a resumed run.
    address
        A Ray cluster to join (``"auto"``, ``"ray://host:10001"``); None starts a local Ray.
    logger
        ``"csv"`` (``progress.jsonl`` only) or ``"tensorboard"`` (also its rows as TensorBoard
        scalars in ``out/tensorboard``, :mod:`agents.tblog`).
    **config
        Arguments of :func:`build_config`.

    Returns
    -------
    dict
        ``checkpoint`` (its path), ``iterations``, ``agent_steps``.

    Raises
    ------
    ValueError
        If ``iterations`` < 1, or on resume when the saved EnvConfig differs from this one.
    """
    import ray

    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    check_logger(logger)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint"
    algo_config = build_config(**config)
    env_data = algo_config.env_config  # the EnvConfig data build_config gave the env
    log = out / "progress.jsonl"
    done = 0
    if (checkpoint / CONFIG_FILE).exists():
        saved = json.loads((checkpoint / CONFIG_FILE).read_text())
        if saved != json.loads(json.dumps(dict(env_data))):
            raise ValueError(f"resume: the EnvConfig in {checkpoint} differs from this run's")
        done = len(log.read_text().splitlines()) if log.exists() else 0
    ray.init(address=address, ignore_reinit_error=True, include_dashboard=False)
    algo = algo_config.build_algo()
    try:
        if done:
            algo.restore_from_path(str(checkpoint.resolve()))
        lines = log.read_text().splitlines()[:done] if log.exists() else []
        steps = json.loads(lines[-1])["agent_steps"] if lines else 0
        board = (
            TensorBoardLog(out, [json.loads(line) for line in lines])
            if logger == "tensorboard"
            else None
        )
        for iteration in range(done, iterations):
            result = algo.train()
            runners = result.get("env_runners", {})
            per_agent = runners.get("num_agent_steps_sampled_lifetime", {})
            steps = int(sum(per_agent.values()) if isinstance(per_agent, dict) else per_agent)
            row = {
                "iteration": iteration + 1,
                "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
                "agent_steps": steps,
                "episode_return_mean": runners.get("episode_return_mean"),
                "time_s": result.get("time_this_iter_s"),
            }
            algo.save_to_path(str(checkpoint.resolve()))
            write_atomic(checkpoint / CONFIG_FILE, json.dumps(dict(env_data), indent=2))
            lines.append(json.dumps(row))
            write_atomic(log, "\n".join(lines) + "\n")
            if board is not None:
                board.add(row)
        if board is not None:
            board.close()
    finally:
        algo.stop()
    return {"checkpoint": str(checkpoint), "iterations": iterations, "agent_steps": steps}


class RLlibPolicy(PerAgentFront):
    """An RLlib checkpoint of :func:`train_rllib` as an :class:`baselines.policies.ArrayPolicy`.

    The shared RLModule's mean action (deterministic: the mean of its diagonal Gaussian) for
    every agent, clipped to [-1, 1]; ``env_overrides`` carries the EnvConfig it was trained
    with.

    Loaded by :func:`agents.loading.load_rllib_module`: through the allow-list unless
    ``trust``.

    Raises
    ------
    agents.loading.UnsafeModelError
        If a pickle of the module asks for a global outside the allow-list.
    ValueError
        If the directory is not such a checkpoint, or, at :meth:`reset`, if the env's spaces
        differ from the module's.
    ImportError
        If RLlib is not installed.
    """

    description = "an RLlib PPO module shared by every agent"

    def __init__(self, path: str | Path, *, trust: bool = False) -> None:
        from agents.common import model_env_overrides
        from agents.model_pickles import load_rllib_module
        from baselines.model_files import model_digest
        from swarm_cover_env.config import env_config_from_dict

        path = Path(path)
        self.module = load_rllib_module(path, trust=trust)
        self.name = f"rllib:{path.name}"
        self.model_path = str(path)
        self.model_digest = model_digest(f"rllib:{path}")
        try:
            self.env_config = env_config_from_dict(json.loads((path / CONFIG_FILE).read_text()))
        except (OSError, TypeError, KeyError, AttributeError, ValueError) as exc:
            raise ValueError(f"its {CONFIG_FILE} is not a readable EnvConfig ({exc})") from None
        self.env_overrides = model_env_overrides(self.env_config)

    def reset_batch(self, batch: Any, seeds: Sequence[int]) -> None:
        """Check the engine's observation and action sizes against the module's spaces."""
        ours = (self.module.observation_space.shape, self.module.action_space.shape)
        got = ((batch.obs_dim,), (batch.dim,))
        if got != ours:
            raise ValueError(f"{self.name}: env spaces {got} differ from the module's {ours}")

    def act_batch(self, observations: np.ndarray, infos: dict[str, np.ndarray]) -> np.ndarray:
        """``(B, N, n)`` mean actions, clipped to [-1, 1], one forward pass per swarm."""
        import torch

        n = self.module.action_space.shape[0]
        blocks = []
        with torch.no_grad():
            for block in observations:
                out = self.module.forward_inference({"obs": torch.as_tensor(block)})
                blocks.append(out["action_dist_inputs"][:, :n].clamp(-1.0, 1.0))
        return torch.stack(blocks).numpy().astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    """``python -m agents.rllib_ppo SCENARIO [options]``: train, print the result as JSON."""
    parser = argparse.ArgumentParser(prog="python -m agents.rllib_ppo")
    parser.add_argument("scenario", nargs="?", default="small")
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--num-env-runners", type=int, default=0)
    parser.add_argument("--train-batch-size", type=int, default=4000)
    parser.add_argument("--minibatch-size", type=int, default=500)
    parser.add_argument("--num-epochs", type=int, default=5)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--action-mode", default="residual")
    parser.add_argument("--env", type=json.loads, default={}, help="EnvConfig fields as JSON")
    parser.add_argument("--address", default=None, help="a Ray cluster to join")
    parser.add_argument("--out", default=None, help="default runs/{scenario}__rllib__s{seed}")
    parser.add_argument(
        "--logger",
        choices=LOGGERS,
        default="csv",
        help="csv: progress.jsonl only; tensorboard: also TensorBoard scalars in OUT/tensorboard",
    )
    ns = parser.parse_args(argv)
    out = ns.out or f"runs/{Path(ns.scenario).stem}__rllib__s{ns.seed}"
    try:
        result = train_rllib(
            out,
            iterations=ns.iterations,
            address=ns.address,
            logger=ns.logger,
            scenario=ns.scenario,
            action_mode=ns.action_mode,
            env=ns.env,
            num_env_runners=ns.num_env_runners,
            train_batch_size=ns.train_batch_size,
            minibatch_size=ns.minibatch_size,
            num_epochs=ns.num_epochs,
            lr=ns.lr,
            seed=ns.seed,
        )
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
