"""swarm-cover-env: resilient multi-UAS transport and coverage.

The DNN transport of Zahed & Rastgoftar ("Deep Neural Network-Based Aerial Transport in the
Presence of Cooperative and Uncooperative UAS") as a numerical core (numpy/scipy) and, on top
of it, PettingZoo and Gymnasium environments.
"""

from swarm_cover_env.network import DNNGraph, build_dnn
from swarm_cover_env.scenarios import Scenario, available_scenarios, make_scenario
from swarm_cover_env.transport import TransportNetwork, build_network

__version__ = "0.1.0"


def _register() -> None:
    """Register the Gymnasium facades and the PettingZoo parallel envs (on import)."""
    import gymnasium
    import pettingzoo

    variants = {
        "": "small",
        "PaperS1": "paper-s1",
        "PaperS2": "paper-s2",
        "SmallFaulty": "small-faulty",
        "Paper3D": "paper-3d",
    }
    for suffix, scenario in variants.items():
        env_id = f"SwarmCover{suffix}-v0"
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point="swarm_cover_env.gym_env:SwarmCoverGymEnv",
                kwargs={"scenario": scenario},
            )
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register(
                "parallel",
                env_id,
                entry_point="swarm_cover_env.swarm_cover_v0:parallel_env",
                kwargs={"scenario": scenario},
            )


_register()

__all__ = [
    "DNNGraph",
    "Scenario",
    "TransportNetwork",
    "__version__",
    "available_scenarios",
    "build_dnn",
    "build_network",
    "make_scenario",
]
