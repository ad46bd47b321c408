"""Environment settings: frozen dataclasses with units and range checks.

:class:`EnvConfig` holds everything an environment is built with (scenario, physics step,
control period, mission time, DNN options, faults) and the three sub-configurations of the
observation, the action map and the reward. It is plain data: saving it with a trained model
and building the env from it again gives the same environment.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_cover_env.core.episode import DEFAULT_MAX_TILT, EpisodeConfig
from swarm_cover_env.core.faults import parse_fault_spec
from swarm_cover_env.core.registry import leader_count_varies
from swarm_cover_env.core.scenarios import Scenario
from swarm_cover_env.core.sim import SimConfig
from swarm_cover_env.core.world import WorldConfig, world_from_settings

__all__ = [
    "ACTION_MODES",
    "MAX_SEEDS",
    "MAX_STEPS",
    "ActionConfig",
    "EnvConfig",
    "ObservationConfig",
    "RewardConfig",
    "config_from_kwargs",
    "env_config_from_dict",
    "env_config_to_dict",
]

MAX_SEEDS = 1_000_000  # seeds one list may name: a list is expanded in memory
MAX_STEPS = 1_000_000  # env steps of one episode (28 h at the default 0.1 s period)

ACTION_MODES = ("offset", "residual", "absolute")


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


@dataclass(frozen=True)
class ObservationConfig:
    """Observation settings.

    Attributes
    ----------
    k_neighbors
        Number of nearest agents observed (relative position and velocity), >= 0.
    sensing_radius
        Radius (m) within which an agent senses target samples, > 0.
    reference
        Also observe the agent's DNN desired position ``r_{i,d}`` (eq. (2)) relative to its
        own, and the nearest sample of D relative to ``r_{i,d}`` (2n features, / L): what an
        agent computes from its mentors' broadcasts and D, and what a residual policy needs
        to see where the DNN is taking it. Off by default (the observation of the paper
        scenarios' shipped models up to 2026-12).
    """

    k_neighbors: int = 4
    sensing_radius: float = 8.0
    reference: bool = False

    def __post_init__(self) -> None:
        _check(
            int(self.k_neighbors) == self.k_neighbors and self.k_neighbors >= 0,
            f"ObservationConfig.k_neighbors must be a whole number >= 0, got {self.k_neighbors}",
        )
        _check(
            np.isfinite(self.sensing_radius) and self.sensing_radius > 0,
            f"ObservationConfig.sensing_radius must be > 0, got {self.sensing_radius}",
        )
        _check(
            isinstance(self.reference, bool | np.bool_),
            f"ObservationConfig.reference must be a bool, got {self.reference!r}",
        )


@dataclass(frozen=True)
class ActionConfig:
    """Action settings.

    Attributes
    ----------
    mode
        ``"offset"``: ``r_d = r_i + a·max_offset``; ``"residual"``: ``r_d = DNN reference +
        a·max_offset``; ``"absolute"``: ``r_d = zone centre + a·L`` (L the workspace scale).
    max_offset
        Offset scale (m) of the offset and residual modes, > 0.
    """

    mode: str = "offset"
    max_offset: float = 10.0

    def __post_init__(self) -> None:
        _check(
            self.mode in ACTION_MODES,
            f"ActionConfig.mode must be one of {ACTION_MODES}, got {self.mode!r}",
        )
        _check(
            np.isfinite(self.max_offset) and self.max_offset > 0,
            f"ActionConfig.max_offset must be > 0, got {self.max_offset}",
        )


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms (per agent and step); see the table in :class:`SwarmCoverEnv`.

    Attributes
    ----------
    coverage
        Weight of the team coverage term (decrease of the Lloyd cost, normalized by its
        initial value: an episode sums to ``(H_0 − H_T) / H_0``).
    in_zone
        Weight of being inside the zone scaled by ``1 + margin`` (sums to at most the weight).
    collision
        Weight of the penalty per neighbour closer than ``safety_distance``.
    safety_distance
        Collision distance (m).
    effort
        Weight of the action-effort penalty ``‖a‖²``.
    local_mix
        0: every agent gets the team mean of the local terms; 1: its own local terms.
    margin
        Convergence margin (0.1 = the paper's 10 %).
    coverage_credit
        Weight of the per-agent coverage credit: the step change of the agent's difference
        credit ``H_{−i} − H`` (what the team's Lloyd cost would lose without it), normalized
        by ``H_0``. An agent moving alone earns exactly the team's coverage progress; 0 (the
        default) leaves the team term alone.
    """

    coverage: float = 1.0
    in_zone: float = 1.0
    collision: float = 1.0
    safety_distance: float = 1.0
    effort: float = 0.05
    local_mix: float = 0.5
    margin: float = 0.1
    coverage_credit: float = 0.0

    def __post_init__(self) -> None:
        for name in ("coverage", "in_zone", "collision", "effort", "margin", "coverage_credit"):
            value = getattr(self, name)
            _check(
                np.isfinite(value) and value >= 0,
                f"RewardConfig.{name} must be finite and >= 0, got {value}",
            )
        _check(
            np.isfinite(self.safety_distance) and self.safety_distance > 0,
            f"RewardConfig.safety_distance must be > 0, got {self.safety_distance}",
        )
        _check(
            0.0 <= self.local_mix <= 1.0,
            f"RewardConfig.local_mix must be in [0, 1], got {self.local_mix}",
        )


@dataclass(frozen=True)
class EnvConfig:
    """Environment settings (all times in seconds).

    Attributes
    ----------
    scenario
        Scenario name, ``.toml`` path, or :class:`~swarm_cover_env.core.scenarios.Scenario`.
    scenario_overrides
        Keyword overrides of a named scenario (e.g. ``{"n_uncooperative": 3}``).
    randomize_formation
        Draw a new formation from the reset seed every episode (N stays fixed); else the
        scenario's seed-0 formation every episode.
    dt
        Physics step (RK4). The default 0.05 s keeps the closed loop within 1e-4 m of the
        linear chain (benchmarks/bench_env.py checks it).
    control_period
        Period of one env step (a multiple of dt).
    mission_time
        Episode length T; truncation after ``round(T / control_period)`` steps.
    tf, lam, mode, empty
        DNN schedule end, closed-loop pole, Algorithm-2 reading and empty-D_i rule.
    max_tilt
        Roll or pitch beyond this (rad) terminates an agent (crash).
    leaders
        ``"static"`` (the paper) or ``"zone"`` (leaders fly into the zone and the followers'
        final positions follow; docs/design.md, "Leaders that fly").
    separation
        ``d_min`` (m) of the spread target abstraction (final positions at least this far
        apart where the zone has room); 0 is the paper's abstraction.
    cvt_sweeps
        When > 0, at most this many constrained Lloyd sweeps move the abstraction's final
        positions toward a centroidal Voronoi tessellation of D, each follower kept in its
        mentors' final simplex (docs/design.md, "Final positions on a centroidal
        tessellation"); 0 is the paper's abstraction.
    safety_distance
        When > 0 (m), the flight-time pairwise separation filter on every desired position
        (any policy's, and the world-driven leaders'); 0 is off.
    safety_in_zone
        With the filter on: it does not push a desired position that lies in the target zone
        out of it (``SimConfig.safety_in_zone``), so a zone too small for the team at the
        safety distance keeps its agents, closer than that distance. Off by default.
    safety_near_horizon
        With the filter on and > 0 (s): one more, shorter look-ahead of the filter
        (``SimConfig.safety_near_horizon``), which keeps apart agents whose set points swap
        sides within a second (a learned residual's corrections can ask for that); 0 is the
        standard look-ahead (1-3 s at λ = 2).
    rejoin_speed
        When > 0 (m/s), the rejoin rule is part of the world: after ``tf``, a cooperative
        agent whose DNN set point lies outside the zone (a mentor stopped or crashed unknown)
        has its reference moved toward the nearest sample of D at this speed
        (:mod:`swarm_cover_env.core.rejoin`); residual actions correct that reference. 0 is
        off (the paper).
    detect
        Run the mentees' online detection of uncooperative agents every episode (on anyway
        for a fault of awareness ``"detected"``); flags are in the ``detected`` info and in
        :meth:`~swarm_cover_env.env.SwarmCoverEnv.detections`.
    uncooperative_awareness
        Awareness of the scenario's own uncooperative agents: ``"known"`` (the paper's
        Scenario 2), ``"unknown"`` or ``"detected"``.
    observation, action, reward
        Sub-configurations.
    faults
        Fault specs sampled every episode (FaultSpec, dict or text such as ``"freeze:2@5"``).
    world
        Wind, sensing and communication models
        (:class:`~swarm_cover_env.core.world.WorldConfig`, or its settings as a dict such as
        ``{"wind": {"speed": 5}, "comms": {"loss": 0.2}}``); default: the ideal world.
    disturbance_observer
        Time constant (s) of the agents' acceleration-disturbance observer, which cancels the
        steady error a steady wind leaves (``SimConfig.disturbance_observer``); 0: the paper's
        controller.
    """

    scenario: str | Path | Scenario = "small"
    scenario_overrides: dict[str, Any] = field(default_factory=dict)
    randomize_formation: bool = True
    dt: float = 0.05
    control_period: float = 0.1
    mission_time: float = 25.0
    tf: float = 15.0
    lam: float = 2.0
    mode: str = "prune"
    empty: str = "nearest"
    max_tilt: float = DEFAULT_MAX_TILT
    leaders: str = "static"
    separation: float = 0.0
    cvt_sweeps: int = 0
    safety_distance: float = 0.0
    safety_in_zone: bool = False
    safety_near_horizon: float = 0.0
    rejoin_speed: float = 0.0
    detect: bool = False
    uncooperative_awareness: str = "known"
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    faults: tuple[Any, ...] = ()
    world: WorldConfig = field(default_factory=WorldConfig)
    disturbance_observer: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.world, dict):
            object.__setattr__(self, "world", world_from_settings(self.world))
        self.episode_config()  # the physics and DNN settings check themselves
        _check(
            np.isfinite(self.mission_time) and self.mission_time >= self.control_period,
            f"EnvConfig.mission_time must be >= control_period, got {self.mission_time}",
        )
        _check(
            self.mission_time / self.control_period <= MAX_STEPS,
            f"EnvConfig.mission_time {self.mission_time:g} s is more than {MAX_STEPS:,} "
            f"control periods of {self.control_period:g} s",
        )
        object.__setattr__(self, "faults", tuple(parse_fault_spec(f) for f in self.faults))

    def episode_config(self) -> EpisodeConfig:
        """The engine settings: RK4 at ``dt``, the reference held over ``control_period``.

        Raises
        ------
        ValueError
            If ``dt``, ``control_period``, ``lam``, ``tf``, ``mode``, ``empty`` or ``max_tilt``
            is out of range (the field is named).
        """
        try:
            sim = SimConfig(
                dt=self.dt,
                control_period=self.control_period,
                reference="hold",
                lam=self.lam,
                safety_distance=self.safety_distance,
                safety_in_zone=self.safety_in_zone,
                safety_near_horizon=self.safety_near_horizon,
                disturbance_observer=self.disturbance_observer,
            )
            return EpisodeConfig(
                sim=sim,
                tf=self.tf,
                mode=self.mode,
                empty=self.empty,
                max_tilt=self.max_tilt,
                leaders=self.leaders,
                separation=self.separation,
                cvt_sweeps=self.cvt_sweeps,
                rejoin_speed=self.rejoin_speed,
                detect=self.detect,
                uncooperative_awareness=self.uncooperative_awareness,
                world=self.world,
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"EnvConfig: {exc}") from None

    @property
    def max_steps(self) -> int:
        """Env steps per episode."""
        return round(self.mission_time / self.control_period)

    @property
    def leader_count_varies(self) -> bool:
        """Whether episodes fly formations with different numbers of leaders (random hulls).

        True when formations are drawn per episode from a scenario whose hulls are random
        (:func:`~swarm_cover_env.core.registry.leader_count_varies`); a fixed formation (a
        :class:`Scenario`, or ``randomize_formation`` off) has one count.
        """
        if not self.randomize_formation or not isinstance(self.scenario, str | Path):
            return False
        return leader_count_varies(self.scenario)


