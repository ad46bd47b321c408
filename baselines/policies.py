"""Scripted policies on the array front: B swarms at once, and the PettingZoo env through them.

Every policy here implements the array protocol :class:`ArrayPolicy`: ``reset_batch(batch,
seeds)`` with a :class:`~swarm_cover_env.batch.SwarmBatch` already reset, and
``act_batch(observations (B, N, D), infos) -> actions (B, N, n)`` with ``infos`` the engine's
arrays (:func:`~swarm_cover_env.batch.batch_infos`: the ``controlled`` and ``alive`` masks,
roles, faults, flags and the DNN's ``reference_action``). Nothing loops over agents. The same
objects also implement the per-agent :class:`Policy` protocol of the PettingZoo env
(``reset(env, seed)``, ``act(obs_dict, infos_dict)``) through :class:`PerAgentFront`, which runs
the array code with B = 1; user policies that only speak dicts keep working there (the harness
flies them one seed at a time).

A policy may carry ``env_overrides``: EnvConfig fields the world it acts in must have (the
DNN variants below change how the world drives the leaders and filters desired positions); the
harness builds the env with them, on the same formations, seeds and faults. Every policy uses
only the engine's public API (scenarios, positions, masks,
:meth:`~swarm_cover_env.batch.SwarmBatch.action_for_desired`); positions are commanded
through the env's action mode, so the same policy works with ``offset``, ``residual`` and
``absolute`` actions.

=============  ================================================================================
name           policy
=============  ================================================================================
dnn            the paper's DNN transport: ``infos[agent]["reference_action"]``
dnn-zone       the DNN with flying leaders (``leaders="zone"``): every agent ends in conv(D)
dnn-safe       the DNN with final positions spread to 1 m and the flight-time safety filter
dnn-zone-safe  both
dnn-zone-      dnn-zone-safe in a world whose reference returns stranded agents: after t_f, a
safe-return    set point the DNN leaves outside the zone flies to D at 4 m/s (rejoin_speed)
dnn-centroid   the DNN with the other reading of an empty D_i (p_i = centroid of its mentors)
dnn-lloyd      a local teacher: the DNN's desired position plus a Lloyd step toward the
               centroid of the agent's Voronoi cell of D, clipped to ±2 m per axis
dnn-lloyd-     dnn-lloyd, and after t_f an agent whose DNN desired position is outside the zone
rejoin         (a mentor stopped or lost) flies toward the nearest point of D at 4 m/s
dnn-zone-      dnn-lloyd-rejoin in dnn-zone-safe's world (flying leaders, spread, safety
safe-rejoin    filter): the teacher of the zone-safe learned models
dnn-cvt-       dnn-lloyd-rejoin with the Lloyd step measured from the DNN's set point and
rejoin         clipped to ±8 m: the agent settles on its Voronoi centroid, not halfway to it
dnn-zone-      dnn-cvt-rejoin in dnn-zone-safe-return's world (flying leaders, spread, safety
safe-cvt       filter, rejoin rule), where the zone-return learned models fly
lloyd          Lloyd/CVT coverage: each controlled agent tracks the centroid of its Voronoi
               cell of the target samples (cells from all live agents; leaders hold)
assignment     optimal-transport style: k-means goals, optimal assignment, minimum-jerk paths
hover          every agent holds its initial position
random         uniform random actions (seeded)
=============  ================================================================================
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.optimize import linear_sum_assignment

from swarm_cover_env.batch import SwarmBatch, batch_infos
from swarm_cover_env.core.rejoin import REJOIN_SPEED, RejoinRule
from swarm_cover_env.core.transport import TransportNetwork, build_network, quintic
from swarm_cover_env.env import SwarmCoverEnv

__all__ = [
    "POLICIES",
    "ArrayPolicy",
    "AssignmentPolicy",
    "DNNCVTRejoinPolicy",
    "DNNCVTTargetsPolicy",
    "DNNCentroidPolicy",
    "DNNLloydPolicy",
    "DNNLloydRejoinPolicy",
    "DNNPolicy",
    "DNNSafePolicy",
    "DNNZonePolicy",
    "DNNZoneSafeCVTPolicy",
    "DNNZoneSafePolicy",
    "DNNZoneSafeRejoinPolicy",
    "DNNZoneSafeReturnPolicy",
    "HoverPolicy",
    "LloydPolicy",
    "PerAgentFront",
    "Policy",
    "RandomPolicy",
    "is_array_policy",
    "make_policy",
]

Actions = dict[str, np.ndarray]


@runtime_checkable
class Policy(Protocol):
    """The per-agent protocol of the PettingZoo env (the harness flies it one seed at a time)."""

    name: str
    description: str

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Prepare for an episode of ``env`` (already reset) with ``seed``."""

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]) -> Actions:
        """Actions of the agents in ``env.agents`` (controlled ones at least)."""


