"""The paper's 12-state quadrotor model, its rotor map and motor map (paper section 2.1).

State row (one per vehicle, ENU world, FLU body, SI units)::

    [x, y, z, vx, vy, vz, roll, pitch, yaw, roll_rate, pitch_rate, yaw_rate]

The rates are Euler-angle rates, as in the paper's model. Rotor speeds are held
constant over a step (the controller runs at the physics rate), and the state is
advanced with classic RK4 at dt = 1 ms: RK4 costs four evaluations of a cheap right-hand
side, and its error at 1 ms (about 1e-12 m over a manoeuvre, see tests) is far below
anything the predictor or the planner can resolve, whereas semi-implicit Euler leaves
millimetres, the size of the errors the prediction networks are judged on.

Scalar inlined kernels hold the physics once; the batch kernels loop over the leading
axis in compiled code, so any mix of vehicle types runs as one batch.
"""

from __future__ import annotations

import numpy as np

from gcs.core.jit import kernel
from gcs.core.vehicle_types import GRAVITY
from gcs.vehicle.params import P

STATE_SIZE = 12
DT = 1e-3  # s, physics and control step (docs/frames.md)


@kernel(inline=True)
def rotor_inputs_of(prm, i, w1, w2, w3, w4):
    """(U1..U4, Omega) of vehicle ``i`` for rotor speeds w1..w4 (rad/s)."""
    b = prm[i, P.LIFT]
    s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
    u1 = b * (s1 + s2 + s3 + s4) / prm[i, P.MASS]
    u2 = prm[i, P.ARM] * b * (s4 - s2) / prm[i, P.IXX]
    u3 = prm[i, P.ARM] * b * (s3 - s1) / prm[i, P.IYY]
    u4 = prm[i, P.TORQUE] * (s1 - s2 + s3 - s4) / prm[i, P.IZZ]
    return u1, u2, u3, u4, w2 + w4 - w1 - w3


@kernel(inline=True)
def speeds_squared_for(prm, i, u1, u2, u3, u4):
    """Inverse rotor map: the w_i^2 that produce (U1..U4), unsaturated."""
    lb = prm[i, P.ARM] * prm[i, P.LIFT]
    total = prm[i, P.MASS] * u1 / prm[i, P.LIFT]
    roll = prm[i, P.IXX] * u2 / lb
    pitch = prm[i, P.IYY] * u3 / lb
    yaw = prm[i, P.IZZ] * u4 / prm[i, P.TORQUE]
    return (
        0.25 * (total + yaw) - 0.5 * pitch,
        0.25 * (total - yaw) - 0.5 * roll,
        0.25 * (total + yaw) + 0.5 * pitch,
        0.25 * (total - yaw) + 0.5 * roll,
    )


@kernel(inline=True)
def rotational_drift(prm, i, p, q, r, omega):
    """Angular accelerations at zero torque input: drag, Coriolis and gyroscopic terms."""
    ixx, iyy, izz = prm[i, P.IXX], prm[i, P.IYY], prm[i, P.IZZ]
    arm, jr = prm[i, P.ARM], prm[i, P.JR]
    return (
        (-arm * prm[i, P.K4] * p + (iyy - izz) * q * r + jr * q * omega) / ixx,
        (-arm * prm[i, P.K5] * q + (izz - ixx) * p * r - jr * p * omega) / iyy,
        (-arm * prm[i, P.K6] * r + (ixx - iyy) * p * q) / izz,
    )


@kernel(inline=True)
def accelerations(prm, i, vx, vy, vz, roll, pitch, yaw, p, q, r, u1, u2, u3, u4, omega, f, tau):
    """Second derivatives of (x, y, z, roll, pitch, yaw); ``f`` world force, ``tau`` torque (N, N m)."""
    m = prm[i, P.MASS]
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    ax = u1 * (cr * sp * cy + sr * sy) + (f[0] - prm[i, P.K1] * vx) / m
    ay = u1 * (cr * sp * sy - sr * cy) + (f[1] - prm[i, P.K2] * vy) / m
    az = u1 * cr * cp + (f[2] - prm[i, P.K3] * vz) / m - GRAVITY
    dp, dq, dr = rotational_drift(prm, i, p, q, r, omega)
    return (
        ax, ay, az,
        u2 + dp + tau[0] / prm[i, P.IXX],
        u3 + dq + tau[1] / prm[i, P.IYY],
        u4 + dr + tau[2] / prm[i, P.IZZ],
    )


