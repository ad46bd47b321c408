"""Uncooperative behaviours and their schedules: fault injection for swarms.

A :class:`FaultSpec` names the faulty agents (explicitly, or a count / fraction drawn with the
episode's generator), a behaviour ``mode``, an ``onset`` time and the network's
``awareness``. :class:`FaultSchedule` turns resolved specs into what the simulator needs at
each control step: desired-position overrides, frozen broadcasts and crash events.

Modes (after onset; before it the agent is cooperative):

=============  ==============================================================================
static         holds its initial position ``a_i`` (the paper's uncooperative agent)
freeze         holds the position it had at onset
drift          moves at constant velocity (``speed`` m/s, random horizontal direction)
random-walk    desired position performs a Gaussian random walk (``speed`` m/s^½ scale)
adversarial    flies away from the target zone centre at ``speed`` m/s, dragging its mentees
silent         flies on with its own reference but stops broadcasting: mentees see its
               position at onset
crash          loses thrust at onset, falls and is terminated at the ground; when known, its
               mentees use its last position before the crash
=============  ==============================================================================

Awareness: ``"known"``: at onset the network is rebuilt as the Actual DNN with the faulty agents
in ``V_u`` (paper Scenario 2 when onset = 0); ``"unknown"``: the Nominal DNN stays and mentees
keep following the faulty agent (or its stale broadcast); ``"detected"``: nobody is told, but
the mentees run the online residual test of :mod:`~swarm_cover_env.core.detection` and the
Actual DNN is rebuilt, blended in from the current reference, when they flag an agent.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_cover_env.core.roles import Role

__all__ = [
    "AWARENESS",
    "FAULT_MODES",
    "FaultSchedule",
    "FaultSpec",
    "eligible_agents",
    "parse_fault_spec",
]

FAULT_MODES = ("static", "freeze", "drift", "random-walk", "adversarial", "silent", "crash")
AWARENESS = ("known", "unknown", "detected")
_MOVING_MODES = ("drift", "random-walk", "adversarial")  # desired position changes with time


@dataclass(frozen=True)
class FaultSpec:
    """Which agents fail, how, when, and whether the network knows.

    Attributes
    ----------
    mode
        One of :data:`FAULT_MODES`.
    agents
        Explicit agent indices (interior, non-core agents only), or None to draw.
    count
        Number of agents to draw with the episode's generator (if ``agents`` is None).
    fraction
        Fraction of the eligible agents to draw (if ``agents`` and ``count`` are None).
    onset
        Time (s) at which the fault starts, >= 0.
    awareness
        ``"known"``, ``"unknown"`` or ``"detected"``.
    speed
        Speed scale (m/s) of drift, random-walk and adversarial modes, >= 0.

    Raises
    ------
    ValueError
        On an unknown mode or awareness, no selector or several, or out-of-range numbers.
    """

    mode: str = "static"
    agents: tuple[int, ...] | None = None
    count: int | None = None
    fraction: float | None = None
    onset: float = 0.0
    awareness: str = "known"
    speed: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in FAULT_MODES:
            raise ValueError(f"FaultSpec.mode must be one of {FAULT_MODES}, got {self.mode!r}")
        if self.awareness not in AWARENESS:
            raise ValueError(
                f"FaultSpec.awareness must be one of {AWARENESS}, got {self.awareness!r}"
            )
        chosen = [
            name for name in ("agents", "count", "fraction") if getattr(self, name) is not None
        ]
        if len(chosen) != 1:
            raise ValueError(
                f"FaultSpec needs exactly one of agents, count, fraction; got {chosen or 'none'}"
            )
        if self.agents is not None:
            object.__setattr__(self, "agents", _agent_tuple(self.agents))
        if self.count is not None and (
            isinstance(self.count, bool)
            or not isinstance(self.count, int | np.integer)
            or self.count < 0
        ):
            raise ValueError(f"FaultSpec.count must be a whole number >= 0, got {self.count!r}")
        if self.fraction is not None and not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"FaultSpec.fraction must be in [0, 1], got {self.fraction!r}")
        if not (np.isfinite(self.onset) and self.onset >= 0):
            raise ValueError(f"FaultSpec.onset must be finite and >= 0, got {self.onset!r}")
        if not (np.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f"FaultSpec.speed must be finite and >= 0, got {self.speed!r}")

    def resolve(self, eligible: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The faulty agents: explicit ones (checked against ``eligible``) or drawn from it.

        Raises
        ------
        ValueError
            If a named agent is not eligible (a leader, out of range) or too many are asked.
        """
        eligible = np.asarray(eligible, dtype=np.int64)
        if self.agents is not None:
            bad = [a for a in self.agents if a not in set(eligible.tolist())]
            if bad:
                raise ValueError(
                    f"FaultSpec.agents: agent {bad[0]} cannot be faulty (only "
                    "interior non-core agents can; leaders are boundary/core)"
                )
            if len(set(self.agents)) != len(self.agents):
                raise ValueError("FaultSpec.agents repeats an agent")
            return np.array(sorted(self.agents), dtype=np.int64)
        count = int(self.count) if self.count is not None else round(self.fraction * len(eligible))  # type: ignore[operator]
        if count > len(eligible):
            raise ValueError(
                f"FaultSpec asks for {count} faulty agents, only {len(eligible)} are eligible"
            )
        return np.sort(rng.choice(eligible, size=count, replace=False))