@runtime_checkable
class ArrayPolicy(Protocol):
    """The array protocol: one call acts for B swarms of N agents.

    ``reset_batch(batch, seeds)`` prepares for the episode that ``batch`` (a reset
    :class:`~swarm_cover_env.batch.SwarmBatch`) has just started, swarm b with ``seeds[b]``.
    ``act_batch(observations, infos)`` maps ``(B, N, D)`` float32 observations and the
    engine's info arrays to ``(B, N, n)`` actions in [-1, 1]; rows of agents that are not
    ``infos["controlled"]`` are ignored by the engine.
    """

    name: str
    description: str

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Prepare for the episode ``batch`` has started (``seeds``: one per swarm)."""

    def act_batch(self, observations: np.ndarray, infos: dict[str, np.ndarray]) -> np.ndarray:
        """``(B, N, n)`` actions for ``(B, N, D)`` observations."""


def is_array_policy(policy: Any) -> bool:
    """Whether ``policy`` implements :class:`ArrayPolicy` (else only the per-agent protocol)."""
    return callable(getattr(policy, "reset_batch", None)) and callable(
        getattr(policy, "act_batch", None)
    )


class PerAgentFront:
    """The per-agent :class:`Policy` protocol from the array methods, with B = 1.

    ``reset(env, seed)`` resets the array policy on the PettingZoo env's engine
    (:attr:`SwarmCoverEnv.batch <swarm_cover_env.env.SwarmCoverEnv.batch>`); ``act`` stacks
    the observations (zeros for agents that left), reads the engine's info arrays, and returns
    the actions of the agents in ``env.agents``.
    """

    name = ""
    description = ""

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:  # pragma: no cover
        """The array policy's reset (subclasses)."""
        raise NotImplementedError

    def act_batch(
        self, observations: np.ndarray, infos: dict[str, np.ndarray]
    ) -> np.ndarray:  # pragma: no cover
        """The array policy's actions (subclasses)."""
        raise NotImplementedError

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Reset on ``env``'s engine (B = 1) with ``seed``."""
        self._env = env
        self.reset_batch(env.batch, [int(seed)])

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]) -> Actions:
        """Actions of the agents in ``env.agents``."""
        env = self._env
        stacked = np.zeros((1, env.n_agents, env.obs_dim), dtype=np.float32)
        index = env.agent_index
        for name, row in observations.items():  # the per-agent front: a dict in, a dict out
            stacked[0, index[name]] = row
        actions = self.act_batch(stacked, batch_infos(env.batch))[0]
        return {a: actions[index[a]] for a in env.agents}


class _DesiredPolicy(PerAgentFront):
    """Base class: desired positions ``(B, N, n)`` for every swarm, commanded as actions."""

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Remember the engine; one generator per swarm, seeded with its seed."""
        self.batch = batch
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]

    def desired(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def act_batch(self, observations: np.ndarray, infos: dict[str, np.ndarray]) -> np.ndarray:
        """The actions that command :meth:`desired`."""
        return self.batch.action_for_desired(self.desired())


class DNNPolicy(PerAgentFront):
    """The paper's DNN transport, read from the engine's ``reference_action`` info."""

    name = "dnn"
    description = "DNN transport (Zahed & Rastgoftar), empty D_i -> nearest point to D"

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Nothing to prepare."""

    def act_batch(self, observations: np.ndarray, infos: dict[str, np.ndarray]) -> np.ndarray:
        """The reference actions."""
        return infos["reference_action"]


