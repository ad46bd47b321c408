"""Registration of the environments with Gymnasium and PettingZoo.

``import swarm_cover_env`` must register the ids (Gymnasium 1.x loads no entry-point plugins),
but it must not import gymnasium or pettingzoo itself: the numerical core
(``swarm_cover_env.core``) is importable without them. So registration is a post-import hook
(``wrapt.register_post_import_hook``): it runs at once when the framework is already imported,
otherwise the moment it is.

========================  ============  ==========================================
id                        scenario      registered with
========================  ============  ==========================================
SwarmCover-v0             small         gymnasium (centralized facade), pettingzoo
SwarmCoverPaperS1-v0      paper-s1      gymnasium, pettingzoo
SwarmCoverPaperS2-v0      paper-s2      gymnasium, pettingzoo
SwarmCoverSmallFaulty-v0  small-faulty  gymnasium, pettingzoo
SwarmCoverPaper3D-v0      paper-3d      gymnasium, pettingzoo
========================  ============  ==========================================
"""

from __future__ import annotations

from types import ModuleType

import wrapt

__all__ = ["ENV_IDS", "install_registration_hooks"]

ENV_IDS: dict[str, str] = {
    "SwarmCover-v0": "small",
    "SwarmCoverPaperS1-v0": "paper-s1",
    "SwarmCoverPaperS2-v0": "paper-s2",
    "SwarmCoverSmallFaulty-v0": "small-faulty",
    "SwarmCoverPaper3D-v0": "paper-3d",
}


def _register_gymnasium(gymnasium: ModuleType) -> None:
    """Register the centralized facades :class:`~swarm_cover_env.gym_env.SwarmCoverGymEnv`."""
    for env_id, scenario in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point="swarm_cover_env.gym_env:SwarmCoverGymEnv",
                kwargs={"scenario": scenario},
            )


def _register_pettingzoo(pettingzoo: ModuleType) -> None:
    """Register the parallel envs in PettingZoo's registry (``pettingzoo.make("parallel", id)``).

    PettingZoo has a registry from 1.27 on; with an older one (1.24 to 1.26, which AgileRL
    pins) there is nothing to register with, and the envs are built directly
    (``swarm_cover_env.swarm_cover_v0.parallel_env(scenario=...)``).
    """
    registry = getattr(pettingzoo, "parallel_registry", None)
    if registry is None or not callable(getattr(pettingzoo, "register", None)):
        return
    for env_id, scenario in ENV_IDS.items():
        if env_id not in registry:
            pettingzoo.register(
                "parallel",
                env_id,
                entry_point="swarm_cover_env.swarm_cover_v0:parallel_env",
                kwargs={"scenario": scenario},
            )


def install_registration_hooks() -> None:
    """Register with gymnasium and pettingzoo now if imported, else as soon as they are."""
    wrapt.register_post_import_hook(_register_gymnasium, "gymnasium")
    wrapt.register_post_import_hook(_register_pettingzoo, "pettingzoo")
