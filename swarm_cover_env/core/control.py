"""Feedback-linearizing tracking control: u = M1⁻¹ (v − M2) with the paper's tracking law.

Paper Section VI (eqs. extquad, vi). With ``z = [r, ṙ, r̈, r⃛]`` the input-state feedback
linearization makes every quadcopter the chain ``r⁗ = v``, ``ψ̈ = u_ψ``; the tracking law

    v = −k1 r⃛ − k2 r̈ − k3 ṙ + k4 (r_d − r),    u_ψ = −k5 ψ̇ − k6 ψ

with poles at −λ (``k1 = 4λ, k2 = 6λ², k3 = 4λ³, k4 = λ⁴``; ``k5 = 2λψ, k6 = λψ²``) closes the
loop. M1 and M2 follow ``docs/model.md`` and are inverted in closed form
(``det M1 = p² cos φ``): no 4x4 solve.

Singularities: M1 is singular at p = 0 or φ = ±90°. :func:`control_input` never returns NaN:
agents with ``p <= eps`` or ``|cos φ| <= eps`` are flagged and get u = 0, or a
:class:`SingularControlError` is raised (``singular="raise"``), by the caller's choice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from swarm_cover_env.core.dynamics import (
    PITCH_RATE,
    ROLL,
    ROLL_RATE,
    THRUST,
    THRUST_RATE,
    YAW,
    YAW_RATE,
    QuadParams,
)
from swarm_cover_env.core.kernels import closed_loop_kernel, sincos

__all__ = [
    "Gains",
    "SingularControlError",
    "chain_state",
    "closed_loop_rates",
    "control_input",
]

SINGULAR_EPS = 1e-6  # p (m/s²) and |cos φ| below this make M1 numerically singular


class SingularControlError(RuntimeError):
    """Raised when M1 is singular (p <= eps or ``|cos φ|`` <= eps) for some agents.

    Attributes
    ----------
    agents
        Flat indices (into the batch) of the singular agents.
    """

    def __init__(self, agents: np.ndarray) -> None:
        self.agents = np.asarray(agents)
        super().__init__(
            f"feedback linearization is singular (thrust p <= eps or |cos roll| <= eps) for "
            f"{len(self.agents)} agent(s), flat indices {self.agents[:10].tolist()}"
        )


@dataclass(frozen=True)
class Gains:
    """Tracking-law gains (paper eq. (29)); build with :meth:`from_poles`.

    Attributes
    ----------
    k1, k2, k3, k4
        Position-chain gains (1/s, 1/s², 1/s³, 1/s⁴).
    k5, k6
        Yaw gains (1/s, 1/s²).
    """

    k1: float
    k2: float
    k3: float
    k4: float
    k5: float
    k6: float

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "k4", "k5", "k6"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"Gains.{name} must be finite and > 0, got {value!r}")

    @classmethod
    def from_poles(cls, lam: float = 2.0, lam_yaw: float = 2.0) -> Gains:
        """Gains placing the four position poles at −λ and both yaw poles at −λψ.

        Raises
        ------
        ValueError
            If a pole is not finite and > 0.
        """
        for name, value in (("lam", lam), ("lam_yaw", lam_yaw)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        return cls(4 * lam, 6 * lam**2, 4 * lam**3, lam**4, 2 * lam_yaw, lam_yaw**2)


def chain_state(
    state: np.ndarray, params: QuadParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The linear-chain state ``(r, ṙ, r̈, r⃛)`` of quadcopter states ``(..., 14)``.

    ``r̈ = p k − g e3`` and ``r⃛ = ṗ k + p (ω × k)`` (docs/model.md); each output is
    ``(..., 3)`` in SI units.
    """
    t = _Terms(state, params)
    return t.position, t.velocity, t.acceleration, t.jerk


