"""What a setpoint stream sends and how it is shaped, shared by the link that sends it, the offline fleet that
stands in for it and the predictors that must foresee it.

A :data:`Source` gives the world-frame point, velocity and acceleration for a time, or None when it has nothing
current. :class:`Shaping` is how a vehicle type's setpoints are shaped for PX4's own controllers (a type's
``px4`` section); :class:`FormationErrors` lets each stream of a formation tell its own distance from the plan
from the part that the whole formation shares.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs.core.vehicle_types import VehicleType

Source = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray] | None]


@dataclass(frozen=True)
class Shaping:
    """How the setpoints are shaped for the autopilot's controller; the defaults send the plan as it is."""

    window: float = 0.0  # s: the acceleration sent is the plan's mean over this window, centred
    drag: tuple[float, float, float] = (0.0, 0.0, 0.0)  # 1/s per axis: drag acceleration added per m/s
    lead: float = 0.0  # s: each setpoint is the plan this far ahead
    position_gain: float = 0.0  # 1/s: velocity added per m of distance from the plan (in OFFBOARD)
    integral_gain: float = 0.0  # 1/s^2: ... and per m s of it
    formation_gain: float = 0.0  # 1/s: ... and per m of it beyond the formation's mean distance from the plan

    @classmethod
    def of(cls, vtype: VehicleType, station_loop: bool = True) -> Shaping:
        """A vehicle type's shaping: none unless PX4's controllers fly it; without the station's own position loop
        where ``station_loop`` is False (a calibration, whose log must show the vehicle's own response)."""
        p = vtype.px4
        if p is None:
            return cls()
        gains = (p.position_gain, p.integral_gain, p.formation_gain) if station_loop else (0.0, 0.0, 0.0)
        return cls(p.acceleration_window, tuple(vtype.drag) if p.drag_compensation else (0.0, 0.0, 0.0), p.lead,
                   *gains)


AS_PLANNED = Shaping()
CORRECTION_LIMIT = 3.0  # m/s: the most the station's own loop adds to the plan's velocity
SETPOINT_RATE = 50.0  # Hz, the streams' default (MissionSettings.setpoint_rate)


class FormationErrors:
    """Each vehicle's latest distance from the plan (world ENU, m), shared by a formation's streams, so that each
    can tell its own part of it from the part the whole formation shares."""

    def __init__(self):
        self.latest: dict[int, np.ndarray] = {}

    def own_part(self, sysid: int, error: np.ndarray) -> np.ndarray:
        """Record ``error`` for vehicle ``sysid``; what of it is beyond the mean of every vehicle's latest."""
        self.latest[sysid] = error
        return error - np.mean(list(self.latest.values()), axis=0)

    def forget(self, sysid: int) -> None:
        """The vehicle is out of OFFBOARD (or has no position): its distance is no part of the formation's."""
        self.latest.pop(sysid, None)
