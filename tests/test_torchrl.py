"""TorchRL's PettingZoo wrapper on every registered environment (numeric infos, specs, rollouts)."""

from __future__ import annotations

import warnings

import pytest

torchrl = pytest.importorskip(
    "torchrl", reason="torchrl is not installed: pip install -e '.[torchrl]' (CI installs it)"
)

from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402 - after the skip
from torchrl.envs.utils import check_env_specs  # noqa: E402 - after the skip

from swarm_cover_env import swarm_cover_v0  # noqa: E402 - after the skip
from swarm_cover_env.registration import ENV_IDS  # noqa: E402 - after the skip


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env_specs_and_rollout_on_every_registered_id(env_id):
    scenario = ENV_IDS[env_id]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = PettingZooWrapper(env=swarm_cover_v0.parallel_env(scenario=scenario), use_mask=True)
        check_env_specs(env)
        rollout = env.rollout(4)
    raw = swarm_cover_v0.parallel_env(scenario=scenario)
    raw.reset(seed=0)
    n_agents, n_unc = raw.n_agents, len(raw.scenario.uncooperative)
    group = rollout["uas"]
    assert group["observation"].shape[:2] == (4, n_agents)
    info = group["info"]
    assert set(info.keys()) == {
        "role",
        "controlled",
        "action_overridden",
        "reference_action",
        "fault",
        "detected",
    }
    assert info["reference_action"].shape[-1] == group["action"].shape[-1]
    # Fault codes: -1 healthy, 0 = "static" for the scenario's own uncooperative agents.
    assert set(info["fault"].unique().tolist()) <= {-1.0, 0.0}
    assert ((info["fault"] == 0).sum(dim=-1) == n_unc).all()
