"""AgileRL's IPPO on the PettingZoo env, with and without crash faults (the documented recipe).

AgileRL 2.58 pins ``pettingzoo<1.27`` and needs ``peft``, so it lives in its own venv:
``.ci/run`` makes one (``pip install agilerl==2.58.0 peft==0.22.0`` over the project's
packages) and runs this file there; elsewhere it is skipped unless AgileRL is importable.

With crash faults the recipe wraps the env in :func:`swarm_cover_env.wrappers.constant_agents`:
AgileRL's vector env fills a crashed agent's observation, reward and done with NaN, and its
IPPO learns from them unmasked (its weights turn NaN after the first update, and then every
action is NaN, which its vector env drops). With every slot kept to the end of the episode
(zeros and reward 0 for a crashed agent) it trains.
"""

from __future__ import annotations

import numpy as np
import pytest

agilerl = pytest.importorskip("agilerl", reason="AgileRL runs in its own venv (see .ci/run)")

from agilerl.algorithms import IPPO  # noqa: E402  (after the skip)
from agilerl.training.train_multi_agent_on_policy import (  # noqa: E402
    train_multi_agent_on_policy,
)
from agilerl.utils.utils import make_multi_agent_vect_envs  # noqa: E402

from swarm_cover_env import swarm_cover_v0  # noqa: E402
from swarm_cover_env.wrappers import constant_agents  # noqa: E402


def _small(crash: bool):
    faults = ("crash:2@0.5",) if crash else ()
    env = swarm_cover_v0.parallel_env(scenario="small", max_cycles=30, faults=faults)
    return constant_agents(env) if crash else env


@pytest.mark.parametrize("crash", [False, True], ids=["no-fault", "crash"])
def test_agilerl_ippo_trains_on_small(crash):
    envs = make_multi_agent_vect_envs(lambda: _small(crash), num_envs=2)
    try:
        envs.reset(seed=0)
        agent_ids = list(envs.agents)
        agent = IPPO(
            [envs.single_observation_space(a) for a in agent_ids],
            [envs.single_action_space(a) for a in agent_ids],
            agent_ids=agent_ids,
            learn_step=64,
            batch_size=64,
        )
        population, fitness = train_multi_agent_on_policy(
            envs,
            "swarm-cover-small",
            "IPPO",
            [agent],
            max_steps=256,  # four updates, each over 32 steps of 2 swarms (a crash each)
            evo_steps=128,
            eval_loop=1,
            verbose=False,
        )
    finally:
        envs.close()
    (trained,) = population
    assert trained.steps >= 256
    assert np.all(np.isfinite(fitness))
    for module in (*trained.actors.values(), *trained.critics.values()):
        for parameter in module.parameters():
            assert parameter.detach().isfinite().all()
