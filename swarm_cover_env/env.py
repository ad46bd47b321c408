"""PettingZoo parallel environment over the batched simulator: DNN transport with faults.

The env adapts :mod:`swarm_cover_env.sim` (B = 1), :mod:`~swarm_cover_env.transport` and
:mod:`~swarm_cover_env.faults`; it implements no physics of its own.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from scipy.spatial import cKDTree

from swarm_cover_env import metrics
from swarm_cover_env.control import chain_state
from swarm_cover_env.faults import (
    FaultSchedule,
    FaultSpec,
    eligible_agents,
    parse_fault_spec,
)
from swarm_cover_env.network import ROLE_NAMES, build_dnn
from swarm_cover_env.scenarios import Scenario, make_scenario
from swarm_cover_env.sim import SimConfig, Simulator
from swarm_cover_env.transport import TransportNetwork, build_network, quintic

__all__ = [
    "ActionConfig",
    "EnvConfig",
    "ObservationConfig",
    "RewardConfig",
    "SwarmCoverEnv",
]

OBS_BOUND = 10.0  # every normalized feature is clipped to [-10, 10]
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
    """

    k_neighbors: int = 4
    sensing_radius: float = 8.0

    def __post_init__(self) -> None:
        _check(
            int(self.k_neighbors) == self.k_neighbors and self.k_neighbors >= 0,
            f"ObservationConfig.k_neighbors must be a whole number >= 0, got {self.k_neighbors}",
        )
        _check(
            np.isfinite(self.sensing_radius) and self.sensing_radius > 0,
            f"ObservationConfig.sensing_radius must be > 0, got {self.sensing_radius}",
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
    """

    coverage: float = 1.0
    in_zone: float = 1.0
    collision: float = 1.0
    safety_distance: float = 1.0
    effort: float = 0.05
    local_mix: float = 0.5
    margin: float = 0.1

    def __post_init__(self) -> None:
        for name in ("coverage", "in_zone", "collision", "effort", "margin"):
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
        Scenario name, ``.toml`` path, or :class:`~swarm_cover_env.scenarios.Scenario`.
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
    observation, action, reward
        Sub-configurations.
    faults
        Fault specs sampled every episode (FaultSpec, dict or text such as ``"freeze:2@5"``).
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
    max_tilt: float = np.deg2rad(80.0)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    faults: tuple[Any, ...] = ()

    def __post_init__(self) -> None:
        SimConfig(dt=self.dt, control_period=self.control_period, lam=self.lam)
        _check(
            np.isfinite(self.mission_time) and self.mission_time >= self.control_period,
            f"EnvConfig.mission_time must be >= control_period, got {self.mission_time}",
        )
        _check(
            self.mode in ("prune", "clamp-first"),
            f"EnvConfig.mode must be 'prune' or 'clamp-first', got {self.mode!r}",
        )
        _check(
            0 < self.max_tilt < np.pi / 2,
            f"EnvConfig.max_tilt must be in (0, pi/2) rad, got {self.max_tilt}",
        )
        object.__setattr__(self, "faults", tuple(parse_fault_spec(f) for f in self.faults))

    @property
    def max_steps(self) -> int:
        """Env steps per episode."""
        return round(self.mission_time / self.control_period)


def _config_from_kwargs(config: EnvConfig | None, kwargs: dict[str, Any]) -> EnvConfig:
    base = config or EnvConfig()
    names = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise TypeError(
            f"SwarmCoverEnv got unexpected keyword argument(s) {unknown}; "
            f"EnvConfig fields: {sorted(names)}"
        )
    return dataclasses.replace(base, **kwargs) if kwargs else base


class SwarmCoverEnv(ParallelEnv):
    """Multi-UAS transport and coverage with cooperative and uncooperative agents.

    ## Description
    N quadcopters (14-state model, feedback-linearizing tracking control) must move from an
    initial formation to cover a target zone. The paper's DNN transport (Zahed & Rastgoftar) is
    the reference policy: each step, ``infos[agent]["reference_action"]`` is the action that
    reproduces it. Leaders (boundary agents and the core) and uncooperative agents are driven by
    the world; their actions are ignored (``infos[agent]["controlled"] is False``), so a learner
    must mask them (the Gymnasium facade and the project's VecEnv expose only controlled
    agents).

    ## Agents
    ``uas_0 … uas_{N-1}``; roles in ``infos[agent]["role"]`` (boundary, core, cooperative,
    uncooperative). A crashed agent (altitude below 0, tilt beyond ``max_tilt``, or singular
    control) is terminated and leaves ``agents``.

    ## Action Space
    ``Box(-1, 1, (n,), float32)`` per agent (n = 2 for planar missions, 3 in 3D); see
    :class:`ActionConfig` for the three modes. Actions are held over the control period; the
    tracking law runs at every physics stage. Out-of-range actions are clipped to [-1, 1]
    (in-range actions are never altered); NaN/inf, wrong shapes or dtypes raise ValueError.

    ## Observation Space
    ``Box(-10, 10, (D,), float32)`` per agent, every feature normalized and clipped. With L the
    workspace scale (largest initial distance to the zone centre) and λ the pole:

    ==================================  =====  ==============================================
    feature                             size   normalization
    ==================================  =====  ==============================================
    position relative to zone centre    n      / L
    velocity, acceleration, jerk        3n     / (0.25 λ L), / (0.15 λ² L), / (0.2 λ³ L)
    mentors' relative positions         (n+1)n / L (zeros when none)
    has-mentors flag                    1      0 or 1
    k nearest agents: rel. pos, vel     2kn    / L, / (0.25 λ L)
    offset to sensed targets' centroid  n      / sensing radius (zeros when none sensed)
    sensed target density               1      count / max count in any sensing disc
    mission phase τ, schedule β(t)      2      in [0, 1]
    role one-hot                        4      boundary, core, cooperative, uncooperative
    ==================================  =====  ==============================================

    ``state()`` is the global state: every agent's normalized position and velocity and role,
    then τ and β.

    ## Rewards
    Per agent and step (weights in :class:`RewardConfig`, T steps per episode):

    ==========  =========================================================  ==========
    term        value                                                      scope
    ==========  =========================================================  ==========
    coverage    ``(H_{t−1} − H_t) / H_0``, H the Lloyd cost of the samples  team
    in-zone     ``1[r_i in zone ⊕ margin] / T``                            local
    collision   ``−(#agents within safety_distance) / T``                 local
    effort      ``−‖a_i‖² / T``                                            local
    ==========  =========================================================  ==========

    ``reward_i = coverage + (1 − mix)·mean_j(local_j) + mix·local_i`` (mean over controlled
    agents). ``infos[agent]["metrics"]`` holds the convergence rate, coverage cost and minimum
    separation.

    ## Starting State
    Agents hover at the scenario's formation (a new formation per reset seed when
    ``randomize_formation``), z = h in planar missions.

    ## Episode End
    Truncation after ``mission_time / control_period`` steps (or ``max_cycles``); per-agent
    termination on crash.

    ## Faults
    ``reset(options={"faults": [...]})`` or ``EnvConfig.faults`` (sampled every episode), or
    :meth:`inject_fault` mid-episode; see :mod:`swarm_cover_env.faults`. The scenario's own
    uncooperative agents are static, known faults from t = 0.

    ## Arguments
    ``SwarmCoverEnv(config=None, render_mode=None, max_cycles=None, **fields)``: an
    :class:`EnvConfig` and/or its fields as keywords (unknown keywords raise TypeError).

    ## Version History
    * v0: initial release.
    """

    metadata = {  # noqa: RUF012 - PettingZoo's convention is a class attribute
        "name": "swarm_cover_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        **kwargs: Any,
    ) -> None:
        self.config = _config_from_kwargs(config, kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or "
                f"None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        if max_cycles is not None and (int(max_cycles) != max_cycles or max_cycles < 1):
            raise ValueError(f"max_cycles must be a whole number >= 1, got {max_cycles}")
        self.max_cycles = int(max_cycles) if max_cycles is not None else self.config.max_steps
        probe = self._make_scenario(0)
        self.dim = probe.dim
        self.n_agents = probe.n_agents
        self.possible_agents = [f"uas_{i}" for i in range(self.n_agents)]
        self.agent_index = {name: i for i, name in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        k, n = self.config.observation.k_neighbors, self.dim
        self.obs_dim = 4 * n + (n + 1) * n + 1 + 2 * k * n + n + 1 + 2 + 4
        self._obs_space = gymnasium.spaces.Box(-OBS_BOUND, OBS_BOUND, (self.obs_dim,), np.float32)
        self._act_space = gymnasium.spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.state_space = gymnasium.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self.n_agents * (2 * n + 4) + 2,), np.float32
        )
        self._rng = np.random.default_rng()
        self._figure: Any = None

    # Spaces (the same object every call, as PettingZoo expects) ---------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """The observation space of ``agent`` (identical for all agents)."""
        return self._obs_space

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """The action space of ``agent`` (identical for all agents)."""
        return self._act_space

    # Episode -----------------------------------------------------------------------------
    def _make_scenario(self, seed: int) -> Scenario:
        scen = self.config.scenario
        if isinstance(scen, Scenario):
            return scen
        return make_scenario(scen, seed=seed, **self.config.scenario_overrides)

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode.

        Parameters
        ----------
        seed
            Seeds the episode's generator (formation, fault draws, random walks).
        options
            ``{"faults": [spec, ...]}`` replaces the configured faults for this episode;
            ``{"formation_seed": s}`` fixes the formation. Other keys are ignored (PettingZoo's
            API test passes arbitrary options).

        Raises
        ------
        ValueError
            On bad fault specs, or a formation of another size.
        """
        options = dict(options or {})
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        rng = self._rng
        if "formation_seed" in options:
            formation_seed = int(options["formation_seed"])
        elif self.config.randomize_formation and not isinstance(self.config.scenario, Scenario):
            formation_seed = int(rng.integers(2**31 - 1))
        else:
            formation_seed = 0
        scenario = self._make_scenario(formation_seed)
        if scenario.n_agents != self.n_agents:
            raise ValueError(
                f"formation seed {formation_seed} gave {scenario.n_agents} agents,"
                f" the env has {self.n_agents}"
            )
        self.scenario = scenario
        nominal = build_dnn(scenario.positions, scenario.target_center, (), mode=self.config.mode)
        self._nominal_roles = nominal.roles
        specs = (
            [FaultSpec(mode="static", agents=scenario.uncooperative)]
            if scenario.uncooperative
            else []
        )
        extra = options.get("faults", self.config.faults)
        if isinstance(extra, FaultSpec | dict | str):
            extra = [extra]
        specs += [parse_fault_spec(s) for s in extra]
        eligible = eligible_agents(self._nominal_roles)
        resolved, taken = [], np.zeros(0, dtype=np.int64)
        for spec in specs:
            chosen = spec.resolve(
                np.setdiff1d(eligible, taken) if spec.agents is None else eligible, rng
            )
            resolved.append((spec, chosen))
            taken = np.union1d(taken, chosen)
        altitude = scenario.altitude
        lifted = self._lift(scenario.positions)
        center = self._lift(scenario.zone.center[None])[0]
        self.faults = FaultSchedule.from_specs(resolved, lifted, center, self.dim == 2, rng)
        self._known = self.faults.known_agents(0.0)
        self.network = self._build(self._known)
        self.sim = Simulator(
            self.network,
            SimConfig(
                dt=self.config.dt,
                control_period=self.config.control_period,
                reference="hold",
                lam=self.config.lam,
            ),
            altitude=altitude,
        )
        self.step_count = 0
        self.alive = np.ones(self.n_agents, dtype=bool)
        self.agents = list(self.possible_agents)
        self._scale = float(
            np.max(np.linalg.norm(scenario.positions - scenario.zone.center, axis=1))
        )
        self._sample_tree = cKDTree(scenario.targets)
        counts = self._sample_tree.query_ball_point(
            scenario.targets, self.config.observation.sensing_radius, return_length=True
        )
        self._max_density = float(max(1, counts.max()))
        self._apply_faults()
        self._frame_cache: dict[str, Any] | None = None
        self._coverage_cache: tuple[Any, float] = (None, 0.0)
        self._coverage0 = self._coverage_cost()
        self._coverage_prev = self._coverage0
        self._last_actions = np.zeros((self.n_agents, self.dim))
        obs = self._observations()
        infos = self._infos()
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _lift(self, points: np.ndarray) -> np.ndarray:
        out = np.zeros((len(points), 3))
        out[:, : self.dim] = points
        if self.dim == 2:
            out[:, 2] = self.scenario.altitude
        return out

    def _build(self, uncooperative: np.ndarray) -> TransportNetwork:
        scen = self.scenario
        return build_network(
            scen.positions,
            scen.targets,
            uncooperative,
            mode=self.config.mode,
            empty=self.config.empty,
            tf=self.config.tf,
        )  # type: ignore[arg-type]

    @property
    def time(self) -> float:
        """Mission time (s)."""
        return self.sim.t

    @property
    def roles(self) -> np.ndarray:
        """``(N,)`` current role codes (active faulty agents count as uncooperative)."""
        role = self.network.graph.roles.copy()
        role[self.faults.agents[self.faults.active]] = 3
        return role

    @property
    def controlled(self) -> np.ndarray:
        """``(N,)`` bool, agents whose actions drive them (cooperative, healthy, alive)."""
        return (self.roles == 2) & self.alive

    def inject_fault(self, spec: FaultSpec | dict[str, Any] | str) -> np.ndarray:
        """Inject a fault mid-episode; its onset is ``max(spec.onset, now)``.

        Returns
        -------
        numpy.ndarray
            The faulty agents.

        Raises
        ------
        ValueError
            If an agent is not eligible or already faulty, or no episode is running.
        """
        if not self.agents:
            raise ValueError("inject_fault needs a running episode: call reset() first")
        spec = parse_fault_spec(spec)
        spec = dataclasses.replace(spec, onset=max(spec.onset, self.sim.t))
        eligible = np.setdiff1d(eligible_agents(self._nominal_roles), self.faults.agents)
        eligible = eligible[self.alive[eligible]]
        if spec.agents is not None:
            clash = np.intersect1d(spec.agents, self.faults.agents)
            if len(clash):
                raise ValueError(f"agent {int(clash[0])} is already faulty")
        chosen = spec.resolve(eligible, self._rng)
        extra = FaultSchedule.from_specs(
            [(spec, chosen)],
            self.faults.initial_positions,
            self.faults.zone_center,
            self.dim == 2,
            self._rng,
        )
        self.faults.extend(extra)
        self._apply_faults()
        return chosen

    def _apply_faults(self) -> None:
        if len(self.faults.agents) == 0:
            return  # nothing to drive, freeze or rebuild
        positions = self.sim.positions[0]
        period = self.config.control_period
        driven, desired, silent, crashes = self.faults.step(self.sim.t, positions, period)
        known = self.faults.known_agents(self.sim.t)
        if not np.array_equal(known, self._known):
            self._known = known
            self.network = self._build(known)
            self.sim.set_networks([self.network])
        mask = np.zeros((1, self.n_agents), dtype=bool)
        target = np.zeros((1, self.n_agents, 3))
        mask[0, driven] = True
        target[0, driven] = desired
        self.sim.set_overrides(mask, target)
        stale = np.zeros((1, self.n_agents), dtype=bool)
        broadcast = np.zeros((1, self.n_agents, 3))
        if len(silent):
            row = {int(a): k for k, a in enumerate(self.faults.agents)}
            stale[0, silent] = True
            broadcast[0, silent] = self.faults.onset_positions[[row[a] for a in silent]]
        self.sim.set_broadcast(stale, broadcast)
        for agent in crashes.tolist():
            self.sim.state[0, agent, 12:14] = 0.0  # thrust cut: the agent falls

    # Step --------------------------------------------------------------------------------
    def _parse_actions(self, actions: dict[str, Any]) -> np.ndarray:
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict agent -> array, got {type(actions).__name__}")
        out = np.zeros((self.n_agents, self.dim))
        live = set(self.agents)
        for name in actions:
            if name not in self.agent_index:
                raise ValueError(
                    f"unknown agent key {name!r}; agents are uas_0 … uas_{self.n_agents - 1}"
                )
            if name not in live:
                raise ValueError(
                    f"agent {name!r} is done (terminated or truncated) and takes no action"
                )
        controlled = self.controlled
        present: list[int] = []
        arrays: list[np.ndarray] = []
        for name in self.agents:
            i = self.agent_index[name]
            if name not in actions:
                if controlled[i]:
                    raise ValueError(f"missing action for controlled agent {name!r}")
                continue
            arr = np.asarray(actions[name])
            if arr.shape != (self.dim,) or arr.dtype.kind not in "fiu":
                what = (
                    f"must be numeric, got dtype {arr.dtype}"
                    if arr.dtype.kind not in "fiu"
                    else f"must have shape ({self.dim},), got {arr.shape}"
                )
                raise ValueError(f"action of {name!r} {what}")
            present.append(i)
            arrays.append(arr)
        if arrays:
            stacked = np.array(arrays, dtype=np.float64)
            finite = np.isfinite(stacked).all(axis=1)
            if not finite.all():
                k = int(np.argmin(finite))
                raise ValueError(
                    f"action of {self.possible_agents[present[k]]!r} is not "
                    f"finite: {stacked[k].tolist()}"
                )
            out[present] = np.clip(stacked, -1.0, 1.0)
        return out

    def _reference(self) -> np.ndarray:
        """``(N, 3)`` DNN reference from the positions mentees see (with stale broadcasts)."""
        return self.sim.desired_positions()[0]

    def _desired_from_actions(self, actions: np.ndarray) -> np.ndarray:
        ref = self._reference()
        pos = self.sim.positions[0]
        n, mode = self.dim, self.config.action.mode
        desired = ref.copy()
        if mode == "offset":
            cand = pos[:, :n] + actions * self.config.action.max_offset
        elif mode == "residual":
            cand = ref[:, :n] + actions * self.config.action.max_offset
        else:
            cand = self.scenario.zone.center + actions * self._scale
        ctrl = self.controlled
        desired[ctrl, :n] = cand[ctrl]
        return desired

    def agent_positions(self) -> np.ndarray:
        """``(N, n)`` copy of the agents' actual positions (m), planar missions x-y only."""
        return self.sim.positions[0][:, : self.dim].copy()

    def action_for_desired(self, desired: np.ndarray) -> np.ndarray:
        """``(N, n)`` float32 actions that command ``desired (N, n)`` positions in this mode.

        The inverse of the action map, clipped to [-1, 1] (a desired position farther than the
        mode allows is approached along the same direction).

        Raises
        ------
        ValueError
            If ``desired`` is not ``(N, n)`` or not finite.
        """
        want = np.asarray(desired, dtype=np.float64)
        if want.shape != (self.n_agents, self.dim) or not np.all(np.isfinite(want)):
            raise ValueError(
                f"desired must be a finite ({self.n_agents}, {self.dim}) array, "
                f"got shape {want.shape}"
            )
        mode = self.config.action.mode
        if mode == "offset":
            act = (want - self.agent_positions()) / self.config.action.max_offset
        elif mode == "residual":
            act = (want - self._reference()[:, : self.dim]) / self.config.action.max_offset
        else:
            act = (want - self.scenario.zone.center) / self._scale
        return np.clip(act, -1.0, 1.0).astype(np.float32)

    def reference_actions(self) -> np.ndarray:
        """``(N, n)`` float32 actions reproducing the DNN reference (clipped to [-1, 1])."""
        ref = self._reference()[:, : self.dim]
        mode = self.config.action.mode
        if mode == "offset":
            act = (ref - self.sim.positions[0][:, : self.dim]) / self.config.action.max_offset
        elif mode == "residual":
            act = np.zeros_like(ref)
        else:
            act = (ref - self.scenario.zone.center) / self._scale
        return np.clip(act, -1.0, 1.0).astype(np.float32)

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Advance one control period with the controlled agents' actions.

        Raises
        ------
        ValueError
            On unknown or done agent keys, a missing action of a controlled agent, or a
            non-finite, mis-shaped or non-numeric action (the agent is named).
        """
        if not self.agents:
            raise ValueError("step() called on a finished episode: call reset()")
        parsed = self._parse_actions(actions)
        self._last_actions = parsed
        self.sim.step(self._desired_from_actions(parsed)[None])
        self.step_count += 1
        self._frame_cache = None
        self._apply_faults()
        state = self.sim.state[0]
        crashed = (
            (state[:, 2] < 0.0)
            | (np.abs(state[:, 6]) > self.config.max_tilt)
            | (np.abs(state[:, 7]) > self.config.max_tilt)
            | self.sim.singular[0]
        )
        newly = crashed & self.alive
        rewards = self._rewards(parsed)
        truncate = self.step_count >= self.max_cycles
        terminations = {a: bool(newly[self.agent_index[a]]) for a in self.agents}
        truncations = {a: truncate and not terminations[a] for a in self.agents}
        obs = self._observations()
        infos = self._infos()
        rewards_out = {a: float(rewards[self.agent_index[a]]) for a in self.agents}
        obs_out = {a: obs[a] for a in self.agents}
        infos_out = {a: infos[a] for a in self.agents}
        self.alive &= ~crashed
        self._frame_cache = None
        self.agents = [a for a in self.agents if not (terminations[a] or truncations[a])]
        if self.render_mode == "human":
            self.render()
        return obs_out, rewards_out, terminations, truncations, infos_out

    # Observations, rewards, infos ---------------------------------------------------------
    def _frame(self) -> dict[str, Any]:
        """Per-step shared geometry: positions, one k-d tree of live agents, zone membership.

        Computed once per step (invalidated by :meth:`step` and :meth:`reset`), so rewards,
        observations and metrics do not rebuild trees.
        """
        if self._frame_cache is None:
            pos = self.sim.positions[0]
            live = np.flatnonzero(self.alive)
            self._frame_cache = {
                "pos": pos,
                "live": live,
                "tree": cKDTree(pos[live, : self.dim]) if len(live) else None,
                "inside": metrics.converged(pos, self.scenario.zone, self.config.reward.margin),
            }
        return self._frame_cache

    def _coverage_cost(self) -> float:
        """Lloyd cost: mean squared distance from each target sample to its nearest agent."""
        key = (self.step_count, int(self.alive.sum()))
        if self._coverage_cache[0] == key:
            return self._coverage_cache[1]
        tree = self._frame()["tree"]
        if tree is None:
            return float(self._coverage0)
        dist, _ = tree.query(self.scenario.targets)
        cost = float(np.mean(dist**2))
        self._coverage_cache = (key, cost)
        return cost

    def _rewards(self, actions: np.ndarray) -> np.ndarray:
        cfg = self.config.reward
        steps = self.config.max_steps
        cost = self._coverage_cost()
        coverage = cfg.coverage * (self._coverage_prev - cost) / max(self._coverage0, 1e-12)
        self._coverage_prev = cost
        frame = self._frame()
        inside = frame["inside"]
        close = np.zeros(self.n_agents)
        if frame["tree"] is not None:
            pairs = frame["tree"].query_pairs(cfg.safety_distance, output_type="ndarray")
            if len(pairs):
                close = np.bincount(frame["live"][pairs.ravel()], minlength=self.n_agents)
        local = (
            cfg.in_zone * inside - cfg.collision * close - cfg.effort * np.sum(actions**2, axis=1)
        ) / steps
        ctrl = self.controlled
        team_local = float(local[ctrl].mean()) if ctrl.any() else 0.0
        return coverage + (1 - cfg.local_mix) * team_local + cfg.local_mix * local

    def _observations(self) -> dict[str, np.ndarray]:
        cfg = self.config.observation
        n, k = self.dim, cfg.k_neighbors
        lam, scale = self.config.lam, self._scale
        state = self.sim.state[0]
        r, v, a, j = chain_state(state, self.sim.config.params)
        r, v, a, j = r[:, :n], v[:, :n], a[:, :n], j[:, :n]
        center = self.scenario.zone.center
        vs = 0.25 * lam * scale
        parts = [
            (r - center) / scale,
            v / vs,
            a / (0.15 * lam**2 * scale),
            j / (0.2 * lam**3 * scale),
        ]
        mentors = self.network.mentors
        has = mentors[:, 0] >= 0
        safe = np.where(mentors >= 0, mentors, np.arange(self.n_agents)[:, None])
        rel = (r[safe] - r[:, None, :]) / scale
        rel[~has] = 0.0
        parts += [rel.reshape(self.n_agents, -1), has[:, None].astype(float)]
        neigh = np.zeros((self.n_agents, 2 * k * n))
        frame = self._frame()
        live = frame["live"]
        if k and len(live) > 1:
            kk = min(k, len(live) - 1)
            _, idx = frame["tree"].query(r, k=kk + 1)
            idx = live[np.atleast_2d(idx)[:, 1:]] if kk > 0 else idx
            dpos = (r[idx] - r[:, None, :]) / scale
            dvel = (v[idx] - v[:, None, :]) / vs
            block = np.concatenate([dpos, dvel], axis=2).reshape(self.n_agents, -1)
            neigh[:, : block.shape[1]] = block
        parts.append(neigh)
        # Targets sensed by each agent: one sparse distance query between the two trees.
        counts = np.zeros(self.n_agents)
        sums = np.zeros((self.n_agents, n))
        if frame["tree"] is not None:
            pairs = self._sample_tree.sparse_distance_matrix(
                frame["tree"], cfg.sensing_radius, output_type="ndarray"
            )
            owner = live[pairs["j"]]
            counts = np.bincount(owner, minlength=self.n_agents).astype(float)
            sensed = self.scenario.targets[pairs["i"]]
            sums = np.stack(
                [
                    np.bincount(owner, weights=sensed[:, d], minlength=self.n_agents)
                    for d in range(n)
                ],
                axis=1,
            )
        centroid = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], r)
        parts += [(centroid - r) / cfg.sensing_radius, (counts / self._max_density)[:, None]]
        t = self.sim.t
        tau = min(1.0, t / self.config.mission_time)
        beta = float(quintic(t, self.network.t0, self.network.tf))
        parts.append(np.tile([tau, beta], (self.n_agents, 1)))
        parts.append(np.eye(4)[self.roles])
        obs = np.clip(np.concatenate(parts, axis=1), -OBS_BOUND, OBS_BOUND).astype(np.float32)
        obs[~self.alive] = 0.0
        return {name: obs[i] for i, name in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        """Global state: all agents' normalized position, velocity and role, then τ and β."""
        n = self.dim
        pos = self.sim.positions[0][:, :n]
        vel = self.sim.velocities[0][:, :n]
        vs = 0.25 * self.config.lam * self._scale
        feats = np.concatenate(
            [(pos - self.scenario.zone.center) / self._scale, vel / vs, np.eye(4)[self.roles]],
            axis=1,
        ).ravel()
        tau = min(1.0, self.sim.t / self.config.mission_time)
        beta = float(quintic(self.sim.t, self.network.t0, self.network.tf))
        out = np.concatenate([feats, [tau, beta]])
        return np.clip(out, -OBS_BOUND, OBS_BOUND).astype(np.float32)

    def team_metrics(self) -> dict[str, float]:
        """Convergence rate (cooperative agents of the current DNN), coverage cost, min sep."""
        frame = self._frame()
        coop = self.network.cooperative
        coop = coop[~np.isin(coop, self.faults.agents[self.faults.active])]
        rate = float(frame["inside"][coop].mean()) if len(coop) else 1.0
        min_sep = float("inf")
        if len(frame["live"]) > 1:
            dist, _ = frame["tree"].query(frame["tree"].data, k=2)
            min_sep = float(dist[:, 1].min())
        return {
            "time": self.sim.t,
            "convergence_rate": rate,
            "coverage_cost": self._coverage_cost(),
            "min_separation": min_sep,
        }

    def _infos(self) -> dict[str, dict[str, Any]]:
        roles, ctrl = self.roles, self.controlled
        ref = self.reference_actions()
        team = self.team_metrics()
        faulty = {
            int(a): m
            for a, m, act in zip(
                self.faults.agents, self.faults.modes, self.faults.active, strict=True
            )
            if act
        }
        return {
            name: {
                "role": ROLE_NAMES[roles[i]],
                "controlled": bool(ctrl[i]),
                "action_overridden": not bool(ctrl[i]),
                "reference_action": ref[i],
                "fault": faulty.get(i),
                "metrics": team,
            }
            for i, name in enumerate(self.possible_agents)
        }

    # Rendering ---------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """Draw the swarm: roles and faults, mentor edges, zone with margin, time and rate."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode")
            return None
        from swarm_cover_env.render import _pyplot, draw_formation, figure_to_rgb

        plt = _pyplot()
        if self._figure is None:
            self._figure = plt.figure(figsize=(5, 5), dpi=80)
        fig = self._figure
        fig.clf()
        ax = fig.add_subplot(1, 1, 1)
        faulty = self.faults.agents[self.faults.active]
        draw_formation(
            ax,
            self.network,
            self.sim.positions[0][:, :2],
            zone=self.scenario.zone if self.dim == 2 else None,
            fan=False,
            faulty=faulty,
            margin=self.config.reward.margin,
        )
        team = self.team_metrics()
        ax.set_title(f"t = {self.sim.t:.1f} s, converged {team['convergence_rate']:.0%}")
        if self.render_mode == "rgb_array":
            return figure_to_rgb(fig)
        import matplotlib

        if matplotlib.get_backend().lower() != "agg":
            plt.pause(1.0 / self.metadata["render_fps"])
        return None

    def close(self) -> None:
        """Release the figure."""
        if self._figure is not None:
            from swarm_cover_env.render import _pyplot

            _pyplot().close(self._figure)
            self._figure = None