def _agent_tuple(agents: Any) -> tuple[int, ...]:
    """Agent indices as a tuple of ints; no silent truncation, string splitting or bools."""
    if isinstance(agents, str | bytes) or not isinstance(agents, Sequence | np.ndarray):
        raise TypeError(
            f"FaultSpec.agents must be a sequence of agent indices, got {type(agents).__name__}"
            f" {agents!r}"
        )
    out = []
    for position, item in enumerate(agents):
        if isinstance(item, bool | np.bool_) or not isinstance(item, int | np.integer):
            raise TypeError(f"FaultSpec.agents[{position}] must be an integer index, got {item!r}")
        if item < 0:
            raise ValueError(f"FaultSpec.agents[{position}] = {item} is negative")
        out.append(int(item))
    return tuple(out)


def parse_fault_spec(value: FaultSpec | dict[str, Any] | str) -> FaultSpec:
    """A FaultSpec from itself, a dict of its fields, or ``"mode:count[@onset][:awareness]"``.

    Examples: ``"static:5"``, ``"freeze:3@5"``, ``"silent:0.1@2:unknown"``,
    ``"drift:5@5:detected"`` (a fraction when the number has a decimal point; awareness
    ``known`` when omitted).

    Raises
    ------
    ValueError
        If the text does not parse or a field is invalid.
    TypeError
        If the value is of another type.
    """
    if isinstance(value, FaultSpec):
        return value
    if isinstance(value, dict):
        return FaultSpec(**value)
    if not isinstance(value, str):
        raise TypeError(
            f"a fault spec must be a FaultSpec, dict or str, got {type(value).__name__}"
        )
    parts = value.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"fault spec {value!r} must look like 'mode:count[@onset][:awareness]'")
    mode, amount = parts[0], parts[1]
    onset = 0.0
    if "@" in amount:
        amount, onset_text = amount.split("@", 1)
        onset = float(onset_text)
    awareness = parts[2] if len(parts) == 3 else "known"
    try:
        number: dict[str, Any] = (
            {"fraction": float(amount)} if "." in amount else {"count": int(amount)}
        )
    except ValueError:
        raise ValueError(f"fault spec {value!r}: {amount!r} is not a count or fraction") from None
    return FaultSpec(mode=mode, onset=onset, awareness=awareness, **number)


