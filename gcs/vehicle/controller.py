"""Sliding-mode formation tracking controller with RBF disturbance observers (paper section 2.2).

One control step per vehicle, at the physics rate:

1. RBF observers (position and attitude loops) update their disturbance estimates
   from the innovation of a rate observer that runs the vehicle model forward.
2. Position loop: surface s = v - v_cmd with v_cmd = v_ref + f(-e); f is linear
   (slope lambda) near the reference and a square root beyond, so the approach never asks
   for more than the braking acceleration: large steps settle without overshoot. v_cmd is
   clipped to the per-axis velocity limit and the commanded acceleration
   a = dv_cmd/dt - k s - eta tanh(s / phi) - d_hat to the per-axis acceleration limit.
3. Desired roll/pitch from the standard ZYX rotation at the measured yaw, tilt limited;
   a critically damped command filter gives the desired attitude's rates. Thrust U1 gives the
   desired vertical acceleration at the current tilt.
4. Attitude loop: s = e' + lambda e per angle, with the model's drag, Coriolis and
   gyroscopic terms cancelled and the observer's estimate subtracted.
5. Rotor allocation by the inverse rotor map: the collective thrust kept, roll and pitch scaled
   into what the rotors leave, yaw given up first; then the motor map to throttle.

All of it is scalar code per vehicle; :func:`control` is the batch entry point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.core.jit import kernel
from gcs.core.vehicle_types import GRAVITY
from gcs.vehicle.dynamics import (
    accelerations,
    hover_rotor_speed,
    rotational_drift,
    rotor_inputs_of,
    speed_of_throttle,
    speeds_squared_for,
    throttle_of_speed,
)
from gcs.vehicle.params import Obs, P

_ZERO3 = (0.0, 0.0, 0.0)


@dataclass
class ControllerState:
    """Per-vehicle memory of the controller (all arrays have the batch axis first).

    observer_rate: (N, 6) the observers' estimates of [vx, vy, vz, roll/pitch/yaw rates].
    observer_weights: (N, 6, M + 1) RBF weights per channel; index 0 is the bias node.
    command_filter: (N, 3, 2) filtered desired [roll, pitch, yaw] and their rates.
    applied_speed: (N, 4) rotor speeds the last command produced (rad/s).
    """

    observer_rate: np.ndarray
    observer_weights: np.ndarray
    command_filter: np.ndarray
    applied_speed: np.ndarray

    @classmethod
    def at_rest(cls, state: np.ndarray, params: np.ndarray, centres: np.ndarray) -> ControllerState:
        """Controller memory for vehicles in ``state`` with hover thrust and no estimate yet."""
        n = state.shape[0]
        command_filter = np.zeros((n, 3, 2))
        command_filter[:, :, 0] = state[:, 6:9]
        return cls(
            observer_rate=np.concatenate([state[:, 3:6], state[:, 9:12]], axis=1),
            observer_weights=np.zeros((n, 6, centres.shape[2] + 1)),
            command_filter=command_filter,
            applied_speed=np.repeat(hover_rotor_speed(params)[:, None], 4, axis=1),
        )


@kernel(inline=True)
def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@kernel(inline=True)
def _observe(centres, i, loop, width, gain, leakage, rate, innovation, weights, dt):
    """Adapt one channel's RBF weights on the innovation and return its estimate."""
    weights[0] += dt * (gain * innovation - leakage * weights[0])
    estimate = weights[0]
    for j in range(centres.shape[2]):
        c = centres[i, loop, j]
        if c != c:  # NaN pads nodes that this vehicle type does not have
            break
        z = (rate - c) / width
        h = np.exp(-0.5 * z * z)
        weights[j + 1] += dt * (gain * h * innovation - leakage * weights[j + 1])
        estimate += weights[j + 1] * h
    return estimate


@kernel(inline=True)
def _approach(err, slope, brake):
    """Velocity that closes position error ``err``, and its derivative w.r.t. -err."""
    x = -err
    ax = abs(x)
    linear_range = brake / (slope * slope)
    if ax <= linear_range:
        return slope * x, slope
    v = np.sqrt(2.0 * brake * (ax - 0.5 * linear_range))
    return np.copysign(v, x), brake / v


