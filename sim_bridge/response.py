"""PX4's multicopter position controller as a vehicle's response to its reference.

The sliding-mode tracker (gcs.vehicle.controller) follows a reference stiffly: it cancels drag
and disturbances, so a step or a ramp is flown almost exactly. A vehicle that PX4 flies does not:
its position controller is a P loop on position feeding a PID loop on velocity, with the
setpoint's velocity and acceleration as feed-forward, velocity limits, a tilt limit and a thrust
scaled by the hover thrust, and it knows nothing of drag. So it lags a ramp until its velocity
integrator has learnt the drag, overshoots when the ramp stops, and climbs at its velocity limit
less the drag. :class:`Px4Response` runs that loop (written from PX4's documented structure and
stock parameters), vectorised over the vehicles that use it, once a chunk (PX4 runs it at its
estimator's rate, about 100 Hz) on their measured state. It turns PX4's thrust command into the
acceleration the airframe gets from it (thrust through a first-order attitude lag, gravity,
linear drag); the sliding-mode tracker then flies that acceleration through the chunk as a short
constant-acceleration track. Gains and limits are each vehicle's MPC_* parameters, read every
chunk, so a PARAM_SET retunes a vehicle in flight.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.core.vehicle_types import GRAVITY
from gcs.vehicle.params import P

THR_XY_MARGIN = 0.3  # PX4's MPC_THR_XY_MARG: thrust kept for horizontal control when the vertical saturates
GAINS = ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MPC_Z_P", "MPC_Z_VEL_P_ACC",
         "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN",
         "MPC_TILTMAX_AIR", "MPC_THR_HOVER", "MPC_THR_MIN", "MPC_THR_MAX")  # the parameters it reads
ATTITUDE_P = 6.5  # 1/s, PX4's MC_ROLL_P = MC_PITCH_P: the attitude loop's bandwidth lags the thrust's tilt


def _norm(v: np.ndarray) -> np.ndarray:
    return np.linalg.norm(v, axis=-1, keepdims=True)


def _constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """v0 + s v1 with the largest s in [0, 1] under ``vmax`` (v0 itself cut to ``vmax`` if it alone is over):
    the position loop's correction goes before the feed-forward, as PX4 prioritises them."""
    total = v0 + v1
    n0 = _norm(v0)[:, 0]
    out = total.copy()
    over = _norm(total)[:, 0] > vmax
    alone = over & (n0 >= vmax)
    out[alone] = v0[alone] * (vmax[alone] / n0[alone])[:, None]
    mix = over & ~alone
    if np.any(mix):  # |v0 + s v1| = vmax: the positive root of a quadratic in s
        a = np.sum(v1[mix] ** 2, axis=1)
        b = 2.0 * np.sum(v0[mix] * v1[mix], axis=1)
        c = n0[mix] ** 2 - vmax[mix] ** 2
        s = (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
        out[mix] = v0[mix] + s[:, None] * v1[mix]
    return out


class Px4Response:
    """PX4's position and velocity loops for ``n`` vehicles (local NED); ``params`` is their packed airframe rows."""

    def __init__(self, params: np.ndarray):
        n = params.shape[0]
        self.thrust_accel = 4.0 * params[:, P.LIFT] * (params[:, P.W_BASE] + params[:, P.C_R]) ** 2 / params[:, P.MASS]
        # drag per unit mass on the NED axes (the packed rows are ENU: north is their y)
        self.drag = np.stack([params[:, P.K2], params[:, P.K1], params[:, P.K3]], axis=1) / params[:, P.MASS, None]
        self.integral = np.zeros((n, 3))
        self.thrust = np.zeros((n, 3))  # the thrust the attitude loop has reached (normalised, NED)
        self.thrust[:, 2] = -0.5
        self.last_vel = np.zeros((n, 3))

    def reset(self, rows: np.ndarray, hover: np.ndarray) -> None:
        """Vehicles on the ground or disarmed: PX4 holds its integrators at zero until take-off."""
        self.integral[rows] = 0.0
        self.thrust[rows] = 0.0
        self.thrust[rows, 2] = -hover[rows]
        self.last_vel[rows] = 0.0

    def accelerate(self, gains: dict[str, np.ndarray], ref_pos, ref_vel, ref_acc, pos, vel, dt: float) -> np.ndarray:
        """The airframe's acceleration (N, 3) NED over the next ``dt`` s under PX4's command for the reference.

        ``gains``: each MPC_* parameter as an (N,) array; NaN in a reference component leaves it out,
        as PX4 treats an unset setpoint field.
        """
        g = gains
        p_gain = np.stack([g["MPC_XY_P"], g["MPC_XY_P"], g["MPC_Z_P"]], axis=1)
        vp = np.stack([g["MPC_XY_VEL_P_ACC"], g["MPC_XY_VEL_P_ACC"], g["MPC_Z_VEL_P_ACC"]], axis=1)
        vi = np.stack([g["MPC_XY_VEL_I_ACC"], g["MPC_XY_VEL_I_ACC"], g["MPC_Z_VEL_I_ACC"]], axis=1)
        vd = np.stack([g["MPC_XY_VEL_D_ACC"], g["MPC_XY_VEL_D_ACC"], g["MPC_Z_VEL_D_ACC"]], axis=1)
        hover, thr_min, thr_max = g["MPC_THR_HOVER"], g["MPC_THR_MIN"], g["MPC_THR_MAX"]
        # position loop: velocity setpoint = feed-forward + P x position error, limited
        from_pos = np.nan_to_num(p_gain * (ref_pos - pos))
        feed = np.nan_to_num(ref_vel)
        vel_sp = np.empty_like(vel)
        vel_sp[:, :2] = _constrain_xy(from_pos[:, :2], feed[:, :2], g["MPC_XY_VEL_MAX"])
        vel_sp[:, 2] = np.clip(from_pos[:, 2] + feed[:, 2], -g["MPC_Z_VEL_MAX_UP"], g["MPC_Z_VEL_MAX_DN"])
        # velocity loop: acceleration setpoint = feed-forward + PID on the velocity error
        vel_err = vel_sp - vel
        vel_dot = (vel - self.last_vel) / dt
        self.last_vel = vel.copy()
        acc_sp = np.nan_to_num(ref_acc) + vp * vel_err + self.integral - vd * vel_dot
        # acceleration to thrust: tilt from the horizontal acceleration (limited), collective from the vertical
        body_z = np.stack([-acc_sp[:, 0], -acc_sp[:, 1], np.full(len(vel), GRAVITY)], axis=1)
        body_z /= _norm(body_z)
        tilt_max = np.radians(g["MPC_TILTMAX_AIR"])
        too_far = body_z[:, 2] < np.cos(tilt_max)
        if np.any(too_far):
            xy = body_z[too_far, :2]
            xy_dir = xy / np.maximum(_norm(xy), 1e-12)
            body_z[too_far, :2] = xy_dir * np.sin(tilt_max[too_far])[:, None]
            body_z[too_far, 2] = np.cos(tilt_max[too_far])
        thrust_z = acc_sp[:, 2] * hover / GRAVITY - hover
        collective = np.minimum(thrust_z / body_z[:, 2], -thr_min)
        thr = body_z * collective[:, None]
        low, high = thr[:, 2] >= -thr_min, thr[:, 2] <= -thr_max  # the vertical anti-windup looks before saturation
        # saturation: vertical first, keeping a horizontal margin; the rest horizontal
        thr_xy_norm = _norm(thr[:, :2])[:, 0]
        margin = np.minimum(thr_xy_norm, THR_XY_MARGIN)
        thr[:, 2] = np.maximum(thr[:, 2], -np.sqrt(np.maximum(thr_max ** 2 - margin ** 2, 0.0)))
        xy_max = np.sqrt(np.maximum(thr_max ** 2 - thr[:, 2] ** 2, 0.0))
        cut = thr_xy_norm > xy_max
        thr[cut, :2] *= (xy_max[cut] / thr_xy_norm[cut])[:, None]
        # integrators with PX4's anti-windup: vertical stops at the thrust limits, horizontal tracks what was produced
        vel_err[:, 2] = np.where((low & (vel_err[:, 2] >= 0)) | (high & (vel_err[:, 2] <= 0)), 0.0, vel_err[:, 2])
        produced = thr[:, :2] * (GRAVITY / hover)[:, None]
        wanted = acc_sp[:, :2]
        limited = np.where((np.sum(wanted ** 2, axis=1) > np.sum(produced ** 2, axis=1))[:, None], produced, wanted)
        vel_err[:, :2] -= (2.0 / vp[:, :2]) * (wanted - limited)
        self.integral += vi * vel_err * dt
        self.integral[:, 2] = np.clip(self.integral[:, 2], -GRAVITY, GRAVITY)
        # the airframe: the tilt follows the command through the attitude loop, the collective at once
        self.thrust[:, :2] += (thr[:, :2] - self.thrust[:, :2]) * (1.0 - math.exp(-ATTITUDE_P * dt))
        self.thrust[:, 2] = thr[:, 2]
        gravity = np.array([0.0, 0.0, GRAVITY])
        return self.thrust * self.thrust_accel[:, None] + gravity - self.drag * vel
