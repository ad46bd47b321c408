"""Online detection of uncooperative agents by their DNN neighbours: a model-based residual test.

The paper leaves the detection of uncooperative agents to future work (Section VIII) and
needs them known in advance (Scenario 2). Here every cooperative agent watches its mentors
(and its mentees).

**What a mentee can predict.** Under the feedback-linearizing tracking law every axis of a
healthy agent is the linear chain ``x⁗ = −k₁x⃛ − k₂ẍ − k₃ẋ − k₄(x − d)`` with four poles at
−λ (docs/model.md), driven by the desired position ``d`` it tracks. For a DNN-driven agent
``d_j = Σ_k w_jk(t) y_k`` is fixed by the network, the weight schedule and what its own mentors
broadcast (``y_k``), all of which the mentee sees too; an agent driven by another policy
announces the desired position it tracks. The mentee integrates the chain exactly over each
control period (zero-order hold, ``Φ = e^{AT}``) from the common initial rest state and compares
the prediction ``x̂_j`` with the broadcast position ``y_j``.

**Threshold from the tracking error bound.** With four real poles the impulse response
``g(t) = λ⁴t³e^{−λt}/6`` of the chain is non-negative with unit integral, so an input error
``δd(t)`` moves the position by at most ``∫ g(s) ‖δd(t − s)‖ ds``. Sampled at the control
instants this is exactly the chain's own zero-order-hold response to the sequence ``M_k`` of
per-period bounds of ``‖δd‖``, which the detector integrates alongside (:attr:`bound`):

* with the reference held over the period (the environment), the mentee's ``d`` is the one the
  agent tracks and ``M_k = 0``;
* with the reference evaluated at every integration stage (``SimConfig.reference = "exact"``)
  the held value misses the motion of ``d`` within the period, and
  ``M_k = 2‖Δd_{k+1}‖ + 2‖Δ²d_{k+1}‖`` bounds ``sup ‖d(t) − d_k‖`` on ``[t_k, t_{k+1}]`` for a
  desired position whose second derivative varies little over two periods.

A healthy agent thus has ``‖y_j − x̂_j‖ ≤ bound_j`` up to the integration error (below
1e-5 m measured); :data:`DETECTION_FLOOR` (1 mm) is a hundred times that. An agent is flagged
when its residual exceeds ``bound + floor`` for :data:`DETECTION_WINDOW` consecutive periods
(one isolated sample never flags). A faulty agent whose position departs from its schedule at
speed ``v`` is flagged ``(bound + floor)/v`` plus the window after its onset.

Every follower is watched by its DNN neighbours, its mentees and its own mentors (an observer
hears the watched agent and the agent's mentors: two hops in the DNN); leaders are sources of
the network, which Algorithm 2 cannot remove, and are not watched. What is done with a flag
(the Actual DNN rebuilt mid-flight) is the episode's business
(:class:`~swarm_cover_env.core.episode.Episode`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from swarm_cover_env.core.control import Gains

__all__ = [
    "DETECTION_FLOOR",
    "DETECTION_WINDOW",
    "FALSE_ALARMS_PER_AGENT_HOUR",
    "DetectionEvent",
    "ResidualDetector",
    "chain_discretization",
    "noise_margin",
    "wind_margin",
]

DETECTION_FLOOR = 1e-3  # m: 100× the integration error of the chain measured on healthy agents
DETECTION_WINDOW = 3  # consecutive control periods above the bound before a flag
# The false-alarm rate the noise margin is set for: one flag of a healthy agent per thousand
# agent-hours (a 100-agent swarm flying 25 s missions: one false flag in 1,440 missions).
FALSE_ALARMS_PER_AGENT_HOUR = 1e-3
# m/s: the transport's agents fly slower (peaks of 4.0-4.4 m/s on paper-s1, paper-s2 and
# paper-3d-u over 25 s); the wind margin bounds the drag on the agent's own motion with it.
AGENT_SPEED_BOUND = 5.0


@dataclass(frozen=True)
class DetectionEvent:
    """One flag: ``agent`` of swarm ``env`` flagged at ``time`` (s).

    ``observers`` are its DNN neighbours that raised it (mentees and mentors); ``residual``
    and ``bound`` (m) are the values at the flag.
    """

    env: int
    agent: int
    time: float
    observers: tuple[int, ...]
    residual: float
    bound: float

    def as_dict(self) -> dict[str, object]:
        """A JSON-ready dict of the event."""
        return {
            "env": self.env,
            "agent": self.agent,
            "time": self.time,
            "observers": list(self.observers),
            "residual": self.residual,
            "bound": self.bound,
        }


def chain_discretization(gains: Gains, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization ``z⁺ = Φ z + Γ d`` of one axis of the closed loop.

    The state is ``z = (x, ẋ, ẍ, x⃛)`` of the chain ``x⁗ = −k₁x⃛ − k₂ẍ − k₃ẋ − k₄(x − d)``.

    Returns
    -------
    phi, gamma
        ``(4, 4)`` and ``(4,)``.

    Raises
    ------
    ValueError
        If ``period`` is not positive and finite.
    """
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be finite and > 0 s, got {period!r}")
    a = np.zeros((5, 5))
    a[0:3, 1:4] = np.eye(3)
    a[3, :4] = [-gains.k4, -gains.k3, -gains.k2, -gains.k1]
    a[3, 4] = gains.k4
    augmented = expm(a * period)
    return augmented[:4, :4].copy(), augmented[:4, 4].copy()


