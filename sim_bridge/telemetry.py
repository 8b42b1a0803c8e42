"""Telemetry: what each stream carries, PX4's default rates on the onboard link, and the scheduler.

The fleet computes a :class:`Snapshot` of every vehicle once per chunk (vectorised over the
batch); the builders turn one row of it into a pymavlink message. Rates are PX4's
``MAVLINK_MODE_ONBOARD`` table (mavlink_main.cpp), the link that PX4 SITL opens on 14540 + i
for an API such as MAVSDK; SET_MESSAGE_INTERVAL changes them per vehicle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import frames, px4
from sim_bridge.px4 import Autopilot, Reference

ma = mavlink
# capabilities PX4 reports: mission float/int, param float, command int, offboard local NED and
# global int, attitude target, MAVLink 2, int32 parameters encoded byte-wise
CAPABILITIES = (ma.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | ma.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | ma.MAV_PROTOCOL_CAPABILITY_MISSION_INT | ma.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | ma.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | ma.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | ma.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | ma.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
FLIGHT_SW_VERSION = 1 << 24 | 14 << 16 | 0 << 8 | ma.FIRMWARE_VERSION_TYPE_OFFICIAL  # v1.14.0
SENSORS = (ma.MAV_SYS_STATUS_SENSOR_3D_GYRO | ma.MAV_SYS_STATUS_SENSOR_3D_ACCEL | ma.MAV_SYS_STATUS_SENSOR_3D_MAG
           | ma.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | ma.MAV_SYS_STATUS_SENSOR_GPS
           | ma.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | ma.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | ma.MAV_SYS_STATUS_SENSOR_YAW_POSITION | ma.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | ma.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | ma.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | ma.MAV_SYS_STATUS_AHRS | ma.MAV_SYS_STATUS_SENSOR_BATTERY)
BATTERY_CELLS, CELL_FULL, CELL_EMPTY = 4, 4.2, 3.5  # V: a 4S pack, linear between full and empty
# PX4's BAT_LOW_THR, BAT_CRIT_THR and BAT_EMERGEN_THR defaults: the share at and below which BATTERY_STATUS reports
# the charge state
CHARGE_STATES = ((0.05, ma.MAV_BATTERY_CHARGE_STATE_EMERGENCY), (0.07, ma.MAV_BATTERY_CHARGE_STATE_CRITICAL),
                 (0.15, ma.MAV_BATTERY_CHARGE_STATE_LOW))
PWM_DISARMED, PWM_MIN, PWM_MAX = 900, 1000, 2000  # PX4's PWM_MAIN_DISARM / MIN / MAX defaults


@dataclass
class Snapshot:
    """Every vehicle's telemetry at one instant, in MAVLink units and frames (one row per vehicle)."""

    time_ms: int
    pos: np.ndarray  # (N, 3) local NED, m
    vel: np.ndarray  # (N, 3) NED, m/s
    euler: np.ndarray  # (N, 3) roll, pitch, yaw of the FRD body in NED, rad
    rates: np.ndarray  # (N, 3) body rates p, q, r (FRD), rad/s
    quat: np.ndarray  # (N, 4) w, x, y, z
    lat: np.ndarray  # (N,) degE7
    lon: np.ndarray  # (N,) degE7
    alt: np.ndarray  # (N,) mm AMSL
    throttle: np.ndarray  # (N, 4) mean over the chunk, 0-1
    battery: np.ndarray  # (N,) remaining share, 0-1


@dataclass
class Home:
    """A vehicle's home (its spawn point, its local NED origin) in geodetic coordinates."""

    lat: int  # degE7
    lon: int  # degE7
    alt: int  # mm AMSL
    origin_alt: int  # mm AMSL of the estimator's origin (GPS_GLOBAL_ORIGIN): home's, unless the estimator errs


def snapshot(time_ms: int, state: np.ndarray, spawn: np.ndarray, origin, throttle: np.ndarray,
             battery: np.ndarray) -> Snapshot:
    """Convert the fleet's ENU state rows (N, 12) to MAVLink's frames and units in one pass."""
    pos_ned = frames.VehicleFrame(spawn).to_local(state[:, :3])
    roll, pitch, yaw = frames.euler_enu_to_ned(state[:, 6], state[:, 7], state[:, 8])
    p, q, r = frames.euler_rates_to_body_rates(state[:, 6], state[:, 7], state[:, 9], state[:, 10], state[:, 11])
    lat, lon, alt = frames.enu_to_geodetic(state[:, :3], origin.latitude, origin.longitude, origin.altitude)
    return Snapshot(time_ms, pos_ned, frames.vector_enu_to_ned(state[:, 3:6]), np.stack([roll, pitch, yaw], axis=1),
                    np.stack([p, q, r], axis=1), frames.euler_to_quaternion(roll, pitch, yaw),
                    np.round(lat * 1e7).astype(np.int64), np.round(lon * 1e7).astype(np.int64),
                    np.round(alt * 1e3).astype(np.int64), throttle, battery)


