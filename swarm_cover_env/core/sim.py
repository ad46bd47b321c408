"""The batched closed-loop simulator core: B environments × N quadcopters, numpy only.

Each agent runs the 14-state model (:mod:`~swarm_cover_env.core.dynamics`) under the
feedback-linearizing tracking law (:mod:`~swarm_cover_env.core.control`). Desired positions come
from any source:

* the paper's DNN transport (default): leaders hold ``p_i``, uncooperative agents hold their
  behaviour's target (static: ``p_i = a_i``), cooperative agents track
  ``r_{i,d} = Σ_j w_ij(t) r_j`` from their mentors' *actual* positions (paper eq. (2));
* an array given to :meth:`Simulator.step` (a policy's actions), held over the control period.

Reference modes (:class:`SimConfig`): ``"exact"`` evaluates the DNN reference and the control
at every RK4 stage, so the closed loop is the linear chain ``r⁗ = v`` to O(dt⁴); ``"hold"``
computes the desired positions once per control period and holds them (the feedback
linearization itself still runs at every stage), as an environment does with actions.

Layout: the state lives in one ``(14, B·N)`` array (structure of arrays), so every component
is a contiguous row and the model's ~150 elementwise operations run on long vectors; the public
:attr:`Simulator.state` is a ``(B, N, 14)`` view of it. One code path serves B = 1 and B > 1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from swarm_cover_env.core.control import (
    Gains,
    SingularControlError,
    chain_state,
    closed_loop_rates,
)
from swarm_cover_env.core.dynamics import (
    POS,
    STATE_DIM,
    THRUST,
    THRUST_RATE,
    VEL,
    QuadParams,
    hover_state,
)
from swarm_cover_env.core.kernels import mix_links_kernel, rk4_stage_kernel
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.safety import PredictiveSeparation
from swarm_cover_env.core.transport import TransportNetwork
from swarm_cover_env.core.validation import as_finite_array, check_positive
from swarm_cover_env.core.world import BlockDraws, CommsChannel, WindField, WorldConfig
from swarm_cover_env.core.zones import TargetZone, zone_groups

__all__ = [
    "MAX_LAMBDA_DT",
    "SimConfig",
    "Simulator",
    "SingularControlError",
    "SwarmReference",
    "Trajectory",
]

ReferenceMode = Literal["exact", "hold"]

# Largest max(λ, λψ)·dt accepted. The closed loop is four poles at -λ; RK4 alone is stable to
# λ·dt ≈ 2.79, but with the DNN reference coupling mentors and mentees at every stage the
# integration diverged from λ·dt ≈ 1.6 on the paper scenarios (measured: stable at 1.4). One
# keeps a margin and, at the default λ = 2, allows dt up to 0.5 s.
MAX_LAMBDA_DT = 1.0
ZONE_BISECTIONS = 8  # halvings of a push held at the zone's edge: within 0.4 % of its length
SAFETY_PERIOD = 0.1  # s between safety-filter updates at RK stages ("exact" reference mode)


def _stage_point(fused: Any, x: np.ndarray, rates: np.ndarray, h: float, out: np.ndarray) -> None:
    """``out = x + h · rates``, the point of the next RK4 stage (compiled when ``fused``)."""
    if fused is not None:
        fused[0](x, rates, h, out)
        return
    np.multiply(rates, h, out=out)
    out += x


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings.

    Attributes
    ----------
    dt
        Physics (RK4) step in seconds, > 0.
    control_period
        Period of :meth:`Simulator.step` in seconds (a whole multiple of ``dt``); None: ``dt``.
    reference
        ``"exact"`` (DNN reference at every RK stage) or ``"hold"`` (once per control period).
    lam, lam_yaw
        Closed-loop poles −λ (position) and −λψ (yaw), 1/s.
    params
        Quadcopter parameters and optional input limits.
    singular
        What a singular feedback linearization does: ``"flag"`` (u = 0, agent marked in
        :attr:`Simulator.singular`) or ``"raise"``.
    safety_distance
        When > 0 (m), every desired position the agents track (DNN reference or a policy's)
        passes the pairwise-separation filter of :mod:`~swarm_cover_env.core.safety`, with
        agents under overrides as fixed obstacles; 0 (default) is the paper's controller.
    safety_in_zone
        With the filter on: a desired position that lies in its swarm's target zone is not
        pushed out of it. Its push is shortened along its line to the zone's edge (bisection
        on the zone's membership, :data:`ZONE_BISECTIONS` halvings), so a zone too small for
        its team at the safety distance keeps the agents inside, closer than that distance.
        Needs the zones (``Simulator(zones=...)``). Off by default.
    safety_near_horizon
        With the filter on and > 0 (s): one more, shorter look-ahead of the filter, which
        keeps apart agents that swap sides faster than its standard look-ahead sees
        (:class:`~swarm_cover_env.core.safety.PredictiveSeparation`'s ``near_horizon``);
        0 (default): the standard look-ahead only.
    disturbance_observer
        When > 0, the time constant τ (s, >= the control period) of an acceleration-disturbance
        observer: each agent compares its measured velocity change over a period with what its
        thrust model predicts, low-passes the difference into ``â``, and tracks
        ``r_d − (k2/k4) â``, which cancels the steady error ``(k2/k4) a`` that a constant
        unmodelled acceleration (a steady wind) leaves in the paper's law; 0 (default) is the
        paper's controller.

    Raises
    ------
    ValueError
        On a non-positive step, a step with ``max(lam, lam_yaw) * dt > 1`` (beyond it the RK4
        integration of the closed loop is not reliably stable, see :data:`MAX_LAMBDA_DT`), a
        period that is not a multiple of ``dt``, an unknown mode, a negative
        ``safety_near_horizon``, or ``safety_in_zone`` or ``safety_near_horizon`` without a
        safety distance.
    TypeError
        If ``safety_in_zone`` is not a bool.
    """

    dt: float = 0.01
    control_period: float | None = None
    reference: ReferenceMode = "exact"
    lam: float = 2.0
    lam_yaw: float = 2.0
    params: QuadParams = field(default_factory=QuadParams)
    singular: Literal["flag", "raise"] = "flag"
    safety_distance: float = 0.0
    safety_in_zone: bool = False
    safety_near_horizon: float = 0.0
    disturbance_observer: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.safety_in_zone, bool | np.bool_):
            raise TypeError(
                f"SimConfig.safety_in_zone must be a bool, got {type(self.safety_in_zone).__name__}"
            )
        if self.safety_in_zone and not self.safety_distance > 0:
            raise ValueError("SimConfig.safety_in_zone needs a safety_distance > 0 (the filter)")
        check_positive(self.safety_distance, "SimConfig.safety_distance", allow_zero=True)
        check_positive(self.safety_near_horizon, "SimConfig.safety_near_horizon", allow_zero=True)
        if self.safety_near_horizon > 0 and not self.safety_distance > 0:
            raise ValueError(
                "SimConfig.safety_near_horizon needs a safety_distance > 0 (the filter)"
            )
        check_positive(self.disturbance_observer, "SimConfig.disturbance_observer", allow_zero=True)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"SimConfig.dt must be finite and > 0, got {self.dt!r}")
        Gains.from_poles(self.lam, self.lam_yaw)
        fastest = max(self.lam, self.lam_yaw)
        if fastest * self.dt > MAX_LAMBDA_DT:
            raise ValueError(
                f"SimConfig.dt={self.dt!r} s is too long for poles at -{fastest:g}/s: RK4 of "
                f"the closed loop needs max(lam, lam_yaw) * dt <= {MAX_LAMBDA_DT:g}, "
                f"i.e. dt <= {MAX_LAMBDA_DT / fastest:g} s"
            )
        if self.control_period is not None:
            ratio = self.control_period / self.dt
            if not (np.isfinite(ratio) and ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
                raise ValueError(
                    f"SimConfig.control_period={self.control_period} must be a positive whole "
                    f"multiple of dt={self.dt}"
                )
        if self.reference not in ("exact", "hold"):
            raise ValueError(
                f"SimConfig.reference must be 'exact' or 'hold', got {self.reference!r}"
            )
        if self.singular not in ("flag", "raise"):
            raise ValueError(f"SimConfig.singular must be 'flag' or 'raise', got {self.singular!r}")
        Gains.from_poles(self.lam, self.lam_yaw)
        if 0 < self.disturbance_observer < self.period - 1e-12:
            raise ValueError(
                f"SimConfig.disturbance_observer={self.disturbance_observer!r} s is shorter "
                f"than the control period {self.period:g} s"
            )

    @property
    def period(self) -> float:
        """Control period (s): ``dt * substeps``."""
        return self.dt * self.substeps

    @property
    def substeps(self) -> int:
        """RK4 steps per control period."""
        return 1 if self.control_period is None else round(self.control_period / self.dt)

    @property
    def gains(self) -> Gains:
        """Tracking-law gains from the poles."""
        return Gains.from_poles(self.lam, self.lam_yaw)


class SwarmReference:
    """The DNN reference ``r_{i,d}(t)`` of B networks at once, on flat ``(3, B·N)`` positions.

    Parameters
    ----------
    networks
        B transport networks with the same N, n, t0 and tf.
    altitude
        Altitude h (m) of planar (n = 2) missions: z is held at h.

    Raises
    ------
    ValueError
        If the networks differ in N, n, t0 or tf.
    """

    def __init__(self, networks: Sequence[TransportNetwork], altitude: float = 10.0) -> None:
        first = networks[0]
        for k, net in enumerate(networks):
            same = (net.n_agents, net.dim, net.t0, net.tf) == (
                first.n_agents,
                first.dim,
                first.t0,
                first.tf,
            )
            if not same:
                raise ValueError(
                    f"networks[{k}] has (N, n, t0, tf) = {(net.n_agents, net.dim, net.t0, net.tf)}"
                    f", networks[0] has {(first.n_agents, first.dim, first.t0, first.tf)}"
                )
        self.networks = list(networks)
        self.n_envs = len(networks)
        self.n_agents = first.n_agents
        self.dim = first.dim
        self.t0, self.tf = first.t0, first.tf
        self.altitude = float(altitude)
        n_total = self.n_envs * self.n_agents
        offsets = np.repeat(np.arange(self.n_envs) * self.n_agents, self.n_agents)
        coop = np.concatenate([net.graph.roles == Role.COOPERATIVE for net in networks])
        self.cooperative = np.flatnonzero(coop)  # flat indices of cooperative agents
        sources = np.flatnonzero(~coop)
        # Safety-filter ranks: followers give way to sources (leaders, uncooperative agents).
        self.priority = (~coop).astype(np.float64)
        mentors = np.concatenate([net.mentors for net in networks]) + offsets[:, None]
        # Sources (leaders, uncooperative agents) read a "virtual mentor" column that holds their
        # p_i with weight 1, so one gather serves every agent and no scattered write is needed.
        mentors[sources] = (n_total + np.arange(len(sources)))[:, None]
        self.mentors = np.ascontiguousarray(mentors.T)  # (n+1, K)
        self._mentors_flat = self.mentors.ravel()
        self.virtual_links = self._mentors_flat >= n_total  # a source's own target, not a radio
        omega = np.concatenate([net.initial_weights for net in networks])
        varpi = np.concatenate([net.final_weights for net in networks])
        omega[sources] = 0.0
        omega[sources, 0] = 1.0
        varpi[sources] = omega[sources]
        self.omega = np.ascontiguousarray(omega.T)
        self._delta = np.ascontiguousarray((varpi - omega).T)  # zero for sources: w stays 1
        self._weights = np.empty_like(self.omega)
        self._weights_t = np.nan
        final = np.concatenate([net.final_positions for net in networks])
        self.final = np.empty((3, n_total))
        self.final[: self.dim] = final.T
        if self.dim == 2:
            self.final[2] = self.altitude
        self.initial = np.empty((3, n_total))
        self.initial[: self.dim] = np.concatenate([net.positions for net in networks]).T
        if self.dim == 2:
            self.initial[2] = self.altitude
        self._extended = np.empty((self.dim, n_total + len(sources)))
        self._extended[:, n_total:] = self.final[: self.dim, sources]
        # Flying leaders (leader_rule "zone") follow a + β(t)(p − a); static sources never move.
        self._source_start = self.initial[: self.dim, sources].copy()
        self._source_path = self.final[: self.dim, sources] - self._source_start
        self._moving_sources = bool(np.any(self._source_path != 0.0))

    def weights(self, t: float) -> np.ndarray:
        """``(n+1, B·N)`` weights ``w(t) = ω + β (ϖ − ω)`` (sources: [1, 0, …]), cached for t."""
        if t != self._weights_t:
            tau = min(1.0, max(0.0, (t - self.t0) / (self.tf - self.t0)))
            beta = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))  # quintic, as transport.quintic
            np.multiply(self._delta, beta, out=self._weights)
            self._weights += self.omega
            if self._moving_sources:
                n_total = self._weights.shape[1]
                np.multiply(self._source_path, beta, out=self._extended[:, n_total:])
                self._extended[:, n_total:] += self._source_start
            self._weights_t = t
        return self._weights

    def links(self, positions: np.ndarray) -> np.ndarray:
        """``(n, (n+1)·B·N)`` what every mentor → mentee link carries: the mentors' positions.

        Link ``k·B·N + i`` carries mentor slot k of agent i (the layout of :attr:`mentors`).
        """
        return np.take(self._with_positions(positions), self._mentors_flat, axis=1)

    def _with_positions(self, positions: np.ndarray) -> np.ndarray:
        """``(n, B·N + sources)`` the agents' positions, then the sources' own targets."""
        self._extended[:, : self._weights.shape[1]] = positions[: self.dim]
        return self._extended

    def __call__(
        self,
        positions: np.ndarray,
        t: float,
        out: np.ndarray | None = None,
        received: np.ndarray | None = None,
    ) -> np.ndarray:
        """Desired positions ``(3, B·N)`` from actual positions ``(3, B·N)`` at time t.

        ``received`` (``(n, (n+1)·B·N)``, see :meth:`links`), if given, is what the links hold
        (late or lost broadcasts): the mentors' positions are read from it, not from
        ``positions``; the sources' own targets are never broadcast.
        """
        out = np.empty((3, self._weights.shape[1])) if out is None else out
        w = self.weights(t)  # (n+1, K)
        mix = mix_links_kernel() if received is None else None
        if mix is not None:
            mix(self._with_positions(positions), self.mentors, w, out)
        else:
            if received is None:
                gathered = self.links(positions)
            else:
                gathered = received.copy()
                virtual = self.virtual_links
                gathered[:, virtual] = np.take(self._extended, self._mentors_flat[virtual], axis=1)
            gathered = gathered.reshape(self.dim, self.dim + 1, -1)
            gathered *= w
            mixed = out[: self.dim]
            np.add(gathered[:, 0], gathered[:, 1], out=mixed)
            for k in range(2, self.dim + 1):
                mixed += gathered[:, k]
        if self.dim == 2:
            out[2].fill(self.altitude)
        return out