@kernel(inline=True)
def _derivative(prm, i, s, u1, u2, u3, u4, omega, f, tau):
    a = accelerations(prm, i, s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11],
                      u1, u2, u3, u4, omega, f, tau)
    return (s[3], s[4], s[5], a[0], a[1], a[2], s[9], s[10], s[11], a[3], a[4], a[5])


@kernel(inline=True)
def _shifted(s, h, k):
    """s + h k for 12-tuples (tuples keep RK4 stages in registers, no allocation)."""
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3],
            s[4] + h * k[4], s[5] + h * k[5], s[6] + h * k[6], s[7] + h * k[7],
            s[8] + h * k[8], s[9] + h * k[9], s[10] + h * k[10], s[11] + h * k[11])


@kernel(inline=True)
def rk4_step(prm, i, s, w1, w2, w3, w4, f, tau, dt):
    """Advance the state row ``s`` (in place) by ``dt`` with rotor speeds held constant."""
    u1, u2, u3, u4, omega = rotor_inputs_of(prm, i, w1, w2, w3, w4)
    s0 = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11])
    k1 = _derivative(prm, i, s0, u1, u2, u3, u4, omega, f, tau)
    k2 = _derivative(prm, i, _shifted(s0, 0.5 * dt, k1), u1, u2, u3, u4, omega, f, tau)
    k3 = _derivative(prm, i, _shifted(s0, 0.5 * dt, k2), u1, u2, u3, u4, omega, f, tau)
    k4 = _derivative(prm, i, _shifted(s0, dt, k3), u1, u2, u3, u4, omega, f, tau)
    h = dt / 6.0
    for j in range(STATE_SIZE):
        s[j] += h * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@kernel(inline=True)
def speed_of_throttle(prm, i, sigma):
    """Motor map: rotor speed (rad/s) for throttle ``sigma``, clipped to [0, 1]."""
    return prm[i, P.C_R] * min(max(sigma, 0.0), 1.0) + prm[i, P.W_BASE]


@kernel(inline=True)
def throttle_of_speed(prm, i, w):
    """Inverse motor map: throttle in [0, 1] that asks for rotor speed ``w``."""
    return min(max((w - prm[i, P.W_BASE]) / prm[i, P.C_R], 0.0), 1.0)


# ---- batch kernels: the public, array-in array-out face of the helpers above ----


@kernel
def integrate(state, rotor_speed, params, force, torque, dt, steps):
    """Advance every vehicle ``steps`` RK4 steps with fixed rotor speeds and disturbances.

    state (N, 12) is updated in place; rotor_speed (N, 4) rad/s; force and torque (N, 3).
    """
    for i in range(state.shape[0]):
        w = rotor_speed[i]
        for _ in range(steps):
            rk4_step(params, i, state[i], w[0], w[1], w[2], w[3], force[i], torque[i], dt)


@kernel
def rotor_inputs(rotor_speed, params):
    """(N, 4) rotor speeds -> ((N, 4) [U1, U2, U3, U4], (N,) net rotor speed Omega)."""
    n = rotor_speed.shape[0]
    u = np.empty((n, 4))
    omega = np.empty(n)
    for i in range(n):
        w = rotor_speed[i]
        u[i, 0], u[i, 1], u[i, 2], u[i, 3], omega[i] = rotor_inputs_of(params, i, w[0], w[1], w[2], w[3])
    return u, omega


@kernel
def speeds_squared(inputs, params):
    """(N, 4) [U1..U4] -> (N, 4) squared rotor speeds (may be negative if infeasible)."""
    n = inputs.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        u = inputs[i]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = speeds_squared_for(params, i, u[0], u[1], u[2], u[3])
    return out


def rotor_speed_from_throttle(throttle: np.ndarray, params: np.ndarray) -> np.ndarray:
    """(..., N, 4) throttle -> rotor speed (rad/s) through the saturating linear motor map."""
    span, base = params[:, P.C_R, None], params[:, P.W_BASE, None]
    return span * np.clip(throttle, 0.0, 1.0) + base


def throttle_from_rotor_speed(rotor_speed: np.ndarray, params: np.ndarray) -> np.ndarray:
    """(..., N, 4) desired rotor speed -> throttle in [0, 1]."""
    span, base = params[:, P.C_R, None], params[:, P.W_BASE, None]
    return np.clip((rotor_speed - base) / span, 0.0, 1.0)


def hover_rotor_speed(params: np.ndarray) -> np.ndarray:
    """(N,) rotor speed at which four rotors carry each vehicle's weight."""
    return np.sqrt(params[:, P.MASS] * GRAVITY / (4.0 * params[:, P.LIFT]))