SEPARATION = 1.0  # m: d_min of the "-safe" variants (the evaluation's safety distance)


class DNNZonePolicy(DNNPolicy):
    """The DNN transport with flying leaders (``EnvConfig.leaders = "zone"``)."""

    name = "dnn-zone"
    description = "DNN transport, leaders fly to the largest affine copy of their polytope in D"
    env_overrides: dict[str, Any] = {"leaders": "zone"}  # noqa: RUF012 - read-only class data


class DNNSafePolicy(DNNPolicy):
    """The DNN transport with spread final positions and the flight-time safety filter."""

    name = "dnn-safe"
    description = "DNN transport, final positions spread to 1 m, predictive safety filter"
    env_overrides: dict[str, Any] = {  # noqa: RUF012 - read-only class data
        "separation": SEPARATION,
        "safety_distance": SEPARATION,
    }


class DNNZoneSafePolicy(DNNPolicy):
    """Flying leaders, spread final positions and the safety filter together."""

    name = "dnn-zone-safe"
    description = "DNN transport, flying leaders, spread to 1 m, predictive safety filter"
    env_overrides: dict[str, Any] = {  # noqa: RUF012 - read-only class data
        "leaders": "zone",
        "separation": SEPARATION,
        "safety_distance": SEPARATION,
    }


class DNNZoneSafeReturnPolicy(DNNPolicy):
    """``dnn-zone-safe`` in a world whose reference applies the rejoin rule (``rejoin_speed``).

    After t_f, the DNN set point of a cooperative agent that lies outside the zone (a mentor
    stopped or crashed, unknown to the DNN) moves toward the nearest sample of D at
    :data:`~swarm_cover_env.core.rejoin.REJOIN_SPEED` (:mod:`swarm_cover_env.core.rejoin`).
    It is the world the ``-zone-return`` learned models correct; unlike
    ``dnn-zone-safe-rejoin`` it takes no Lloyd step.
    """

    name = "dnn-zone-safe-return"
    description = "dnn-zone-safe; after t_f, set points left outside the zone return to D (4 m/s)"
    env_overrides: dict[str, Any] = {  # noqa: RUF012 - read-only class data
        **DNNZoneSafePolicy.env_overrides,
        "rejoin_speed": REJOIN_SPEED,
    }


CVT_SWEEPS = 40  # constrained Lloyd sweeps of dnn-cvt-targets' final positions (settled by ~20)
# The safety filter's distance there (m). At 1 m, tracking lag let 5 of 320 fault-free
# flights of paper-s1/s2 (tuning seeds 7040-7199) bring one pair under 1 m; 1.25 m left none,
# the rates and H_T/H_0 unchanged (also under 10 % unknown static, drift and crash faults).
CVT_SAFETY_DISTANCE = 1.25
# And its shortest look-ahead (s). Residual corrections of the cvt models made two agents
# swap sides within a second in 3 of 80 fault-free tuning flights (7200-7239), closer than
# 1 m, under the filter's standard 1 s; a 0.5 s look-ahead left none, at the same rate and cost.
CVT_NEAR_HORIZON = 0.5


class DNNCVTTargetsPolicy(DNNPolicy):
    """``dnn-zone-safe-return`` whose final positions are refined toward a CVT of D.

    The world adds ``cvt_sweeps`` (:data:`CVT_SWEEPS`) to ``dnn-zone-safe-return``'s: before
    the spread, the abstraction's final positions ``p_i`` take constrained Lloyd sweeps, each
    follower kept in its mentors' ε-shrunk final simplex
    (:func:`~swarm_cover_env.core.transport.build_network`), so the transport ends near a
    centroidal Voronoi tessellation of D with the paper's graph, weights and set points
    (Theorem 1). The refinement is part of the network build, which the paper also computes
    before flight; in flight the agents only track the DNN reference, as ``dnn`` does. Its
    safety filter keeps :data:`CVT_SAFETY_DISTANCE` between desired positions, a margin over
    the 1 m at which close pairs are counted, and also looks :data:`CVT_NEAR_HORIZON` ahead.
    It is the world the ``-cvt`` learned models correct.
    """

    name = "dnn-cvt-targets"
    description = "dnn-zone-safe-return, final positions refined toward a CVT of D (40 sweeps)"
    env_overrides: dict[str, Any] = {  # noqa: RUF012 - read-only class data
        **DNNZoneSafeReturnPolicy.env_overrides,
        "cvt_sweeps": CVT_SWEEPS,
        "safety_distance": CVT_SAFETY_DISTANCE,
        "safety_near_horizon": CVT_NEAR_HORIZON,
    }