def home_of(spawn: np.ndarray, origin) -> list[Home]:
    lat, lon, alt = frames.enu_to_geodetic(spawn, origin.latitude, origin.longitude, origin.altitude)
    return [Home(round(a * 1e7), round(b * 1e7), round(c * 1e3), round(c * 1e3))
            for a, b, c in zip(lat, lon, alt, strict=True)]


class EstimatorErrors:
    """What PX4 SITL's estimator reports wrong, for a fleet that asks for it (``estimator_errors``): SIH's home
    is a float32 latitude and longitude (steps of about 0.4 m), the EKF origin's altitude comes from the
    simulated GPS (SITL: 0.74 m off), the local z reads +0.2 to +1.5 m on the ground (a bias the vehicle also
    flies by: setpoints are in its estimated frame), and every position has a little noise. Drawn per vehicle
    from the fleet's seed."""

    Z_BIAS = (0.2, 1.5)  # m, uniform: the spread SITL showed on the ground
    ORIGIN_ALT = (0.5, 1.0)  # m, uniform, around SITL's 0.74
    NOISE = 0.02  # m, standard deviation of the position noise (SIH's GPS and EKF at rest: centimetres)

    def __init__(self, homes: list[Home], seed: int, sysids: list[int]):
        rngs = [np.random.default_rng([seed, sysid]) for sysid in sysids]
        self.offset = np.zeros((len(homes), 3))  # estimated minus true local NED position, m
        self.offset[:, 2] = [r.uniform(*self.Z_BIAS) for r in rngs]
        self.homes = []
        for h, r in zip(homes, rngs, strict=True):
            lat, lon = (round(float(np.float32(d / 1e7)) * 1e7) for d in (h.lat, h.lon))
            self.homes.append(Home(lat, lon, h.alt, h.alt + round(r.uniform(*self.ORIGIN_ALT) * 1e3)))
        self.shift = np.array([[q.lat - h.lat, q.lon - h.lon] for q, h in zip(self.homes, homes, strict=True)])
        self.rng = np.random.default_rng([seed, 0])

    def apply(self, snap: Snapshot) -> None:
        """Turn the true state in ``snap`` into what the estimator reports."""
        snap.pos += self.offset + self.rng.normal(0.0, self.NOISE, snap.pos.shape)
        snap.lat += self.shift[:, 0]
        snap.lon += self.shift[:, 1]


@dataclass
class View:
    """What the builders see of one vehicle: its snapshot row, autopilot, last reference and home."""

    snap: Snapshot
    i: int
    ap: Autopilot
    ref: Reference
    home: Home


def heartbeat(mav, v: View):
    return mav.heartbeat_encode(ma.MAV_TYPE_QUADROTOR, ma.MAV_AUTOPILOT_PX4, v.ap.base_mode(v.snap.time_ms / 1e3),
                                v.ap.custom_mode,
                                v.ap.system_status(v.snap.time_ms / 1e3))


def _battery(v: View) -> tuple[float, float, float]:
    """(remaining share 0-1, pack voltage V, current A) of the vehicle's battery."""
    share = float(v.snap.battery[v.i])
    volts = BATTERY_CELLS * (CELL_EMPTY + (CELL_FULL - CELL_EMPTY) * share)
    current = 1.0 + 40.0 * float(v.snap.throttle[v.i].mean())  # A: avionics plus motors (about 20 A at hover)
    return share, volts, current


def sys_status(mav, v: View):
    health = SENSORS | (ma.MAV_SYS_STATUS_PREARM_CHECK if v.ap.prearm_ok(v.snap.time_ms / 1e3) else 0)
    present = SENSORS | ma.MAV_SYS_STATUS_PREARM_CHECK
    share, volts, current = _battery(v)
    return mav.sys_status_encode(present, present, health, 0, round(volts * 1000), round(current * 100),
                                 round(share * 100), 0, 0, 0, 0, 0, 0)


def battery_status(mav, v: View):
    """PX4's battery message: the same charge as SYS_STATUS, per-cell voltages and the charge state."""
    share, volts, current = _battery(v)
    state = next((s for at, s in CHARGE_STATES if share <= at), ma.MAV_BATTERY_CHARGE_STATE_OK)
    cells = [round(volts / BATTERY_CELLS * 1000)] * BATTERY_CELLS + [0xFFFF] * (10 - BATTERY_CELLS)
    return mav.battery_status_encode(0, ma.MAV_BATTERY_FUNCTION_ALL, ma.MAV_BATTERY_TYPE_LIPO, 0x7FFF, cells,
                                     round(current * 100), -1, -1, round(share * 100), 0, state)


def attitude(mav, v: View):
    e, w = v.snap.euler[v.i], v.snap.rates[v.i]
    return mav.attitude_encode(v.snap.time_ms, e[0], e[1], e[2], w[0], w[1], w[2])


def attitude_quaternion(mav, v: View):
    q, w = v.snap.quat[v.i], v.snap.rates[v.i]
    return mav.attitude_quaternion_encode(v.snap.time_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2])