@kernel(inline=True)
def _position_axis(prm, i, pos, vel, ref_p, ref_v, ref_a, d_hat):
    """Commanded acceleration (m/s^2, limits applied) on one world axis."""
    err = pos - ref_p
    err_rate = vel - ref_v
    shaped, slope = _approach(err, prm[i, P.POS_LAMBDA], prm[i, P.A_BRAKE])
    v_cmd = ref_v + shaped
    v_max = prm[i, P.V_MAX]
    if abs(v_cmd) > v_max:
        v_cmd = np.copysign(v_max, v_cmd)
        dv_cmd = 0.0
    else:
        dv_cmd = ref_a - slope * err_rate
    s = vel - v_cmd
    a = dv_cmd - prm[i, P.POS_K] * s - prm[i, P.POS_ETA] * np.tanh(s / prm[i, P.POS_PHI]) - d_hat
    a_max = prm[i, P.A_MAX]
    return min(max(a, -a_max), a_max)


@kernel(inline=True)
def _filter_command(cf, c, target, omega, dt):
    """Critically damped 2nd-order filter on angle channel ``c``: (angle, rate, accel)."""
    x1, x2 = cf[c, 0], cf[c, 1]
    acc = omega * omega * wrap_angle(target - x1) - 2.0 * omega * x2
    x2 += dt * acc
    x1 = wrap_angle(x1 + dt * x2)
    cf[c, 0], cf[c, 1] = x1, x2
    return x1, x2, acc


@kernel(inline=True)
def _attitude_axis(prm, i, angle, rate, des, des_rate, des_acc, drift, d_hat):
    err = wrap_angle(angle - des)
    err_rate = rate - des_rate
    lam = prm[i, P.ATT_LAMBDA]
    s = err_rate + lam * err
    return (des_acc - lam * err_rate - drift - d_hat
            - prm[i, P.ATT_K] * s - prm[i, P.ATT_ETA] * np.tanh(s / prm[i, P.ATT_PHI]))


@kernel(inline=True)
def _yaw_share(base, yaw, lo, hi, share):
    """Largest share of the yaw term that keeps base + share*yaw inside [lo, hi]."""
    v = base + share * yaw
    if v > hi and yaw > 0.0:
        share = max(0.0, (hi - base) / yaw)
    elif v < lo and yaw < 0.0:
        share = max(0.0, (lo - base) / yaw)
    return share


@kernel(inline=True)
def _allocate(prm, i, u1, u2, u3, u4, sigma):
    """Rotor throttles for (U1..U4): the collective thrust first, then roll and pitch scaled into what the rotors
    have left, yaw last. Clipping each rotor on its own would give up the collective: a heavy type whose roll and
    pitch saturate would run two rotors full and two idle and climb metres off a track whose acceleration turns
    every 100 ms."""
    q1, q2, q3, q4 = speeds_squared_for(prm, i, u1, u2, u3, u4)
    # the yaw input adds +y to rotors 1 and 3 and -y to rotors 2 and 4; pitch acts on 1 and 3, roll on 2 and 4
    y = 0.25 * prm[i, P.IZZ] * u4 / prm[i, P.TORQUE]
    lo = prm[i, P.W_BASE] ** 2
    hi = (prm[i, P.W_BASE] + prm[i, P.C_R]) ** 2
    c = min(max(0.25 * (q1 + q2 + q3 + q4), lo), hi)
    pitch, roll = 0.5 * (q3 - q1), 0.5 * (q4 - q2)
    largest = max(abs(pitch), abs(roll))
    k = min(1.0, min(hi - c, c - lo) / largest) if largest > 0.0 else 1.0
    b1, b2, b3, b4 = c - k * pitch, c - k * roll, c + k * pitch, c + k * roll
    share = _yaw_share(b1, y, lo, hi, 1.0)
    share = _yaw_share(b3, y, lo, hi, share)
    share = _yaw_share(b2, -y, lo, hi, share)
    share = _yaw_share(b4, -y, lo, hi, share)
    q = (b1 + share * y, b2 - share * y, b3 + share * y, b4 - share * y)
    for j in range(4):
        sigma[j] = throttle_of_speed(prm, i, np.sqrt(min(max(q[j], lo), hi)))


