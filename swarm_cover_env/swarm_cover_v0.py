"""PettingZoo module convention: ``raw_env`` (AEC), ``env()`` (wrapped AEC), ``parallel_env()``.

>>> from swarm_cover_env import swarm_cover_v0
>>> env = swarm_cover_v0.parallel_env(scenario="paper-s2")

The environment is parallel by nature (all agents act at once); the AEC form is PettingZoo's
conversion of it, as for other parallel-first environments.
"""

from __future__ import annotations

from typing import Any

from gymnasium.utils import EzPickle
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.env import AECEnv

from swarm_cover_env.env import SwarmCoverEnv

__all__ = ["env", "parallel_env", "raw_env"]


class raw_env(parallel_to_aec_wrapper, EzPickle):  # noqa: N801 - PettingZoo's module convention
    """The AEC environment, unwrapped: PettingZoo's AEC view of :class:`SwarmCoverEnv`.

    Parameters
    ----------
    **kwargs
        Arguments of :class:`~swarm_cover_env.env.SwarmCoverEnv` (``config``,
        ``render_mode``, ``max_cycles`` and EnvConfig fields).
    """

    def __init__(self, **kwargs: Any) -> None:
        EzPickle.__init__(self, **kwargs)
        super().__init__(SwarmCoverEnv(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC env with PettingZoo's order enforcement, as PettingZoo's own ``env()`` functions."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))


def parallel_env(**kwargs: Any) -> SwarmCoverEnv:
    """The parallel env; keywords go to :class:`~swarm_cover_env.env.SwarmCoverEnv`."""
    return SwarmCoverEnv(**kwargs)
