"""swarm-cover-env: resilient multi-UAS transport and coverage.

The DNN transport of Zahed & Rastgoftar ("Deep Neural Network-Based Aerial Transport in the
Presence of Cooperative and Uncooperative UAS") as a numerical core (:mod:`swarm_cover_env.core`,
numpy/scipy only) and, on top of it, PettingZoo and Gymnasium environments
(:mod:`swarm_cover_env.swarm_cover_v0`, :mod:`swarm_cover_env.gym_env`).

Importing the package registers the environment ids with Gymnasium and PettingZoo
(:mod:`swarm_cover_env.registration`) without importing either.
"""

from swarm_cover_env.core import (
    DNNGraph,
    Scenario,
    TransportNetwork,
    available_scenarios,
    build_dnn,
    build_network,
    make_scenario,
)
from swarm_cover_env.registration import install_registration_hooks

__version__ = "0.1.0"

install_registration_hooks()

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
