"""One engine for a flight: scenarios, DNN networks, fault schedules and the simulator of B swarms.

:class:`Episode` owns everything that changes during a flight and advances it together:

* the B :class:`~swarm_cover_env.core.scenarios.Scenario` objects (same N and n);
* the fault schedule of each swarm: the scenario's own uncooperative agents (static faults,
  known from t = 0: paper Scenario 2) followed by any extra :class:`FaultSpec`;
* the DNN transport network of each swarm, rebuilt as the Actual DNN (paper Section III-B)
  whenever the set of *known* faulty agents changes;
* with online detection (``EpisodeConfig.detect`` or a fault of awareness ``"detected"``), the
  mentees' residual test of :mod:`~swarm_cover_env.core.detection`: a flagged agent joins
  ``V_u``, the Actual DNN is rebuilt mid-flight (Algorithm 2 on the initial formation, the
  weight schedule kept) and blended in from the reference the agents had, so that every
  desired position is continuous in time;
* the batched :class:`~swarm_cover_env.core.sim.Simulator`.

Every front end drives this one object: :func:`~swarm_cover_env.core.mission.run_missions`
(the paper's mission, B = number of formation seeds), the PettingZoo environment (B = 1, with
actions as desired positions) and, through it, the baselines and the vector environments.
The order within a step is fixed: integrate one control period, then advance the fault
behaviours to the new time (onsets, overrides, frozen broadcasts, thrust cuts) and rebuild
networks whose known faulty set changed; then, when detecting, test the watched agents and
re-plan the swarms where one was flagged.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_cover_env.core.control import chain_state
from swarm_cover_env.core.detection import (
    DetectionEvent,
    ResidualDetector,
    noise_margin,
    wind_margin,
)
from swarm_cover_env.core.dynamics import EULER, POS
from swarm_cover_env.core.faults import (
    AWARENESS,
    FaultSchedule,
    FaultSpec,
    eligible_agents,
    parse_fault_spec,
)
from swarm_cover_env.core.network import build_dnn
from swarm_cover_env.core.rejoin import RejoinRule
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.scenarios import Scenario
from swarm_cover_env.core.sim import SimConfig, Simulator, Trajectory
from swarm_cover_env.core.transport import (
    EMPTY_RULES,
    LEADER_RULES,
    TransportNetwork,
    build_network,
)
from swarm_cover_env.core.validation import check_positive
from swarm_cover_env.core.world import WorldConfig

__all__ = ["DEFAULT_MAX_TILT", "DEFAULT_REPLAN_BLEND", "Episode", "EpisodeConfig"]

DEFAULT_MAX_TILT = float(np.deg2rad(80.0))  # rad; beyond it an agent counts as crashed
# s over which a mid-flight re-plan is blended in: with a quintic ramp a jump J of the desired
# position is spread at a peak rate of 1.875 J / 2 s, below the agents' cruise speeds for the
# few-metre jumps that re-planning makes (the settling time 4.7/λ of the loop is 2.4 s at λ = 2)
DEFAULT_REPLAN_BLEND = 2.0


@dataclass(frozen=True)
class EpisodeConfig:
    """How an episode is flown.

    Attributes
    ----------
    sim
        Simulator settings (step, control period, reference mode, poles).
    tf
        End of the weight schedule (s), paper Section V (t0 = 0).
    mode
        Reading of Algorithm 2 for uncooperative agents: ``"prune"`` or ``"clamp-first"``.
    empty
        Rule for an empty target set ``D_i`` (``"nearest"``, ``"centroid"``, ``"initial"``).
    max_tilt
        Roll or pitch beyond this (rad) counts as a crash, in (0, π/2).
    leaders
        ``"static"`` (the paper) or ``"zone"`` (leaders fly into the zone), see
        :func:`~swarm_cover_env.core.transport.build_network`.
    separation
        ``d_min`` (m) of the spread target abstraction; 0 is the paper's. The flight-time
        safety filter is ``sim.safety_distance``.
    cvt_sweeps
        Most constrained Lloyd sweeps toward a centroidal Voronoi tessellation of D applied
        to the abstraction's final positions (see
        :func:`~swarm_cover_env.core.transport.build_network`); 0 is the paper's.
    rejoin_speed
        When > 0 (m/s), the rejoin rule (:mod:`~swarm_cover_env.core.rejoin`) is part of the
        reference: after ``tf``, cooperative agents whose DNN set point lies outside the zone
        fly back to D at this speed. The reference is then held over each control period (as
        in ``"hold"`` mode). 0 is off (the paper).
    detect
        Run the online detection of uncooperative agents even when no fault asks for it
        (awareness ``"detected"`` switches it on): for false-positive measurements.
    replan_blend
        Seconds over which a re-planned DNN is blended in (> 0).
    uncooperative_awareness
        Awareness of the scenario's own uncooperative agents (static from t = 0):
        ``"known"`` is the paper's Scenario 2; ``"unknown"`` or ``"detected"`` make them
        faults the network is not told of.
    world
        Wind, sensing and communication models
        (:class:`~swarm_cover_env.core.world.WorldConfig`; default: the ideal world).

    Raises
    ------
    ValueError
        On an unknown mode or rule, ``tf <= 0``, a tilt out of range, a negative separation
        or a negative ``cvt_sweeps``.
    """

    sim: SimConfig = field(default_factory=SimConfig)
    tf: float = 15.0
    mode: str = "prune"
    empty: str = "nearest"
    max_tilt: float = DEFAULT_MAX_TILT
    leaders: str = "static"
    separation: float = 0.0
    cvt_sweeps: int = 0
    rejoin_speed: float = 0.0
    detect: bool = False
    replan_blend: float = DEFAULT_REPLAN_BLEND
    uncooperative_awareness: str = "known"
    world: WorldConfig = field(default_factory=WorldConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.world, WorldConfig):
            raise TypeError(f"world must be a WorldConfig, got {type(self.world).__name__}")
        if self.uncooperative_awareness not in AWARENESS:
            raise ValueError(
                f"uncooperative_awareness must be one of {AWARENESS}, "
                f"got {self.uncooperative_awareness!r}"
            )
        if not isinstance(self.detect, bool | np.bool_):
            raise TypeError(f"detect must be a bool, got {self.detect!r}")
        check_positive(self.replan_blend, "replan_blend")
        if self.leaders not in LEADER_RULES:
            raise ValueError(f"leaders must be one of {LEADER_RULES}, got {self.leaders!r}")
        check_positive(self.separation, "separation", allow_zero=True)
        if isinstance(self.cvt_sweeps, bool) or not isinstance(self.cvt_sweeps, int | np.integer):
            raise TypeError(f"cvt_sweeps must be an int, got {self.cvt_sweeps!r}")
        if self.cvt_sweeps < 0:
            raise ValueError(f"cvt_sweeps must be >= 0, got {self.cvt_sweeps}")
        check_positive(self.rejoin_speed, "rejoin_speed", allow_zero=True)
        if self.mode not in ("prune", "clamp-first"):
            raise ValueError(f"mode must be 'prune' or 'clamp-first', got {self.mode!r}")
        if self.empty not in EMPTY_RULES:
            raise ValueError(f"empty must be one of {EMPTY_RULES}, got {self.empty!r}")
        if not (np.isfinite(self.tf) and self.tf > 0):
            raise ValueError(f"tf must be finite and > 0 s, got {self.tf!r}")
        if not 0 < self.max_tilt < np.pi / 2:
            raise ValueError(f"max_tilt must be in (0, pi/2) rad, got {self.max_tilt!r}")


def _as_specs(faults: Any) -> list[FaultSpec]:
    if isinstance(faults, FaultSpec | dict | str):
        faults = [faults]
    return [parse_fault_spec(f) for f in faults]


def _with_scenario_world(config: EpisodeConfig, scenarios: Sequence[Scenario]) -> EpisodeConfig:
    """``config`` flown in the scenarios' own world when it names none (the ideal world).

    Raises
    ------
    ValueError
        If the scenarios of one batch carry different worlds (one simulator flies them all).
    """
    worlds = [s.world for s in scenarios]
    for k, world in enumerate(worlds):
        if world != worlds[0]:
            raise ValueError(
                f"scenarios[{k}] carries another world than scenarios[0]: the swarms of one "
                "episode share one world"
            )
    if not config.world.ideal or worlds[0].ideal:
        return config
    return dataclasses.replace(config, world=worlds[0])


class Episode:
    """B swarms flown together, with their networks and faults.

    Parameters
    ----------
    scenarios
        B scenarios with the same N, n and altitude.
    config
        :class:`EpisodeConfig`.
    faults
        Extra fault specs (FaultSpec, dict or text), applied to every swarm after the scenario's
        own static uncooperative agents. Drawn agents come from each swarm's generator.
    swarm_faults
        Instead of ``faults``: one such list per swarm.
    rngs
        One generator per swarm (fault draws, drift directions, random walks); default
        ``np.random.default_rng(0)`` for each.

    Attributes
    ----------
    scenarios, networks, schedules
        Per swarm: the problem, its current DNN transport, its fault schedule.
    sim
        The batched simulator.
    nominal_roles
        ``(B, N)`` roles in the Nominal DNN (no uncooperative agent): who may become faulty.
    detector
        The :class:`~swarm_cover_env.core.detection.ResidualDetector`, or None when not
        detecting.
    detections
        Every :class:`~swarm_cover_env.core.detection.DetectionEvent` so far, in time order.
    roles_revision
        Bumped whenever a network is replaced or a fault injected: with the time, what
        :meth:`roles` depends on (a caller may keep its roles while both are unchanged).

    Raises
    ------
    ValueError
        If the scenarios differ in size, dimension or altitude, ``rngs`` or ``swarm_faults``
        has the wrong length,
        a fault names an agent that cannot be faulty, or a network cannot be built.
    """

    def __init__(
        self,
        scenarios: Scenario | Sequence[Scenario],
        config: EpisodeConfig | None = None,
        *,
        faults: Any = (),
        swarm_faults: Sequence[Any] | None = None,
        rngs: Sequence[np.random.Generator] | None = None,
    ) -> None:
        scens = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
        if not scens:
            raise ValueError("scenarios must hold at least one Scenario")
        first = scens[0]
        for k, scen in enumerate(scens):
            if (scen.n_agents, scen.dim, scen.altitude) != (
                first.n_agents,
                first.dim,
                first.altitude,
            ):
                raise ValueError(
                    f"scenarios[{k}] has (N, n, altitude) = "
                    f"{(scen.n_agents, scen.dim, scen.altitude)}, scenarios[0] has "
                    f"{(first.n_agents, first.dim, first.altitude)}"
                )
        if rngs is None:
            rngs = [np.random.default_rng(0) for _ in scens]
        if len(rngs) != len(scens):
            raise ValueError(f"rngs must hold {len(scens)} generators, got {len(rngs)}")
        self.config = _with_scenario_world(config or EpisodeConfig(), scens)
        self.scenarios = scens
        self.rngs = list(rngs)
        self.n_envs, self.n_agents, self.dim = len(scens), first.n_agents, first.dim
        self.altitude = first.altitude
        if swarm_faults is not None and len(swarm_faults) != len(scens):
            raise ValueError(f"swarm_faults must hold {len(scens)} lists, got {len(swarm_faults)}")
        specs = (
            [_as_specs(f) for f in swarm_faults]
            if swarm_faults is not None
            else [_as_specs(faults)] * len(scens)
        )
        self.nominal_roles = np.stack([self._nominal_roles(s) for s in scens])
        self.schedules = [self._schedule(k, scen, specs[k]) for k, scen in enumerate(scens)]
        self._known = [sched.known_agents(0.0) for sched in self.schedules]
        self._flagged = [np.zeros(0, dtype=np.int64) for _ in scens]
        self._held: list[dict[int, np.ndarray]] = [{} for _ in scens]  # flagged, holding still
        self.networks = [self._build(k, known) for k, known in enumerate(self._known)]
        self.roles_revision = 0
        self._faulty_key: int | None = None
        # the world's draws come from children of each swarm's generator (spawning draws
        # nothing from it, so the faults' draws stay what they are)
        self.sim = Simulator(
            self.networks,
            self.config.sim,
            altitude=self.altitude,
            world=self.config.world,
            world_rngs=self.rngs,
            zones=[s.zone for s in scens],
        )
        self.rejoin = (
            RejoinRule(
                [s.zone for s in scens], [s.targets for s in scens], self.config.rejoin_speed
            )
            if self.config.rejoin_speed > 0
            else None
        )
        self.detections: list[DetectionEvent] = []
        self.detector: ResidualDetector | None = None
        self._apply_faults()
        if self.config.detect or any(s.detecting() for s in self.schedules):
            self._start_detection()

    # Construction ------------------------------------------------------------------------
    def lift(self, points: np.ndarray) -> np.ndarray:
        """``(K, 3)`` copies of ``(K, n)`` points, z = altitude h in planar missions."""
        out = np.zeros((len(points), 3))
        out[:, : self.dim] = points
        if self.dim == 2:
            out[:, 2] = self.altitude
        return out

    def _schedule(self, k: int, scen: Scenario, extra: list[FaultSpec]) -> FaultSchedule:
        own = (
            [
                FaultSpec(
                    mode="static",
                    agents=scen.uncooperative,
                    awareness=self.config.uncooperative_awareness,
                )
            ]
            if scen.uncooperative
            else []
        )
        eligible = eligible_agents(self.nominal_roles[k])
        resolved, taken = [], np.zeros(0, dtype=np.int64)
        for spec in own + extra:
            pool = np.setdiff1d(eligible, taken) if spec.agents is None else eligible
            chosen = spec.resolve(pool, self.rngs[k])
            resolved.append((spec, chosen))
            taken = np.union1d(taken, chosen)
        center = self.lift(scen.zone.center[None])[0]
        return FaultSchedule.from_specs(
            resolved, self.lift(scen.positions), center, self.dim == 2, self.rngs[k]
        )

    def _nominal_roles(self, scen: Scenario) -> np.ndarray:
        key = ("roles", tuple(np.ravel(scen.target_center).tolist()), self.config.mode)

        def build() -> np.ndarray:
            roles = build_dnn(scen.positions, scen.target_center, (), mode=self.config.mode).roles
            return _read_only(roles)

        return _shared_build(scen, key, build)

    def _build(self, k: int, uncooperative: np.ndarray) -> TransportNetwork:
        scen, cfg = self.scenarios[k], self.config
        key = (
            "network",
            tuple(int(i) for i in np.ravel(uncooperative)),
            cfg.mode,
            cfg.empty,
            cfg.tf,
            cfg.leaders,
            cfg.separation,
            cfg.cvt_sweeps,
        )

        def build() -> TransportNetwork:
            net = build_network(
                scen.positions,
                scen.targets,
                uncooperative,
                mode=cfg.mode,  # type: ignore[arg-type]
                empty=cfg.empty,  # type: ignore[arg-type]
                tf=cfg.tf,
                leaders=cfg.leaders,  # type: ignore[arg-type]
                separation=cfg.separation,
                cvt_sweeps=cfg.cvt_sweeps,
            )
            for holder in (net, net.graph):
                for value in vars(holder).values():
                    if isinstance(value, np.ndarray):
                        _read_only(value)
            return net

        return _shared_build(scen, key, build)

    # State -------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Mission time (s)."""
        return self.sim.t

    def roles(self) -> np.ndarray:
        """``(B, N)`` int8 roles now: the networks' roles, active faulty agents uncooperative."""
        cached = getattr(self, "_network_roles", None)
        if cached is None or cached[0] != self.roles_revision:
            # the graphs' roles change only when a network is replaced, which bumps the revision
            cached = (self.roles_revision, np.stack([net.graph.roles for net in self.networks]))
            self._network_roles = cached
        roles = cached[1].copy()
        for k in self.faulty_swarms():
            sched = self.schedules[k]
            roles[k, sched.agents[sched.active]] = Role.UNCOOPERATIVE
        return roles

    def faulty_swarms(self) -> list[int]:
        """Indices of the swarms whose fault schedule names at least one agent (any onset)."""
        # schedules gain agents only through inject(), which bumps the revision
        if self._faulty_key != self.roles_revision:
            self._faulty = [k for k, s in enumerate(self.schedules) if len(s.agents)]
            self._faulty_key = self.roles_revision
        return self._faulty

    def active_faulty(self, k: int = 0) -> np.ndarray:
        """Sorted agents of swarm ``k`` whose fault has started."""
        sched = self.schedules[k]
        return np.sort(sched.agents[sched.active])

    def scored_mask(self) -> np.ndarray:
        """``(B, N)`` bool: the agents a convergence rate counts, in every swarm.

        Cooperative in the Nominal DNN and not faulty: an agent flagged by mistake still
        counts (as a miss if it is one).
        """
        mask = self.nominal_roles == Role.COOPERATIVE
        for k in self.faulty_swarms():
            sched = self.schedules[k]
            mask[k, sched.agents[sched.active]] = False
        return mask

    def scored_agents(self, k: int = 0) -> np.ndarray:
        """Sorted agents of swarm ``k`` that a convergence rate counts (:meth:`scored_mask`)."""
        return np.flatnonzero(self.scored_mask()[k])

    def watched_faulty(self, k: int = 0) -> np.ndarray:
        """Sorted faulty agents of swarm ``k`` watched after their onset (empty if not detecting).

        Every follower not yet flagged is watched by its DNN neighbours; a faulty agent is
        watched unless an earlier flag already took it out of the network.
        """
        if self.detector is None:
            return np.zeros(0, dtype=np.int64)
        return np.array(sorted(self._watched_faulty[k]), dtype=np.int64)

    def flagged(self, k: int = 0) -> np.ndarray:
        """Sorted agents of swarm ``k`` flagged by online detection so far."""
        return self._flagged[k].copy()

    def crashed(self) -> np.ndarray:
        """``(B, N)`` bool: below the ground, tilted beyond ``max_tilt``, or singular control."""
        state = self.sim.state
        roll, pitch = state[..., EULER.start], state[..., EULER.start + 1]
        # the larger of |φ| and |θ| without a reduction over a last axis of 2 (same values)
        tilt = np.maximum(np.abs(roll), np.abs(pitch))
        return (state[..., POS.start + 2] < 0.0) | (tilt > self.config.max_tilt) | self.sim.singular

    def dnn_reference(self) -> np.ndarray:
        """``(B, N, 3)`` the DNN transport's desired positions now (stale broadcasts, overrides)."""
        return self.sim.desired_positions()

    def time_past_tf(self) -> np.ndarray:
        """``(B,)`` ``t − t_f`` of each swarm's current network (s; negative before t_f)."""
        return self.t - np.array([net.tf for net in self.networks])

    def reference(self) -> np.ndarray:
        """``(B, N, 3)`` the reference the agents fly: :meth:`dnn_reference`, rejoin rule applied.

        With ``config.rejoin_speed > 0``, after ``tf`` the set points of cooperative agents that
        the DNN leaves outside their zone move toward D (:mod:`~swarm_cover_env.core.rejoin`);
        otherwise this is :meth:`dnn_reference`.
        """
        reference = self.dnn_reference()
        if self.rejoin is None:
            return reference
        late = self.time_past_tf()
        stranded = self.rejoin.stranded(reference, self.roles() == Role.COOPERATIVE, late)
        if stranded.any():
            reference[..., : self.dim] = self.rejoin.set_points(reference, stranded, late)
        return reference

    # Advancing ---------------------------------------------------------------------------
    def step(self, desired: np.ndarray | None = None) -> None:
        """Advance one control period, then the fault behaviours.

        Parameters
        ----------
        desired
            None: the reference (the DNN's; with the rejoin rule on, :meth:`reference` held
            over the period); else ``(B, N, 3)`` desired positions held over the period
            (agents driven by faults follow their override either way).

        Raises
        ------
        ValueError, FloatingPointError
            As :meth:`Simulator.step <swarm_cover_env.core.sim.Simulator.step>`.
        """
        if desired is None and self.rejoin is not None:
            desired = self.reference()
        self.sim.step(desired)
        self._after_step()

    def run(self, duration: float, record_every: float = 0.1) -> Trajectory:
        """Fly ``duration`` seconds on the reference and record it (see ``Simulator.run``)."""
        desired = self.reference if self.rejoin is not None else None
        return self.sim.run(duration, record_every, after_step=self._after_step, desired=desired)

    def _after_step(self) -> None:
        # An agent that reached the ground lies there (Simulator.retire); one that lost control
        # in the air (thrust cut, singular, tipped over) falls on until it does.
        self.sim.retire(self.sim.state[..., POS][..., 2] < 0.0)
        self._apply_faults()
        if self.detector is not None:
            self._detect()

    # Online detection and re-planning ----------------------------------------------------
    def _start_detection(self) -> None:
        chain = np.stack(chain_state(self.sim.state, self.config.sim.params), axis=2)
        sensing, sim = self.config.world.sensing, self.config.sim
        margin = noise_margin(
            sim.gains,
            sim.period,
            sensing.position_noise,
            sensing.velocity_noise,
            sensing.bias_walk,
        )
        wind = self.config.world.wind
        if wind is not None:
            margin += wind_margin(sim.gains, wind.drag, wind.speed, wind.sigmas)
        self.detector = ResidualDetector(
            chain, sim.gains, sim.period, held=sim.reference == "hold", margin=margin
        )
        self._watch = np.stack([self._watched(k) for k in range(self.n_envs)])
        self._watched_faulty: list[set[int]] = [set() for _ in range(self.n_envs)]
        self._expected = self.sim.network_desired()
        self._overridden = self.sim.override_mask()

    def _watched(self, k: int) -> np.ndarray:
        """``(N,)`` agents of swarm ``k`` under test: the followers not flagged yet.

        Each is watched by its DNN neighbours: its mentees and its own mentors (a follower
        always has n + 1 mentors, none of them in ``V_u``).
        """
        followers = self.networks[k].graph.roles == Role.COOPERATIVE
        followers[self._flagged[k]] = False
        return followers

    def _detect(self) -> None:
        """Test the watched agents over the last period; re-plan swarms with a new flag."""
        assert self.detector is not None
        intent = self._expected
        held = self.sim.last_held
        if held is not None:
            # Agents not driven by the world tracked what they were given (a policy's desired
            # position, after the safety filter); driven ones were expected to track the DNN.
            given = held.T.reshape(self.n_envs, self.n_agents, 3)
            intent = np.where(self._overridden[..., None], intent, given)
        for k, sched in enumerate(self.schedules):
            if len(sched.agents):
                started = sched.agents[sched.active]
                self._watched_faulty[k].update(started[self._watch[k, started]].tolist())
        upcoming = self.sim.network_desired()
        flags = self.detector.update(intent, self.sim.broadcast(), self._watch, upcoming)
        if flags.any():
            anchor = upcoming
            for k in np.flatnonzero(flags.any(axis=1)):
                self._flag(int(k), np.flatnonzero(flags[k]))
            self.sim.set_networks(self.networks)
            self._apply_holds()
            upcoming = self.sim.network_desired()
            moved = np.any(upcoming != anchor, axis=-1) & flags.any(axis=1)[:, None]
            if moved.any():
                self.sim.blend_from(moved, anchor, self.config.replan_blend)
                upcoming = self.sim.network_desired()
        self._expected = upcoming
        self._overridden = self.sim.override_mask()

    def _flag(self, k: int, agents: np.ndarray) -> None:
        """Record the flags of swarm ``k``, add them to ``V_u`` and rebuild its network."""
        assert self.detector is not None
        net = self.networks[k]
        healthy = np.ones(self.n_agents, dtype=bool)
        healthy[self._flagged[k]] = False
        followers = (net.graph.roles == Role.COOPERATIVE) & healthy
        positions = self.sim.positions[k]
        sched = self.schedules[k]
        falling = sched.agents[np.array([m == "crash" for m in sched.modes], dtype=bool)]
        for agent in agents.tolist():
            mentees = followers & np.any(net.mentors == agent, axis=1)
            mentors = net.mentors[agent][net.mentors[agent] >= 0]
            mentees[mentors[healthy[mentors]]] = True
            observers = np.flatnonzero(mentees)
            self.detections.append(
                DetectionEvent(
                    env=k,
                    agent=agent,
                    time=float(self.t),
                    observers=tuple(int(o) for o in observers),
                    residual=float(self.detector.residual[k, agent]),
                    bound=float(self.detector.bound[k, agent]),
                )
            )
            if agent not in falling:
                # A flagged agent is cut out of the network; a healthy one (a false alarm)
                # or one with a working controller then holds where it is.
                self._held[k][agent] = positions[agent].copy()
        self._flagged[k] = np.union1d(self._flagged[k], agents)
        self.networks[k] = self._build(k, np.union1d(self._known[k], self._flagged[k]))
        self.roles_revision += 1
        self._watch[k] = self._watched(k)

    def _apply_holds(self) -> None:
        """Keep flagged agents that no fault drives at their position at the flag."""
        if not any(self._held):
            return
        mask = self.sim.override_mask()
        target = self.sim.override_targets()
        for k, held in enumerate(self._held):
            for agent, position in held.items():
                if not mask[k, agent]:
                    mask[k, agent] = True
                    target[k, agent] = position
        self.sim.set_overrides(mask, target)

    def inject(
        self,
        spec: FaultSpec | dict[str, Any] | str,
        k: int = 0,
        *,
        exclude: np.ndarray | None = None,
    ) -> np.ndarray:
        """Inject a fault into swarm ``k`` now; its onset is ``max(spec.onset, t)``.

        Parameters
        ----------
        spec
            The fault (FaultSpec, dict of its fields, or text such as ``"drift:2@5"``).
        k
            Swarm index.
        exclude
            Agents that cannot be chosen or named (e.g. agents already lost).

        Returns
        -------
        numpy.ndarray
            The faulty agents.

        Raises
        ------
        ValueError
            If a named agent cannot be faulty or already is, or too many are asked.
        """
        spec = parse_fault_spec(spec)
        spec = dataclasses.replace(spec, onset=max(spec.onset, self.t))
        sched = self.schedules[k]
        if spec.agents is not None:
            clash = np.intersect1d(spec.agents, sched.agents)
            if len(clash):
                raise ValueError(f"agent {int(clash[0])} is already faulty")
        pool = np.setdiff1d(eligible_agents(self.nominal_roles[k]), sched.agents)
        if exclude is not None:
            pool = np.setdiff1d(pool, np.asarray(exclude, dtype=np.int64))
        chosen = spec.resolve(pool, self.rngs[k])
        extra = FaultSchedule.from_specs(
            [(spec, chosen)],
            sched.initial_positions,
            sched.zone_center,
            self.dim == 2,
            self.rngs[k],
        )
        sched.extend(extra)
        self.roles_revision += 1
        self._apply_faults()
        return chosen

    def _apply_faults(self) -> None:
        """Advance every swarm's faults to ``t``; rebuild networks whose known set changed."""
        t, period = self.sim.t, self.config.sim.period
        live = [k for k in self.faulty_swarms() if not self.schedules[k].settled(t)]
        if not live:
            return
        positions = self.sim.positions
        mask = self.sim.override_mask()
        target = self.sim.override_targets()
        stale = self.sim.broadcast_mask()
        broadcast = self.sim.broadcast_positions()
        cut = np.zeros((self.n_envs, self.n_agents), dtype=bool)
        rebuilt = False
        for k in live:
            sched = self.schedules[k]
            driven, desired, silent, crashes = sched.step(t, positions[k], period)
            known = sched.known_agents(t)
            if not np.array_equal(known, self._known[k]):
                self._known[k] = known
                self.networks[k] = self._build(k, np.union1d(known, self._flagged[k]))
                self.roles_revision += 1
                rebuilt = True
                if self.detector is not None:
                    self._watch[k] = self._watched(k)
            mask[k] = False
            mask[k, driven] = True
            target[k, driven] = desired
            stale[k] = False
            if len(silent):
                stale[k, silent] = True
                broadcast[k, silent] = sched.positions_at_onset(silent)
            cut[k, crashes] = True
            for agent, position in self._held[k].items():
                if not mask[k, agent]:
                    mask[k, agent] = True
                    target[k, agent] = position
        if rebuilt:
            self.sim.set_networks(self.networks)
        self.sim.set_overrides(mask, target)
        self.sim.set_broadcast(stale, broadcast)
        if cut.any():
            self.sim.cut_thrust(cut)


