"""The array engine behind every environment front: B swarms of one EnvConfig, stepped together.

:class:`SwarmBatch` adapts one :class:`~swarm_cover_env.core.episode.Episode` of B swarms to
the environment's semantics (actions, observations, rewards, terminations, infos) as arrays over
``(B, N)``, with no Python loop over agents and none over swarms on the step path (faults and
re-planning touch only the swarms they concern). Three fronts use it:

* :class:`~swarm_cover_env.env.SwarmCoverEnv`, the PettingZoo env, with B = 1;
* :class:`~swarm_cover_env.vector.SwarmCoverBatchEnv`, the array API ``(B, N, ...)``;
* :class:`~swarm_cover_env.vector.SwarmCoverVecEnv`, the SB3 VecEnv (one slot per controlled
  agent).

Because they run this one code, B swarms stepped together equal B single envs on the same
seeds, bit for bit. All B swarms share the clock, so they start and end their episodes together
(the horizon is fixed); a swarm whose agents are all lost waits for the others.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np

from swarm_cover_env.actions import ActionMap
from swarm_cover_env.config import EnvConfig, config_from_kwargs
from swarm_cover_env.core.episode import Episode
from swarm_cover_env.core.faults import FAULT_MODES, parse_fault_spec
from swarm_cover_env.core.registry import make_scenario
from swarm_cover_env.core.roles import Role
from swarm_cover_env.core.scenarios import Scenario
from swarm_cover_env.core.transport import quintic
from swarm_cover_env.core.world import as_world
from swarm_cover_env.observations import (
    OBS_BOUND,
    CoverageTracker,
    Observer,
    StepFrame,
    TargetSet,
    zone_groups,
)
from swarm_cover_env.rewards import RewardModel

__all__ = ["NO_FAULT", "SwarmBatch", "SwarmCoverBatchEnv"]

NO_FAULT = -1  # fault code of a healthy agent


class SwarmBatch:
    """B swarms of one :class:`~swarm_cover_env.config.EnvConfig` as arrays.

    Parameters
    ----------
    config
        The environment's configuration (every swarm uses it).
    n_envs
        B >= 1.
    max_cycles
        Steps before truncation (default ``config.max_steps``).

    Attributes
    ----------
    dim, n_agents, obs_dim, state_size
        n, N, D and the size of the global state.
    episode
        The running :class:`~swarm_cover_env.core.episode.Episode` (None before reset).
    scenarios
        The B scenarios of the episode.
    alive
        ``(B, N)`` bool, agents not terminated; read-only (a step that loses an agent
        replaces the array, so one read earlier keeps its values).
    step_count
        Steps since reset.

    Raises
    ------
    ValueError
        If ``n_envs`` < 1.
    """

    def __init__(self, config: EnvConfig, n_envs: int = 1, max_cycles: int | None = None) -> None:
        if isinstance(n_envs, bool) or int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be a whole number >= 1, got {n_envs!r}")
        self.config = config
        self.n_envs = int(n_envs)
        self.max_cycles = config.max_steps if max_cycles is None else int(max_cycles)
        probe = self.make_scenario(0)
        self.dim, self.n_agents = probe.dim, probe.n_agents
        self.observer = Observer(
            config.observation, self.dim, self.n_agents, config.lam, config.mission_time
        )
        self.reward_model = RewardModel(config.reward, config.max_steps)
        self.obs_dim = self.observer.size
        self.state_size = self.observer.state_size
        self.episode: Episode | None = None
        self.frame: StepFrame | None = None
        self.rngs = [np.random.default_rng() for _ in range(self.n_envs)]

    def make_scenario(self, seed: int) -> Scenario:
        """The configured scenario for formation seed ``seed``."""
        scen = self.config.scenario
        if isinstance(scen, Scenario):
            return scen
        return make_scenario(scen, seed=seed, **self.config.scenario_overrides)

    # Episode -----------------------------------------------------------------------------
    def reset(
        self,
        seeds: Sequence[int | None] | None = None,
        options: Sequence[dict[str, Any] | None] | None = None,
    ) -> np.ndarray:
        """Start an episode in every swarm; ``(B, N, D)`` float32 observations.

        Parameters
        ----------
        seeds
            Per swarm: seeds its generator (formation, fault draws, random walks); None keeps
            drawing from the current one.
        options
            Per swarm: ``{"faults": [spec, ...]}`` replaces the configured faults for this
            episode; ``{"formation_seed": s}`` fixes the formation; ``{"world": w}`` flies
            this episode in world ``w`` (a :class:`~swarm_cover_env.core.world.WorldConfig`,
            its settings dict or its text, :func:`~swarm_cover_env.core.world.world_from_text`;
            every swarm of the batch must name the same one, since one simulator flies them).
            Other keys are ignored.

        Raises
        ------
        ValueError, TypeError
            As :func:`check_reset_arguments` (checked before anything changes), or on a
            formation of another size.
        """
        B = self.n_envs
        seeds, opts = check_reset_arguments(seeds, options, B)
        for b, seed in enumerate(seeds):
            if seed is not None:
                self.rngs[b] = np.random.default_rng(seed)
        scenarios = [self._scenario(b, opts[b]) for b in range(B)]
        faults = [opts[b].get("faults", self.config.faults) for b in range(B)]
        self.scenarios = scenarios
        episode_config = self.config.episode_config()
        if "world" in opts[0]:
            episode_config = dataclasses.replace(episode_config, world=opts[0]["world"])
        self.episode = Episode(scenarios, episode_config, swarm_faults=faults, rngs=self.rngs)
        self.step_count = 0
        self.alive = _frozen(np.ones((B, self.n_agents), dtype=bool))
        centers = np.stack([s.zone.center for s in scenarios])
        self.scale = np.array(
            [float(np.max(np.linalg.norm(s.positions - s.zone.center, axis=1))) for s in scenarios]
        )
        self.action_map = ActionMap(self.config.action, centers, self.scale)
        self.targets = TargetSet([s.targets for s in scenarios])
        self.coverage = CoverageTracker(self.targets, self.n_agents)
        self.observer.reset(self.targets, centers, self.scale)
        self._mentors_key: tuple[Episode, int] | None = None
        self._roles_key: tuple[Any, ...] | None = None
        self._controlled_key: tuple[np.ndarray, np.ndarray] | None = None
        self._reference_actions_key: tuple[Any, ...] | None = None
        self._zone_groups = zone_groups([s.zone for s in scenarios])
        self.frame = self.new_frame()
        credit = self.frame.coverage_credit if self.config.reward.coverage_credit > 0 else None
        self.reward_model.reset(self.frame.coverage_cost, credit)
        self.last_actions = np.zeros((B, self.n_agents, self.dim))
        return self.observe()

    def _scenario(self, b: int, options: dict[str, Any]) -> Scenario:
        if "formation_seed" in options:
            formation_seed = options["formation_seed"]
            if isinstance(formation_seed, bool) or not isinstance(formation_seed, int | np.integer):
                raise ValueError(f"formation_seed must be an integer, got {formation_seed!r}")
            if formation_seed < 0:
                raise ValueError(f"formation_seed must be >= 0, got {formation_seed}")
        elif self.config.randomize_formation and not isinstance(self.config.scenario, Scenario):
            formation_seed = int(self.rngs[b].integers(2**31 - 1))
        else:
            formation_seed = 0
        scenario = self.make_scenario(int(formation_seed))
        if scenario.n_agents != self.n_agents:
            raise ValueError(
                f"formation seed {formation_seed} gave {scenario.n_agents} agents,"
                f" the env has {self.n_agents}"
            )
        return scenario

    @property
    def zone_groups(self) -> list[tuple[Any, np.ndarray]]:
        """``[(zone, swarm indices), ...]``: the swarms of this episode grouped by zone."""
        return self._zone_groups

    def running(self) -> Episode:
        """The episode; raises ValueError before the first reset."""
        if self.episode is None:
            raise ValueError("no episode is running: call reset() first")
        return self.episode

    def new_frame(self) -> StepFrame:
        """A :class:`StepFrame` of the current positions that has computed nothing yet.

        Planned as the step plans it (the observation's neighbour count, the reward's safety
        distance, the coverage credit if rewarded), hinted by the current frame's neighbours.
        """
        return StepFrame(
            self.running().sim.positions,
            self.alive,
            self.dim,
            self._zone_groups,
            self.config.reward.margin,
            self.targets,
            self.coverage,
            plan=(self.config.observation.k_neighbors, (self.config.reward.safety_distance,)),
            hint=None if self.frame is None else self.frame.planned_neighbours,
            credit=self.config.reward.coverage_credit > 0,
        )

    # State -------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Mission time (s)."""
        return self.running().t

    @property
    def roles(self) -> np.ndarray:
        """``(B, N)`` current role codes (active faulty agents count as uncooperative)."""
        episode = self.running()
        # roles change with fault onsets (time), injections and re-planning (the revision);
        # the episode is held, so a new episode never matches an old key
        key = (episode, episode.t, episode.roles_revision)
        held = self._roles_key
        if held is None or any(a is not b and a != b for a, b in zip(held, key, strict=True)):
            self._roles = episode.roles()
            self._roles_key = key
        return self._roles

    @property
    def controlled(self) -> np.ndarray:
        """``(B, N)`` bool, agents whose actions drive them (cooperative, healthy, alive).

        Read-only: kept while the roles and the ``alive`` array are the same objects (a step
        replaces ``alive`` only when an agent is lost).
        """
        roles, alive = self.roles, self.alive
        held = self._controlled_key
        if held is None or held[0] is not roles or held[1] is not alive:
            mask = (roles == Role.COOPERATIVE) & alive
            mask.flags.writeable = False
            self._controlled, self._controlled_key = mask, (roles, alive)
        return self._controlled

    def beta(self) -> np.ndarray:
        """``(B,)`` the weight schedule β(t) of each swarm's current network."""
        # the swarms' networks share t0 and tf (the simulator's reference checks it)
        reference = self.running().sim.reference
        return np.full(self.n_envs, quintic(self.time, reference.t0, reference.tf))

    def mentors(self) -> np.ndarray:
        """``(B, N, n+1)`` mentor indices of the current networks (-1 where none)."""
        episode = self.running()
        # a network is replaced only with a bump of the revision; the episode is held, so a
        # new episode never matches an old key
        key = (episode, episode.roles_revision)
        held = self._mentors_key
        if held is None or held[0] is not key[0] or held[1] != key[1]:
            self._mentors = np.stack([net.mentors for net in episode.networks])
            self._mentors_key = key
        return self._mentors

    def reference(self) -> np.ndarray:
        """``(B, N, 3)`` reference from the positions mentees see (stale broadcasts too).

        The DNN transport's, with the world's rejoin rule applied when ``rejoin_speed > 0``
        (:meth:`Episode.reference <swarm_cover_env.core.episode.Episode.reference>`).
        """
        return self.running().reference()

    def dnn_reference(self) -> np.ndarray:
        """``(B, N, 3)`` the DNN transport's own reference, without the world's rejoin rule."""
        return self.running().dnn_reference()

    def positions(self) -> np.ndarray:
        """``(B, N, n)`` copy of the actual positions (m), planar missions x-y only."""
        return self.running().sim.positions[..., : self.dim].copy()

    def measured_positions(self) -> np.ndarray:
        """``(B, N, n)`` positions as the agents measure them (m); :meth:`positions` when exact."""
        return self.running().sim.measured_positions()[..., : self.dim]

    def reference_actions(self) -> np.ndarray:
        """``(B, N, n)`` float32 actions reproducing the DNN reference (clipped to [-1, 1]).

        A copy of what is kept while the simulator's revision and time and the episode's roles
        revision are unchanged (what the reference and the measured positions depend on).
        """
        episode = self.running()
        sim = episode.sim
        # the episode and simulator are held, so a new episode never matches an old key
        key = (episode, sim, sim.revision, sim.t, episode.roles_revision)
        held = self._reference_actions_key
        if held is None or any(a is not b and a != b for a, b in zip(held, key, strict=True)):
            ref = self.reference()[..., : self.dim]
            self._reference_actions = self.action_map.actions(
                ref, self._positions_for_actions(), ref
            )
            self._reference_actions_key = key
        return self._reference_actions.copy()

    def _positions_for_actions(self) -> np.ndarray | None:
        # the measured positions are the base only of offset actions (ActionMap.base)
        return self.measured_positions() if self.action_map.uses_positions else None

    def action_for_desired(self, desired: np.ndarray) -> np.ndarray:
        """``(B, N, n)`` float32 actions that command ``desired (B, N, n)`` positions.

        Raises
        ------
        ValueError
            If ``desired`` has the wrong shape or is not finite.
        """
        want = np.asarray(desired, dtype=np.float64)
        shape = (self.n_envs, self.n_agents, self.dim)
        if want.shape != shape or not np.all(np.isfinite(want)):
            raise ValueError(f"desired must be a finite {shape} array, got shape {want.shape}")
        ref = self.reference()[..., : self.dim]
        # relative to the measured position, as step() reads the action back
        return self.action_map.actions(want, self._positions_for_actions(), ref)

    def fault_codes(self) -> np.ndarray:
        """``(B, N)`` int64 active fault mode (index in ``FAULT_MODES``), NO_FAULT for none."""
        codes = np.full((self.n_envs, self.n_agents), NO_FAULT, dtype=np.int64)
        episode = self.running()
        for b in episode.faulty_swarms():
            sched = episode.schedules[b]
            modes = np.array([FAULT_MODES.index(m) for m in sched.modes], dtype=np.int64)
            codes[b, sched.agents[sched.active]] = modes[sched.active]
        return codes

    def detected(self) -> np.ndarray:
        """``(B, N)`` bool, flagged by online detection."""
        out = np.zeros((self.n_envs, self.n_agents), dtype=bool)
        episode = self.running()
        if episode.detector is not None:
            for b in range(self.n_envs):
                out[b, episode.flagged(b)] = True
        return out

    # Step --------------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Advance one control period with ``(B, N, n)`` actions (already clipped, finite).

        Actions of agents not controlled are ignored. Returns ``(observations (B, N, D),
        rewards (B, N), terminated (B, N), truncated)``: ``terminated`` marks agents that crashed
        in this step (their observation is their last), ``truncated`` that the horizon is
        reached. Rows of agents lost earlier are zeros.
        """
        episode = self.running()
        # actions of agents not controlled are ignored, and cost no effort; an offset action
        # is relative to where the agent believes it is (measured position)
        actions, desired = self.action_map.command(
            actions, self.controlled, self._positions_for_actions(), self.reference()
        )
        self.last_actions = actions
        episode.step(desired)
        self.step_count += 1
        crashed = episode.crashed()
        newly = crashed & self.alive
        self.frame = self.new_frame()
        # The neighbour pass and the Lloyd search run aside while the infos' reference actions
        # (the next step's reference with them), the sensing-field read and the observation
        # run here: the observation waits for the first, the reward for the second.
        self.frame.start_coverage()
        self.reference_actions()
        obs = self.observe()
        rewards = self.reward_model(self.frame, actions, self.controlled)
        if newly.any():
            # a new array, so that what was handed out of the old one (frames, masks) stays
            self.alive = _frozen(self.alive & ~crashed)
            self.frame = self.new_frame()
        return obs, rewards, newly, self.step_count >= self.max_cycles

    def observe(self) -> np.ndarray:
        """``(B, N, D)`` float32 observations of the current frame."""
        sim = self.running().sim
        return self.observer.observe(
            self.frame,
            sim.measured_state(),  # what the agents know: measured, not true, motion
            sim.config.params,
            self.mentors(),
            self.roles,
            self.time,
            self.beta(),
            self.reference()[..., : self.dim] if self.config.observation.reference else None,
        )

    def state(self) -> np.ndarray:
        """``(B, state_size)`` global states: agents' position, velocity and role; τ, β."""
        sim = self.running().sim
        return self.observer.global_state(
            sim.positions, sim.velocities, self.roles, self.time, self.beta()
        )

    def convergence_rates(self) -> np.ndarray:
        """``(B,)`` share of cooperative agents (current DNN, not faulty) in the zone."""
        episode = self.running()
        inside = self.frame.inside
        rates = np.ones(self.n_envs)
        for b, net in enumerate(episode.networks):
            coop = np.setdiff1d(net.cooperative, episode.active_faulty(b))
            if len(coop):
                rates[b] = float(inside[b, coop].mean())
        return rates

    def coverage_costs(self) -> np.ndarray:
        """``(B,)`` current Lloyd costs (m²); H_0 for a swarm with no live agent."""
        cost = self.frame.coverage_cost
        return np.where(np.isnan(cost), self.reward_model.initial_cost, cost)

    @property
    def initial_coverage_costs(self) -> np.ndarray:
        """``(B,)`` Lloyd costs H_0 at reset (m²)."""
        return self.reward_model.initial_cost.copy()


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def batch_infos(batch: SwarmBatch) -> dict[str, np.ndarray]:
    """Per-agent info arrays ``(B, N, ...)`` now: masks, roles, faults, flags, DNN actions.

    Also the world's: ``broadcast_age`` ``(B, N, n+1)`` control periods since each held
    mentor broadcast was sent (zeros on the ideal channel) and ``saturated_steps`` ``(B, N)``
    RK stages so far in which the actuator limits clipped an agent's inputs.
    """
    roles = batch.roles
    sim = batch.running().sim
    return {
        "controlled": batch.controlled.copy(),
        "alive": batch.alive.copy(),
        "role": roles.astype(np.int64),
        "fault": batch.fault_codes(),
        "detected": batch.detected(),
        "reference_action": batch.reference_actions(),
        "broadcast_age": sim.broadcast_age(),
        "saturated_steps": sim.saturated_steps.copy(),
    }


