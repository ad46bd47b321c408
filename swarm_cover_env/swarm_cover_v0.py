"""PettingZoo module convention: ``parallel_env()``, ``env()`` (AEC) and ``raw_env``.

>>> from swarm_cover_env import swarm_cover_v0
>>> env = swarm_cover_v0.parallel_env(scenario="paper-s2")
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers
from pettingzoo.utils.env import AECEnv

from swarm_cover_env.env import SwarmCoverEnv

__all__ = ["env", "parallel_env", "raw_env"]

raw_env = SwarmCoverEnv


def parallel_env(**kwargs: Any) -> SwarmCoverEnv:
    """The parallel env; keywords go to :class:`~swarm_cover_env.env.SwarmCoverEnv`."""
    return SwarmCoverEnv(**kwargs)


def env(**kwargs: Any) -> AECEnv:
    """The AEC env by conversion of the parallel one, with PettingZoo's order enforcement."""
    return wrappers.OrderEnforcingWrapper(parallel_to_aec(SwarmCoverEnv(**kwargs)))
