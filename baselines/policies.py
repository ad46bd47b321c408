"""Scripted policies behind one protocol, driving :class:`~swarm_cover_env.env.SwarmCoverEnv`.

A policy may carry ``env_overrides``: EnvConfig fields the world it acts in must have (the
DNN variants below change how the world drives the leaders and filters desired positions); the
harness builds the env with them, on the same formations, seeds and faults. Every policy uses
only the env's public API: ``reset`` gives it the env (for the scenario's
target samples, roles, :meth:`~swarm_cover_env.env.SwarmCoverEnv.agent_positions` and
:meth:`~swarm_cover_env.env.SwarmCoverEnv.action_for_desired`); ``act`` maps observations
and infos to actions of the controlled agents. Positions are commanded through the env's
action mode, so the same policy works with ``offset``, ``residual`` and ``absolute`` actions.

=============  ================================================================================
name           policy
=============  ================================================================================
dnn            the paper's DNN transport: ``infos[agent]["reference_action"]``
dnn-zone       the DNN with flying leaders (``leaders="zone"``): every agent ends in conv(D)
dnn-safe       the DNN with final positions spread to 1 m and the flight-time safety filter
dnn-zone-safe  both
dnn-centroid   the DNN with the other reading of an empty D_i (p_i = centroid of its mentors)
dnn-lloyd      a local teacher: the DNN's desired position plus a Lloyd step toward the
               centroid of the agent's Voronoi cell of D, clipped to ±2 m per axis
dnn-lloyd-     dnn-lloyd, and after t_f an agent whose DNN desired position is outside the zone
rejoin         (a mentor stopped or lost) flies toward the nearest point of D at 4 m/s
lloyd          Lloyd/CVT coverage: each controlled agent tracks the centroid of its Voronoi
               cell of the target samples (cells from all live agents; leaders hold)
assignment     optimal-transport style: k-means goals, optimal assignment, minimum-jerk paths
hover          every agent holds its initial position
random         uniform random actions (seeded)
=============  ================================================================================
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from swarm_cover_env.core.transport import TransportNetwork, build_network, quintic
from swarm_cover_env.env import SwarmCoverEnv

__all__ = [
    "POLICIES",
    "AssignmentPolicy",
    "DNNCentroidPolicy",
    "DNNLloydPolicy",
    "DNNLloydRejoinPolicy",
    "DNNPolicy",
    "DNNSafePolicy",
    "DNNZonePolicy",
    "DNNZoneSafePolicy",
    "HoverPolicy",
    "LloydPolicy",
    "Policy",
    "RandomPolicy",
    "make_policy",
]

Actions = dict[str, np.ndarray]


@runtime_checkable
class Policy(Protocol):
    """What the evaluation harness needs of a policy."""

    name: str
    description: str

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Prepare for an episode of ``env`` (already reset) with ``seed``."""

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]) -> Actions:
        """Actions of the agents in ``env.agents`` (controlled ones at least)."""


class _DesiredPolicy:
    """Base class: a policy that computes desired positions ``(N, n)`` for the whole team."""

    name = ""
    description = ""

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        self.env = env
        self.rng = np.random.default_rng(seed)

    def desired(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]) -> Actions:
        actions = self.env.action_for_desired(self.desired())
        index = self.env.agent_index
        return {a: actions[index[a]] for a in self.env.agents}


class DNNPolicy:
    """The paper's DNN transport, read from the env's ``reference_action`` info."""

    name = "dnn"
    description = "DNN transport (Zahed & Rastgoftar), empty D_i -> nearest point to D"

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Remember the env."""
        self.env = env

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]) -> Actions:
        """The reference action of every live agent."""
        return {a: infos[a]["reference_action"] for a in self.env.agents}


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


class DNNCentroidPolicy(_DesiredPolicy):
    """The DNN transport with ``empty="centroid"``: its own network, the env's known V_u."""

    name = "dnn-centroid"
    description = "DNN transport, empty D_i -> centroid of the mentors' final simplex"

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Build the centroid-rule network for the env's formation and known faults."""
        super().reset(env, seed)
        self._unc: tuple[int, ...] | None = None
        self.net: TransportNetwork | None = None

    def desired(self) -> np.ndarray:
        """Σ_j w_ij(t) r_j from the actual positions with the centroid-rule weights."""
        unc = tuple(self.env.network.uncooperative.tolist())
        if unc != self._unc:
            scen = self.env.scenario
            self.net = build_network(
                scen.positions,
                scen.targets,
                unc,
                empty="centroid",
                mode=self.env.config.mode,
                tf=self.env.config.tf,
                leaders=self.env.config.leaders,  # type: ignore[arg-type]
                separation=self.env.config.separation,
            )
            self._unc = unc
        net: TransportNetwork = self.net  # type: ignore[assignment]
        return net.reference(self.env.agent_positions(), self.env.time)


