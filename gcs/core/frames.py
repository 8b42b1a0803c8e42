"""Every conversion between the project's frames and MAVLink's, once, as symmetric pairs.

Inside the project the world is ENU (x east, y north, z up) and the body FLU, with
ZYX Euler angles and Euler-angle rates; MAVLink (PX4) speaks a vehicle's local NED (origin
where its estimator started), the FRD body, body rates and quaternions. World -> NED is
(n, e, d) = (y, x, -z); the yaw turns from east counter-clockwise to north clockwise,
yaw_ned = pi/2 - yaw_enu; roll is kept and pitch negated between the FLU body in ENU and the
FRD body in NED. Geodetic coordinates use PX4's map projection (azimuthal equidistant about
a reference point), so that latitude and longitude round-trip with what a PX4 vehicle
reports. Every function takes arrays with any leading batch shape; angles come back wrapped
to (-pi, pi].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EARTH_RADIUS = 6371000.0  # m, PX4's CONSTANTS_RADIUS_OF_EARTH
MIN_COS_PITCH = 1e-6  # Euler-angle rates are singular at pitch +-90 deg: a vehicle never flies there


def _f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def wrap_pi(a) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - _f64(a), 2.0 * np.pi)


# ------------------------------------------------------------------ vectors: velocity, acceleration
def vector_enu_to_ned(v) -> np.ndarray:
    """(..., 3) world ENU vectors (velocities, accelerations) as NED: the axis swap alone."""
    v = _f64(v)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def vector_ned_to_enu(v) -> np.ndarray:
    """(..., 3) NED vectors as world ENU."""
    v = _f64(v)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


# ------------------------------------------------------------------ points
@dataclass(frozen=True)
class VehicleFrame:
    """Where a vehicle's local NED origin lies in the world (ENU, m); ``(..., 3)`` for a batch of vehicles.

    Nothing assumes that vehicles share an origin: each PX4 vehicle's LOCAL_POSITION_NED is
    relative to where its own estimator started.
    """

    origin_enu: np.ndarray

    @classmethod
    def from_geodetic(cls, lat, lon, alt, world_origin) -> VehicleFrame:
        """``lat, lon, alt`` (deg, deg, m AMSL) of the local origin; ``world_origin`` a GeodeticOrigin."""
        return cls(geodetic_to_enu(lat, lon, alt, world_origin.latitude, world_origin.longitude,
                                   world_origin.altitude))

    def to_local(self, p_enu) -> np.ndarray:
        """World ENU points -> the vehicle's local NED."""
        return vector_enu_to_ned(_f64(p_enu) - self.origin_enu)

    def to_world(self, p_ned) -> np.ndarray:
        """Local NED points -> world ENU."""
        return vector_ned_to_enu(p_ned) + self.origin_enu


# ------------------------------------------------------------------ attitude
def yaw_enu_to_ned(yaw) -> np.ndarray:
    """Heading from east counter-clockwise -> from north clockwise, wrapped."""
    return wrap_pi(np.pi / 2 - _f64(yaw))


def yaw_ned_to_enu(yaw) -> np.ndarray:
    """Heading from north clockwise -> from east counter-clockwise, wrapped."""
    return wrap_pi(np.pi / 2 - _f64(yaw))


