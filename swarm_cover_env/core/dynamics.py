"""The 14-state quadcopter model (paper eq. (1)) and its RK4 integrator.

State ``x = [x, y, z, ẋ, ẏ, ż, φ, θ, ψ, φ̇, θ̇, ψ̇, p, ṗ]`` (``docs/model.md``):
position (m), velocity (m/s), Z-Y-X Euler angles (rad) and rates (rad/s), specific thrust p
(thrust / mass, m/s²; with a mass, the thrust force in N) and its rate. Input
``u = [p̈, φ̈, θ̈, ψ̈]``: the dynamic extension makes thrust a state and its second derivative an
input; Euler-angle accelerations are inputs. Dynamics::

    ṙ = velocity,   r̈ = (p/m) k(φ, θ, ψ) − g e3,   η̈ = [u2, u3, u4],   p̈ = u1

with the thrust direction ``k = R e3 = [cψ sθ cφ + sψ sφ, sψ sθ cφ − cψ sφ, cθ cφ]``.

Every function works on arrays ``(..., 14)`` (any batch shape, e.g. ``(B, N, 14)``); the slices
below name the components.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm_cover_env.core.kernels import sincos

__all__ = [
    "EULER",
    "EULER_RATE",
    "POS",
    "STATE_DIM",
    "THRUST",
    "THRUST_RATE",
    "VEL",
    "QuadParams",
    "derivative",
    "flat_to_state",
    "hover_state",
    "rk4_step",
]

STATE_DIM = 14
POS = slice(0, 3)  # position r (m)
VEL = slice(3, 6)  # velocity ṙ (m/s)
EULER = slice(6, 9)  # roll φ, pitch θ, yaw ψ (rad)
EULER_RATE = slice(9, 12)  # φ̇, θ̇, ψ̇ (rad/s)
THRUST = 12  # p: specific thrust (m/s²), or thrust force (N) with a mass
THRUST_RATE = 13  # ṗ
ROLL, PITCH, YAW = 6, 7, 8
ROLL_RATE, PITCH_RATE, YAW_RATE = 9, 10, 11


@dataclass(frozen=True)
class QuadParams:
    """Physical parameters and optional input limits of the quadcopter.

    Attributes
    ----------
    g
        Gravity (m/s²), > 0.
    mass
        Mass (kg). None: the thrust state p is specific thrust (thrust / mass).
    max_thrust_snap
        Bound on ``|u1| = |p̈|`` (m/s⁴, or N/s² with a mass); None for no limit.
    max_angular_accel
        Bound on ``|u2|, |u3|, |u4|`` (rad/s²); None for no limit.

    With a limit the feedback linearization is no longer exact whenever it saturates; the
    simulator counts saturated agent-steps.

    Raises
    ------
    ValueError
        If a value is not finite and positive.
    """

    g: float = 9.81
    mass: float | None = None
    max_thrust_snap: float | None = None
    max_angular_accel: float | None = None

    def __post_init__(self) -> None:
        for name in ("g", "mass", "max_thrust_snap", "max_angular_accel"):
            value = getattr(self, name)
            if value is None and name != "g":
                continue
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ValueError(f"QuadParams.{name} must be finite and > 0, got {value!r}")

    @property
    def thrust_scale(self) -> float:
        """Factor turning the thrust state into specific thrust (1/m, or 1)."""
        return 1.0 if self.mass is None else 1.0 / self.mass

    @property
    def has_limits(self) -> bool:
        """Whether any input limit is set."""
        return self.max_thrust_snap is not None or self.max_angular_accel is not None


def derivative(
    state: np.ndarray, u: np.ndarray, params: QuadParams, out: np.ndarray | None = None
) -> np.ndarray:
    """Time derivative of the state, ``ẋ = F(x) + G(x) u`` (paper eq. (1)).

    Parameters
    ----------
    state
        ``(..., 14)`` states.
    u
        ``(..., 4)`` inputs ``[p̈, φ̈, θ̈, ψ̈]``.
    params
        Model parameters.
    out
        Optional ``(..., 14)`` array to write into (may be a transposed view).

    Returns
    -------
    numpy.ndarray
        ``(..., 14)`` derivative.
    """
    if out is None:
        out = np.empty(np.broadcast_shapes(state.shape, u.shape[:-1] + (STATE_DIM,)))
    # one call for the three angles (ROLL, PITCH, YAW are consecutive components)
    sines, cosines = sincos(state[..., ROLL : YAW + 1])
    sphi, stheta, spsi = sines[..., 0], sines[..., 1], sines[..., 2]
    cphi, ctheta, cpsi = cosines[..., 0], cosines[..., 1], cosines[..., 2]
    thrust = state[..., THRUST] * params.thrust_scale
    stc = stheta * cphi
    out[..., 0] = state[..., 3]
    out[..., 1] = state[..., 4]
    out[..., 2] = state[..., 5]
    out[..., 3] = thrust * (cpsi * stc + spsi * sphi)
    out[..., 4] = thrust * (spsi * stc - cpsi * sphi)
    out[..., 5] = thrust * (ctheta * cphi) - params.g
    out[..., 6] = state[..., 9]
    out[..., 7] = state[..., 10]
    out[..., 8] = state[..., 11]
    out[..., 9] = u[..., 1]
    out[..., 10] = u[..., 2]
    out[..., 11] = u[..., 3]
    out[..., 12] = state[..., 13]
    out[..., 13] = u[..., 0]
    return out


def rk4_step(
    f: Callable[[np.ndarray, float], np.ndarray], state: np.ndarray, t: float, dt: float
) -> np.ndarray:
    """One classical Runge-Kutta step of ``ẋ = f(x, t)``; ``f`` sees every stage."""
    k1 = f(state, t)
    k2 = f(state + 0.5 * dt * k1, t + 0.5 * dt)
    k3 = f(state + 0.5 * dt * k2, t + 0.5 * dt)
    k4 = f(state + dt * k3, t + dt)
    return state + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def hover_state(positions: np.ndarray, params: QuadParams | None = None) -> np.ndarray:
    """Hover at ``positions (..., 3)``: at rest, level, p = g (specific) so r̈ = r⃛ = 0."""
    params = params or QuadParams()
    pos = np.asarray(positions, dtype=np.float64)
    state = np.zeros(pos.shape[:-1] + (STATE_DIM,))
    state[..., POS] = pos
    state[..., THRUST] = params.g / params.thrust_scale
    return state


def flat_to_state(
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    jerk: np.ndarray,
    yaw: np.ndarray | float = 0.0,
    yaw_rate: np.ndarray | float = 0.0,
    params: QuadParams | None = None,
) -> np.ndarray:
    """The state with given flat outputs ``(r, ṙ, r̈, r⃛, ψ, ψ̇)`` (docs/model.md).

    Inputs are ``(..., 3)`` (yaw and rate ``(...)``). Inverts the map implemented by
    :func:`swarm_cover_env.core.control.chain_state`.

    Raises
    ------
    ValueError
        If ``r̈ + g e3`` vanishes (free fall: the attitude is undefined) or the roll would be
        ±90°.
    """
    params = params or QuadParams()
    acc = np.asarray(acceleration, dtype=np.float64)
    jrk = np.asarray(jerk, dtype=np.float64)
    yaw = np.broadcast_to(np.asarray(yaw, dtype=np.float64), acc.shape[:-1])
    yaw_rate = np.broadcast_to(np.asarray(yaw_rate, dtype=np.float64), acc.shape[:-1])
    lift = acc.copy()
    lift[..., 2] += params.g
    p = np.linalg.norm(lift, axis=-1)
    if np.any(p <= 1e-9):
        raise ValueError("flat_to_state: r̈ + g e3 = 0 (free fall), the attitude is undefined")
    k = lift / p[..., None]
    cpsi, spsi = np.cos(yaw), np.sin(yaw)
    # b = Rz(ψ)ᵀ k
    b = np.stack(
        [cpsi * k[..., 0] + spsi * k[..., 1], -spsi * k[..., 0] + cpsi * k[..., 1], k[..., 2]],
        axis=-1,
    )
    phi = -np.arcsin(np.clip(b[..., 1], -1.0, 1.0))
    theta = np.arctan2(b[..., 0], b[..., 2])
    if np.any(np.abs(np.cos(phi)) <= 1e-9):
        raise ValueError("flat_to_state: roll of ±90° is singular")
    p_dot = np.einsum("...i,...i->...", k, jrk)
    k_dot = (jrk - p_dot[..., None] * k) / p[..., None]
    bk = np.stack(
        [
            cpsi * k_dot[..., 0] + spsi * k_dot[..., 1],
            -spsi * k_dot[..., 0] + cpsi * k_dot[..., 1],
            k_dot[..., 2],
        ],
        axis=-1,
    )
    e3_cross_b = np.stack([-b[..., 1], b[..., 0], np.zeros_like(b[..., 0])], axis=-1)
    b_dot = bk - yaw_rate[..., None] * e3_cross_b
    sphi, cphi, stheta, ctheta = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    b_phi = np.stack([-stheta * sphi, -cphi, -ctheta * sphi], axis=-1)
    b_theta = cphi[..., None] * np.stack([ctheta, np.zeros_like(ctheta), -stheta], axis=-1)
    phi_dot = np.einsum("...i,...i->...", b_phi, b_dot)
    theta_dot = np.einsum("...i,...i->...", b_theta, b_dot) / cphi**2
    state = np.zeros(acc.shape[:-1] + (STATE_DIM,))
    state[..., POS] = position
    state[..., VEL] = velocity
    state[..., ROLL], state[..., PITCH], state[..., YAW] = phi, theta, yaw
    state[..., ROLL_RATE], state[..., PITCH_RATE], state[..., YAW_RATE] = (
        phi_dot,
        theta_dot,
        yaw_rate,
    )
    state[..., THRUST] = p / params.thrust_scale
    state[..., THRUST_RATE] = p_dot / params.thrust_scale
    return state