def noise_margin(
    gains: Gains,
    period: float,
    position_noise: float,
    velocity_noise: float = 0.0,
    bias_walk: float = 0.0,
    *,
    axes: int = 3,
    window: int = DETECTION_WINDOW,
    false_alarms_per_hour: float = FALSE_ALARMS_PER_AGENT_HOUR,
) -> float:
    """Residual margin (m) that measurement noise adds to the detector's threshold.

    A healthy agent j tracks ``d_j`` with its measured position ``r_j + n_j`` and velocity
    ``ṙ_j + m_j``; in the tracking law that is ``d_j − n_j − (k3/k4) m_j`` (core/world.py). It
    broadcasts its measured position, so the residual against the noiseless prediction is,
    per axis, ``e_k = n_k − Σ_i g_i (n_{k−i} + (k3/k4) m_{k−i})`` with ``g_i`` the chain's
    zero-order-hold impulse response (``g_0 = 0``). White noise of σ_p and σ_v gives
    ``Var e = σ_p² (1 + Σ g_i²) + (k3/k4)² σ_v² Σ g_i²``; a random-walk bias of σ_b per √s
    mostly cancels (the agent tracks with the same bias it broadcasts), leaving
    ``σ_b² T Σ_i (1 − G_i)²`` with ``G_i`` the step response. The squared residual norm over
    ``axes`` axes is then about σ² χ²(axes), and a flag needs ``window`` periods above the
    threshold, so a per-period exceedance probability ``q`` with
    ``q^window = false_alarms_per_hour · T / 3600`` holds the false-alarm rate; the margin is
    ``σ √(χ²_axes quantile at 1 − q)``.

    Returns
    -------
    float
        The margin (m); 0 without noise.

    Raises
    ------
    ValueError
        On a negative noise level or a rate outside (0, 3600 / T).
    """
    from scipy.stats import chi2

    for name, value in (
        ("position_noise", position_noise),
        ("velocity_noise", velocity_noise),
        ("bias_walk", bias_walk),
    ):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    if not position_noise and not velocity_noise and not bias_walk:
        return 0.0
    phi, gamma = chain_discretization(gains, period)
    impulse, state = [], gamma.copy()
    for _ in range(max(50, int(20.0 / period))):  # the chain settles within a few 1/λ
        impulse.append(state[0])
        state = phi @ state
    impulse = np.array(impulse)  # g_1, g_2, ...
    step = np.cumsum(impulse)
    ratio = gains.k3 / gains.k4
    variance = (
        position_noise**2 * (1.0 + np.sum(impulse**2))
        + (ratio * velocity_noise) ** 2 * np.sum(impulse**2)
        + bias_walk**2 * period * (1.0 + np.sum((1.0 - step) ** 2))
    )
    per_period = false_alarms_per_hour * period / 3600.0
    if not 0 < per_period < 1:
        raise ValueError(
            f"false_alarms_per_hour must be in (0, {3600 / period:g}), got "
            f"{false_alarms_per_hour!r}"
        )
    exceed = per_period ** (1.0 / window)
    return float(np.sqrt(variance * chi2.isf(exceed, axes)))


def wind_margin(
    gains: Gains,
    drag: float,
    mean_speed: float,
    gust_sigmas: np.ndarray,
    speed_bound: float = AGENT_SPEED_BOUND,
) -> float:
    """Residual margin (m) for wind the mentees do not know: ``(k2/k4) k_d (|w̄| + 3σ + v)``.

    An unmodelled acceleration ``a`` moves a tracking agent's position through
    ``H(s) = (s² + k1 s + k2) / (s + λ)⁴`` (the controller reads its thrust model, not the
    true acceleration); with the chain's gains its impulse response is non-negative with
    integral ``k2/k4 = 6/λ²`` (s²), so ``|δr| ≤ (k2/k4) sup |a|``. The drag
    ``a = k_d (w − v)`` is bounded by the mean wind, three standard deviations of the gust
    vector (``gust_sigmas``: along, across, vertical) and ``speed_bound`` for the agent's
    own velocity.

    Returns
    -------
    float
        The margin (m).
    """
    gust = 3.0 * float(np.sqrt(np.sum(np.square(gust_sigmas))))
    return float(gains.k2 / gains.k4 * drag * (mean_speed + gust + speed_bound))