def check_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(actions)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"actions must be numeric, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise ValueError(f"actions must have shape {shape}, got {arr.shape}")
    # the row search runs only when something is wrong; the clip makes the float64 copy
    if not np.isfinite(arr).all():
        finite = np.isfinite(arr).reshape(len(arr), -1).all(axis=1)
        raise ValueError(f"actions are not finite at index {int(np.argmin(finite))}")
    return np.clip(arr, -1.0, 1.0, dtype=np.float64)


def check_reset_arguments(
    seeds: Sequence[int | None] | None,
    options: Sequence[dict[str, Any] | None] | None,
    n_envs: int,
) -> tuple[list[int | None], list[dict[str, Any]]]:
    """Per-swarm seeds and option dicts of a reset, checked whole before any swarm resets.

    Returns
    -------
    tuple
        ``n_envs`` seeds (int or None) and ``n_envs`` option dicts (copies; ``faults``
        parsed into :class:`~swarm_cover_env.core.faults.FaultSpec`).

    Raises
    ------
    TypeError
        If a seed is not a whole number or None (``True`` included), an option is not a dict,
        or ``faults`` is not a list of fault specs; the swarm index is named.
    ValueError
        If a seed is negative, a fault spec or a world is malformed, the swarms name
        different worlds, or the sequences do not have ``n_envs`` entries.
    """
    seed_list = [None] * n_envs if seeds is None else list(seeds)
    raw = [None] * n_envs if options is None else list(options)
    if len(seed_list) != n_envs or len(raw) != n_envs:
        raise ValueError(
            f"seeds and options must have {n_envs} entries, got {len(seed_list)}, {len(raw)}"
        )
    where = (lambda b: f" of swarm {b}") if n_envs > 1 else (lambda b: "")
    for b, seed in enumerate(seed_list):
        if seed is None:
            continue
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise TypeError(f"seed{where(b)} must be a whole number or None, got {seed!r}")
        if seed < 0:
            raise ValueError(f"seed{where(b)} must be >= 0, got {seed}")
    opts: list[dict[str, Any]] = []
    for b, option in enumerate(raw):
        if option is None:
            opts.append({})
            continue
        if not isinstance(option, dict):
            raise TypeError(
                f"options{where(b)} must be a dict or None, got {type(option).__name__}"
            )
        option = dict(option)
        if "faults" in option:
            faults = option["faults"]
            if isinstance(faults, str | bytes | dict) or not isinstance(faults, list | tuple):
                raise TypeError(
                    f"options['faults']{where(b)} must be a list of fault specs such as "
                    f"['static:2@5'], got {faults!r}"
                )
            try:
                option["faults"] = tuple(parse_fault_spec(f) for f in faults)
            except (TypeError, ValueError) as exc:
                raise type(exc)(f"options['faults']{where(b)}: {exc}") from None
        if "world" in option:
            try:
                option["world"] = as_world(option["world"])
            except (TypeError, ValueError) as exc:
                raise type(exc)(f"options['world']{where(b)}: {exc}") from None
        opts.append(option)
    worlds = [o.get("world") for o in opts]
    if any(w != worlds[0] for w in worlds):
        first = next(b for b, w in enumerate(worlds) if w != worlds[0])
        raise ValueError(
            f"options['world'] of swarm {first} differs from swarm 0's: the swarms of one "
            "batch fly in one world"
        )
    return seed_list, opts