def local_position_ned(mav, v: View):
    p, u = v.snap.pos[v.i], v.snap.vel[v.i]
    return mav.local_position_ned_encode(v.snap.time_ms, p[0], p[1], p[2], u[0], u[1], u[2])


def global_position_int(mav, v: View):
    s, i = v.snap, v.i
    u = np.round(s.vel[i] * 100).astype(int)
    hdg = round(np.degrees(s.euler[i, 2]) * 100) % 36000
    return mav.global_position_int_encode(s.time_ms, int(s.lat[i]), int(s.lon[i]), int(s.alt[i]),
                                          int(s.alt[i]) - v.home.alt, int(u[0]), int(u[1]), int(u[2]), hdg)


def extended_sys_state(mav, v: View):
    return mav.extended_sys_state_encode(ma.MAV_VTOL_STATE_UNDEFINED, v.ap.landed_state())


def home_position(mav, v: View):
    h = v.home
    return mav.home_position_encode(h.lat, h.lon, h.alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                    v.snap.time_ms * 1000)


def gps_global_origin(mav, v: View):
    return mav.gps_global_origin_encode(v.home.lat, v.home.lon, v.home.origin_alt, v.snap.time_ms * 1000)


def position_target_local_ned(mav, v: View):
    r = v.ref
    return mav.position_target_local_ned_encode(v.snap.time_ms, ma.MAV_FRAME_LOCAL_NED,
                                                ma.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE, *r.pos, *r.vel, *r.acc,
                                                r.yaw, 0.0)


def servo_output_raw(mav, v: View):
    armed = [round(PWM_MIN + (PWM_MAX - PWM_MIN) * t) for t in v.snap.throttle[v.i]]
    pwm = armed if v.ap.armed else [PWM_DISARMED] * 4
    return mav.servo_output_raw_encode(v.snap.time_ms * 1000 % 2**32, 0, *pwm, 0, 0, 0, 0)


def autopilot_version(mav, v: View):
    return mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                        0, 0, v.ap.sysid)


def statustexts(mav, severity: int, text: str, ids) -> list:
    """STATUSTEXT as PX4 sends a text: every one with the next of ``ids``, a long one in 50-byte chunks sharing it."""
    chunk_id = next(ids) % 65535 + 1
    return [mav.statustext_encode(severity, chunk, chunk_id, seq)
            for chunk, _, seq in px4.split_statustext(text, chunk_id)]


Builder = Callable[[object, View], object]
# msg id -> (builder, default rate in Hz on PX4's onboard link; 0: only on request)
STREAMS: dict[int, tuple[Builder, float]] = {
    ma.MAVLINK_MSG_ID_HEARTBEAT: (heartbeat, 1.0),
    ma.MAVLINK_MSG_ID_SYS_STATUS: (sys_status, 5.0),
    ma.MAVLINK_MSG_ID_BATTERY_STATUS: (battery_status, 0.5),
    ma.MAVLINK_MSG_ID_ATTITUDE: (attitude, 100.0),
    ma.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (attitude_quaternion, 50.0),
    ma.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (local_position_ned, 30.0),
    ma.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (global_position_int, 50.0),
    ma.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (extended_sys_state, 5.0),
    ma.MAVLINK_MSG_ID_HOME_POSITION: (home_position, 0.5),
    ma.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: (position_target_local_ned, 10.0),
    ma.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: (servo_output_raw, 10.0),
    ma.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: (gps_global_origin, 0.0),
    ma.MAVLINK_MSG_ID_AUTOPILOT_VERSION: (autopilot_version, 0.0),
}


class Schedule:
    """One vehicle's stream intervals (integer microseconds of simulated time) and when each is next due.

    A stream due several times within one chunk is sent once, and its next time advances by
    whole intervals, so the long-run rate is exact even when the interval is not a multiple of
    the chunk; a stream more than an interval late (a stalled run) restarts from now.
    """

    def __init__(self, rates: dict[int, float]):
        self.interval: dict[int, int] = {}
        self.next_due: dict[int, int] = {}
        self.defaults = {m: (round(1e6 / hz) if hz > 0 else 0) for m, hz in rates.items()}
        for m, us in self.defaults.items():
            self.set(m, us, 0)

    def set(self, msg_id: int, interval_us: int, now_us: int) -> None:
        """SET_MESSAGE_INTERVAL semantics: -1 stops, 0 restores the default, > 0 sets the interval."""
        if interval_us == 0:
            interval_us = self.defaults.get(msg_id, 0)
        if interval_us <= 0:
            self.interval.pop(msg_id, None)
            self.next_due.pop(msg_id, None)
            return
        self.interval[msg_id] = interval_us
        self.next_due[msg_id] = now_us

    def get(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's answer: the interval, or -1 when the stream is off."""
        return self.interval.get(msg_id, -1)

    def due(self, now_us: int) -> list[int]:
        out = []
        for m, t in self.next_due.items():
            if t <= now_us:
                out.append(m)
                step = self.interval[m]
                t += step
                self.next_due[m] = now_us if t < now_us - step else t
        return out