@dataclass(frozen=True)
class Trajectory:
    """A recorded flight.

    Attributes
    ----------
    times
        ``(F,)`` record times (s).
    positions
        ``(F, B, N, 3)`` positions (m).
    velocities
        ``(F, B, N, 3)`` velocities (m/s).
    setpoints
        ``(F, B, N, 3)`` ideal set points s(t) (Theorem 1), z = h in planar missions.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    setpoints: np.ndarray


class Simulator:
    """Batched closed-loop simulation of B swarms of N quadcopters.

    Parameters
    ----------
    networks
        One :class:`~swarm_cover_env.core.transport.TransportNetwork` or a sequence of B with equal
        N (the DNN reference). Agents start hovering at their initial positions (z = h in 2D).
    config
        :class:`SimConfig`.
    altitude
        Altitude h of planar missions (m).
    initial_state
        Optional ``(B, N, 14)`` initial states instead of hover.
    reference_fn
        Optional replacement of the DNN reference: ``f(positions (3, B·N), t) -> (3, B·N)``,
        evaluated like the DNN reference (every stage in "exact" mode).
    world
        Wind, sensing and communication models (:class:`~swarm_cover_env.core.world.WorldConfig`);
        None or an ideal one: the ideal world, bit for bit.
    world_rngs
        One generator per swarm for the world's draws (default: seeds 0 … B−1); each model
        draws from its own child of it, so switching one model on leaves the others' draws.
    zones
        One target zone per swarm (:class:`~swarm_cover_env.core.zones.TargetZone`): needed by
        ``config.safety_in_zone``, ignored otherwise.

    Raises
    ------
    ValueError
        If ``config.safety_in_zone`` is on with a safety distance and ``zones`` is missing,
        of another length than B, or of another dimension than the missions.

    Attributes
    ----------
    t
        Current time (s).
    singular
        ``(B, N)`` bool, agents whose feedback linearization hit the singularity guard.
    saturated_steps
        ``(B, N)`` int, RK stages in which an agent's input was clipped by the limits.
    """

    def __init__(
        self,
        networks: TransportNetwork | Sequence[TransportNetwork],
        config: SimConfig | None = None,
        *,
        altitude: float = 10.0,
        initial_state: np.ndarray | None = None,
        reference_fn: Callable[[np.ndarray, float], np.ndarray] | None = None,
        world: WorldConfig | None = None,
        world_rngs: Sequence[np.random.Generator] | None = None,
        zones: Sequence[TargetZone] | None = None,
    ) -> None:
        nets = [networks] if isinstance(networks, TransportNetwork) else list(networks)
        if not nets:
            raise ValueError("networks must hold at least one TransportNetwork")
        self.config = config or SimConfig()
        self.reference = SwarmReference(nets, altitude)
        self.reference_fn = reference_fn or self.reference
        self.n_envs, self.n_agents = self.reference.n_envs, self.reference.n_agents
        self._gains = self.config.gains
        self._params = self.config.params
        n_total = self.n_envs * self.n_agents
        self._x = np.empty((STATE_DIM, n_total))
        if initial_state is None:
            self._x[:] = hover_state(self.reference.initial.T, self._params).T
        else:
            init = np.asarray(initial_state, dtype=np.float64)
            expected = (self.n_envs, self.n_agents, STATE_DIM)
            if init.shape != expected:
                raise ValueError(f"initial_state must be {expected}, got {init.shape}")
            if not np.all(np.isfinite(init)):
                raise ValueError("initial_state must be finite")
            self._x[:] = init.reshape(n_total, STATE_DIM).T
        self.t = 0.0
        # bumped by every method that changes what desired_positions() returns
        self._revision = 0
        self._desired_cache: tuple[tuple[Any, ...], np.ndarray] | None = None
        self.singular = np.zeros((self.n_envs, self.n_agents), dtype=bool)
        self.saturated_steps = np.zeros((self.n_envs, self.n_agents), dtype=np.int64)
        self._k = [np.empty_like(self._x) for _ in range(4)]
        self._stage = np.empty_like(self._x)
        self._desired = np.empty((3, n_total))
        self._override = np.zeros(n_total, dtype=bool)  # agents driven by set_overrides
        self._override_desired = np.zeros((3, n_total))
        self._stale = np.zeros(n_total, dtype=bool)  # agents whose broadcast is frozen
        self._broadcast = np.zeros((3, n_total))
        self._seen = np.empty((3, n_total))
        self._shifted = np.empty((3, n_total))  # desired + measurement/observer shift
        self._any_override = False  # cached mask.any(): checked at every RK stage
        self._retired = np.zeros(n_total, dtype=bool)  # crashed agents, no longer integrated
        self._any_retired = False
        self._env_index = np.repeat(np.arange(self.n_envs), self.n_agents)
        self._safety = (
            PredictiveSeparation(
                self.config.safety_distance,
                self.config.lam,
                near_horizon=self.config.safety_near_horizon,
            )
            if self.config.safety_distance > 0
            else None
        )
        self._safety_correction: np.ndarray | None = None
        self._safety_next = -np.inf
        self._safety_zones = self._zones_kept(zones) if self._safety is not None else None
        self._any_stale = False
        # Re-planning blends (see blend_from): anchor, per-column start time, active columns.
        self._blend_anchor = np.zeros((3, n_total))
        self._blend_start = np.full(n_total, -np.inf)
        self._blend_columns = np.zeros(0, dtype=np.int64)
        self._blend_duration = 0.0
        self.last_held: np.ndarray | None = None  # (3, B·N) desired held over the last period
        self._setup_world(world, world_rngs)

    # The imperfect world (core/world.py) -------------------------------------------------
    def _setup_world(
        self, world: WorldConfig | None, rngs: Sequence[np.random.Generator] | None
    ) -> None:
        self.world = world if world is not None and not world.ideal else None
        self._wind: WindField | None = None
        self._comms: CommsChannel | None = None
        self._sensing = None
        self._wind_velocity: np.ndarray | None = None
        self._measure_error: np.ndarray | None = None  # (3, B·N) position error this period
        self._desired_shift: np.ndarray | None = None  # the sum of the two below
        self._sensing_shift: np.ndarray | None = None  # −(n_p + k3/k4 n_v)
        self._observer_shift: np.ndarray | None = None  # −(k2/k4) â
        self._velocity_error: np.ndarray | None = None
        self._setup_observer()
        self._actuators = None if self.world is None else self.world.actuators
        if self.world is None:
            return
        if self._actuators is not None:
            g = self._params.g
            self._thrust_low = self._actuators.thrust_min * g
            self._thrust_high = self._actuators.thrust_max * g
            self._tilt = np.deg2rad(self._actuators.max_tilt)
        if rngs is None:
            rngs = [np.random.default_rng(b) for b in range(self.n_envs)]
        if len(rngs) != self.n_envs:
            raise ValueError(f"world_rngs must hold {self.n_envs} generators, got {len(rngs)}")
        wind_rngs, sensing_rngs, comms_rngs = zip(*(rng.spawn(3) for rng in rngs), strict=True)
        period = self.config.period
        if self.world.wind is not None:
            self._wind = WindField(
                self.world.wind, list(wind_rngs), self.n_agents, period, self._x[POS]
            )
            self._wind_velocity = self._wind.velocity(self._x[POS])
        if self.world.sensing.active:
            self._sensing = self.world.sensing
            self._sensing_draws = BlockDraws(list(sensing_rngs), (3, 3, self.n_agents))
            self._bias = np.zeros((3, self._x.shape[1]))
            self._draw_measurement()
        if self.world.comms.active:
            latency = self.world.comms.latency_periods(period)
            self._comms_links_of_swarm()
            self._comms = CommsChannel(
                self.world.comms,
                list(comms_rngs),
                (self.reference.dim + 1) * self.n_agents,
                latency,
                self._link_values(),
                link_order=self._slot_major,
            )
            self._received = self._comms.received

    def _comms_links_of_swarm(self) -> None:
        # The channel draws per swarm, a swarm's links contiguous (swarm-major); the
        # reference's links are slot-major ((n+1) × B·N): the draws are taken in that order.
        slots, n_total = self.reference.dim + 1, self._x.shape[1]
        index = np.arange(slots * n_total).reshape(slots, self.n_envs, self.n_agents)
        swarm_major = index.transpose(1, 0, 2).ravel()  # swarm-major position -> link
        self._slot_major = np.argsort(swarm_major)  # link -> swarm-major position

    def _link_values(self) -> np.ndarray:
        """What every link would carry now (slot-major): the mentors' measured positions."""
        return self.reference.links(self._seen_positions(self._x))

    def _draw_measurement(self) -> None:
        sensing = self._sensing
        assert sensing is not None
        # (B, 3 kinds, 3 axes, N) -> (kinds, axes, B·N)
        noise = np.moveaxis(self._sensing_draws.next(), 0, 2).reshape(3, 3, -1)
        error = self._bias + sensing.position_noise * noise[0]
        velocity_error = sensing.velocity_noise * noise[1]
        self._bias += sensing.bias_walk * np.sqrt(self.config.period) * noise[2]
        self._measure_error = error
        self._velocity_error = velocity_error
        self._sensing_shift = -(error + (self._gains.k3 / self._gains.k4) * velocity_error)
        self._combine_shifts()

    def _combine_shifts(self) -> None:
        """The desired-position shift of the tracking law: measurement errors, observer."""
        parts = [p for p in (self._sensing_shift, self._observer_shift) if p is not None]
        self._desired_shift = None if not parts else parts[0] if len(parts) == 1 else sum(parts)

    def _world_period(self) -> None:
        """Draw this control period's wind, measurement errors and deliveries."""
        if self._wind is not None:
            self._wind_velocity = self._wind.velocity(self._x[POS])
        if self._comms is not None:
            self._received = self._comms.deliver(self._link_values())

    def _world_after_period(self) -> None:
        if self._wind is not None:
            self._wind.advance()
        if self._sensing is not None:
            self._draw_measurement()

    def _setup_observer(self) -> None:
        tau = self.config.disturbance_observer
        self._observer_on = tau > 0
        if not self._observer_on:
            return
        n_total = self._x.shape[1]
        self._disturbance = np.zeros((3, n_total))  # â (m/s²)
        self._model_accel = [np.zeros((3, n_total)) for _ in range(4)]  # per RK stage
        self._model_dv = np.zeros((3, n_total))  # Δv the thrust model predicts this period
        self._observer_shift = np.zeros((3, n_total))

    def _measured_velocity(self) -> np.ndarray:
        v = self._x[VEL]
        return v + self._velocity_error if self._velocity_error is not None else v.copy()

    def _observe_period(self, start_velocity: np.ndarray) -> None:
        """â ← â + (T/τ)(Δv_measured / T − Δv_model / T − â); the shift −(k2/k4) â."""
        period = self.config.period
        innovation = (self._measured_velocity() - start_velocity - self._model_dv) / period
        innovation -= self._disturbance
        self._disturbance += (period / self.config.disturbance_observer) * innovation
        np.multiply(self._disturbance, -self._gains.k2 / self._gains.k4, out=self._observer_shift)
        self._model_dv.fill(0.0)
        self._combine_shifts()

    def disturbance_estimate(self) -> np.ndarray:
        """``(B, N, 3)`` the observer's acceleration-disturbance estimate â (m/s²); zeros off."""
        if not self._observer_on:
            return np.zeros((self.n_envs, self.n_agents, 3))
        return self._disturbance.T.reshape(self.n_envs, self.n_agents, 3).copy()

    def _limit_inputs(self, x: np.ndarray, out: np.ndarray) -> None:
        """Clip u1 (thrust), u2, u3 (roll, pitch) to critically damped walls at the bounds."""
        bounds = self._actuators
        assert bounds is not None
        omega = bounds.wall_rate
        clipped = np.zeros(x.shape[1], dtype=bool)
        scale = self._params.thrust_scale
        for row, state, rate, low, high in (
            (13, THRUST, THRUST_RATE, self._thrust_low, self._thrust_high),
            (9, 6, 9, -self._tilt, self._tilt),
            (10, 7, 10, -self._tilt, self._tilt),
        ):
            value, speed = x[state], x[rate]
            if row == 13 and scale != 1.0:
                value, speed = value * scale, speed * scale
            upper = -2.0 * omega * speed - omega**2 * (value - high)
            lower = -2.0 * omega * speed - omega**2 * (value - low)
            wanted = out[row] * scale if row == 13 and scale != 1.0 else out[row]
            limited = np.minimum(np.maximum(wanted, lower), upper)
            changed = limited != wanted
            if changed.any():
                clipped |= changed
                out[row] = limited / scale if row == 13 and scale != 1.0 else limited
        if clipped.any():
            self.saturated_steps += clipped.reshape(self.n_envs, self.n_agents)

    def wind_velocity(self) -> np.ndarray:
        """``(B, N, 3)`` wind at every agent this period (m/s); zeros in still air."""
        if self._wind_velocity is None:
            return np.zeros((self.n_envs, self.n_agents, 3))
        return self._wind_velocity.T.reshape(self.n_envs, self.n_agents, 3).copy()

    def measurement_error(self) -> np.ndarray:
        """``(B, N, 3)`` position measurement error this period (m); zeros when exact."""
        if self._measure_error is None:
            return np.zeros((self.n_envs, self.n_agents, 3))
        return self._measure_error.T.reshape(self.n_envs, self.n_agents, 3).copy()

    def broadcast_age(self) -> np.ndarray:
        """``(B, N, n+1)`` control periods since each mentor's broadcast a mentee holds was sent.

        Zeros with the ideal channel; source agents (no mentors) read 0.
        """
        slots = self.reference.dim + 1
        if self._comms is None:
            return np.zeros((self.n_envs, self.n_agents, slots), dtype=np.int64)
        age = self._comms.age().reshape(slots, self.n_envs, self.n_agents)
        age = age.transpose(1, 2, 0).copy()
        virtual = self.reference.virtual_links.reshape(slots, self.n_envs, self.n_agents)
        age[virtual.transpose(1, 2, 0)] = 0
        return age

    # World-side control of individual agents (faults, scripted agents) --------------------
    def set_overrides(self, mask: np.ndarray, desired: np.ndarray | None = None) -> None:
        """Drive the agents in ``mask (B, N)`` to ``desired (B, N, 3)`` instead of the reference.

        The override replaces the reference of those agents at every stage until changed;
        pass an all-False mask to clear it.

        Raises
        ------
        ValueError
            On wrong shapes or non-finite desired positions of masked agents.
        """
        self._revision += 1
        flat = np.asarray(mask, dtype=bool).reshape(-1)
        if flat.size != self._override.size:
            raise ValueError(f"mask must be {(self.n_envs, self.n_agents)}, got {np.shape(mask)}")
        if flat.any():
            if desired is None:
                raise ValueError("desired is required where mask is True")
            arr = np.asarray(desired, dtype=np.float64).reshape(-1, 3).T
            if arr.shape != self._override_desired.shape:
                raise ValueError(f"desired must be {(self.n_envs, self.n_agents, 3)}")
            if not np.all(np.isfinite(arr[:, flat])):
                raise ValueError("desired positions of overridden agents must be finite")
            self._override_desired[:, flat] = arr[:, flat]
        self._override[:] = flat
        self._any_override = bool(flat.any())

    def set_broadcast(self, mask: np.ndarray, positions: np.ndarray | None = None) -> None:
        """Freeze what mentees see of the agents in ``mask (B, N)`` at ``positions (B, N, 3)``.

        Models an agent that stops broadcasting ("silent"): its mentees keep using the last
        broadcast position in their reference. An all-False mask restores live positions.
        """
        self._revision += 1
        flat = np.asarray(mask, dtype=bool).reshape(-1)
        if flat.size != self._stale.size:
            raise ValueError(f"mask must be {(self.n_envs, self.n_agents)}, got {np.shape(mask)}")
        if flat.any():
            arr = np.asarray(positions, dtype=np.float64).reshape(-1, 3).T
            self._broadcast[:, flat] = arr[:, flat]
        self._stale[:] = flat
        self._any_stale = bool(flat.any())

    def blend_from(self, mask: np.ndarray, anchor: np.ndarray, duration: float) -> None:
        """Blend the reference of the agents in ``mask (B, N)`` in from ``anchor (B, N, 3)``.

        From now (``t_d``) until ``t_d + duration`` those agents track
        ``(1 − σ) a + σ r(t)``, with ``r`` the (new) network reference, ``a`` the anchor and
        ``σ`` the quintic ramp 10τ³ − 15τ⁴ + 6τ⁵ of ``τ = (t − t_d)/duration``: the anchor acts
        as one more virtual mentor whose weight ``1 − σ`` falls smoothly from 1 to 0, so the
        weights stay non-negative and sum to one and a desired position equal to the anchor at
        ``t_d`` is continuous in time. Used when the DNN is rebuilt mid-flight.

        Raises
        ------
        ValueError
            On wrong shapes, a non-finite anchor or a non-positive duration.
        """
        self._revision += 1
        flat = np.asarray(mask, dtype=bool).reshape(-1)
        if flat.size != self._x.shape[1]:
            raise ValueError(f"mask must be {(self.n_envs, self.n_agents)}, got {np.shape(mask)}")
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be finite and > 0 s, got {duration!r}")
        arr = np.asarray(anchor, dtype=np.float64).reshape(-1, 3).T
        if arr.shape != self._blend_anchor.shape or not np.all(np.isfinite(arr[:, flat])):
            raise ValueError(f"anchor must be a finite {(self.n_envs, self.n_agents, 3)} array")
        self._blend_anchor[:, flat] = arr[:, flat]
        self._blend_start[flat] = self.t
        self._blend_duration = float(duration)
        self._blend_columns = np.union1d(self._blend_columns, np.flatnonzero(flat))

    def _blend(self, desired: np.ndarray, t: float) -> None:
        """Apply the active re-planning blends to ``desired (3, B·N)`` in place."""
        cols = self._blend_columns
        tau = np.clip((t - self._blend_start[cols]) / self._blend_duration, 0.0, 1.0)
        if t >= self._blend_start[cols].max() + self._blend_duration:
            self._blend_columns = np.zeros(0, dtype=np.int64)  # every blend has ended
            return
        sigma = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
        anchor = self._blend_anchor[:, cols]
        desired[:, cols] = anchor + sigma * (desired[:, cols] - anchor)

    def override_mask(self) -> np.ndarray:
        """``(B, N)`` bool copy: agents currently driven by :meth:`set_overrides`."""
        return self._override.reshape(self.n_envs, self.n_agents).copy()

    def override_targets(self) -> np.ndarray:
        """``(B, N, 3)`` copy of the override desired positions (meaningful where masked)."""
        return self._override_desired.T.reshape(self.n_envs, self.n_agents, 3).copy()

    def broadcast_mask(self) -> np.ndarray:
        """``(B, N)`` bool copy: agents whose broadcast is frozen by :meth:`set_broadcast`."""
        return self._stale.reshape(self.n_envs, self.n_agents).copy()

    def broadcast_positions(self) -> np.ndarray:
        """``(B, N, 3)`` copy of the frozen broadcast positions (meaningful where masked)."""
        return self._broadcast.T.reshape(self.n_envs, self.n_agents, 3).copy()

    def retire(self, mask: np.ndarray) -> None:
        """Stop integrating the agents in ``mask (B, N)`` (and those retired before): they stay put.

        For agents that reached the ground (:class:`~swarm_cover_env.core.episode.Episode`
        retires them): they lie where they hit it. Integrating them on would serve nothing
        and can overflow: below the ground the tracking law keeps commanding an agent dragged
        down by a crashed mentor, tipped over, where M1 is nearly singular.

        Raises
        ------
        ValueError
            If the mask has the wrong size.
        """
        self._revision += 1
        self._retired |= self._agent_mask(mask)
        self._any_retired = bool(self._retired.any())

    def _agent_mask(self, mask: np.ndarray) -> np.ndarray:
        """A ``(B, N)`` agent mask as ``(B·N,)`` bool; ValueError on another size."""
        flat = np.asarray(mask, dtype=bool).reshape(-1)
        if flat.size != self._x.shape[1]:
            raise ValueError(f"mask must be {(self.n_envs, self.n_agents)}, got {np.shape(mask)}")
        return flat

    @property
    def retired(self) -> np.ndarray:
        """``(B, N)`` bool copy: the agents :meth:`retire` stopped."""
        return self._retired.reshape(self.n_envs, self.n_agents).copy()

    def cut_thrust(self, mask: np.ndarray) -> None:
        """Set thrust p and its rate ṗ to zero for the agents in ``mask (B, N)``: they fall.

        Raises
        ------
        ValueError
            If the mask has the wrong size.
        """
        self._revision += 1
        flat = self._agent_mask(mask)
        self._x[THRUST, flat] = 0.0
        self._x[THRUST_RATE, flat] = 0.0

    def set_networks(self, networks: Sequence[TransportNetwork]) -> None:
        """Replace the DNN of every env (same N), e.g. when faults become known mid-flight."""
        self._revision += 1
        reference = SwarmReference(list(networks), self.reference.altitude)
        if (reference.n_envs, reference.n_agents) != (self.n_envs, self.n_agents):
            raise ValueError("set_networks needs the same number of envs and agents")
        if self.reference_fn is self.reference:
            self.reference_fn = reference
        self.reference = reference
        if self._safety is not None:
            self._safety.reset()
            self._safety_correction = None
        if self._comms is not None:
            # the new network's links start from what each mentor broadcasts now
            self._comms.reset_links(self._link_values())
            self._received = self._comms.received

    # State views ---------------------------------------------------------------------
    @property
    def revision(self) -> int:
        """A counter bumped by every method that changes the simulation.

        The state, time, overrides, broadcasts, blends or networks: what is derived from them
        may be kept while the counter is unchanged.
        """
        return self._revision

    @property
    def state(self) -> np.ndarray:
        """``(B, N, 14)`` read-only view of the state (it changes through the methods only)."""
        view = self._x.T.reshape(self.n_envs, self.n_agents, STATE_DIM)
        view.flags.writeable = False
        return view

    def measured_state(self) -> np.ndarray:
        """``(B, N, 14)`` the state as the agents measure it: position and velocity errors added.

        A copy; the state itself when the sensing model is off (the ideal world), which the
        caller must not change. The thrust and attitude states are the agent's own and exact.
        """
        if self._measure_error is None:
            return self.state
        x = self._x.copy()
        x[POS] += self._measure_error
        if self._velocity_error is not None:
            x[VEL] += self._velocity_error
        return x.T.reshape(self.n_envs, self.n_agents, STATE_DIM)

    def measured_positions(self) -> np.ndarray:
        """``(B, N, 3)`` positions as the agents measure them (m): a copy, exact when ideal."""
        seen = self._x[POS] if self._measure_error is None else self._x[POS] + self._measure_error
        return seen.T.reshape(self.n_envs, self.n_agents, 3).copy()

    @property
    def positions(self) -> np.ndarray:
        """``(B, N, 3)`` copy of the positions (m)."""
        return self._x[POS].T.reshape(self.n_envs, self.n_agents, 3).copy()

    @property
    def velocities(self) -> np.ndarray:
        """``(B, N, 3)`` copy of the velocities (m/s)."""
        return self._x[VEL].T.reshape(self.n_envs, self.n_agents, 3).copy()

    def setpoints(self, t: float | None = None) -> np.ndarray:
        """``(B, N, 3)`` ideal set points s(t) of every env (z = h in planar missions)."""
        t = self.t if t is None else t
        out = np.empty((self.n_envs, self.n_agents, 3))
        dim = self.reference.dim
        for env, net in enumerate(self.reference.networks):
            out[env, :, :dim] = net.setpoints(t)
        if dim == 2:
            out[..., 2] = self.reference.altitude
        return out

    # Integration ---------------------------------------------------------------------
    def _rates(self, x: np.ndarray, t: float, held: np.ndarray | None, out: np.ndarray) -> None:
        desired = held if held is not None else self._reference_now(x, t, stage=True)
        if self._desired_shift is not None:
            # measured, not true, position and velocity in the tracking law (core/world.py)
            desired = np.add(desired, self._desired_shift, out=self._shifted)
        _, bad, saturated, _ = closed_loop_rates(
            x,
            desired,
            self._gains,
            self._params,
            singular=self.config.singular,
            out=out,
            inputs=False,
        )
        if self._observer_on:
            self._model_accel[self._stage_index][:] = out[3:6]
        if self._wind_velocity is not None:
            out[3:6] += self.world.wind.drag * (self._wind_velocity - x[3:6])  # type: ignore[union-attr]
        if self._actuators is not None:
            self._limit_inputs(x, out)
        if bad.any():
            self.singular |= bad.reshape(self.n_envs, self.n_agents)
        if saturated is not None:
            self.saturated_steps += saturated.reshape(self.n_envs, self.n_agents)

    def _seen_positions(self, x: np.ndarray) -> np.ndarray:
        """``(3, B·N)`` positions as broadcast: stale ones substituted (a shared buffer)."""
        seen = x[POS]
        if self._measure_error is not None:
            seen = np.add(seen, self._measure_error, out=self._seen)
        if self._any_stale:
            if seen is not self._seen:
                np.copyto(self._seen, seen)
                seen = self._seen
            seen[:, self._stale] = self._broadcast[:, self._stale]
        return seen

    def _network_reference(self, x: np.ndarray, t: float, out: np.ndarray | None) -> np.ndarray:
        """Reference ``(3, B·N)`` on the broadcast positions, re-planning blends applied."""
        seen = self._seen_positions(x)
        if self.reference_fn is self.reference:
            received = self._received if self._comms is not None else None
            desired = self.reference(seen, t, self._desired if out is None else out, received)
        else:
            desired = np.array(self.reference_fn(seen, t), dtype=np.float64)
        if len(self._blend_columns):
            self._blend(desired, t)
        return desired

    def _reference_now(
        self,
        x: np.ndarray,
        t: float,
        out: np.ndarray | None = None,
        *,
        stage: bool = False,
        peek: bool = False,
    ) -> np.ndarray:
        """Reference ``(3, B·N)`` seen by the agents: stale broadcasts in, overrides applied."""
        desired = self._network_reference(x, t, out)
        return self._apply_overrides(desired, x, t, stage=stage, peek=peek)

    def network_desired(self) -> np.ndarray:
        """``(B, N, 3)`` what the network asks of every agent now, overrides not applied.

        The reference on the broadcast positions (stale ones included) with re-planning blends,
        before overrides and the safety filter: what the mentees of an agent expect it to track.
        """
        out = self._network_reference(self._x, self.t, np.empty((3, self._x.shape[1])))
        return out.T.reshape(self.n_envs, self.n_agents, 3).copy()

    def broadcast(self) -> np.ndarray:
        """``(B, N, 3)`` positions as the agents broadcast them (stale where frozen)."""
        seen = self._seen_positions(self._x)
        return seen.T.reshape(self.n_envs, self.n_agents, 3).copy()

    def desired_positions(self) -> np.ndarray:
        """``(B, N, 3)`` desired positions the agents would track now, time not advanced.

        The configured reference with stale broadcasts and overrides applied, before the
        safety filter (which :meth:`step` applies to whatever desired positions it is given).
        Kept until one of the simulator's methods changes what it depends on (state, time,
        overrides, broadcasts, blends, networks), so asking again costs a copy; a copy is
        returned each time.
        """
        key = (self._revision, self.t, self.reference_fn, self.reference)
        cached = self._desired_cache
        if cached is None or any(
            a is not b and a != b for a, b in zip(cached[0], key, strict=True)
        ):
            held = self._reference_now(
                self._x, self.t, out=np.empty((3, self._x.shape[1])), peek=True
            )
            cached = (key, held.T.reshape(self.n_envs, self.n_agents, 3).copy())
            # an env step asks for it before the physics and again after (infos, observation)
            self._desired_cache = cached
        return cached[1].copy()

    def _apply_overrides(
        self,
        desired: np.ndarray,
        x: np.ndarray | None = None,
        t: float | None = None,
        *,
        stage: bool = False,
        peek: bool = False,
    ) -> np.ndarray:
        """Overrides, then (with ``safety_distance > 0``) the predictive separation filter.

        At RK stages (``stage``, "exact" mode) the filter's correction is recomputed once per
        :data:`SAFETY_PERIOD` and held in between (the filter costs k-d tree sweeps). A
        ``peek`` (``desired_positions``: what the reference asks, before the world's filter)
        skips the filter and leaves its memory untouched.
        """
        if self._any_override:
            desired[:, self._override] = self._override_desired[:, self._override]
        if self._safety is not None and not peek:
            t = self.t if t is None else t
            if stage and self._safety_correction is not None and t < self._safety_next:
                desired += self._safety_correction
                return desired
            # Planar missions keep their common altitude: separation in the horizontal plane.
            axes = self.reference.dim
            chain = tuple(
                c[:, :axes] for c in chain_state((self._x if x is None else x).T, self._params)
            )
            fixed = self._override if self._any_override else None
            filtered = desired.copy()
            filtered[:axes] = self._safety(
                desired[:axes].T, chain, self._env_index, fixed, t, priority=self.reference.priority
            ).T
            if self._safety_zones is not None:
                filtered[:axes] = self._kept_in_zone(desired[:axes], filtered[:axes])
            if stage:
                self._safety_correction = filtered - desired
                self._safety_next = t + SAFETY_PERIOD - 1e-9
            desired[:] = filtered
        return desired

    def _zones_kept(
        self, zones: Sequence[TargetZone] | None
    ) -> list[tuple[TargetZone, np.ndarray]] | None:
        """The zone groups for ``safety_in_zone``: ``[(zone, flat agent columns), ...]``."""
        if not self.config.safety_in_zone:
            return None
        if zones is None:
            raise ValueError("SimConfig.safety_in_zone needs the swarms' zones: pass zones=[...]")
        zones = list(zones)
        if len(zones) != self.n_envs:
            raise ValueError(
                f"zones must hold one zone per swarm ({self.n_envs}), got {len(zones)}"
            )
        for k, zone in enumerate(zones):
            if zone.dim != self.reference.dim:
                raise ValueError(
                    f"zones[{k}] is {zone.dim}D, the missions are {self.reference.dim}D"
                )
        columns = np.arange(self.n_envs * self.n_agents).reshape(self.n_envs, self.n_agents)
        return [(zone, columns[swarms].ravel()) for zone, swarms in zone_groups(zones)]

    def _kept_in_zone(self, before: np.ndarray, after: np.ndarray) -> np.ndarray:
        """``(n, K)`` filtered positions, pushes out of the zone shortened to stay in it.

        Only desired positions that were in their zone before the filter are held back: the
        largest share of the push found by :data:`ZONE_BISECTIONS` halvings that keeps the
        position in the zone (0 keeps the position as it was).
        """
        out = after.copy()
        for zone, cols in self._safety_zones or ():
            start, end = before[:, cols].T, after[:, cols].T
            leaving = zone.contains(start) & ~zone.contains(end)
            if not leaving.any():
                continue
            rows = cols[leaving]
            start, push = start[leaving], end[leaving] - start[leaving]
            low, high = np.zeros(len(rows)), np.ones(len(rows))
            for _ in range(ZONE_BISECTIONS):
                middle = 0.5 * (low + high)
                inside = zone.contains(start + middle[:, None] * push)
                low, high = np.where(inside, middle, low), np.where(inside, high, middle)
            out[:, rows] = (start + low[:, None] * push).T
        return out

    def _rk4(self, dt: float, held: np.ndarray | None) -> None:
        x, (k1, k2, k3, k4), stage, t = self._x, self._k, self._stage, self.t
        fused = rk4_stage_kernel()
        self._stage_index = 0
        self._rates(x, t, held, k1)
        self._hold_retired(k1)
        _stage_point(fused, x, k1, 0.5 * dt, stage)
        self._stage_index = 1
        self._rates(stage, t + 0.5 * dt, held, k2)
        self._hold_retired(k2)
        _stage_point(fused, x, k2, 0.5 * dt, stage)
        self._stage_index = 2
        self._rates(stage, t + 0.5 * dt, held, k3)
        self._hold_retired(k3)
        _stage_point(fused, x, k3, dt, stage)
        self._stage_index = 3
        self._rates(stage, t + dt, held, k4)
        self._hold_retired(k4)
        if self._observer_on:
            # the velocity change the thrust model accounts for, with RK4's own weights
            a1, a2, a3, a4 = self._model_accel
            self._model_dv += (dt / 6.0) * (a1 + 2.0 * (a2 + a3) + a4)
        if fused is not None:
            fused[1](x, k1, k2, k3, k4, dt)
            return
        k2 += k3
        k2 *= 2.0
        k1 += k2
        k1 += k4
        k1 *= dt / 6.0
        x += k1

    def _hold_retired(self, rates: np.ndarray) -> None:
        """Zero the ``(14, B·N)`` rates of retired agents: every RK stage keeps their state."""
        if self._any_retired:
            rates[:, self._retired] = 0.0

    def step(self, desired: np.ndarray | None = None) -> None:
        """Advance one control period.

        Parameters
        ----------
        desired
            None: the configured reference (DNN by default; every RK stage in "exact" mode,
            once per period in "hold" mode). Otherwise ``(B, N, 3)`` desired positions held
            over the period (any policy). Agents under :meth:`set_overrides` follow their
            override either way.

        Raises
        ------
        ValueError
            If ``desired`` has the wrong shape or is not finite.
        FloatingPointError
            If the state became non-finite (the agents are named).
        SingularControlError
            With ``singular="raise"`` when the linearization is singular.
        """
        self._revision += 1
        dt = self.config.dt
        held: np.ndarray | None = None
        if self.world is not None:
            self._world_period()
        if desired is not None:
            arr = as_finite_array(desired, "desired")
            if arr.shape != (self.n_envs, self.n_agents, 3):
                raise ValueError(
                    f"desired must be {(self.n_envs, self.n_agents, 3)}, got {arr.shape}"
                )
            held = self._apply_overrides(np.ascontiguousarray(arr.reshape(-1, 3).T))
        elif self.config.reference == "hold":
            held = self._reference_now(self._x, self.t, out=np.empty((3, self._x.shape[1])))
        self.last_held = held
        start_velocity = self._measured_velocity() if self._observer_on else None
        for _ in range(self.config.substeps):
            self._rk4(dt, held)
            self.t += dt
        if self.world is not None:
            self._world_after_period()
        if start_velocity is not None:
            self._observe_period(start_velocity)
        if not np.all(np.isfinite(self._x)):
            cols = np.flatnonzero(~np.all(np.isfinite(self._x), axis=0))
            raise FloatingPointError(
                f"state became non-finite for flat agent indices {cols[:10].tolist()} at "
                f"t = {self.t:.3f} s"
            )

    def run(
        self,
        duration: float,
        record_every: float = 0.1,
        *,
        after_step: Callable[[], None] | None = None,
        desired: Callable[[], np.ndarray] | None = None,
    ) -> Trajectory:
        """Simulate ``duration`` seconds from the current time on the configured reference.

        Parameters
        ----------
        duration
            Seconds to simulate, > 0 and a whole number of control periods.
        record_every
            Recording interval (s), rounded to whole control periods (at least one); the
            first frame is the current state, the last the final one.
        after_step
            Called after every control period (the episode engine advances faults there).
        desired
            If given, called at the start of every control period for the ``(B, N, 3)``
            desired positions held over it (the episode's rejoin rule); else the configured
            reference.

        Returns
        -------
        Trajectory

        Raises
        ------
        ValueError
            If ``duration`` is not positive and finite or not a whole number of control
            periods, or ``record_every`` is not positive.
        """
        period = self.config.period
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be finite and > 0 s, got {duration!r}")
        if not (np.isfinite(record_every) and record_every > 0):
            raise ValueError(f"record_every must be finite and > 0 s, got {record_every!r}")
        steps = round(duration / period)
        if steps < 1 or abs(steps * period - duration) > 1e-9 * max(1.0, duration):
            raise ValueError(
                f"duration {duration:g} s is not a whole number of control periods of "
                f"{period:g} s (nearest: {max(steps, 1) * period:g} s)"
            )
        stride = max(1, round(record_every / period))
        times, pos, vel, sps = [], [], [], []

        def record() -> None:
            times.append(self.t)
            pos.append(self.positions)
            vel.append(self.velocities)
            sps.append(self.setpoints())

        record()
        for k in range(1, steps + 1):
            self.step(None if desired is None else desired())
            if after_step is not None:
                after_step()
            if k % stride == 0 or k == steps:
                record()
        return Trajectory(np.array(times), np.stack(pos), np.stack(vel), np.stack(sps))