# Networks (Algorithms 1 and 2, the abstraction and the weights) are deterministic in the
# formation, the targets, the uncooperative agents known and the DNN options, and cost about
# 20 ms at N = 100: an evaluation builds the same ones for every policy and fault case. They
# are shared for scenarios whose arrays are read-only (those of the scenario cache, which no
# caller can change), keyed by the scenario object (held, so its id is not reused) and the
# build's arguments, and handed out read-only.
NETWORK_CACHE = 1024
_BUILDS: OrderedDict[tuple[Any, ...], tuple[Scenario, Any]] = OrderedDict()
_BUILDS_LOCK = threading.Lock()


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _shared_build(scen: Scenario, key: tuple[Any, ...], build: Any) -> Any:
    if scen.positions.flags.writeable or scen.targets.flags.writeable:
        return build()  # a scenario its owner may still change: built every time
    full = (id(scen), *key)
    with _BUILDS_LOCK:
        hit = _BUILDS.get(full)
        if hit is not None and hit[0] is scen:
            _BUILDS.move_to_end(full)
            return hit[1]
    value = build()
    with _BUILDS_LOCK:
        _BUILDS[full] = (scen, value)
        while len(_BUILDS) > NETWORK_CACHE:
            _BUILDS.popitem(last=False)
    return value
