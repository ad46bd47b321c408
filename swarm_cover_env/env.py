"""PettingZoo parallel environment over the episode engine: DNN transport with faults.

The env maps the batched engine :class:`~swarm_cover_env.batch.SwarmBatch` with B = 1 (one
:class:`~swarm_cover_env.core.episode.Episode`, actions, observations, rewards) to PettingZoo's
dicts: the vector envs run the same code with B swarms, so they give the same numbers. It
implements no physics, no network and no fault behaviour of its own.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import EzPickle
from pettingzoo import ParallelEnv

from swarm_cover_env.batch import SwarmBatch
from swarm_cover_env.config import EnvConfig, config_from_kwargs
from swarm_cover_env.core.episode import Episode
from swarm_cover_env.core.faults import FAULT_MODES, FaultSpec
from swarm_cover_env.core.roles import ROLE_NAMES, Role
from swarm_cover_env.core.transport import TransportNetwork
from swarm_cover_env.observations import OBS_BOUND

__all__ = ["SwarmCoverEnv"]


class SwarmCoverEnv(ParallelEnv, EzPickle):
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
    ``uas_0 … uas_{N-1}``. A crashed agent (altitude below 0, tilt beyond ``max_tilt``, or singular
    control) is terminated and leaves ``agents``.

    ## Action Space
    ``Box(-1, 1, (n,), float32)`` per agent (n = 2 for planar missions, 3 in 3D); see
    :class:`~swarm_cover_env.config.ActionConfig` for the three modes. Actions are held over
    the control period; the
    tracking law runs at every physics stage. Out-of-range actions are clipped to [-1, 1]
    (in-range actions are never altered); NaN/inf, wrong shapes or dtypes raise ValueError.

    ## Observation Space
    ``Box(-10, 10, (D,), float32)`` per agent, every feature normalized and clipped. With L the
    workspace scale (largest initial distance to the zone centre) and λ the pole:

    ====================================  ======  ==============================================
    feature                               size    normalization
    ====================================  ======  ==============================================
    position relative to zone centre      n       / L
    velocity, acceleration, jerk          3n      / (0.25 λ L), / (0.15 λ² L), / (0.2 λ³ L)
    mentors' relative positions           (n+1)n  / L (zeros when none)
    has-mentors flag                      1       0 or 1
    k nearest agents: rel. pos, vel       2kn     / L, / (0.25 λ L)
    offset to sensed targets' centroid    n       / sensing radius (zeros when none sensed)
    sensed target density                 1       count / max count in any sensing disc
    mission phase τ, schedule β(t)        2       in [0, 1]
    role one-hot                          4       boundary, core, cooperative, uncooperative
    DNN desired position − own, nearest   n, n    / L, / L (only with
    sample of D − DNN desired position            ``ObservationConfig.reference``)
    ====================================  ======  ==============================================

    The sensed targets are the samples within the sensing radius. Their count and coordinate
    sum are computed exactly at reset on a grid of spacing radius/4 and interpolated
    multilinearly at the agent (O(1) per agent; see
    :class:`~swarm_cover_env.observations.SensingField`). Neighbours at exactly equal distances
    are ordered by agent index.

    ``state()`` is the global state: every agent's normalized position and velocity and role,
    then τ and β.

    ## Rewards
    Per agent and step (weights in :class:`~swarm_cover_env.config.RewardConfig`, T steps per
    episode):

    ==========  ============================================================  ==========
    term        value                                                         scope
    ==========  ============================================================  ==========
    coverage    ``(H_{t−1} − H_t) / H_0``, H the Lloyd cost of the samples    team
    credit      ``(C_{i,t} − C_{i,t−1}) / H_0`` with ``C_i = H_{−i} − H``     local
                (weight ``coverage_credit``, 0 by default)
    in-zone     ``1[r_i in zone ⊕ margin] / T``                               local
    collision   ``−(#agents within safety_distance) / T``                     local
    effort      ``−‖a_i‖² / T``                                               local
    ==========  ============================================================  ==========

    ``reward_i = coverage + (1 − mix)·mean_j(local_j) + mix·local_i`` (mean over controlled
    agents). :meth:`team_metrics` gives the convergence rate, coverage cost and minimum
    separation.

    ## Infos
    Every value is a number or a fixed-shape array, with the same keys at every step (so that
    array-only libraries such as TorchRL can stack them):

    ======================  =========  ==========================================================
    key                     dtype      meaning
    ======================  =========  ==========================================================
    ``role``                int64      role code: ``env.role_names[code]`` is ``"boundary"``,
                                       ``"core"``, ``"cooperative"`` or ``"uncooperative"``
    ``controlled``          bool       the agent's action drives it
    ``action_overridden``   bool       the world drives it (leader, faulty, uncooperative)
    ``reference_action``    float32    ``(n,)`` the action that reproduces the DNN transport
    ``fault``               int64      active fault mode, ``env.fault_names[code]``; -1 for none
    ``detected``            bool       flagged by its mentees' online detection (``detect``)
    ``broadcast_age``       int64      ``(n+1,)`` control periods since each mentor broadcast it
                                       holds was sent (``EnvConfig.world``'s channel; zeros when
                                       ideal or without a mentor)
    ``saturated_steps``     int64      RK stages so far in which the actuator limits clipped its
                                       inputs (``world.actuators``; 0 without limits)
    ======================  =========  ==========================================================

    With ``EnvConfig.world``'s sensing model on, observations, actions and the scripted
    baselines use the measured, not the true, positions and velocities (white noise plus a
    random-walk bias); rewards and metrics use the truth.

    ## Starting State
    Agents hover at the scenario's formation (a new formation per reset seed when
    ``randomize_formation``), z = h in planar missions.

    ## Episode End
    Truncation after ``mission_time / control_period`` steps (or ``max_cycles``); per-agent
    termination on crash.

    ## Faults
    ``reset(options={"faults": [...]})`` or ``EnvConfig.faults`` (sampled every episode), or
    :meth:`inject_fault` mid-episode; see :mod:`swarm_cover_env.core.faults`. The scenario's own
    uncooperative agents are static, known faults from t = 0.

    ## Arguments
    ``SwarmCoverEnv(config=None, render_mode=None, max_cycles=None, **fields)``: an
    :class:`~swarm_cover_env.config.EnvConfig` and/or its fields as keywords (unknown keywords
    raise TypeError). The env pickles (``EzPickle``): unpickling rebuilds it from these
    arguments, unreset.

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
        EzPickle.__init__(self, config, render_mode, max_cycles, **kwargs)
        self.config = config_from_kwargs(config, kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or "
                f"None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        if max_cycles is not None and (
            isinstance(max_cycles, bool) or int(max_cycles) != max_cycles or max_cycles < 1
        ):
            raise ValueError(f"max_cycles must be a whole number >= 1, got {max_cycles!r}")
        self.max_cycles = int(max_cycles) if max_cycles is not None else self.config.max_steps
        self._batch = SwarmBatch(self.config, 1, self.max_cycles)
        self.dim = self._batch.dim
        self.n_agents = self._batch.n_agents
        self.possible_agents = [f"uas_{i}" for i in range(self.n_agents)]
        self.agent_index = {name: i for i, name in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.role_names = ROLE_NAMES
        self.fault_names = FAULT_MODES
        self.obs_dim = self._batch.obs_dim
        # One Space object per agent, made on first use: seeding or sampling one agent's space
        # leaves the others alone, and each call returns the same object (as PettingZoo asks).
        self._obs_spaces: dict[str, gymnasium.spaces.Box] = {}
        self._act_spaces: dict[str, gymnasium.spaces.Box] = {}
        self.state_space = gymnasium.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self._batch.state_size,), np.float32
        )
        self._figure: Any = None
        self._seeded = False

    # Spaces (one object per agent, the same every call, as PettingZoo expects) -------------
    def _check_agent(self, agent: str) -> None:
        if agent not in self.agent_index:
            raise ValueError(f"unknown agent {agent!r}; agents are uas_0 … uas_{self.n_agents - 1}")

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """The observation space of ``agent``: ``Box(±OBS_BOUND, (obs_dim,), float32)``.

        Every agent has its own Space object (equal to the others'), so seeding or sampling
        one does not move another's; repeated calls return the same object.

        Raises
        ------
        ValueError
            If ``agent`` is not one of :attr:`possible_agents`.
        """
        space = self._obs_spaces.get(agent)
        if space is None:
            self._check_agent(agent)
            space = gymnasium.spaces.Box(-OBS_BOUND, OBS_BOUND, (self.obs_dim,), np.float32)
            self._obs_spaces[agent] = space
        return space

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """The action space of ``agent``: ``Box(-1, 1, (n,), float32)``, one object per agent.

        Raises
        ------
        ValueError
            If ``agent`` is not one of :attr:`possible_agents`.
        """
        space = self._act_spaces.get(agent)
        if space is None:
            self._check_agent(agent)
            space = gymnasium.spaces.Box(-1.0, 1.0, (self.dim,), np.float32)
            self._act_spaces[agent] = space
        return space

    # Episode -----------------------------------------------------------------------------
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
            On bad fault specs, a negative formation seed, or a formation of another size.
        """
        obs = self._batch.reset([seed], [options])[0]
        self.scenario = self._batch.scenarios[0]
        self.agents = list(self.possible_agents)
        out = {name: obs[i] for i, name in enumerate(self.possible_agents)}
        infos = self._infos()
        if self.render_mode == "human":
            self.render()
        return out, infos

    @property
    def batch(self) -> SwarmBatch:
        """The engine this env adapts (B = 1): what array policies act on."""
        return self._batch

    @property
    def episode(self) -> Episode | None:
        """The running :class:`~swarm_cover_env.core.episode.Episode` (B = 1), None before reset."""
        return self._batch.episode

    @property
    def step_count(self) -> int:
        """Steps since reset."""
        return self._batch.step_count

    @property
    def alive(self) -> np.ndarray:
        """``(N,)`` bool, agents not terminated."""
        return self._batch.alive[0]

    @property
    def _last_actions(self) -> np.ndarray:
        return self._batch.last_actions[0]

    def _running(self) -> Episode:
        return self._batch.running()

    @property
    def network(self) -> TransportNetwork:
        """The current DNN transport (the Actual DNN once faults are known)."""
        return self._running().networks[0]

    @property
    def sim(self) -> Any:
        """The episode's :class:`~swarm_cover_env.core.sim.Simulator` (B = 1), read-only use."""
        return self._running().sim

    @property
    def faults(self) -> Any:
        """The episode's :class:`~swarm_cover_env.core.faults.FaultSchedule`."""
        return self._running().schedules[0]

    @property
    def time(self) -> float:
        """Mission time (s)."""
        return self._running().t

    @property
    def roles(self) -> np.ndarray:
        """``(N,)`` current role codes (active faulty agents count as uncooperative)."""
        return self._batch.roles[0]

    @property
    def controlled(self) -> np.ndarray:
        """``(N,)`` bool, agents whose actions drive them (cooperative, healthy, alive)."""
        return (self.roles == Role.COOPERATIVE) & self.alive

    def detections(self) -> list[dict[str, Any]]:
        """Online detection's flags this episode, in time order.

        Each is a dict: ``agent``, ``time``, ``observers`` (its mentees that flagged it),
        ``residual`` and ``bound`` (m).
        """
        events = self._running().detections
        return [{k: v for k, v in e.as_dict().items() if k != "env"} for e in events]

    def watched_faulty(self) -> list[int]:
        """Faulty agents a healthy mentee watched after their onset (detectable ones)."""
        return self._running().watched_faulty(0).tolist()

    def scored_agents(self) -> np.ndarray:
        """Agents a convergence rate counts: cooperative in the Nominal DNN, not faulty."""
        return self._running().scored_agents(0)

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
        return self._running().inject(spec, exclude=np.flatnonzero(~self.alive))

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
        # An agent that has left ``agents`` (crashed) may still get an action from a client
        # that batches every possible agent (PettingZoo's own aec_to_parallel wrapper,
        # PufferLib, AgileRL): it is ignored, as those wrappers do; its value is not read.
        actions = {name: value for name, value in actions.items() if name in live}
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
        return self._batch.reference()[0]

    def reference_positions(self) -> np.ndarray:
        """``(N, n)`` the DNN transport's desired positions now (what ``reference_action`` asks)."""
        return self._reference()[:, : self.dim].copy()

    def agent_positions(self) -> np.ndarray:
        """``(N, n)`` copy of the agents' actual positions (m), planar missions x-y only."""
        return self._batch.positions()[0]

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
        return self._batch.action_for_desired(want[None])[0]

    def reference_actions(self) -> np.ndarray:
        """``(N, n)`` float32 actions reproducing the DNN reference (clipped to [-1, 1])."""
        return self._batch.reference_actions()[0]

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

        ``actions`` maps agent names to ``(n,)`` arrays in [-1, 1] (clipped). Agents not
        controlled (leaders, uncooperative, faulty) may be given an action or not; it is
        ignored. So are actions for agents that have already left :attr:`agents` (crashed):
        clients that send every possible agent work unchanged.

        Raises
        ------
        ValueError
            On an unknown agent key, a missing action of a controlled agent, or a non-finite,
            mis-shaped or non-numeric action of a live agent (the agent is named).
        """
        if not self.agents:
            raise ValueError("step() called on a finished episode: call reset()")
        parsed = self._parse_actions(actions)
        obs, rewards, newly, truncate = self._batch.step(parsed[None])
        # per agent through lists (Python bools and floats, row views): no numpy call each
        index = [self.agent_index[a] for a in self.agents]
        crashed, reward_list, rows = newly[0].tolist(), rewards[0].tolist(), list(obs[0])
        terminations = {a: crashed[i] for a, i in zip(self.agents, index, strict=True)}
        truncations = {a: truncate and not terminations[a] for a in self.agents}
        infos = self._infos()
        rewards_out = {a: reward_list[i] for a, i in zip(self.agents, index, strict=True)}
        obs_out = {a: rows[i] for a, i in zip(self.agents, index, strict=True)}
        infos_out = {a: infos[a] for a in self.agents}
        self.agents = [a for a in self.agents if not (terminations[a] or truncations[a])]
        if self.render_mode == "human":
            self.render()
        return obs_out, rewards_out, terminations, truncations, infos_out

    # Observations, state, metrics, infos --------------------------------------------------
    def state(self) -> np.ndarray:
        """Global state: all agents' normalized position, velocity and role, then τ and β."""
        return self._batch.state()[0]

    def team_metrics(self) -> dict[str, float]:
        """Convergence rate (cooperative agents of the current DNN), coverage cost, min sep.

        Also ``saturated_steps``: RK stages in which an agent's input was clipped by actuator
        limits, summed over the agents and the episode so far (0 without limits).
        """
        batch = self._batch
        return {
            "time": self.time,
            "convergence_rate": float(batch.convergence_rates()[0]),
            "coverage_cost": float(batch.coverage_costs()[0]),
            "min_separation": float(batch.frame.min_separation[0]),
            "saturated_steps": float(batch.running().sim.saturated_steps[0].sum()),
        }

    @property
    def initial_coverage_cost(self) -> float:
        """Coverage cost H_0 at reset (m²): divide ``team_metrics()["coverage_cost"]`` by it."""
        return float(self._batch.initial_coverage_costs[0])

    def _infos(self) -> dict[str, dict[str, Any]]:
        batch = self._batch
        roles, ctrl = self.roles, self.controlled
        ref = batch.reference_actions()[0]
        fault_code = batch.fault_codes()[0]
        detected = batch.detected()[0]
        sim = batch.running().sim
        age, saturated = sim.broadcast_age()[0], sim.saturated_steps[0]
        ctrl = np.asarray(ctrl, dtype=bool)
        # iterating the arrays hands out numpy scalars and rows (np.int64, np.bool_, views),
        # without a numpy call per agent and field
        columns = zip(
            self.possible_agents,
            np.asarray(roles, dtype=np.int64),
            ctrl,
            ~ctrl,
            ref,
            fault_code,
            detected,
            age,
            np.asarray(saturated, dtype=np.int64),
            strict=True,
        )
        return {
            name: {
                "role": role,
                "controlled": on,
                "action_overridden": off,
                "reference_action": action,
                "fault": fault,
                "detected": flag,
                "broadcast_age": age_i,
                "saturated_steps": steps,
            }
            for name, role, on, off, action, fault, flag, age_i, steps in columns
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
        draw_formation(
            ax,
            self.network,
            self.agent_positions()[:, :2],
            zone=self.scenario.zone if self.dim == 2 else None,
            fan=False,
            faulty=self._running().active_faulty(),
            margin=self.config.reward.margin,
        )
        team = self.team_metrics()
        ax.set_title(f"t = {self.time:.1f} s, converged {team['convergence_rate']:.0%}")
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