def config_from_kwargs(config: EnvConfig | None, kwargs: dict[str, Any]) -> EnvConfig:
    """``config`` (default :class:`EnvConfig`) with the fields in ``kwargs`` replaced.

    Raises
    ------
    TypeError
        If a keyword is not an EnvConfig field (the fields are listed).
    """
    base = config or EnvConfig()
    names = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise TypeError(
            f"SwarmCoverEnv got unexpected keyword argument(s) {unknown}; "
            f"EnvConfig fields: {sorted(names)}"
        )
    return dataclasses.replace(base, **kwargs) if kwargs else base


_SUBCONFIGS = {
    "observation": ObservationConfig,
    "action": ActionConfig,
    "reward": RewardConfig,
}


def env_config_to_dict(config: EnvConfig) -> dict[str, Any]:
    """Plain JSON-able data of ``config`` (sub-configurations and faults as dicts).

    Raises
    ------
    ValueError
        If the scenario is a :class:`Scenario` object (only names and ``.toml`` paths are
        data that can be saved with a model).
    """
    if isinstance(config.scenario, Scenario):
        raise ValueError(
            "EnvConfig.scenario is a Scenario object; save a scenario name or .toml path"
        )
    data = dataclasses.asdict(config)
    data["scenario"] = str(config.scenario)
    data["faults"] = [dataclasses.asdict(f) for f in config.faults]
    for optional in ("disturbance_observer", "safety_near_horizon"):
        if not data[optional]:
            del data[optional]  # the default, as below
    if config.world.ideal:
        # the ideal world is the default: leaving it out keeps every file and experiment
        # key written before the world models existed
        del data["world"]
    return data