def euler_enu_to_ned(roll, pitch, yaw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles of the FLU body in ENU -> of the FRD body in NED."""
    return _f64(roll), -_f64(pitch), yaw_enu_to_ned(yaw)


def euler_ned_to_enu(roll, pitch, yaw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles of the FRD body in NED (MAVLink ATTITUDE) -> of the FLU body in ENU."""
    return _f64(roll), -_f64(pitch), yaw_ned_to_enu(yaw)


def up_axis(attitude: np.ndarray) -> np.ndarray:
    """The body's up axis (its thrust direction) in the world frame (..., 3) from ZYX (roll, pitch, yaw) (..., 3)."""
    roll, pitch, yaw = np.moveaxis(np.asarray(attitude, dtype=np.float64), -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=-1)


def euler_rates_to_body_rates(roll, pitch, droll, dpitch, dyaw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Euler-angle rates of the FLU body in ENU (angles ENU too) -> body rates (p, q, r) of the FRD body."""
    roll, pitch = _f64(roll), _f64(pitch)
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    p = droll - dyaw * sp
    q = dpitch * cr + dyaw * sr * cp
    r = -dpitch * sr + dyaw * cr * cp
    return _f64(p), -q, -r


def body_rates_to_euler_rates(roll, pitch, p, q, r) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body rates (p, q, r) of the FRD body -> Euler-angle rates of the FLU body in ENU (angles ENU)."""
    roll, pitch = _f64(roll), _f64(pitch)
    q, r = -_f64(q), -_f64(r)  # FRD -> FLU
    cr, sr = np.cos(roll), np.sin(roll)
    cp = np.maximum(np.cos(pitch), MIN_COS_PITCH)
    turn = q * sr + r * cr
    return _f64(p) + turn * np.tan(pitch), q * cr - r * sr, turn / cp


def euler_to_quaternion(roll, pitch, yaw) -> np.ndarray:
    """(..., 4) quaternion [w, x, y, z] of ZYX Euler angles (MAVLink's ATTITUDE_QUATERNION order)."""
    cr, sr = np.cos(_f64(roll) / 2), np.sin(_f64(roll) / 2)
    cp, sp = np.cos(_f64(pitch) / 2), np.sin(_f64(pitch) / 2)
    cy, sy = np.cos(_f64(yaw) / 2), np.sin(_f64(yaw) / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def quaternion_to_euler(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles (roll, pitch, yaw) of (..., 4) quaternions [w, x, y, z], normalised first."""
    q = _f64(q)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return wrap_pi(roll), pitch, wrap_pi(yaw)


# ------------------------------------------------------------------ geodetic
def enu_to_geodetic(enu, lat0: float, lon0: float, alt0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World ENU points (..., 3) -> (lat deg, lon deg, alt m AMSL) about the origin (lat0, lon0, alt0)."""
    enu = _f64(enu)
    x, y = enu[..., 1] / EARTH_RADIUS, enu[..., 0] / EARTH_RADIUS  # north, east in radians of arc
    la0, lo0 = np.radians(lat0), np.radians(lon0)
    c = np.hypot(x, y)
    safe = np.where(c > 0, c, 1.0)
    sin_c, cos_c = np.sin(c), np.cos(c)
    lat = np.where(c > 0, np.arcsin(cos_c * np.sin(la0) + x * sin_c * np.cos(la0) / safe), la0)
    lon = np.where(c > 0, lo0 + np.arctan2(y * sin_c, c * np.cos(la0) * cos_c - x * np.sin(la0) * sin_c), lo0)
    return np.degrees(lat), np.degrees(lon), alt0 + enu[..., 2]


def geodetic_to_enu(lat, lon, alt, lat0: float, lon0: float, alt0: float) -> np.ndarray:
    """(lat deg, lon deg, alt m AMSL) -> world ENU points (..., 3) about the origin (lat0, lon0, alt0)."""
    la, lo = np.radians(_f64(lat)), np.radians(_f64(lon))
    la0, lo0 = np.radians(lat0), np.radians(lon0)
    cos_dlon = np.cos(lo - lo0)
    arg = np.clip(np.sin(la0) * np.sin(la) + np.cos(la0) * np.cos(la) * cos_dlon, -1.0, 1.0)
    c = np.arccos(arg)
    k = np.where(np.abs(c) > 0, c / np.where(np.sin(c) == 0, 1.0, np.sin(c)), 1.0)
    north = k * (np.cos(la0) * np.sin(la) - np.sin(la0) * np.cos(la) * cos_dlon) * EARTH_RADIUS
    east = k * np.cos(la) * np.sin(lo - lo0) * EARTH_RADIUS
    return np.stack([east, north, _f64(alt) - alt0], axis=-1)