class DNNCentroidPolicy(_DesiredPolicy):
    """The DNN transport with ``empty="centroid"``: its own networks, the engine's known V_u."""

    name = "dnn-centroid"
    description = "DNN transport, empty D_i -> centroid of the mentors' final simplex"

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Forget the networks of the previous episode."""
        super().reset_batch(batch, seeds)
        self._known: list[tuple[int, ...] | None] = [None] * batch.n_envs
        self.nets: list[TransportNetwork | None] = [None] * batch.n_envs

    def _network(self, b: int) -> TransportNetwork:
        """Swarm b's centroid-rule network, rebuilt when its known V_u changes."""
        unc = tuple(self.batch.running().networks[b].uncooperative.tolist())
        if unc != self._known[b]:
            scen, cfg = self.batch.scenarios[b], self.batch.config
            self.nets[b] = build_network(
                scen.positions,
                scen.targets,
                unc,
                empty="centroid",
                mode=cfg.mode,
                tf=cfg.tf,
                leaders=cfg.leaders,  # type: ignore[arg-type]
                separation=cfg.separation,
                cvt_sweeps=cfg.cvt_sweeps,
            )
            self._known[b] = unc
        return self.nets[b]  # type: ignore[return-value]

    def desired(self) -> np.ndarray:
        """Σ_j w_ij(t) r_j from the measured positions with the centroid-rule weights."""
        pos, t = self.batch.measured_positions(), self.batch.time
        return np.stack(  # one network per swarm (not per agent)
            [self._network(b).reference(pos[b], t) for b in range(self.batch.n_envs)]
        )


def _voronoi_centroids(batch: SwarmBatch) -> tuple[np.ndarray, np.ndarray]:
    """Voronoi cells of every swarm's samples: ``(B, N, n)`` centroids and ``(B, N)`` sizes.

    Cells come from the live agents of the sample's swarm; an empty cell's centroid is the
    agent's position.
    """
    frame, targets = batch.frame, batch.targets
    B, N = batch.n_envs, batch.n_agents
    pos = frame.planar
    # The step's exact Lloyd cost has just found every sample's nearest live agent: its cell.
    frame.coverage_cost  # noqa: B018 - computed once per step, here if not yet
    owner = batch.coverage.nearest
    found = owner >= 0
    counts = np.bincount(owner[found], minlength=B * N).reshape(B, N)
    sums = np.zeros((B * N, batch.dim))
    np.add.at(sums, owner[found], targets.points[found])
    sums = sums.reshape(B, N, batch.dim)
    centroid = np.where(counts[..., None] > 0, sums / np.maximum(counts, 1)[..., None], pos)
    return centroid, counts


LLOYD_STEP = 2.0  # m: largest per-axis Lloyd correction of the dnn-lloyd teacher
CVT_STEP = 8.0  # m: largest per-axis distance of dnn-cvt-rejoin's set point from the DNN's