class ResidualDetector:
    """Mentees' prediction of their mentors, residuals, bounds and flags for B swarms.

    Parameters
    ----------
    chain
        ``(B, N, 4, 3)`` initial chain states ``(r, ṙ, r̈, r⃛)`` of every agent.
    gains
        The tracking law's gains (poles −λ).
    period
        Control period T (s) between updates.
    held
        Whether agents hold their desired position over the period (``M_k = 0``).
    floor
        Residual floor (m) added to the bound, > 0.
    window
        Consecutive periods above the threshold before a flag, >= 1.
    margin
        Extra residual margin (m) for measurement noise (:func:`noise_margin`), >= 0.

    Raises
    ------
    ValueError
        On a chain of the wrong shape, a non-positive period or floor, or a window below 1.
    """

    def __init__(
        self,
        chain: np.ndarray,
        gains: Gains,
        period: float,
        *,
        held: bool,
        floor: float = DETECTION_FLOOR,
        window: int = DETECTION_WINDOW,
        margin: float = 0.0,
    ) -> None:
        chain = np.asarray(chain, dtype=np.float64)
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be finite and >= 0 m, got {margin!r}")
        self.margin = float(margin)
        if chain.ndim != 4 or chain.shape[2:] != (4, 3):
            raise ValueError(f"chain must be (B, N, 4, 3), got {chain.shape}")
        if not (np.isfinite(floor) and floor > 0):
            raise ValueError(f"floor must be finite and > 0 m, got {floor!r}")
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be a whole number >= 1, got {window!r}")
        self.phi, self.gamma = chain_discretization(gains, period)
        self.held = bool(held)
        self.floor = float(floor)
        self.window = int(window)
        self.predicted = np.moveaxis(chain, 2, 0).copy()  # (4, B, N, 3)
        self.bound_state = np.zeros((4, *chain.shape[:2]))
        self.residual = np.zeros(chain.shape[:2])
        self.streak = np.zeros(chain.shape[:2], dtype=np.int64)
        self._previous_step: np.ndarray | None = None  # Δd_k, for Δ²d in "exact" mode

    @property
    def bound(self) -> np.ndarray:
        """``(B, N)`` tracking-error bound (m) of a healthy agent now."""
        return self.bound_state[0]

    @property
    def threshold(self) -> np.ndarray:
        """``(B, N)`` residual above which a period counts against the agent.

        The bound, the floor and the noise margin.
        """
        return self.bound_state[0] + (self.floor + self.margin)

    def update(
        self,
        intent: np.ndarray,
        observed: np.ndarray,
        watched: np.ndarray,
        next_intent: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance the predictions over one period and test the watched agents.

        Parameters
        ----------
        intent
            ``(B, N, 3)`` desired positions the agents should have tracked over the period.
        observed
            ``(B, N, 3)`` broadcast positions at the end of the period.
        watched
            ``(B, N)`` bool: agents under test (others keep being predicted, never flagged).
        next_intent
            ``(B, N, 3)`` desired positions at the end of the period, for ``M_k`` when agents
            do not hold theirs (``held=False``); ignored otherwise.

        Returns
        -------
        numpy.ndarray
            ``(B, N)`` bool: agents flagged now (above threshold for ``window`` periods).

        Raises
        ------
        ValueError
            If an array has the wrong shape, or ``next_intent`` is missing when needed.
        """
        shape = self.residual.shape
        for name, array in (("intent", intent), ("observed", observed)):
            if np.shape(array) != (*shape, 3):
                raise ValueError(f"{name} must be {(*shape, 3)}, got {np.shape(array)}")
        if np.shape(watched) != shape:
            raise ValueError(f"watched must be {shape}, got {np.shape(watched)}")
        margin = np.zeros(shape)
        if not self.held:
            if next_intent is None or np.shape(next_intent) != (*shape, 3):
                raise ValueError(f"next_intent must be {(*shape, 3)} when agents do not hold d")
            step = np.asarray(next_intent) - np.asarray(intent)
            curvature = step if self._previous_step is None else step - self._previous_step
            margin = 2.0 * (np.linalg.norm(step, axis=-1) + np.linalg.norm(curvature, axis=-1))
            self._previous_step = step
        self.predicted = np.tensordot(self.phi, self.predicted, axes=(1, 0))
        self.predicted += self.gamma[:, None, None, None] * np.asarray(intent)
        self.bound_state = np.tensordot(self.phi, self.bound_state, axes=(1, 0))
        self.bound_state += self.gamma[:, None, None] * margin
        self.residual = np.linalg.norm(np.asarray(observed) - self.predicted[0], axis=-1)
        above = (self.residual > self.threshold) & np.asarray(watched, dtype=bool)
        self.streak = np.where(above, self.streak + 1, 0)
        return self.streak >= self.window