class _Terms:
    """Trigonometry and chain terms shared by the controller and :func:`chain_state`."""

    def __init__(self, state: np.ndarray, params: QuadParams) -> None:
        # one call for the three angles (ROLL, PITCH, YAW are consecutive components)
        sines, cosines = sincos(state[..., ROLL : YAW + 1])
        self.sphi, self.stheta, self.spsi = sines[..., 0], sines[..., 1], sines[..., 2]
        self.cphi, self.ctheta, self.cpsi = cosines[..., 0], cosines[..., 1], cosines[..., 2]
        self.phi_dot = state[..., ROLL_RATE]
        self.theta_dot = state[..., PITCH_RATE]
        self.psi_dot = state[..., YAW_RATE]
        scale = params.thrust_scale
        self.p = state[..., THRUST] * scale
        self.p_dot = state[..., THRUST_RATE] * scale
        self.g = params.g
        self.state = state
        # b = Rz(ψ)ᵀ k, yaw-frame angular velocity ω', and ω' × b.
        self.bx = self.stheta * self.cphi
        self.by = -self.sphi
        self.bz = self.ctheta * self.cphi
        self.wx = self.ctheta * self.phi_dot
        self.wy = self.theta_dot
        self.wz = self.psi_dot - self.stheta * self.phi_dot
        self.cx = self.wy * self.bz - self.wz * self.by
        self.cy = self.wz * self.bx - self.wx * self.bz
        self.cz = self.wx * self.by - self.wy * self.bx

    def _to_world(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.stack([self.cpsi * x - self.spsi * y, self.spsi * x + self.cpsi * y, z], axis=-1)

    @property
    def position(self) -> np.ndarray:
        return self.state[..., 0:3]

    @property
    def velocity(self) -> np.ndarray:
        return self.state[..., 3:6]

    @property
    def acceleration(self) -> np.ndarray:
        acc = self._to_world(self.p * self.bx, self.p * self.by, self.p * self.bz)
        acc[..., 2] -= self.g
        return acc

    @property
    def jerk(self) -> np.ndarray:
        return self._to_world(
            self.p_dot * self.bx + self.p * self.cx,
            self.p_dot * self.by + self.p * self.cy,
            self.p_dot * self.bz + self.p * self.cz,
        )


def closed_loop_rates(
    x: np.ndarray,
    desired: np.ndarray,
    gains: Gains,
    params: QuadParams,
    *,
    singular: Literal["raise", "flag"] = "raise",
    eps: float = SINGULAR_EPS,
    out: np.ndarray | None = None,
    inputs: bool = True,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Fused controller and model on component-first arrays (the simulator's hot path).

    Computes ``u = M1⁻¹ (v − M2)`` for the tracking law toward ``desired`` and, when ``out`` is
    given, writes the state derivative ``F(x) + G(x) u`` into it, sharing the trigonometry.

    Parameters
    ----------
    x
        ``(14, ...)`` states, component first (a ``(14, K)`` structure of arrays, or
        ``np.moveaxis(state, -1, 0)``).
    desired
        ``(3, ...)`` desired positions (m).
    gains, params, singular, eps
        As in :func:`control_input`.
    out
        Optional ``(14, ...)`` array for the derivative.
    inputs
        With ``out`` given, False skips gathering ``u`` (the simulator reads only ``out``).

    Returns
    -------
    u
        ``(4, ...)`` inputs, component first (None when ``inputs`` is False and ``out`` is
        given).
    singular_mask
        ``(...)`` bool.
    saturated_mask
        ``(...)`` bool, or None when ``params`` sets no limits (nothing can saturate).
    out
        The derivative (or None).

    Raises
    ------
    SingularControlError
        If ``singular="raise"`` and M1 is singular for some agent.
    """
    kernel = closed_loop_kernel() if out is not None and x.ndim == 2 else None
    if kernel is not None:
        return _closed_loop_compiled(kernel, x, desired, gains, params, singular, eps, out, inputs)
    sin, cos = sincos(x[6:9])
    sphi, stheta, spsi = sin[0], sin[1], sin[2]
    cphi, ctheta, cpsi = cos[0], cos[1], cos[2]
    phid, thetad, psid = x[9], x[10], x[11]
    scale = params.thrust_scale
    p = x[12] * scale if scale != 1.0 else x[12]
    pd = x[13] * scale if scale != 1.0 else x[13]
    # b = Rz(ψ)ᵀ k (unit thrust axis in the yaw frame), ω' and ω' × b.
    bx, by, bz = stheta * cphi, -sphi, ctheta * cphi
    wx, wz = ctheta * phid, psid - stheta * phid
    cx = thetad * bz - wz * by
    cy = wz * bx - wx * bz
    cz = wx * by - thetad * bx
    # Tracking law (eq. (29)) and M2 folded together in the yaw frame:
    # c = Rzᵀ(k4 (r_d − r) − k3 ṙ) + g k2 e3 − α b − γ (ω'×b) − p h
    # with α = k2 p + k1 ṗ, γ = k1 p + 2ṗ, h = q'×b + ω'×(ω'×b) + u4 (e3×b).
    e = desired - x[0:3]
    e *= gains.k4
    e -= gains.k3 * x[3:6]
    ex = cpsi * e[0] + spsi * e[1]
    ey = cpsi * e[1] - spsi * e[0]
    alpha = gains.k2 * p + gains.k1 * pd
    gamma = gains.k1 * p + 2.0 * pd
    u4 = -gains.k5 * psid - gains.k6 * x[8]
    ptd = phid * thetad
    qx = -stheta * ptd - thetad * psid
    qy = ctheta * phid * psid
    qz = -ctheta * ptd
    qzu = qz + u4  # q'×b and u4 (e3×b) share the b_y and b_x factors
    hx = qy * bz - qzu * by + thetad * cz - wz * cy
    hy = qzu * bx - qx * bz + wz * cx - wx * cz
    hz = qx * by - qy * bx + wx * cy - thetad * cx
    c_x = ex - alpha * bx - gamma * cx - p * hx
    c_y = ey - alpha * by - gamma * cy - p * hy
    c_z = e[2] + params.g * gains.k2 - alpha * bz - gamma * cz - p * hz
    bad = (p <= eps) | (np.abs(cphi) <= eps)
    any_bad = bool(bad.any())
    if any_bad:
        if singular == "raise":
            raise SingularControlError(np.flatnonzero(bad))
        p_div, c_div = np.where(bad, 1.0, p), np.where(bad, 1.0, cphi)
    else:
        p_div, c_div = p, cphi
    u1 = bx * c_x + by * c_y + bz * c_z
    if scale != 1.0:
        u1 /= scale
    u2 = -sphi * (stheta * c_x + ctheta * c_z)
    u2 -= cphi * c_y
    u2 /= p_div
    u3 = ctheta * c_x - stheta * c_z
    u3 /= p_div * c_div
    u = None
    saturated = None
    if any_bad or params.has_limits or out is None:
        u = np.stack([u1, u2, u3, u4])
        if any_bad:
            u[:, bad] = 0.0
        if params.has_limits:
            limit = np.array(
                [
                    np.inf if params.max_thrust_snap is None else params.max_thrust_snap,
                    *(
                        [np.inf if params.max_angular_accel is None else params.max_angular_accel]
                        * 3
                    ),
                ]
            ).reshape((4,) + (1,) * (u.ndim - 1))
            clipped = np.clip(u, -limit, limit)
            saturated = np.any(clipped != u, axis=0)
            u = clipped
        u1, u2, u3, u4 = u[0], u[1], u[2], u[3]
    if out is not None:
        out[0:3] = x[3:6]
        pbx, pby = p * bx, p * by
        out[3] = cpsi * pbx - spsi * pby
        out[4] = spsi * pbx + cpsi * pby
        out[5] = p * bz - params.g
        out[6:9] = x[9:12]
        out[9] = u2
        out[10] = u3
        out[11] = u4
        out[12] = x[13]
        out[13] = u1
        if u is None and inputs:
            u = out[[13, 9, 10, 11]]
    return u, bad, saturated, out


def _closed_loop_compiled(
    kernel: Any,
    x: np.ndarray,
    desired: np.ndarray,
    gains: Gains,
    params: QuadParams,
    singular: Literal["raise", "flag"],
    eps: float,
    out: np.ndarray,
    inputs: bool,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`closed_loop_rates` on the compiled kernel (``(14, K)`` states, ``out`` given)."""
    count = x.shape[1]
    bad = np.empty(count, dtype=bool)
    saturated = np.empty(count, dtype=bool)
    limits = np.array(
        [
            np.inf if params.max_thrust_snap is None else params.max_thrust_snap,
            np.inf if params.max_angular_accel is None else params.max_angular_accel,
        ]
    )
    states, targets = np.asarray(x, dtype=np.float64), np.asarray(desired, dtype=np.float64)
    # the kernel is compiled on the premise that its outputs overlap none of its inputs
    if np.may_share_memory(out, states):
        states = states.copy()
    if np.may_share_memory(out, targets):
        targets = targets.copy()
    kernel(
        states,
        targets,
        gains.k1,
        gains.k2,
        gains.k3,
        gains.k4,
        gains.k5,
        gains.k6,
        params.g,
        params.thrust_scale,
        eps,
        limits,
        out,
        bad,
        saturated,
    )
    if singular == "raise" and bad.any():
        raise SingularControlError(np.flatnonzero(bad))
    u = out[[13, 9, 10, 11]] if inputs else None
    return u, bad, saturated if params.has_limits else None, out


def control_input(
    state: np.ndarray,
    desired: np.ndarray,
    gains: Gains,
    params: QuadParams,
    *,
    singular: Literal["raise", "flag"] = "raise",
    eps: float = SINGULAR_EPS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Input ``u`` that makes ``r⁗ = v`` with the tracking law toward ``desired``.

    Parameters
    ----------
    state
        ``(..., 14)`` states.
    desired
        ``(..., 3)`` desired positions ``r_{i,d}`` (m).
    gains
        Tracking-law gains.
    params
        Model parameters (and optional input limits, which saturate u).
    singular
        ``"raise"``: raise :class:`SingularControlError`; ``"flag"``: return u = 0 for singular
        agents and mark them.
    eps
        Threshold on p (m/s²) and ``|cos φ|``.

    Returns
    -------
    u
        ``(..., 4)`` inputs ``[p̈, φ̈, θ̈, ψ̈]``.
    singular_mask
        ``(...)`` bool, agents where M1 was singular.
    saturated_mask
        ``(...)`` bool, agents whose u was clipped by the limits.

    Raises
    ------
    SingularControlError
        If ``singular="raise"`` and some agent is singular.
    """
    u, bad, saturated, _ = closed_loop_rates(
        np.moveaxis(np.asarray(state, dtype=np.float64), -1, 0),
        np.moveaxis(np.asarray(desired, dtype=np.float64), -1, 0),
        gains,
        params,
        singular=singular,
        eps=eps,
    )
    if saturated is None:
        saturated = np.zeros(bad.shape, dtype=bool)
    return np.moveaxis(u, 0, -1), bad, saturated
