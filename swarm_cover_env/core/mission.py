"""The paper's mission (Section VII) end to end: build, fly, measure; batched over seeds.

:func:`run_missions` builds the DNN transport for each seed of a scenario, flies all seeds at
once in one :class:`~swarm_cover_env.core.sim.Simulator` (B = number of seeds) and measures each
with the paper's convergence rule. The ``swarm-cover run`` command prints and draws the result.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_cover_env.core import metrics
from swarm_cover_env.core.detection import DetectionEvent
from swarm_cover_env.core.episode import Episode, EpisodeConfig
from swarm_cover_env.core.registry import make_scenario
from swarm_cover_env.core.scenarios import Scenario
from swarm_cover_env.core.sim import SimConfig, Trajectory
from swarm_cover_env.core.transport import TransportNetwork
from swarm_cover_env.core.world import WorldConfig

__all__ = ["MissionResult", "run_missions"]


@dataclass(frozen=True, eq=False)
class MissionResult:
    """One seed's flight and its measures.

    Attributes
    ----------
    seed
        Formation seed.
    scenario, network
        The problem and its DNN transport.
    times
        ``(F,)`` record times (s).
    positions
        ``(F, N, 3)`` recorded positions (m).
    setpoints
        ``(F, N, 3)`` ideal set points s(t).
    rate_over_time
        ``(F,)`` convergence rate of the cooperative agents at each record time.
    converged
        ``(N,)`` bool at the final time (sources: False).
    not_converged
        Cooperative agents outside the zone + margin at the final time.
    rate
        Final convergence rate (cooperative agents only).
    min_separation
        Smallest inter-agent distance over the flight (m).
    time_to_90
        First time the rate reaches 90 % (s), NaN if never.
    max_final_error
        ``max_i ‖r_i − p_i‖`` at the final time (m).
    max_tracking_error
        ``max_{i,t} ‖r_i(t) − s_i(t)‖`` over the flight (m).
    singular_agents
        Agents whose feedback linearization hit the singularity guard.
    build_seconds, sim_seconds
        Wall time of this seed's build, and of the batched flight divided by B.
    detections
        Online detection's flags in this swarm (empty when not detecting).
    faulty
        The faulty agents of this swarm (scenario's own and injected).
    """

    seed: int
    scenario: Scenario
    network: TransportNetwork
    times: np.ndarray
    positions: np.ndarray
    setpoints: np.ndarray
    rate_over_time: np.ndarray
    converged: np.ndarray
    not_converged: np.ndarray
    rate: float
    min_separation: float
    time_to_90: float
    max_final_error: float
    max_tracking_error: float
    singular_agents: np.ndarray
    build_seconds: float
    sim_seconds: float
    detections: tuple[DetectionEvent, ...] = ()
    faulty: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def summary(self) -> dict[str, Any]:
        """JSON-ready measures (no trajectories)."""
        empty = set(self.network.empty_target_agents.tolist())
        coop = np.union1d(np.flatnonzero(self.converged), self.not_converged)
        return {
            "seed": self.seed,
            "scenario": self.scenario.name,
            "rate": self.rate,
            "n_converged": int(self.converged[coop].sum()),
            "n_cooperative": len(coop),
            "not_converged": [
                {"agent": int(a), "empty_target_set": a in empty}
                for a in self.not_converged.tolist()
            ],
            "n_empty_targets": len(empty),
            "empty_target_agents": sorted(empty),
            "min_separation_m": self.min_separation,
            "time_to_90_s": None if np.isnan(self.time_to_90) else self.time_to_90,
            "max_final_error_m": self.max_final_error,
            "max_tracking_error_m": self.max_tracking_error,
            "singular_agents": self.singular_agents.tolist(),
            "build_s": self.build_seconds,
            "sim_s": self.sim_seconds,
            "faulty": self.faulty.tolist(),
            "detections": [event.as_dict() for event in self.detections],
        }


def run_missions(
    scenario: str | Scenario,
    seeds: Sequence[int] = (0,),
    *,
    duration: float = 25.0,
    config: SimConfig | None = None,
    mode: str = "prune",
    empty: str = "nearest",
    tf: float = 15.0,
    margin: float = metrics.DEFAULT_MARGIN,
    record_every: float = 0.1,
    faults: Any = (),
    leaders: str = "static",
    separation: float = 0.0,
    cvt_sweeps: int = 0,
    rejoin_speed: float = 0.0,
    detect: bool = False,
    uncooperative_awareness: str = "known",
    world: WorldConfig | None = None,
) -> list[MissionResult]:
    """Fly a scenario for each seed (batched in one :class:`Episode`) and measure it.

    Parameters
    ----------
    scenario
        Scenario name / file path, or a :class:`Scenario` (then ``seeds`` must have one entry).
    seeds
        Formation seeds; all are simulated together (B = len(seeds)). Seed s also seeds the
        fault draws of its swarm.
    duration
        Mission length T (s), a whole number of control periods; the paper uses 25 s.
    config
        Simulator settings (default: dt = 0.01 s, "exact" reference, λ = 2).
    mode, empty, tf
        DNN options, see :func:`~swarm_cover_env.core.transport.build_network`.
    margin
        Convergence margin (0.1 = 10 %).
    record_every
        Recording interval (s).
    faults
        Extra fault specs for every seed (see :class:`~swarm_cover_env.core.faults.FaultSpec`).
    leaders, separation
        Leader rule and spread ``d_min`` (m) of the network, see
        :class:`~swarm_cover_env.core.episode.EpisodeConfig`; the flight-time safety filter is
        ``config.safety_distance``.
    cvt_sweeps
        Most constrained Lloyd sweeps of the final positions toward a CVT of D (0: the
        paper's abstraction), see :func:`~swarm_cover_env.core.transport.build_network`.
    rejoin_speed
        When > 0 (m/s), the rejoin rule of :mod:`~swarm_cover_env.core.rejoin`: after ``tf``,
        set points the DNN leaves outside the zone return to D at this speed (0: the paper).
    detect
        Run online detection of uncooperative agents (on anyway when a fault's awareness is
        ``"detected"``); its flags are in :attr:`MissionResult.detections`.
    uncooperative_awareness
        Awareness of the scenario's own uncooperative agents (``"known"``: paper Scenario 2).
    world
        Wind, sensing and communication models (default: the ideal world); seed s seeds its
        swarm's draws.

    Returns
    -------
    list of MissionResult
        One per seed, in order.

    Raises
    ------
    ValueError
        If ``seeds`` is empty or negative, several seeds are given with a Scenario object, the
        seeds' formations differ in size, or ``duration`` is not a whole number of periods.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must not be empty")
    if min(seeds) < 0:
        raise ValueError(f"seeds must be >= 0, got {min(seeds)}")
    if isinstance(scenario, Scenario):
        if len(seeds) != 1:
            raise ValueError("a Scenario object is one formation: pass exactly one seed")
        scenarios = [scenario]
    else:
        scenarios = [make_scenario(scenario, seed=s) for s in seeds]
    started = time.perf_counter()
    episode = Episode(
        scenarios,
        EpisodeConfig(
            sim=config or SimConfig(),
            tf=tf,
            mode=mode,
            empty=empty,
            leaders=leaders,
            separation=separation,
            cvt_sweeps=cvt_sweeps,
            rejoin_speed=rejoin_speed,
            detect=detect,
            uncooperative_awareness=uncooperative_awareness,
            world=world or WorldConfig(),
        ),
        faults=faults,
        rngs=[np.random.default_rng(s) for s in seeds],
    )
    build_seconds = (time.perf_counter() - started) / len(seeds)
    started = time.perf_counter()
    trajectory: Trajectory = episode.run(duration, record_every=record_every)
    sim_seconds = (time.perf_counter() - started) / len(seeds)
    results = []
    for env, (seed, scen) in enumerate(zip(seeds, scenarios, strict=True)):
        net = episode.networks[env]
        pos = trajectory.positions[:, env]
        sps = trajectory.setpoints[:, env]
        coop = episode.scored_agents(env)
        rates = metrics.convergence_rate(pos, scen.zone, coop, margin)
        inside = metrics.converged(pos[-1], scen.zone, margin)
        coop_mask = np.zeros(net.n_agents, dtype=bool)
        coop_mask[coop] = True
        results.append(
            MissionResult(
                seed=seed,
                scenario=scen,
                network=net,
                times=trajectory.times,
                positions=pos,
                setpoints=sps,
                rate_over_time=rates,
                converged=inside & coop_mask,
                not_converged=coop[~inside[coop]],
                rate=float(rates[-1]),
                min_separation=float(metrics.min_separation(pos).min()),
                time_to_90=float(metrics.time_to_rate(trajectory.times, rates, 0.9)),
                max_final_error=float(metrics.final_error(pos[-1], net.final_positions).max()),
                max_tracking_error=float(metrics.tracking_error(pos, sps).max()),
                singular_agents=np.flatnonzero(episode.sim.singular[env]),
                build_seconds=build_seconds,
                sim_seconds=sim_seconds,
                detections=tuple(e for e in episode.detections if e.env == env),
                faulty=np.sort(episode.schedules[env].agents),
            )
        )
    return results
