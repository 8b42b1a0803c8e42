"""World ENU <-> one vehicle's local NED frame, through the vehicle's geodetic local origin (docs/frames.md).

A PX4 vehicle's LOCAL_POSITION_NED is relative to where its estimator started
(GPS_GLOBAL_ORIGIN); the mission's world frame is relative to the scenario's geodetic
origin. The offset between the two is all the mapping needs; the axis swap and the
geodetic projection are the simulator's own (one implementation of each, in
``sim_bridge.frames``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_bridge.frames import enu_to_ned, geodetic_to_enu, ned_to_enu, wrap_pi

__all__ = ["VehicleFrame", "euler_ned_to_enu", "euler_rates", "ned_to_enu", "vector_to_ned"]


@dataclass(frozen=True)
class VehicleFrame:
    """Where a vehicle's local NED origin lies in the world (ENU, m)."""

    origin_enu: np.ndarray

    @classmethod
    def from_geodetic(cls, lat: float, lon: float, alt: float, world_origin) -> VehicleFrame:
        """``lat, lon, alt`` (deg, deg, m AMSL) of the local origin; ``world_origin`` a GeodeticOrigin."""
        enu = geodetic_to_enu(lat, lon, alt, world_origin.latitude, world_origin.longitude, world_origin.altitude)
        return cls(np.asarray(enu, dtype=np.float64))

    def to_local(self, p_enu) -> np.ndarray:
        return enu_to_ned(np.asarray(p_enu, dtype=np.float64) - self.origin_enu)

    def to_world(self, p_ned) -> np.ndarray:
        return ned_to_enu(np.asarray(p_ned, dtype=np.float64)) + self.origin_enu


def vector_to_ned(v_enu) -> np.ndarray:
    """Velocities and accelerations need only the axis swap."""
    return enu_to_ned(np.asarray(v_enu, dtype=np.float64))


def euler_ned_to_enu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """FRD/NED Euler angles (MAVLink ATTITUDE) to the project's FLU/ENU ones: roll kept, pitch negated."""
    return roll, -pitch, float(wrap_pi(np.pi / 2 - yaw))


def euler_rates(roll: float, pitch: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """Body rates (FRD, rad/s) to the project's ENU Euler-angle rates (roll, pitch, yaw)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp = max(np.cos(pitch), 1e-6)
    droll = p + (q * sr + r * cr) * np.tan(pitch)
    dpitch = q * cr - r * sr
    dyaw = (q * sr + r * cr) / cp
    return float(droll), float(-dpitch), float(-dyaw)