class DNNLloydPolicy(_DesiredPolicy):
    """A local teacher for imitation: the DNN's desired position plus a clipped Lloyd step.

    Each controlled agent asks for ``r_d + clip(c_i − r_i, ±LLOYD_STEP)`` with ``r_d`` the DNN
    transport's desired position and ``c_i`` the centroid of its Voronoi cell of the target
    samples (cells from every live agent). An agent whose cell is empty keeps the DNN's ``r_d``.
    Local: an agent needs its Voronoi neighbours and the samples of its cell.

    Because the step is measured from the agent's position ``r_i``, a tracked set point
    settles where ``r_i = r_d + (c_i − r_i)``: halfway between the DNN's set point and the
    centroid (:class:`DNNCVTRejoinPolicy` measures it from ``r_d`` and settles on ``c_i``).
    """

    name = "dnn-lloyd"
    description = "DNN desired position + Lloyd step toward the own Voronoi centroid (±2 m)"
    lloyd_step: float = LLOYD_STEP
    # The point the Lloyd step is measured from: the agent's position, or the DNN's set point.
    step_from: Literal["position", "reference"] = "position"

    def desired(self) -> np.ndarray:
        """The DNN's desired positions, shifted by the clipped Lloyd step for controlled agents."""
        batch = self.batch
        ref = batch.reference()[..., : batch.dim]
        centroid, counts = _voronoi_centroids(batch)
        origin = batch.frame.planar if self.step_from == "position" else ref
        step = np.clip(centroid - origin, -self.lloyd_step, self.lloyd_step)
        shift = np.where((counts > 0)[..., None] & batch.controlled[..., None], step, 0.0)
        return ref + shift


class DNNLloydRejoinPolicy(DNNLloydPolicy):
    """The ``dnn-lloyd`` teacher plus the rejoin rule for agents the DNN strands outside the zone.

    The DNN transport ends at ``t_f`` (the schedule β of eq. (18) reaches 1). After it, a
    controlled agent whose DNN desired position ``r_d`` lies outside the zone is stranded: a
    mentor stopped or crashed without being known as uncooperative, and the barycentric
    combination of eq. (2) keeps pulling it out. Such an agent asks for

        ``r_d + u · min(‖g − r_d‖, REJOIN_SPEED · (t − t_f))``

    with ``g`` the sample of D nearest to ``r_d`` and ``u`` the unit vector toward it: a set
    point that leaves ``r_d`` at a bounded speed and stops at D
    (:class:`~swarm_cover_env.core.rejoin.RejoinRule`, on the DNN's own reference). Every other
    agent asks for what ``dnn-lloyd`` asks. The rule needs the agent's own DNN set point and D,
    which every agent has in the paper's setting; it changes nothing while the DNN's desired
    positions are in the zone (without faults, or with known ones). In a world whose reference
    already rejoins (``rejoin_speed > 0``) the teacher asks for the same set points.
    """

    name = "dnn-lloyd-rejoin"
    description = "dnn-lloyd; after t_f, agents the DNN leaves outside the zone fly to D (4 m/s)"

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Build the rejoin rule on each swarm's zone and target samples."""
        super().reset_batch(batch, seeds)
        self._rule = RejoinRule(
            [s.zone for s in batch.scenarios], [s.targets for s in batch.scenarios], REJOIN_SPEED
        )

    def desired(self) -> np.ndarray:
        """``dnn-lloyd``'s desired positions, stranded agents' moved toward D after t_f."""
        batch = self.batch
        desired = super().desired()
        late = batch.running().time_past_tf()
        ref = batch.dnn_reference()[..., : batch.dim]
        stranded = self._rule.stranded(ref, batch.controlled, late)
        if stranded.any():
            desired[stranded] = self._rule.set_points(ref, stranded, late)[stranded]
        return desired


class DNNCVTRejoinPolicy(DNNLloydRejoinPolicy):
    """``dnn-lloyd-rejoin`` whose Lloyd step ends on the Voronoi centroid: a stronger teacher.

    Each controlled agent asks for ``r_d + clip(c_i − r_d, ±CVT_STEP)``: its own Voronoi
    centroid of the target samples ``c_i`` whenever that lies within :data:`CVT_STEP` (8 m per
    axis) of the DNN's desired position ``r_d``, else the point that far toward it. A tracked
    set point therefore settles on ``c_i`` (Lloyd's fixed point, a centroidal Voronoi
    tessellation of D; Cortés et al. 2004) where ``dnn-lloyd`` settles halfway, while the
    DNN's transport still decides where each agent goes first. Stranded agents follow the
    rejoin rule as in :class:`DNNLloydRejoinPolicy`. Local, like ``dnn-lloyd``: an agent
    needs its DNN set point, its Voronoi neighbours and the samples of its cell.
    """

    name = "dnn-cvt-rejoin"
    description = "dnn-lloyd-rejoin, Lloyd step from the DNN set point (±8 m): ends on the centroid"
    lloyd_step = CVT_STEP
    step_from: Literal["position", "reference"] = "reference"