def env_config_from_dict(data: dict[str, Any]) -> EnvConfig:
    """The :class:`EnvConfig` that :func:`env_config_to_dict` wrote (round trip).

    Raises
    ------
    TypeError, ValueError
        On unknown fields (named) or values out of range.
    """
    names = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise TypeError(f"saved EnvConfig has unknown field(s) {unknown}")
    fields = dict(data)
    for key, cls in _SUBCONFIGS.items():
        if isinstance(fields.get(key), dict):
            fields[key] = cls(**fields[key])
    if "faults" in fields:
        fields["faults"] = tuple(fields["faults"])
    if isinstance(fields.get("world"), dict):
        fields["world"] = world_from_settings(fields["world"])
    if "scenario_overrides" in fields:
        fields["scenario_overrides"] = dict(fields["scenario_overrides"])
    return EnvConfig(**fields)


def seed_list(text: str) -> list[int]:
    """Parse ``"0-19"``, ``"3"`` or ``"0,2,5-7"`` into a sorted list of distinct seeds >= 0.

    Raises
    ------
    ValueError
        If a part is not a whole number >= 0, a range is reversed (the part is named), the
        list is empty, or it holds more than :data:`MAX_SEEDS` seeds.
    TypeError
        If ``text`` is not text (or a whole number).
    """
    seeds: set[int] = set()
    if not isinstance(text, str | int) or isinstance(text, bool):
        raise TypeError(f"a seed list is text such as '0-19', got {type(text).__name__}")
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part:
                low, high = part.split("-", 1)
                lo, hi = int(low), int(high)
                if hi < lo:
                    raise ValueError(f"seed range {part!r} is reversed")
                if hi - lo + 1 + len(seeds) > MAX_SEEDS:
                    raise ValueError(
                        f"seed list {text!r} holds {hi - lo + 1 + len(seeds):,} seeds, more "
                        f"than {MAX_SEEDS:,}"
                    )
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError as exc:
            if "reversed" in str(exc) or "more than" in str(exc):
                raise
            raise ValueError(
                f"bad seed list {text!r}: {part!r} (seeds are whole numbers >= 0, ranges a-b)"
            ) from None
    if not seeds:
        raise ValueError(f"seed list {text!r} names no seed")
    if min(seeds) < 0:
        raise ValueError(f"seeds must be >= 0, got {min(seeds)}")
    return sorted(seeds)