def _voronoi_centroids(
    positions: np.ndarray, live: np.ndarray, targets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(N, n)`` centroid of each live agent's Voronoi cell of the samples, ``(N,)`` counts."""
    _, owner = cKDTree(positions[live]).query(targets)
    owner = live[owner]
    counts = np.bincount(owner, minlength=len(positions))
    sums = np.zeros_like(positions)
    np.add.at(sums, owner, targets)
    centroid = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], positions)
    return centroid, counts


LLOYD_STEP = 2.0  # m: largest per-axis Lloyd correction of the dnn-lloyd teacher


class DNNLloydPolicy(_DesiredPolicy):
    """A local teacher for imitation: the DNN's desired position plus a clipped Lloyd step.

    Each controlled agent asks for ``r_d + clip(c_i − r_i, ±LLOYD_STEP)`` with ``r_d`` the DNN
    transport's desired position and ``c_i`` the centroid of its Voronoi cell of the target
    samples (cells from every live agent). An agent whose cell is empty keeps the DNN's ``r_d``.
    Local: an agent needs its Voronoi neighbours and the samples of its cell.
    """

    name = "dnn-lloyd"
    description = "DNN desired position + Lloyd step toward the own Voronoi centroid (±2 m)"

    def desired(self) -> np.ndarray:
        """The DNN's desired positions, shifted by the clipped Lloyd step for controlled agents."""
        env = self.env
        pos = env.agent_positions()
        ref = env.reference_positions()
        centroid, counts = _voronoi_centroids(pos, np.flatnonzero(env.alive), env.scenario.targets)
        step = np.clip(centroid - pos, -LLOYD_STEP, LLOYD_STEP)
        shift = np.where((counts > 0)[:, None] & env.controlled[:, None], step, 0.0)
        return ref + shift


REJOIN_SPEED = 4.0  # m/s: how fast a stranded agent's set point moves toward D after t_f