class DNNZoneSafeCVTPolicy(DNNCVTRejoinPolicy):
    """``dnn-cvt-rejoin`` in ``dnn-zone-safe-return``'s world: the centroid script there.

    The leaders fly into the zone, the final positions are spread to 1 m, every desired
    position passes the flight-time safety filter and the reference applies the rejoin rule
    (:class:`DNNZoneSafeReturnPolicy`'s ``env_overrides``); on top, each controlled agent asks
    for :class:`DNNCVTRejoinPolicy`'s set point. A learned policy trained in that world with
    ``--teacher dnn-cvt-rejoin`` distils exactly this controller.
    """

    name = "dnn-zone-safe-cvt"
    description = "dnn-cvt-rejoin with flying leaders, spread to 1 m, safety filter, rejoin rule"
    env_overrides = DNNZoneSafeReturnPolicy.env_overrides


class LloydPolicy(_DesiredPolicy):
    """Lloyd/CVT coverage of the target samples (Cortés et al. 2004).

    Each controlled agent tracks the mass centroid of its Voronoi cell of the samples; the
    cells come from every live agent (leaders included, which hold their positions). An agent
    whose cell holds no sample stays put, as in the canonical algorithm. Decentralization:
    an agent needs its Voronoi neighbours' positions and the samples of its own cell; this
    implementation computes all cells centrally (one k-d tree query for every swarm).
    """

    name = "lloyd"
    description = "Lloyd/CVT: move toward the centroid of the own Voronoi cell of D"

    def desired(self) -> np.ndarray:
        """Cell centroids for controlled agents, current positions for the rest."""
        batch = self.batch
        centroid, _ = _voronoi_centroids(batch)
        return np.where(batch.controlled[..., None], centroid, batch.frame.planar)


class AssignmentPolicy(_DesiredPolicy):
    """Optimal-transport style baseline: k-means goals, optimal assignment, minimum-jerk paths.

    At reset, each swarm's target samples are clustered into as many goals as it has
    controlled agents (k-means, seeded: a discrete CVT of the samples); goals are assigned by
    ``scipy.optimize.linear_sum_assignment`` on squared distance from the initial positions;
    each agent then follows the straight minimum-jerk path ``a + β(t) (g − a)`` with the
    env's schedule ``[t0, tf]``. Centralized (one assignment at t0).
    """

    name = "assignment"
    description = "k-means goals + optimal assignment (Hungarian) + minimum-jerk paths"

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Cluster, assign and store the paths (one assignment per swarm)."""
        super().reset_batch(batch, seeds)
        start = batch.measured_positions()
        self.start = start
        self.goal = start.copy()
        controlled = batch.controlled
        for b in range(batch.n_envs):
            agents = np.flatnonzero(controlled[b])
            if len(agents):
                goals = _kmeans(batch.scenarios[b].targets, len(agents), self.rngs[b])
                cost = np.sum((start[b, agents, None, :] - goals[None, :, :]) ** 2, axis=2)
                rows, cols = linear_sum_assignment(cost)
                self.goal[b, agents[rows]] = goals[cols]
        networks = batch.running().networks
        self.t0 = np.array([net.t0 for net in networks])
        self.tf = np.array([net.tf for net in networks])

    def desired(self) -> np.ndarray:
        """Positions on the minimum-jerk paths at the engine's time."""
        t = self.batch.time
        beta = np.array([float(quintic(t, a, b)) for a, b in zip(self.t0, self.tf, strict=True)])
        return self.start + beta[:, None, None] * (self.goal - self.start)


