"""The numerical core: numpy and scipy only.

Nothing under ``swarm_cover_env.core`` imports gymnasium, pettingzoo, torch or matplotlib
(a test checks it in a fresh interpreter), so the paper's method can be used, tested and
benchmarked without any learning framework.

=================  ==========================================================================
module             what it holds
=================  ==========================================================================
zones              target zones and their samples (paper Section IV, the set D)
formations         initial formations: boundary polytope and interior fill
scenarios          the Scenario record: formation, targets, zone, V_u
registry           the named scenarios (paper Section VII) and make_scenario
scenario_files     scenarios described in TOML
roles              role codes of agents (boundary, core, cooperative, uncooperative)
network            Algorithms 1 and 2: the layered mentor-mentee graph (Section III)
transport          target abstraction, barycentric weights, schedule, set points (Secs. IV-V)
dynamics           the 14-state quadcopter model and RK4 (Section V)
control            feedback linearization and the tracking law (Section V, eq. (14))
sim                the batched closed-loop simulator (B swarms x N agents)
faults             uncooperative behaviours and their schedules
episode            one engine for a flight: scenario, network, faults, simulator
mission            the paper's mission end to end, batched over formation seeds
metrics            pure functions of positions, zone and samples
validation         argument checks shared by the core
=================  ==========================================================================
"""

from swarm_cover_env.core.network import DNNGraph, build_dnn
from swarm_cover_env.core.registry import available_scenarios, make_scenario
from swarm_cover_env.core.scenarios import Scenario
from swarm_cover_env.core.transport import TransportNetwork, build_network

__all__ = [
    "DNNGraph",
    "Scenario",
    "TransportNetwork",
    "available_scenarios",
    "build_dnn",
    "build_network",
    "make_scenario",
]