@kernel(inline=True)
def control_vehicle(prm, centres, i, m, ref_p, ref_v, ref_a, ref_yaw,
                    obs_rate, obs_w, cf, applied, dt, sigma, scratch):
    """One control step of vehicle ``i`` on measured state ``m``; writes throttle ``sigma``.

    ``scratch`` is a (12,) work array, passed in so that a step allocates nothing.
    """
    # 1. disturbance estimates (acceleration units) from the rate observers
    d_hat, innovation = scratch[:6], scratch[6:]
    for c in range(6):
        d_hat[c] = 0.0
        rate = m[3 + c] if c < 3 else m[6 + c]
        innovation[c] = rate - obs_rate[c]
        block = P.POBS_ON if c < 3 else P.AOBS_ON
        if prm[i, block + Obs.ON] > 0.0:
            d_hat[c] = _observe(centres, i, c // 3, prm[i, block + Obs.WIDTH], prm[i, block + Obs.ADAPTATION],
                                prm[i, block + Obs.LEAKAGE], rate, innovation[c], obs_w[c], dt)

    # 2. position loop -> desired acceleration incl. gravity and drag compensation
    mass = prm[i, P.MASS]
    ux = _position_axis(prm, i, m[0], m[3], ref_p[0], ref_v[0], ref_a[0], d_hat[0]) + prm[i, P.K1] * m[3] / mass
    uy = _position_axis(prm, i, m[1], m[4], ref_p[1], ref_v[1], ref_a[1], d_hat[1]) + prm[i, P.K2] * m[4] / mass
    uz = _position_axis(prm, i, m[2], m[5], ref_p[2], ref_v[2], ref_a[2], d_hat[2]) + prm[i, P.K3] * m[5] / mass
    uz = max(uz + GRAVITY, 0.1 * GRAVITY)  # never ask for free fall or inverted flight

    # 3. thrust and desired attitude at the measured yaw, tilt limited
    horizontal = np.hypot(ux, uy)
    limit = uz * prm[i, P.TAN_MAX_TILT]
    if horizontal > limit:
        ux *= limit / horizontal
        uy *= limit / horizontal
    norm = np.sqrt(ux * ux + uy * uy + uz * uz)
    cy, sy = np.cos(m[8]), np.sin(m[8])
    roll_target = np.arcsin(min(max((ux * sy - uy * cy) / norm, -1.0), 1.0))
    pitch_target = np.arctan2(ux * cy + uy * sy, uz)
    # thrust that gives exactly the desired vertical acceleration at the current tilt
    # (u_z = cos(roll) cos(pitch) U1): while the attitude lags its target, neither the
    # vertical nor the horizontal acceleration overshoots the command
    u1 = uz / max(np.cos(m[6]) * np.cos(m[7]), prm[i, P.COS_MAX_TILT])
    omega_f = prm[i, P.CMD_OMEGA]
    r_d, r_dd, r_ddd = _filter_command(cf, 0, roll_target, omega_f, dt)
    p_d, p_dd, p_ddd = _filter_command(cf, 1, pitch_target, omega_f, dt)
    y_d, y_dd, y_ddd = _filter_command(cf, 2, ref_yaw, omega_f, dt)

    # 4. attitude loop
    w_applied = rotor_inputs_of(prm, i, applied[0], applied[1], applied[2], applied[3])
    drift = rotational_drift(prm, i, m[9], m[10], m[11], w_applied[4])
    u2 = _attitude_axis(prm, i, m[6], m[9], r_d, r_dd, r_ddd, drift[0], d_hat[3])
    u3 = _attitude_axis(prm, i, m[7], m[10], p_d, p_dd, p_ddd, drift[1], d_hat[4])
    u4 = _attitude_axis(prm, i, m[8], m[11], y_d, y_dd, y_ddd, drift[2], d_hat[5])

    # 5. allocation and motor map
    _allocate(prm, i, u1, u2, u3, u4, sigma)
    for j in range(4):
        applied[j] = speed_of_throttle(prm, i, sigma[j])

    # rate observers predict the next measured rates with the input just applied
    a1, a2, a3, a4, omega = rotor_inputs_of(prm, i, applied[0], applied[1], applied[2], applied[3])
    model = accelerations(prm, i, m[3], m[4], m[5], m[6], m[7], m[8], m[9], m[10], m[11],
                          a1, a2, a3, a4, omega, _ZERO3, _ZERO3)
    for c in range(6):
        gain = prm[i, (P.POBS_ON if c < 3 else P.AOBS_ON) + Obs.GAIN]
        obs_rate[c] += dt * (model[c] + d_hat[c] + gain * innovation[c])


@kernel
def control(measured, ref_pos, ref_vel, ref_acc, ref_yaw, params, centres,
            obs_rate, obs_weights, command_filter, applied_speed, dt):
    """One control step for a batch; returns (N, 4) throttle and updates the memory arrays."""
    n = measured.shape[0]
    sigma = np.empty((n, 4))
    scratch = np.empty((n, 12))
    for i in range(n):
        control_vehicle(params, centres, i, measured[i], ref_pos[i], ref_vel[i], ref_acc[i], ref_yaw[i],
                        obs_rate[i], obs_weights[i], command_filter[i], applied_speed[i], dt, sigma[i],
                        scratch[i])
    return sigma
