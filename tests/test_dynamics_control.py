"""The 14-state model, the feedback linearization and the tracking law."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.linalg import expm

from swarm_cover_env.core.control import (
    Gains,
    SingularControlError,
    chain_state,
    closed_loop_rates,
    control_input,
)
from swarm_cover_env.core.dynamics import (
    EULER,
    THRUST,
    QuadParams,
    derivative,
    flat_to_state,
    hover_state,
    rk4_step,
)

PARAMS = QuadParams()
GAINS = Gains.from_poles(2.0, 2.0)


def random_flat(rng, k, scale=1.0):
    return (
        rng.normal(size=(k, 3)) * 5,
        rng.normal(size=(k, 3)) * scale,
        rng.normal(size=(k, 3)) * scale,
        rng.normal(size=(k, 3)) * scale,
        rng.normal(size=k) * 0.3,
        rng.normal(size=k) * 0.2,
    )


@given(st.integers(0, 10_000))
def test_flat_output_map_round_trips(seed):
    rng = np.random.default_rng(seed)
    flat = random_flat(rng, 8)
    state = flat_to_state(*flat, params=PARAMS)
    for got, want in zip(chain_state(state, PARAMS), flat[:4], strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(state[:, 8], flat[4])


def test_hover_is_an_equilibrium():
    state = hover_state(np.array([[1.0, 2.0, 10.0], [-3.0, 0.0, 10.0]]), PARAMS)
    u, bad, _ = control_input(state, state[:, :3], GAINS, PARAMS)
    assert not bad.any()
    assert np.abs(derivative(state, u, PARAMS)).max() <= 1e-12


def test_snap_equals_commanded_v():
    """r⁗ = v: differentiate the jerk of the model numerically along a random state."""
    rng = np.random.default_rng(3)
    state = flat_to_state(*random_flat(rng, 5), params=PARAMS)
    desired = rng.normal(size=(5, 3)) * 10
    u, _, _ = control_input(state, desired, GAINS, PARAMS)
    r, v, a, j = chain_state(state, PARAMS)
    snap_cmd = -GAINS.k1 * j - GAINS.k2 * a - GAINS.k3 * v + GAINS.k4 * (desired - r)
    h = 1e-6
    xp = state + h * derivative(state, u, PARAMS)
    xm = state - h * derivative(state, u, PARAMS)
    snap = (chain_state(xp, PARAMS)[3] - chain_state(xm, PARAMS)[3]) / (2 * h)
    np.testing.assert_allclose(snap, snap_cmd, rtol=1e-5, atol=1e-5)


def chain_solution(z0, desired, times):
    a = np.zeros((4, 4))
    a[0, 1] = a[1, 2] = a[2, 3] = 1
    a[3] = [-GAINS.k4, -GAINS.k3, -GAINS.k2, -GAINS.k1]
    return np.stack([np.einsum("ij,kjd->kid", expm(a * t), z0)[:, 0] + desired for t in times])


@pytest.mark.parametrize("mass", [None, 1.5])
def test_closed_loop_is_the_linear_chain(mass):
    params = QuadParams(mass=mass)
    rng = np.random.default_rng(11)
    flat = random_flat(rng, 6)
    state = flat_to_state(*flat, params=params)
    desired = rng.normal(size=(6, 3)) * 10

    def f(x, t):
        return derivative(x, control_input(x, desired, GAINS, params)[0], params)

    z0 = np.stack([flat[0] - desired, flat[1], flat[2], flat[3]], axis=1)
    dt, err = 0.01, 0.0
    checkpoints = {k: k * dt for k in range(200, 2001, 200)}
    for k in range(1, 2001):
        state = rk4_step(f, state, (k - 1) * dt, dt)
        if k in checkpoints:
            want = chain_solution(z0, desired, [checkpoints[k]])[0]
            err = max(err, np.abs(state[:, :3] - want).max())
    assert err < 1e-6
    assert np.abs(state[:, 8]).max() < 1e-6  # yaw decays to 0


def test_yaw_decays_to_zero():
    state = hover_state(np.zeros((1, 3)), PARAMS)
    state[0, EULER.start + 2] = 0.5

    def f(x, t):
        return derivative(x, control_input(x, np.zeros((1, 3)), GAINS, PARAMS)[0], PARAMS)

    for k in range(1000):
        state = rk4_step(f, state, k * 0.01, 0.01)
    assert abs(state[0, 8]) < 1e-3


def test_singular_guard():
    state = hover_state(np.zeros((3, 3)), PARAMS)
    state[1, THRUST] = 0.0  # no thrust: M1 singular
    state[2, EULER.start] = np.pi / 2  # roll 90°
    with pytest.raises(SingularControlError, match="2 agent"):
        control_input(state, np.ones((3, 3)), GAINS, PARAMS)
    u, bad, _ = control_input(state, np.ones((3, 3)), GAINS, PARAMS, singular="flag")
    np.testing.assert_array_equal(bad, [False, True, True])
    assert np.all(np.isfinite(u)) and np.all(u[1:] == 0)


def test_limits_saturate_and_are_counted():
    params = QuadParams(max_thrust_snap=1.0, max_angular_accel=0.5)
    state = hover_state(np.zeros((2, 3)), params)
    u, _, sat = control_input(state, np.array([[50.0, 0, 0], [0, 0, 0]]), GAINS, params)
    assert sat.tolist() == [True, False]
    assert np.abs(u[:, 1:]).max() <= 0.5 and np.abs(u[:, 0]).max() <= 1.0


def test_component_first_kernel_matches():
    rng = np.random.default_rng(5)
    state = flat_to_state(*random_flat(rng, 7), params=PARAMS)
    desired = rng.normal(size=(7, 3))
    u, _, _ = control_input(state, desired, GAINS, PARAMS)
    out = np.empty((14, 7))
    u2, _, _, _ = closed_loop_rates(state.T.copy(), desired.T.copy(), GAINS, PARAMS, out=out)
    np.testing.assert_array_equal(u, u2.T)
    np.testing.assert_allclose(out.T, derivative(state, u, PARAMS), atol=1e-13)


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"g": -1.0}, "g"),
        ({"mass": 0.0}, "mass"),
        ({"max_thrust_snap": np.nan}, "max_thrust"),
    ],
)
def test_bad_params(kwargs, message):
    with pytest.raises(ValueError, match=message):
        QuadParams(**kwargs)


def test_bad_gains():
    with pytest.raises(ValueError, match="lam"):
        Gains.from_poles(-1.0)
    with pytest.raises(ValueError, match="free fall"):
        flat_to_state(
            np.zeros((1, 3)), np.zeros((1, 3)), np.array([[0, 0, -9.81]]), np.zeros((1, 3))
        )