class DNNLloydRejoinPolicy(DNNLloydPolicy):
    """The ``dnn-lloyd`` teacher plus a rejoin rule for agents the DNN strands outside the zone.

    The DNN transport ends at ``t_f`` (the schedule β of eq. (18) reaches 1). After it, a
    controlled agent whose DNN desired position ``r_d`` lies outside the zone is stranded: a
    mentor stopped or crashed without being known as uncooperative, and the barycentric
    combination of eq. (2) keeps pulling it out. Such an agent asks for

        ``r_d + u · min(‖g − r_d‖, REJOIN_SPEED · (t − t_f))``

    with ``g`` the sample of D nearest to ``r_d`` and ``u`` the unit vector toward it: a set
    point that leaves ``r_d`` at a bounded speed and stops at D. Every other agent asks for what
    ``dnn-lloyd`` asks. The rule needs the agent's own DNN set point and D, which every agent
    has in the paper's setting; it changes nothing while the DNN's desired positions are in
    the zone (without faults, or with known ones).
    """

    name = "dnn-lloyd-rejoin"
    description = "dnn-lloyd; after t_f, agents the DNN leaves outside the zone fly to D (4 m/s)"

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Index the target samples for the nearest-point queries."""
        super().reset(env, seed)
        self.samples = cKDTree(env.scenario.targets)

    def desired(self) -> np.ndarray:
        """``dnn-lloyd``'s desired positions, stranded agents' moved toward D after t_f."""
        env = self.env
        desired = super().desired()
        late = env.time - env.network.tf
        if late <= 0:
            return desired
        ref = env.reference_positions()
        stranded = env.controlled & ~env.scenario.zone.contains(ref)  # controlled: alive too
        if not stranded.any():
            return desired
        _, nearest = self.samples.query(ref[stranded])
        gap = env.scenario.targets[nearest] - ref[stranded]
        distance = np.linalg.norm(gap, axis=1, keepdims=True)
        travel = np.minimum(distance, REJOIN_SPEED * late)
        desired[stranded] = ref[stranded] + gap * (travel / np.maximum(distance, 1e-12))
        return desired


class LloydPolicy(_DesiredPolicy):
    """Lloyd/CVT coverage of the target samples (Cortés et al. 2004).

    Each controlled agent tracks the mass centroid of its Voronoi cell of the samples; the
    cells come from every live agent (leaders included, which hold their positions). An agent
    whose cell holds no sample stays put, as in the canonical algorithm. Decentralization:
    an agent needs its Voronoi neighbours' positions and the samples of its own cell; this
    implementation computes all cells centrally (a k-d tree per step).
    """

    name = "lloyd"
    description = "Lloyd/CVT: move toward the centroid of the own Voronoi cell of D"

    def desired(self) -> np.ndarray:
        """Cell centroids for controlled agents, current positions for the rest."""
        env = self.env
        pos = env.agent_positions()
        centroid, _ = _voronoi_centroids(pos, np.flatnonzero(env.alive), env.scenario.targets)
        return np.where(env.controlled[:, None], centroid, pos)


class AssignmentPolicy(_DesiredPolicy):
    """Optimal-transport style baseline: k-means goals, optimal assignment, minimum-jerk paths.

    At reset, the target samples are clustered into as many goals as there are controlled
    agents (k-means, seeded: a discrete CVT of the samples); goals are assigned by
    ``scipy.optimize.linear_sum_assignment`` on squared distance from the initial positions;
    each agent then follows the straight minimum-jerk path ``a + β(t) (g − a)`` with the
    env's schedule ``[t0, tf]``. Centralized (one assignment at t0).
    """

    name = "assignment"
    description = "k-means goals + optimal assignment (Hungarian) + minimum-jerk paths"

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Cluster, assign and store the paths."""
        super().reset(env, seed)
        start = env.agent_positions()
        self.start = start
        self.goal = start.copy()
        agents = np.flatnonzero(env.controlled)
        if len(agents):
            goals = _kmeans(env.scenario.targets, len(agents), self.rng)
            cost = np.sum((start[agents, None, :] - goals[None, :, :]) ** 2, axis=2)
            rows, cols = linear_sum_assignment(cost)
            self.goal[agents[rows]] = goals[cols]
        self.t0, self.tf = env.network.t0, env.network.tf

    def desired(self) -> np.ndarray:
        """Positions on the minimum-jerk paths at the env's time."""
        beta = float(quintic(self.env.time, self.t0, self.tf))
        return self.start + beta * (self.goal - self.start)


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

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Remember the initial positions."""
        super().reset(env, seed)
        self.start = env.agent_positions()

    def desired(self) -> np.ndarray:
        """The initial positions."""
        return self.start


class RandomPolicy:
    """Uniform random actions in [-1, 1], from a generator seeded at reset."""

    name = "random"
    description = "uniform random actions (seeded)"

    def reset(self, env: SwarmCoverEnv, seed: int) -> None:
        """Seed the generator."""
        self.env = env
        self.rng = np.random.default_rng(seed)

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]) -> Actions:
        """One random action per live agent."""
        n = self.env.dim
        return {a: self.rng.uniform(-1, 1, n).astype(np.float32) for a in self.env.agents}


POLICIES: dict[str, Callable[[], Policy]] = {
    "dnn": DNNPolicy,
    "dnn-zone": DNNZonePolicy,
    "dnn-safe": DNNSafePolicy,
    "dnn-zone-safe": DNNZoneSafePolicy,
    "dnn-centroid": DNNCentroidPolicy,
    "dnn-lloyd": DNNLloydPolicy,
    "dnn-lloyd-rejoin": DNNLloydRejoinPolicy,
    "lloyd": LloydPolicy,
    "assignment": AssignmentPolicy,
    "hover": HoverPolicy,
    "random": RandomPolicy,
}


def make_policy(name: str) -> Policy:
    """A scripted policy by name (see :data:`POLICIES`).

    Learned policies (``sb3:PATH.zip``) live above this layer, in :mod:`agents`; the CLI
    composes the two.

    Raises
    ------
    ValueError
        If the name is unknown (the known names are listed).
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; known: {sorted(POLICIES)}")
    return POLICIES[name]()
