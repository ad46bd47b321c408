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
        "broadcast_age",
        "saturated_steps",
    }
    assert info["reference_action"].shape[-1] == group["action"].shape[-1]
    # the world's infos stack as arrays too: (n+1) mentor slots, zeros in the ideal world
    assert info["broadcast_age"].shape[-1] == group["action"].shape[-1] + 1
    assert not info["broadcast_age"].any() and not info["saturated_steps"].any()
    # Fault codes: -1 healthy, 0 = "static" for the scenario's own uncooperative agents.
    assert set(info["fault"].unique().tolist()) <= {-1.0, 0.0}
    assert ((info["fault"] == 0).sum(dim=-1) == n_unc).all()


def _crash_rollout(**options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        raw = swarm_cover_v0.parallel_env(scenario="small", max_cycles=40, faults=("crash:2@0.5",))
        env = PettingZooWrapper(env=raw, use_mask=True, **options)
        env.set_seed(0)
        return env.rollout(40, break_when_any_done=False)


def test_rollout_through_crash_faults_with_done_on_any_false():
    # the recipe: the episode goes on with the crashed agents masked out, to the time limit
    rollout = _crash_rollout(done_on_any=False)
    masked = (~rollout["next", "uas", "mask"]).sum(-1)
    assert masked[:5].tolist() == [0] * 5 and masked[5:-1].tolist() == [2] * 34
    done = rollout["next", "done"].squeeze(-1)
    assert not done[:-1].any() and bool(done[-1])
    # TorchRL's default for this env ends (and resets) the episode at the first crash
    default = _crash_rollout()["next", "done"].squeeze(-1)
    assert bool(default[5]) and int(default.sum()) > 1
