"""swarm-cover-env: resilient multi-UAS transport and coverage.

The DNN transport of Zahed & Rastgoftar ("Deep Neural Network-Based Aerial Transport in the
Presence of Cooperative and Uncooperative UAS") as a numerical core (numpy/scipy) and, on top
of it, PettingZoo and Gymnasium environments.
"""

from swarm_cover_env.network import DNNGraph, build_dnn
from swarm_cover_env.scenarios import Scenario, available_scenarios, make_scenario
from swarm_cover_env.transport import TransportNetwork, build_network

__version__ = "0.1.0"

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