@dataclass
class FaultSchedule:
    """Runtime state of the faults of one swarm.

    Parameters
    ----------
    agents
        ``(F,)`` faulty agents; ``modes``, ``onsets``, ``aware``, ``speeds`` per agent.
    initial_positions
        ``(N, 3)`` initial positions (z = h in planar missions).
    zone_center
        ``(3,)`` centre of the target zone (z = h in planar missions).
    planar
        Whether motion is planar (drift and walks stay horizontal).
    rng
        The episode's generator (directions and walks).
    awareness
        Per agent ``"known"``, ``"unknown"`` or ``"detected"``; None: from ``aware``.
    """

    agents: np.ndarray
    modes: list[str]
    onsets: np.ndarray
    aware: np.ndarray
    speeds: np.ndarray
    initial_positions: np.ndarray
    zone_center: np.ndarray
    planar: bool
    rng: np.random.Generator
    awareness: list[str] | None = None
    active: np.ndarray = field(init=False)
    onset_positions: np.ndarray = field(init=False)
    desired: np.ndarray = field(init=False)
    directions: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = len(self.agents)
        if self.awareness is None:
            self.awareness = ["known" if k else "unknown" for k in self.aware]
        self.active = np.zeros(n, dtype=bool)
        self.onset_positions = np.zeros((n, 3))
        self.desired = np.zeros((n, 3))
        direction = self.rng.normal(size=(n, 3))
        if self.planar:
            direction[:, 2] = 0.0
        norm = np.linalg.norm(direction, axis=1, keepdims=True)
        self.directions = direction / np.where(norm > 0, norm, 1.0)

    @classmethod
    def from_specs(
        cls,
        specs: Iterable[tuple[FaultSpec, np.ndarray]],
        initial_positions: np.ndarray,
        zone_center: np.ndarray,
        planar: bool,
        rng: np.random.Generator,
    ) -> FaultSchedule:
        """Build from resolved ``(spec, agents)`` pairs; an agent named twice keeps the first.

        Raises
        ------
        ValueError
            If an agent appears in two specs.
        """
        agents, modes, onsets, aware, speeds, awareness = [], [], [], [], [], []
        for spec, chosen in specs:
            for agent in chosen.tolist():
                if agent in agents:
                    raise ValueError(f"agent {agent} is named by two fault specs")
                agents.append(agent)
                modes.append(spec.mode)
                onsets.append(spec.onset)
                aware.append(spec.awareness == "known")
                awareness.append(spec.awareness)
                speeds.append(spec.speed)
        return cls(
            np.array(agents, dtype=np.int64),
            modes,
            np.array(onsets, float),
            np.array(aware, bool),
            np.array(speeds, float),
            np.asarray(initial_positions, float),
            np.asarray(zone_center, float),
            planar,
            rng,
            awareness,
        )

    def extend(self, other: FaultSchedule) -> None:
        """Append the faults of ``other`` (mid-episode injection).

        Raises
        ------
        ValueError
            If an agent is already faulty.
        """
        clash = np.intersect1d(self.agents, other.agents)
        if len(clash):
            raise ValueError(f"agent {int(clash[0])} is already faulty")
        for name in (
            "agents",
            "onsets",
            "aware",
            "speeds",
            "active",
            "onset_positions",
            "desired",
            "directions",
        ):
            setattr(self, name, np.concatenate([getattr(self, name), getattr(other, name)]))
        self.modes = self.modes + other.modes
        self.awareness = list(self.awareness or []) + list(other.awareness or [])

    def positions_at_onset(self, agents: np.ndarray) -> np.ndarray:
        """``(k, 3)`` positions the faulty ``agents`` had at their onset.

        Raises
        ------
        ValueError
            If an agent is not in this schedule.
        """
        row = {int(a): i for i, a in enumerate(self.agents)}
        missing = [int(a) for a in agents if int(a) not in row]
        if missing:
            raise ValueError(f"agent {missing[0]} is not faulty in this schedule")
        return self.onset_positions[[row[int(a)] for a in agents]]

    def settled(self, t: float) -> bool:
        """Whether stepping at ``t`` or later changes nothing any more.

        True once every fault has started and none moves with time (static, freeze, silent,
        crash after its thrust cut): overrides, broadcasts and the known set stay as they are.
        """
        if not np.all(self.active):
            return False
        return not any(mode in _MOVING_MODES for mode in self.modes)

    def known_agents(self, t: float) -> np.ndarray:
        """Faulty agents whose fault the network knows at time t (built into V_u)."""
        return self.agents[self.aware & (self.onsets <= t + 1e-9)]

    def step(
        self, t: float, positions: np.ndarray, period: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance the behaviours to time t.

        Parameters
        ----------
        t
            Current time (s).
        positions
            ``(N, 3)`` actual positions.
        period
            Control period (s), the random-walk time step.

        Returns
        -------
        override_agents, override_desired
            Agents driven by the world and their desired positions ``(k, 3)``.
        silent_agents
            Agents whose broadcast is frozen (their onset positions are in
            :attr:`onset_positions`): silent agents, and crashed agents the network knows.
        new_crashes
            Agents whose crash starts now.
        """
        starting = ~self.active & (self.onsets <= t + 1e-9)
        if np.any(starting):
            self.onset_positions[starting] = positions[self.agents[starting]]
            self.desired[starting] = self.onset_positions[starting]
            self.active |= starting
        modes = np.array(self.modes, dtype=object)
        elapsed = np.maximum(t - self.onsets, 0.0)[:, None]
        for mode in ("static", "freeze", "drift", "random-walk", "adversarial"):
            sel = self.active & (modes == mode)
            if not np.any(sel):
                continue
            if mode == "static":
                self.desired[sel] = self.initial_positions[self.agents[sel]]
            elif mode == "freeze":
                self.desired[sel] = self.onset_positions[sel]
            elif mode == "drift":
                self.desired[sel] = (
                    self.onset_positions[sel]
                    + self.directions[sel] * self.speeds[sel, None] * elapsed[sel]
                )
            elif mode == "random-walk":
                kick = self.rng.normal(size=(int(sel.sum()), 3))
                if self.planar:
                    kick[:, 2] = 0.0
                self.desired[sel] += kick * self.speeds[sel, None] * np.sqrt(period)
            else:  # adversarial: straight away from the zone centre
                away = self.onset_positions[sel] - self.zone_center
                if self.planar:
                    away[:, 2] = 0.0
                norm = np.linalg.norm(away, axis=1, keepdims=True)
                away = away / np.where(norm > 0, norm, 1.0)
                self.desired[sel] = (
                    self.onset_positions[sel] + away * self.speeds[sel, None] * elapsed[sel]
                )
        driven = self.active & np.isin(
            modes, ["static", "freeze", "drift", "random-walk", "adversarial"]
        )
        # A known crash is cut out of the network: its mentees use its last good position
        # instead of following it to the ground (unknown crashes drag their mentees down).
        silent = self.active & ((modes == "silent") | ((modes == "crash") & self.aware))
        crashes = starting & (modes == "crash")
        return self.agents[driven], self.desired[driven], self.agents[silent], self.agents[crashes]

    def describe(self) -> list[dict[str, Any]]:
        """Per faulty agent: id, mode, onset, awareness, active."""
        return [
            {
                "agent": int(a),
                "mode": m,
                "onset": float(o),
                "awareness": k,
                "active": bool(act),
            }
            for a, m, o, k, act in zip(
                self.agents, self.modes, self.onsets, self.awareness or [], self.active, strict=True
            )
        ]

    def detecting(self) -> bool:
        """Whether any fault is to be found by online detection (awareness ``"detected"``)."""
        return "detected" in (self.awareness or [])


def eligible_agents(roles: np.ndarray, exclude: Sequence[int] = ()) -> np.ndarray:
    """Agents that may be faulty: cooperative ones, minus ``exclude``, sorted ``(k,)`` int64."""
    return np.setdiff1d(
        np.flatnonzero(roles == Role.COOPERATIVE), np.asarray(exclude, dtype=np.int64)
    )
