"""The imperfect world: wind and turbulence, sensor noise, lossy and late broadcasts.

Every model is off by default (a :class:`WorldConfig` with nothing set changes no number the
simulator computes), batched over B swarms × N agents, and seeded per swarm, so a swarm flies
the same whatever batch it is in. The simulator draws each model once per control period and
holds the draw over the period's RK4 steps (sensors and radios run at the control rate).

* **Wind** (:class:`WindConfig`): a mean wind plus turbulence from Dryden shaping filters on
  white noise (MIL-F-8785C forms: first order along the mean wind, second order across it and
  vertically), one independent process per agent, acting as linear drag ``a = k_d (w − v)`` on
  the 14-state dynamics. The filters are sampled exactly (the discrete process has the
  continuous filter's autocorrelation at the sample times).
* **Sensing** (:class:`SensingConfig`): each agent measures its position with white noise plus
  a random-walk bias (GPS-like) and its velocity with white noise. The controller and the
  broadcasts use the measurement; metrics keep the truth. In the tracking law position and
  velocity enter only through ``k4 (r_d − r) − k3 ṙ``, so the measurement error acts exactly as
  a shift of the desired position by ``−(n_p + (k3/k4) n_v)``: that is how it is applied.
* **Communication** (:class:`CommsConfig`): every mentor → mentee link delivers the mentor's
  broadcast ``latency`` seconds (whole control periods) late, or loses it, independently per
  link and period (Bernoulli) or in bursts (a two-state Gilbert–Elliott channel). A mentee
  holds the last value it received; its age is known (:meth:`CommsChannel.age`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import linalg

__all__ = [
    "GUST_FIELDS",
    "ActuatorConfig",
    "BlockDraws",
    "CommsChannel",
    "CommsConfig",
    "DrydenFilter",
    "SensingConfig",
    "WindConfig",
    "WindField",
    "WorldConfig",
    "as_world",
    "dryden_autocorrelation",
    "mil_low_altitude_scales",
    "world_from_settings",
    "world_from_text",
]


def _finite(value: Any, name: str, *, low: float = 0.0, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    if not (math.isfinite(value) and low <= value <= high):
        raise ValueError(f"{name} must be finite and in [{low:g}, {high:g}], got {value!r}")
    return float(value)


def mil_low_altitude_scales(altitude: float) -> tuple[np.ndarray, np.ndarray]:
    """Turbulence length scales and intensity ratios of MIL-F-8785C at low altitude.

    For altitude h (ft in the standard; the forms are dimensionless ratios once h is in the
    same unit as the scales, here metres, clamped to h >= 1 m):
    ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``, and
    ``σ_u / σ_w = σ_v / σ_w = 1 / (0.177 + 0.000823 h)^0.4``.

    Returns
    -------
    (lengths, ratios)
        ``(3,)`` length scales (m) along, across and vertical, and ``(3,)`` intensity ratios
        ``σ_axis / σ_u`` (1, 1, σ_w/σ_u).
    """
    h = max(1.0, float(altitude))
    base = 0.177 + 0.000823 * h
    horizontal = h / base**1.2
    ratio_w = base**0.4  # σ_w / σ_u
    return np.array([horizontal, horizontal, h]), np.array([1.0, 1.0, ratio_w])


def dryden_autocorrelation(
    lag: np.ndarray, sigma: float, length: float, airspeed: float, order: int
) -> np.ndarray:
    """Closed-form autocorrelation of the Dryden gust at time lags ``lag`` (s).

    Order 1 (along the mean wind): ``σ² exp(−τ/T)``; order 2 (across, vertical):
    ``σ² (1 − τ/(2T)) exp(−τ/T)``, with ``T = L / V`` (Taylor's frozen turbulence).

    Raises
    ------
    ValueError
        If ``order`` is not 1 or 2.
    """
    tau = np.abs(np.asarray(lag, dtype=np.float64)) / (length / airspeed)
    if order == 1:
        return sigma**2 * np.exp(-tau)
    if order == 2:
        return sigma**2 * (1.0 - tau / 2.0) * np.exp(-tau)
    raise ValueError(f"order must be 1 or 2, got {order}")


class DrydenFilter:
    """One axis of Dryden turbulence as an exactly sampled linear filter on white noise.

    Order 1 realises ``H(s) ∝ 1 / (1 + T s)``; order 2 realises
    ``H(s) ∝ (1 + √3 T s) / (1 + T s)²`` (MIL-F-8785C), ``T = L / V``. The output is scaled
    to the stationary standard deviation ``sigma``; the state starts in its stationary
    distribution, and one step of ``dt`` adds exactly the covariance the continuous filter
    accumulates, so the samples have :func:`dryden_autocorrelation` at lags ``k dt``.

    Parameters
    ----------
    sigma
        Intensity (m/s), >= 0.
    length
        Length scale L (m), > 0.
    airspeed
        Taylor speed V (m/s), > 0.
    order
        1 or 2.
    dt
        Sample period (s), > 0.
    """

    def __init__(self, sigma: float, length: float, airspeed: float, order: int, dt: float) -> None:
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {order}")
        self.sigma = _finite(sigma, "sigma")
        self.order = order
        big_t = _finite(length, "length", low=1e-9) / _finite(airspeed, "airspeed", low=1e-9)
        if order == 1:
            a = np.array([[-1.0 / big_t]])
            b = np.array([[1.0]])
            c = np.array([1.0])
        else:
            a = np.array([[0.0, 1.0], [-1.0 / big_t**2, -2.0 / big_t]])
            b = np.array([[0.0], [1.0]])
            # (c0 + c1 s) / (s + 1/T)²  ∝  (1 + √3 T s) / (1 + T s)²
            c = np.array([1.0, math.sqrt(3.0) * big_t])
        stationary = linalg.solve_continuous_lyapunov(a, -b @ b.T)
        c = c * (1.0 / math.sqrt(float(c @ stationary @ c)))
        self.transition = linalg.expm(a * dt)
        step_cov = stationary - self.transition @ stationary @ self.transition.T
        self.step_factor = np.linalg.cholesky(step_cov + 1e-15 * np.eye(len(c)))
        self._start_factor = np.linalg.cholesky(stationary)
        self.output = c * self.sigma

    @property
    def n_states(self) -> int:
        """States per process (1 or 2)."""
        return self.order

    def start(self, noise: np.ndarray) -> np.ndarray:
        """States ``(..., n_states)`` drawn from the stationary law, given unit normals."""
        return _apply(self._start_factor, noise)

    def advance(self, states: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """States one ``dt`` later, given unit normals ``(..., n_states)``."""
        return _apply(self.transition, states) + _apply(self.step_factor, noise)

    def value(self, states: np.ndarray) -> np.ndarray:
        """Gust velocity ``(...)`` (m/s) of the states."""
        out = states[..., 0] * self.output[0]
        for k in range(1, len(self.output)):
            out = out + states[..., k] * self.output[k]
        return out


def _apply(matrix: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """``vectors @ matrix.T`` for a 1×1 or 2×2 matrix, summed elementwise.

    Not a matrix product: BLAS rounds a row differently with the number of rows, and a
    swarm's turbulence must not depend on the batch it flies in.
    """
    columns = [
        sum(vectors[..., j] * matrix[i, j] for j in range(matrix.shape[1]))
        for i in range(matrix.shape[0])
    ]
    return np.stack(columns, axis=-1)


GUST_FIELDS = ("frozen", "independent")
# Periods of gust history a frozen field keeps (the longest delay it can give; beyond it the
# delay is clamped): 20 000 periods of 0.1 s are 2000 s, past any mission.
MAX_GUST_HISTORY = 20_000


@dataclass(frozen=True)
class WindConfig:
    """A mean wind with Dryden turbulence, acting through linear drag.

    Attributes
    ----------
    speed
        Mean wind speed (m/s), >= 0.
    direction
        Direction the wind blows toward, in degrees from +x toward +y.
    gust
        Turbulence intensity σ_u along the mean wind (m/s), >= 0; across it σ_v = σ_u and
        vertically σ_w from MIL-F-8785C's low-altitude ratio at ``altitude``.
    altitude
        Altitude (m) that sets the low-altitude length scales and ratios
        (:func:`mil_low_altitude_scales`); 10 m is the paper's planar altitude.
    airspeed
        Speed V (m/s) of Taylor's frozen-turbulence hypothesis, T = L / V; None: the mean wind
        speed, at least 1 m/s (hovering agents see the turbulence advected by the wind).
    drag
        Linear drag per unit mass k_d (1/s): the wind accelerates an agent by
        ``k_d (w − v)``. 0.3 /s is a small quadrotor's order of magnitude (a 30 g frame with
        rotor drag of about 0.01 N s/m).
    field
        How the turbulence varies between the agents of a swarm. ``"frozen"`` (Taylor's
        frozen turbulence, the default): one Dryden process per swarm, advected along the
        mean wind at V, so an agent sees the gust that passed an agent s metres upwind of it
        s / V seconds earlier (agents side by side see the same gust). ``"independent"``: one
        process per agent, a worst case with no spatial correlation at all (neighbours 1 m
        apart gust apart as if they were kilometres apart).
    """

    speed: float = 0.0
    direction: float = 0.0
    gust: float = 0.0
    altitude: float = 10.0
    airspeed: float | None = None
    drag: float = 0.3
    field: str = "frozen"

    def __post_init__(self) -> None:
        if self.field not in GUST_FIELDS:
            raise ValueError(f"WindConfig.field must be one of {GUST_FIELDS}, got {self.field!r}")
        _finite(self.speed, "WindConfig.speed", high=100.0)
        _finite(self.direction, "WindConfig.direction", low=-360.0, high=360.0)
        _finite(self.gust, "WindConfig.gust", high=50.0)
        _finite(self.altitude, "WindConfig.altitude", high=1e4)
        if self.airspeed is not None:
            _finite(self.airspeed, "WindConfig.airspeed", low=1e-3, high=100.0)
        _finite(self.drag, "WindConfig.drag", high=100.0)

    @property
    def mean(self) -> np.ndarray:
        """``(3,)`` mean wind velocity (m/s)."""
        angle = math.radians(self.direction)
        return np.array([math.cos(angle), math.sin(angle), 0.0]) * self.speed

    @property
    def taylor_speed(self) -> float:
        """The V of T = L / V (m/s)."""
        return self.airspeed if self.airspeed is not None else max(1.0, self.speed)

    @property
    def sigmas(self) -> np.ndarray:
        """``(3,)`` gust intensities (m/s) along, across and vertical."""
        return self.gust * mil_low_altitude_scales(self.altitude)[1]

    def filters(self, dt: float) -> tuple[DrydenFilter, DrydenFilter, DrydenFilter]:
        """The three Dryden filters (along, across, vertical) sampled every ``dt`` s."""
        lengths = mil_low_altitude_scales(self.altitude)[0]
        sigmas, v = self.sigmas, self.taylor_speed
        return tuple(  # type: ignore[return-value]
            DrydenFilter(sigmas[k], lengths[k], v, 1 if k == 0 else 2, dt) for k in range(3)
        )


@dataclass(frozen=True)
class SensingConfig:
    """GPS-like position and velocity measurement errors.

    Attributes
    ----------
    position_noise
        White position noise σ_p per axis (m), >= 0; 0.1 m is a good RTK-less GNSS fix.
    velocity_noise
        White velocity noise σ_v per axis (m/s), >= 0.
    bias_walk
        Random-walk bias of the position, σ_b per axis and √s (m/√s), >= 0: after t seconds
        the bias has standard deviation σ_b √t.
    """

    position_noise: float = 0.0
    velocity_noise: float = 0.0
    bias_walk: float = 0.0

    def __post_init__(self) -> None:
        _finite(self.position_noise, "SensingConfig.position_noise", high=100.0)
        _finite(self.velocity_noise, "SensingConfig.velocity_noise", high=100.0)
        _finite(self.bias_walk, "SensingConfig.bias_walk", high=100.0)

    @property
    def active(self) -> bool:
        """Whether any error is set."""
        return bool(self.position_noise or self.velocity_noise or self.bias_walk)


@dataclass(frozen=True)
class CommsConfig:
    """Mentor → mentee broadcasts that arrive late or not at all.

    Attributes
    ----------
    latency
        Delay of every delivered broadcast (s), >= 0; rounded to whole control periods
        (an error if it is not one, within 1e-6).
    loss
        Long-run probability that a broadcast is lost on a link, in [0, 1).
    burst
        None: losses are independent (Bernoulli per link and period). A number >= 1: the
        mean length (in periods) of a loss burst of a Gilbert–Elliott channel per link (a
        good state that delivers and a bad state that loses, with the transition
        probabilities that give the long-run ``loss``).
    """

    latency: float = 0.0
    loss: float = 0.0
    burst: float | None = None

    def __post_init__(self) -> None:
        _finite(self.latency, "CommsConfig.latency", high=60.0)
        _finite(self.loss, "CommsConfig.loss", high=0.999)
        if self.burst is not None:
            _finite(self.burst, "CommsConfig.burst", low=1.0, high=1e6)

    @property
    def active(self) -> bool:
        """Whether the channel differs from the ideal one."""
        return bool(self.latency or self.loss)

    def latency_periods(self, period: float) -> int:
        """The latency in whole control periods of ``period`` s.

        Raises
        ------
        ValueError
            If the latency is not a whole number of periods.
        """
        periods = self.latency / period
        if abs(periods - round(periods)) > 1e-6:
            raise ValueError(
                f"CommsConfig.latency={self.latency:g} s is not a whole number of control "
                f"periods of {period:g} s"
            )
        return round(periods)


@dataclass(frozen=True)
class ActuatorConfig:
    """Thrust bounds and a tilt limit that the feedback-linearizing controller cannot exceed.

    The thrust p and the roll and pitch angles are states of the 14-state model, driven by
    the inputs u1 = p̈ and u2 = φ̈, u3 = θ̈. Near a bound each input is clipped to a critically
    damped wall, ``u ≤ −2ω ẋ − ω² (x − x_max)`` (and the mirror image at the lower bound),
    so the state settles on the bound instead of crossing it; every RK stage in which an
    agent's input is clipped counts in ``Simulator.saturated_steps``. Tracking is no longer
    exact while an agent saturates.

    Attributes
    ----------
    thrust_min, thrust_max
        Specific-thrust bounds as multiples of g (0.2 and 2.0: a thrust-to-weight ratio of 2,
        a small quadrotor's order).
    max_tilt
        Roll and pitch limit (degrees), in (0, 80).
    wall_rate
        ω of the walls (1/s), > 0.
    """

    thrust_min: float = 0.2
    thrust_max: float = 2.0
    max_tilt: float = 35.0
    wall_rate: float = 20.0

    def __post_init__(self) -> None:
        _finite(self.thrust_min, "ActuatorConfig.thrust_min", high=1.0)
        _finite(self.thrust_max, "ActuatorConfig.thrust_max", low=1.0, high=100.0)
        _finite(self.max_tilt, "ActuatorConfig.max_tilt", low=1.0, high=79.0)
        _finite(self.wall_rate, "ActuatorConfig.wall_rate", low=1e-3, high=1e3)


@dataclass(frozen=True)
class WorldConfig:
    """Wind, sensing and communication models; None or default fields: the ideal world.

    Attributes
    ----------
    wind
        :class:`WindConfig`, or None for still air (and no drag).
    sensing
        :class:`SensingConfig` (default: exact measurements).
    comms
        :class:`CommsConfig` (default: instant, lossless broadcasts).
    actuators
        :class:`ActuatorConfig`, or None for unbounded thrust and attitude.
    """

    wind: WindConfig | None = None
    sensing: SensingConfig = field(default_factory=SensingConfig)
    comms: CommsConfig = field(default_factory=CommsConfig)
    actuators: ActuatorConfig | None = None

    @property
    def ideal(self) -> bool:
        """True when no model is on: the simulator is then exactly the ideal one."""
        return (
            self.wind is None
            and not self.sensing.active
            and not self.comms.active
            and self.actuators is None
        )


class BlockDraws:
    """Per-swarm random draws for one period at a time, drawn ``block`` periods at once.

    Swarm b's values for period k are the k-th slice of its own generator's stream, so they
    do not depend on the batch; drawing many periods per call keeps the per-call cost of B
    generators off the step.

    Parameters
    ----------
    rngs
        One generator per swarm.
    shape
        Shape of one swarm's draw per period.
    kind
        ``"normal"`` (standard normal) or ``"uniform"`` ([0, 1)).
    block
        Periods drawn per call, >= 1.

    Raises
    ------
    ValueError
        On an unknown kind.
    """

    def __init__(
        self,
        rngs: list[np.random.Generator],
        shape: tuple[int, ...],
        kind: str = "normal",
        block: int = 64,
    ) -> None:
        if kind not in ("normal", "uniform"):
            raise ValueError(f"kind must be 'normal' or 'uniform', got {kind!r}")
        self.rngs, self.shape, self.kind, self.block = rngs, shape, kind, int(block)
        self._buffer: np.ndarray | None = None
        self._next = self.block

    def next(self) -> np.ndarray:
        """``(B, *shape)`` this period's draws."""
        if self._next == self.block:
            size = (self.block, *self.shape)
            # single precision: half the cost of the draws, and noise needs no more digits
            if self.kind == "normal":
                blocks = [rng.standard_normal(size, dtype=np.float32) for rng in self.rngs]
            else:
                blocks = [rng.random(size, dtype=np.float32) for rng in self.rngs]
            self._buffer = np.stack(blocks, axis=1)
            self._next = 0
        assert self._buffer is not None
        out = self._buffer[self._next]
        self._next += 1
        return out


class WindField:
    """The wind of B swarms × N agents, drawn per period.

    ``WindConfig.field`` ``"independent"``: one turbulence process per agent.
    ``"frozen"``: one process per swarm whose samples are kept for as long as the turbulence
    takes to cross the swarm; an agent whose along-wind coordinate is s sees the sample of
    ``(s − s_0) / V`` seconds ago (linear between periods), s_0 a point upwind of the initial
    formation by one formation span (an agent further upwind than s_0 sees the newest sample).
    Every agent's gust is then the Dryden process of the swarm, delayed: the same statistics.

    Parameters
    ----------
    config
        The wind.
    rngs
        One generator per swarm (its draws depend on nothing else).
    n_agents
        Agents per swarm.
    period
        Sample period (s).
    positions
        ``(3, B·N)`` initial positions (m), swarm-major; needed by a frozen field.

    Raises
    ------
    ValueError
        If a frozen field is given no positions.
    """

    def __init__(
        self,
        config: WindConfig,
        rngs: list[np.random.Generator],
        n_agents: int,
        period: float,
        positions: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self.rngs = rngs
        self.n_agents = n_agents
        self.period = period
        self.filters = config.filters(period)
        self._slices = []
        start = 0
        for f in self.filters:
            self._slices.append(slice(start, start + f.n_states))
            start += f.n_states
        self._n_states = start
        self._transition = np.zeros((start, start))
        self._step_factor = np.zeros((start, start))
        for f, sl in zip(self.filters, self._slices, strict=True):
            self._transition[sl, sl] = f.transition
            self._step_factor[sl, sl] = f.step_factor
        self.frozen = config.field == "frozen"
        processes = 1 if self.frozen else n_agents
        self._processes = processes
        self.states = np.concatenate([self._draw_start(rng, processes) for rng in rngs])
        self._noise = BlockDraws(rngs, (processes, self._n_states))
        angle = math.radians(config.direction)
        # columns: along, across, vertical in the world frame
        self._axes = np.array(
            [
                [math.cos(angle), -math.sin(angle), 0.0],
                [math.sin(angle), math.cos(angle), 0.0],
                [0.0, 0.0, 1.0],
            ]
        )
        self.mean = config.mean
        if self.frozen:
            if positions is None:
                raise ValueError("a frozen gust field needs the agents' initial positions")
            self._start_history(np.asarray(positions, dtype=np.float64))

    def _draw_start(self, rng: np.random.Generator, processes: int) -> np.ndarray:
        noise = rng.standard_normal((processes, self._n_states))
        return np.concatenate(
            [f.start(noise[:, s]) for f, s in zip(self.filters, self._slices, strict=True)], axis=1
        )

    def _gusts(self) -> np.ndarray:
        """``(processes·B, 3)`` along, across, vertical gusts of the current states."""
        return np.stack(
            [f.value(self.states[:, s]) for f, s in zip(self.filters, self._slices, strict=True)],
            axis=1,
        )

    def _along(self, positions: np.ndarray) -> np.ndarray:
        """``(B, N)`` along-wind coordinates (m) of ``(3, B·N)`` positions."""
        # elementwise, not a matrix product: BLAS may round a column differently with the
        # batch's size, and a swarm's wind must not depend on its batch
        cos, sin = self._axes[0, 0], self._axes[1, 0]
        return (cos * positions[0] + sin * positions[1]).reshape(-1, self.n_agents)

    def _world_frame(self, gusts: np.ndarray) -> np.ndarray:
        """``(3, K)`` mean wind plus ``(K, 3)`` along, across, vertical gusts, world frame."""
        cos, sin = self._axes[0, 0], self._axes[1, 0]
        along, across, vertical = gusts[:, 0], gusts[:, 1], gusts[:, 2]
        return (
            np.stack([cos * along - sin * across, sin * along + cos * across, vertical + 0.0])
            + self.mean[:, None]
        )

    def _start_history(self, positions: np.ndarray) -> None:
        along = self._along(positions)
        span = along.max(axis=1) - along.min(axis=1)
        pad = span + 10.0  # room for a swarm moving upwind by its own size
        self._upwind = along.min(axis=1) - pad  # s_0 per swarm
        self._speed = self.config.taylor_speed
        # each swarm's history covers its own reach (so a swarm's gusts and draws do not
        # depend on the other swarms of a batch)
        reach = span + 2.0 * pad
        depth = np.ceil(reach / (self._speed * self.period)).astype(np.int64) + 2
        self._depths = np.minimum(depth, MAX_GUST_HISTORY)
        self._depth = int(self._depths.max())
        n_swarms = len(self.rngs)
        # The process's past, run up from the start draw (it is stationary): swarm b's
        # history starts depth_b − 1 periods ago, with normals of its own generator.
        warm = np.zeros((self._depth, n_swarms, self._n_states))
        for b, rng in enumerate(self.rngs):
            d = int(self._depths[b])
            warm[self._depth - d + 1 :, b] = rng.standard_normal((d - 1, self._n_states))
        self._history = np.zeros((self._depth, n_swarms, 3))
        for k in range(self._depth - 1, -1, -1):
            live = (self._depths > k)[:, None]
            self._history[k] = np.where(live, self._gusts(), 0.0)
            if k:
                noise = warm[self._depth - k]
                moved = (self.states[:, None, :] * self._transition).sum(axis=2)
                moved += (noise[:, None, :] * self._step_factor).sum(axis=2)
                # a swarm's run-up starts at its own depth: earlier steps leave it alone
                self.states = np.where(self._depths[:, None] > k, moved, self.states)
        self._newest = 0  # index of the current sample; older ones follow (mod depth)
        self._swarm_column = np.arange(n_swarms)[:, None]

    def _step(self) -> None:
        noise = self._noise.next().reshape(-1, self._n_states)
        # the three filters as one block-diagonal map, multiplied and summed elementwise
        # (a row's sum does not depend on the number of rows, unlike a BLAS product)
        moved = (self.states[:, None, :] * self._transition).sum(axis=2)
        moved += (noise[:, None, :] * self._step_factor).sum(axis=2)
        self.states = moved

    def advance(self) -> None:
        """Move the turbulence one period on."""
        self._step()
        if self.frozen:
            self._newest = (self._newest - 1) % self._depth
            self._history[self._newest] = self._gusts()

    def velocity(self, positions: np.ndarray | None = None) -> np.ndarray:
        """``(3, B·N)`` wind velocity at every agent (m/s), at ``(3, B·N)`` positions (m).

        Raises
        ------
        ValueError
            If a frozen field is given no positions.
        """
        if not self.frozen:
            return self._world_frame(self._gusts())
        if positions is None:
            raise ValueError("a frozen gust field needs the agents' positions")
        lag = (self._along(positions) - self._upwind[:, None]) / (self._speed * self.period)
        lag = np.clip(lag, 0.0, (self._depths - 1.0)[:, None])
        older = np.minimum(lag.astype(np.int64), (self._depths - 2)[:, None])  # lag >= 0
        frac = (lag - older).reshape(-1, 1)
        n_swarms = len(self.rngs)
        # rows of the flat (depth·B, 3) history: period (newest + older) of swarm b
        row = (self._newest + older) % self._depth * n_swarms + self._swarm_column
        flat = self._history.reshape(-1, 3)
        first = flat.take(row.ravel(), axis=0)
        row = (row + n_swarms) % (self._depth * n_swarms)
        second = flat.take(row.ravel(), axis=0)
        return self._world_frame(first + frac * (second - first))


class CommsChannel:
    """Per-link delivery of broadcasts: latency, Bernoulli or Gilbert–Elliott losses, holds.

    Links are the columns of a ``(L,)`` flat link index (mentor slot × mentee of the
    reference's gather); the caller hands in, every period, the sent values of every link.

    Parameters
    ----------
    config
        The channel.
    rngs
        One generator per swarm.
    links_per_swarm
        Links of one swarm (the gather's (n+1)·N).
    latency_periods
        Delay in periods.
    initial
        ``(d, L)`` values every link holds before its first delivery (the initial formation).
    link_order
        ``(L,)``: the draw of link j is entry ``link_order[j]`` of the swarm-major draws
        (swarm b's links ``b·links_per_swarm …``), so that a swarm's losses come from its own
        generator whatever the caller's layout; None: the caller's links are swarm-major.
    """

    def __init__(
        self,
        config: CommsConfig,
        rngs: list[np.random.Generator],
        links_per_swarm: int,
        latency_periods: int,
        initial: np.ndarray,
        link_order: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self._order = link_order
        self.rngs = rngs
        self.links_per_swarm = links_per_swarm
        self.latency = latency_periods
        self.received = np.array(initial, dtype=np.float64)
        self._age = np.zeros(self.received.shape[1], dtype=np.int64)
        self._sent: list[np.ndarray] = []
        self._bad = np.zeros(self.received.shape[1], dtype=bool)  # Gilbert–Elliott state
        if config.burst is not None:
            to_good = 1.0 / config.burst
            self._to_good = to_good
            self._to_bad = config.loss * to_good / (1.0 - config.loss)
            # start in the stationary law
            self._bad = self._ordered(
                np.concatenate([rng.random(links_per_swarm) < config.loss for rng in rngs])
            )
        self._draws = BlockDraws(rngs, (links_per_swarm,), "uniform")

    def age(self) -> np.ndarray:
        """``(L,)`` periods since the value a link holds was sent."""
        return self._age.copy()

    def _ordered(self, swarm_major: np.ndarray) -> np.ndarray:
        return swarm_major if self._order is None else swarm_major[self._order]

    def _losses(self) -> np.ndarray:
        draws = self._ordered(self._draws.next().reshape(-1))
        if self.config.burst is None:
            return draws < self.config.loss
        flip = np.where(self._bad, draws < self._to_good, draws < self._to_bad)
        self._bad ^= flip
        return self._bad.copy()

    def deliver(self, sent: np.ndarray) -> np.ndarray:
        """Send this period's values ``(d, L)``; returns what every link holds now ``(d, L)``.

        ``sent`` is kept until it arrives: the caller must not write into it afterwards.
        """
        self._sent.append(np.asarray(sent, dtype=np.float64))  # the caller hands a new array
        self._age += 1
        if len(self._sent) > self.latency:
            arriving = self._sent.pop(0)
            if self.config.loss:
                delivered = ~self._losses()
                np.copyto(self.received, arriving, where=delivered)
                np.copyto(self._age, self.latency, where=delivered)
            else:
                self.received[:] = arriving
                self._age[:] = self.latency
        return self.received

    def reset_links(self, current: np.ndarray) -> None:
        """New links (a rebuilt network): every link holds ``current (d, L)``, age 0."""
        self.received = np.array(current, dtype=np.float64)
        self._age[:] = 0
        self._sent = [np.array(current, dtype=np.float64) for _ in self._sent]


# "model.field" -> the model's class, for flat settings (CLI flags, grid axes, TOML keys)
WORLD_FIELDS: dict[str, type] = {
    "wind": WindConfig,
    "sensing": SensingConfig,
    "comms": CommsConfig,
    "actuators": ActuatorConfig,
}


def world_from_settings(settings: dict[str, Any]) -> WorldConfig:
    """A :class:`WorldConfig` from flat ``{"wind.speed": 5, "comms.loss": 0.2, ...}`` settings.

    None values are left at their defaults; wind is on when any ``wind.*`` value is given.
    Nested dicts (``{"wind": {"speed": 5}}``) are accepted too.

    Raises
    ------
    ValueError
        On an unknown model or field (the known ones are listed) or a value out of range
        (the field is named).
    TypeError
        On a value that is not a number.
    """
    grouped: dict[str, dict[str, Any]] = {name: {} for name in WORLD_FIELDS}
    flat: dict[str, Any] = {}
    for key, value in settings.items():
        if key in WORLD_FIELDS and value is None:
            continue  # a model saved as off (dataclasses.asdict of a WorldConfig)
        if isinstance(value, dict):
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    for key, value in flat.items():
        model, _, name = key.partition(".")
        cls = WORLD_FIELDS.get(model)
        names = {f.name for f in dataclasses.fields(cls)} if cls else set()
        if cls is None or name not in names:
            known = sorted(
                f"{m}.{f.name}" for m, c in WORLD_FIELDS.items() for f in dataclasses.fields(c)
            )
            raise ValueError(f"unknown world setting {key!r}; known: {', '.join(known)}")
        if value is not None:
            grouped[model][name] = value
    return WorldConfig(
        wind=WindConfig(**grouped["wind"]) if grouped["wind"] else None,
        sensing=SensingConfig(**grouped["sensing"]),
        comms=CommsConfig(**grouped["comms"]),
        actuators=ActuatorConfig(**grouped["actuators"]) if grouped["actuators"] else None,
    )


def world_from_text(text: str) -> WorldConfig:
    """A :class:`WorldConfig` from ``"ideal"`` or ``"wind.speed=5,wind.gust=1,comms.loss=0.2"``.

    The compact form of command lines and training mixes: comma-separated ``model.field=value``
    settings (numbers; ``wind.field`` takes a name).

    Raises
    ------
    ValueError
        On a malformed item (named) or as :func:`world_from_settings`.
    """
    if not isinstance(text, str):
        raise TypeError(f"a world text must be a string, got {type(text).__name__}")
    if text.strip() == "ideal":
        return WorldConfig()
    settings: dict[str, Any] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key or not value:
            raise ValueError(
                f"world text item {item!r} is not model.field=value (or the whole text 'ideal')"
            )
        if key == "wind.field":
            settings[key] = value
            continue
        try:
            settings[key] = float(value)
        except ValueError:
            raise ValueError(f"world text item {item!r}: {value!r} is not a number") from None
    return world_from_settings(settings)


def as_world(value: Any) -> WorldConfig:
    """A :class:`WorldConfig`, its settings dict or its text (:func:`world_from_text`).

    Raises
    ------
    TypeError
        On anything else.
    """
    if isinstance(value, WorldConfig):
        return value
    if isinstance(value, dict):
        return world_from_settings(value)
    if isinstance(value, str):
        return world_from_text(value)
    raise TypeError(
        f"a world must be a WorldConfig, a settings dict or a text, got {type(value).__name__}"
    )
