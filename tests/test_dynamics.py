"""The rigid-body model, rotor map, motor map and the RK4 integrator."""

import numpy as np
import pytest

from gcs.vehicle.dynamics import (
    hover_rotor_speed,
    integrate,
    rotor_inputs,
    rotor_speed_from_throttle,
    speeds_squared,
    throttle_from_rotor_speed,
)
from gcs.vehicle.params import pack_parameters


@pytest.fixture(scope="module")
def params(mixed):
    return pack_parameters(mixed)


def test_rotor_map_round_trips(params):
    rng = np.random.default_rng(1)
    w = hover_rotor_speed(params)[:, None] * rng.uniform(0.7, 1.3, size=(4, 4))
    u, _ = rotor_inputs(w, params)
    np.testing.assert_allclose(speeds_squared(u, params), w**2, rtol=1e-12)


def test_rotor_layout_signs(params):
    """Plus layout in FLU: 1 front, 2 right, 3 rear, 4 left; rotors 1 and 3 yaw positive."""
    base = np.repeat(hover_rotor_speed(params)[:, None], 4, axis=1)
    for rotor, channel, sign in [(3, 1, +1), (1, 1, -1), (2, 2, +1), (0, 2, -1), (0, 3, +1), (1, 3, -1)]:
        w = base.copy()
        w[:, rotor] *= 1.05
        u, omega = rotor_inputs(w, params)
        assert np.all(np.sign(u[:, channel]) == sign), (rotor, channel)
    u, omega = rotor_inputs(base, params)
    np.testing.assert_allclose(u[:, 0], 9.8, rtol=1e-12)  # hover: U1 = g
    np.testing.assert_allclose(u[:, 1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(omega, 0.0, atol=1e-12)


def test_hover_is_an_equilibrium(params):
    state = np.zeros((4, 12))
    state[:, :3] = [1.0, 2.0, 3.0]
    w = np.repeat(hover_rotor_speed(params)[:, None], 4, axis=1)
    integrate(state, w, params, np.zeros((4, 3)), np.zeros((4, 3)), 1e-3, 10_000)
    assert np.abs(state[:, :3] - [1.0, 2.0, 3.0]).max() < 1e-9
    assert np.abs(state[:, 3:]).max() < 1e-9


def test_motor_map_is_linear_and_saturates(params):
    sigma = np.array([[-0.5, 0.0, 0.5, 1.5]] * 4)
    w = rotor_speed_from_throttle(sigma, params)
    base, span = params[:, 14:15], params[:, 15:16]  # P.W_BASE, P.C_R
    np.testing.assert_allclose(w, base + span * np.array([0.0, 0.0, 0.5, 1.0]))
    np.testing.assert_allclose(throttle_from_rotor_speed(w, params), [[0.0, 0.0, 0.5, 1.0]] * 4)


def _tumble(params, dt, duration=1.0):
    """Open loop from 3 m/s with unequal rotors, wind force and torque: rolls ~1.4 rad in 1 s."""
    hover = hover_rotor_speed(params)
    w = np.stack([hover * 1.01, hover * 0.995, hover, hover * 1.004], axis=1)
    state = np.zeros((4, 12))
    state[:, 3], state[:, 9] = 3.0, 0.2
    force = np.array([[0.5, 0, 0], [0, 0.3, 0], [0, 0, -0.2], [0.1, 0.1, 0.1]])
    torque = np.array([[0.01, 0, 0], [0, 0, 0.002], [0, 0.003, 0], [0, 0, 0]])
    integrate(state, w, params, force, torque, dt, round(duration / dt))
    return state


def test_rk4_at_1ms_matches_a_fine_reference(params):
    """RK4 is fourth order here: halving dt cuts the error ~16x; at 1 ms it is ~1e-13 m.

    Measured: 4.3e-11 m (4 ms), 2.7e-12 m (2 ms), 1.7e-13 m (1 ms) against dt = 1/64 ms.
    The 1e-10 m bound leaves three orders of magnitude for other platforms' libm; the
    order bound (ratio > 10 for a 2x step, 16 in theory) catches a lower-order scheme.
    """
    reference = _tumble(params, 1e-3 / 64)
    assert np.abs(reference[:, 6]).max() > 0.5  # the manoeuvre is far from linear
    err = {dt: np.abs(_tumble(params, dt)[:, :3] - reference[:, :3]).max() for dt in (4e-3, 2e-3, 1e-3)}
    assert err[1e-3] < 1e-10
    assert err[4e-3] / err[2e-3] > 10