def _seed_list(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    if seed is None:
        return [None] * n
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        return [int(seed) + b for b in range(n)]
    if isinstance(seed, bool | str | bytes | float) or not hasattr(seed, "__len__"):
        raise TypeError(f"seed must be a whole number, {n} seeds or None, got {seed!r}")
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int or {n} seeds, got {len(seeds)}")
    return seeds


class SwarmCoverBatchEnv:
    """B swarms as arrays: ``reset() -> (B, N, D)``, ``step((B, N, n)) -> (B, N, ...)``.

    Parameters
    ----------
    n_envs
        B >= 1.
    config
        :class:`~swarm_cover_env.config.EnvConfig` (and/or its fields as keywords).
    max_cycles
        Steps per episode (default ``config.max_steps``).

    Attributes
    ----------
    single_observation_space, single_action_space
        One agent's spaces (those of :class:`~swarm_cover_env.env.SwarmCoverEnv`).
    observation_space, action_space
        ``(B, N, D)`` and ``(B, N, n)`` boxes.
    batch
        The :class:`~swarm_cover_env.batch.SwarmBatch` (scenarios, episode, metrics).

    Notes
    -----
    ``step`` returns ``obs (B, N, D) float32, rewards (B, N) float64, terminated (B, N) bool,
    truncated (B, N) bool, infos``. ``infos`` is a dict of arrays: ``controlled`` and
    ``alive`` ``(B, N)`` (the masks for the next action: only controlled agents' actions are
    used), ``role``, ``fault`` ``(B, N)`` int64, ``detected`` ``(B, N)`` bool,
    ``reference_action`` ``(B, N, n)`` float32 (the DNN transport). Auto-reset is same-step
    (Gymnasium's ``AutoresetMode.SAME_STEP``): at the horizon the returned observations are
    the new episode's, and ``infos["final_obs"]``, ``infos["final_info"]`` and
    ``infos["episode"]`` (``r`` ``(B, N)`` returns, ``l`` length, ``rate`` and ``coverage``
    ``(B,)``) describe the one that ended. A terminated agent's row is zeros afterwards.

    Raises
    ------
    ValueError
        If ``n_envs`` < 1, or as :class:`~swarm_cover_env.config.EnvConfig`.
    """

    metadata = {"autoreset_mode": gymnasium.vector.AutoresetMode.SAME_STEP}  # noqa: RUF012 - Gymnasium's convention

    def __init__(
        self,
        n_envs: int = 1,
        config: EnvConfig | None = None,
        max_cycles: int | None = None,
        **fields: Any,
    ) -> None:
        self.config = config_from_kwargs(config, fields)
        self.batch = SwarmBatch(self.config, n_envs, max_cycles)
        self.num_envs = self.batch.n_envs
        b, n_agents, d, n = self.num_envs, self.batch.n_agents, self.batch.obs_dim, self.batch.dim
        self.single_observation_space = gymnasium.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (d,), np.float32
        )
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.observation_space = gymnasium.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (b, n_agents, d), np.float32
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (b, n_agents, n), np.float32)
        self._returns = np.zeros((b, n_agents))
        self._started = False

    def reset(
        self,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | Sequence[dict[str, Any] | None] | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Start an episode in every swarm.

        Parameters
        ----------
        seed
            An int seeds swarm b with ``seed + b``; or one seed per swarm; None continues each
            swarm's generator.
        options
            One dict for every swarm or one per swarm (``faults``, ``formation_seed``, as in
            :meth:`SwarmCoverEnv.reset <swarm_cover_env.env.SwarmCoverEnv.reset>`).

        Raises
        ------
        ValueError
            On sequences of the wrong length, or as the single env's reset.
        """
        b = self.num_envs
        opts = [options] * b if options is None or isinstance(options, dict) else list(options)
        obs = self.batch.reset(_seed_list(seed, b), opts)
        self._returns[:] = 0.0
        self._started = True
        return obs, self.infos()

    def infos(self) -> dict[str, np.ndarray]:
        """The per-agent info arrays of the current step (see the class notes)."""
        return batch_infos(self.batch)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every swarm one control period; auto-reset at the horizon.

        Raises
        ------
        ValueError
            Before :meth:`reset`, or on actions of the wrong shape, dtype or non-finite values.
        """
        if not self._started:
            raise ValueError("step() before reset(): call reset() first")
        batch = self.batch
        acts = check_actions(actions, self.action_space.shape)
        was_alive = batch.alive  # read-only; a step replaces it rather than changing it
        obs, rewards, terminated, done = batch.step(acts)
        rewards = np.where(was_alive, rewards, 0.0)
        self._returns += rewards
        truncated = np.broadcast_to(done, terminated.shape) & was_alive & ~terminated
        infos: dict[str, Any] = self.infos()
        if done:
            infos["final_obs"] = obs
            infos["final_info"] = dict(infos)
            infos["episode"] = {
                "r": self._returns.copy(),
                "l": np.full(self.num_envs, batch.step_count),
                "rate": batch.convergence_rates(),
                "coverage": batch.coverage_costs() / batch.initial_coverage_costs,
            }
            obs, fresh = self.reset()  # each swarm's generator continues
            infos.update(fresh)
        return obs, rewards, terminated, truncated.copy(), infos

    def close(self) -> None:
        """Nothing to release (no figures, no processes)."""