def _kmeans(samples: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """K cluster centres of the samples (k-means++ init, seeded); k >= len gives the samples."""
    if k >= len(samples):
        extra = rng.choice(len(samples), size=k - len(samples), replace=True)
        return np.concatenate([samples, samples[extra]])
    centres, _ = kmeans2(samples, k, minit="++", seed=rng)
    return centres


class HoverPolicy(_DesiredPolicy):
    """Every agent holds the position it had at reset."""

    name = "hover"
    description = "hold the initial position"

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Remember the initial positions."""
        super().reset_batch(batch, seeds)
        self.start = batch.measured_positions()

    def desired(self) -> np.ndarray:
        """The initial positions."""
        return self.start


class RandomPolicy(PerAgentFront):
    """Uniform random actions in [-1, 1], from one generator per swarm seeded at reset.

    Swarm b draws one action per live agent, in agent order, from its generator: the stream
    of a single env seeded alike.
    """

    name = "random"
    description = "uniform random actions (seeded)"

    def reset_batch(self, batch: SwarmBatch, seeds: Sequence[int]) -> None:
        """Seed the generators."""
        self.batch = batch
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]

    def act_batch(self, observations: np.ndarray, infos: dict[str, np.ndarray]) -> np.ndarray:
        """Random actions of the live agents (zeros for the others)."""
        alive = infos["alive"]
        out = np.zeros((*alive.shape, self.batch.dim), dtype=np.float32)
        for b, rng in enumerate(self.rngs):  # one draw per swarm
            out[b, alive[b]] = rng.uniform(-1, 1, (int(alive[b].sum()), self.batch.dim))
        return out


class DNNZoneSafeRejoinPolicy(DNNLloydRejoinPolicy):
    """``dnn-lloyd-rejoin`` flown in ``dnn-zone-safe``'s world: the teacher of the zone-safe models.

    The leaders fly into the zone, the final positions are spread to 1 m and every desired
    position passes the flight-time safety filter (:class:`DNNZoneSafePolicy`'s
    ``env_overrides``); on top, each controlled agent asks for the Lloyd step and the rejoin
    rule of :class:`DNNLloydRejoinPolicy`. A learned policy trained in that world
    (``--env '{"leaders": "zone", "separation": 1.0, "safety_distance": 1.0}'``) with
    ``--teacher dnn-lloyd-rejoin`` distils exactly this controller.
    """

    name = "dnn-zone-safe-rejoin"
    description = "dnn-lloyd-rejoin with flying leaders, spread to 1 m, predictive safety filter"
    env_overrides = DNNZoneSafePolicy.env_overrides


POLICIES: dict[str, Callable[[], Any]] = {
    "dnn": DNNPolicy,
    "dnn-zone": DNNZonePolicy,
    "dnn-safe": DNNSafePolicy,
    "dnn-zone-safe": DNNZoneSafePolicy,
    "dnn-zone-safe-return": DNNZoneSafeReturnPolicy,
    "dnn-cvt-targets": DNNCVTTargetsPolicy,
    "dnn-centroid": DNNCentroidPolicy,
    "dnn-lloyd": DNNLloydPolicy,
    "dnn-lloyd-rejoin": DNNLloydRejoinPolicy,
    "dnn-zone-safe-rejoin": DNNZoneSafeRejoinPolicy,
    "dnn-cvt-rejoin": DNNCVTRejoinPolicy,
    "dnn-zone-safe-cvt": DNNZoneSafeCVTPolicy,
    "lloyd": LloydPolicy,
    "assignment": AssignmentPolicy,
    "hover": HoverPolicy,
    "random": RandomPolicy,
}


def make_policy(name: str) -> Any:
    """A scripted policy by name (see :data:`POLICIES`); it speaks both protocols.

    Learned policies (``sb3:``, ``torchrl:``, ``rllib:``) live above this layer, in
    :mod:`agents.loading`; the CLI composes the two.

    Raises
    ------
    ValueError
        If the name is unknown (the known names are listed).
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; known: {sorted(POLICIES)}")
    return POLICIES[name]()
