"""The battery rule of a mission: a vehicle flies it only with the charge to fly it, come home and land with the
reserve (``battery_reserve_pct``) left, and leaves the formation to return home once its charge is down to what
the way home and the reserve take.

The use per metre and per second is the vehicle's own, learned from its logs, or its type's default
(:mod:`gcs.core.energy`). The way out is the straight line from its start to its point at the target times
``battery_detour`` (the formation weaves round obstacles), with the climb to the start height, the climb or
descent to the target's and the ``settle_time`` at the end as seconds aloft; the way home is PX4's RTL from the
target, up to RTL_RETURN_ALT, home and down.
"""

from __future__ import annotations

import numpy as np

from gcs.core.energy import Energy, Return
from gcs.core.vehicle_types import VehicleType
from gcs.mission.settings import MissionSettings

RTL_RETURN_ALT = 60.0  # m: PX4's default, for a vehicle that has not told its own


def way_back(vtype: VehicleType, params: dict) -> Return:
    """How PX4's RTL flies this vehicle home: its RTL_RETURN_ALT (``params`` as the station keeps them), its
    type's climb and descent rates."""
    altitude = params.get("RTL_RETURN_ALT", (RTL_RETURN_ALT,))[0]
    return Return(float(altitude), vtype.position.climb_rate, vtype.position.descent_rate)


def mission_need(energy: Energy, vtype: VehicleType, params: dict, settings: MissionSettings, start: np.ndarray,
                 height: float, end: np.ndarray, home: np.ndarray) -> tuple[float, float, float]:
    """(% the mission takes, metres, seconds) for a vehicle that takes off at ``home`` to ``height`` above the
    world's origin at ``start`` and ends at ``end`` (world ENU, m), then returns home."""
    home_metres, home_seconds = way_back(vtype, params).way(end, home)
    metres = settings.battery_detour * float(np.linalg.norm(end[:2] - start[:2])) + home_metres
    p = vtype.position
    rise = end[2] - height
    seconds = (max(0.0, height - home[2]) / p.climb_rate + abs(rise) / (p.climb_rate if rise > 0 else p.descent_rate)
               + settings.settle_time + home_seconds)
    return energy.need(metres, seconds), metres, seconds


def going_home(charge: int, energy: Energy, vtype: VehicleType, params: dict, settings: MissionSettings,
               here: np.ndarray, home: np.ndarray) -> str | None:
    """Why the vehicle must leave for home now (its ``charge`` in %, ``here`` and ``home`` world ENU), or None."""
    need = energy.need(*way_back(vtype, params).way(here, home))
    if charge > need + settings.battery_reserve_pct:
        return None
    return (f"battery: {charge} % left, {need:.1f} % to return home plus the {settings.battery_reserve_pct:g} % "
            f"reserve ({energy.source})")


def refusal(sysid: int, charge: int, need: float, metres: float, seconds: float, energy: Energy,
            settings: MissionSettings) -> str | None:
    """Why the vehicle cannot fly the mission on its ``charge`` (%), or None."""
    if charge >= need + settings.battery_reserve_pct:
        return None
    return (f"vehicle {sysid} has {charge} % battery, but this mission needs {need:.1f} % ({metres:.0f} m flown on "
            f"at {energy.per_metre:.4g} %/m and {seconds:.0f} s climbing, hovering and descending at "
            f"{energy.per_second:.4g} %/s, out and home: {energy.source}) plus the {settings.battery_reserve_pct:g} % "
            "reserve (battery_reserve_pct)")
