"""The MAVLink boundary's frames: ENU world <-> per-vehicle local NED, Euler angles, geodetic.

docs/frames.md: world -> NED is (n, e, d) = (y, x, -z), yaw_ned = pi/2 - yaw_enu, roll
unchanged and pitch negated between the FLU body in ENU and the FRD body in NED. Geodetic
coordinates use PX4's local projection (azimuthal equidistant about a reference point,
``MapProjection`` in PX4), so that latitude/longitude round-trip with what a PX4 vehicle reports.
Every function works on arrays with any leading batch shape.
"""

from __future__ import annotations

import numpy as np

EARTH_RADIUS = 6371000.0  # m, PX4's CONSTANTS_RADIUS_OF_EARTH


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """(..., 3) ENU vectors as NED; the map is its own inverse."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


ned_to_enu = enu_to_ned


def wrap_pi(a):
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)


def yaw_enu_to_ned(yaw):
    """Heading from east counter-clockwise -> from north clockwise; its own inverse."""
    return wrap_pi(np.pi / 2 - np.asarray(yaw, dtype=np.float64))


yaw_ned_to_enu = yaw_enu_to_ned


def euler_enu_to_ned(roll, pitch, yaw):
    """(roll, pitch, yaw) of the FLU body in ENU -> of the FRD body in NED."""
    return np.asarray(roll), -np.asarray(pitch), yaw_enu_to_ned(yaw)


def body_rates(roll, pitch, droll, dpitch, dyaw):
    """Euler-angle rates (ZYX, FLU in ENU) -> body rates (p, q, r) of the FRD body."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    p = droll - dyaw * sp
    q = dpitch * cr + dyaw * sr * cp
    r = -dpitch * sr + dyaw * cr * cp
    return p, -q, -r


def quaternion(roll, pitch, yaw) -> np.ndarray:
    """(..., 4) quaternion [w, x, y, z] of ZYX Euler angles (MAVLink's ATTITUDE_QUATERNION order)."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def enu_to_geodetic(enu: np.ndarray, lat0: float, lon0: float, alt0: float):
    """World ENU points (..., 3) -> (lat deg, lon deg, alt m AMSL) about the origin (lat0, lon0, alt0)."""
    enu = np.asarray(enu, dtype=np.float64)
    x, y = enu[..., 1] / EARTH_RADIUS, enu[..., 0] / EARTH_RADIUS  # north, east in radians of arc
    la0, lo0 = np.radians(lat0), np.radians(lon0)
    c = np.hypot(x, y)
    safe = np.where(c > 0, c, 1.0)
    sin_c, cos_c = np.sin(c), np.cos(c)
    lat = np.where(c > 0, np.arcsin(cos_c * np.sin(la0) + x * sin_c * np.cos(la0) / safe), la0)
    lon = np.where(c > 0, lo0 + np.arctan2(y * sin_c, c * np.cos(la0) * cos_c - x * np.sin(la0) * sin_c), lo0)
    return np.degrees(lat), np.degrees(lon), alt0 + enu[..., 2]


def geodetic_to_enu(lat, lon, alt, lat0: float, lon0: float, alt0: float) -> np.ndarray:
    """Inverse of :func:`enu_to_geodetic`."""
    la, lo = np.radians(np.asarray(lat, dtype=np.float64)), np.radians(np.asarray(lon, dtype=np.float64))
    la0, lo0 = np.radians(lat0), np.radians(lon0)
    cos_dlon = np.cos(lo - lo0)
    arg = np.clip(np.sin(la0) * np.sin(la) + np.cos(la0) * np.cos(la) * cos_dlon, -1.0, 1.0)
    c = np.arccos(arg)
    k = np.where(np.abs(c) > 0, c / np.where(np.sin(c) == 0, 1.0, np.sin(c)), 1.0)
    north = k * (np.cos(la0) * np.sin(la) - np.sin(la0) * np.cos(la) * cos_dlon) * EARTH_RADIUS
    east = k * np.cos(la) * np.sin(lo - lo0) * EARTH_RADIUS
    return np.stack([east, north, np.asarray(alt, dtype=np.float64) - alt0], axis=-1)
