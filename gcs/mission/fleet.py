"""What the mission loop asks of the vehicles it flies, declared once: a station, its vehicles, and what each
vehicle last told it.

Two stations fly the same loop: :class:`gcs.link.station.GroundStation` (PX4 vehicles over MAVLink, real or
simulated) and :class:`gcs.mission.direct.DirectFleet` (the vehicle model in this process, the offline path).
Neither imports this module; they satisfy it by shape, and tests/test_fleet_protocols.py holds both to every
member. The loop imports only this, never the link, so the offline path runs without a line of MAVLink.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Protocol

import numpy as np

from gcs.core.frames import VehicleFrame
from gcs.core.geofence import FenceItem
from gcs.core.scenario import GeodeticOrigin
from gcs.core.setpoints import FormationErrors, Shaping, Source


class VehicleView(Protocol):
    """What a vehicle last reported, as the station keeps it: heartbeat, status, parameters, position."""

    autopilot: int | None  # MAV_AUTOPILOT
    vehicle_type: int | None  # MAV_TYPE
    system_status: int  # MAV_STATE
    booted: bool  # it has reported a state past UNINIT and BOOT
    armed: bool
    prearm_ok: bool
    mode: tuple[int, int]  # PX4's (main, sub) mode
    alike: int  # heartbeats in a row with the latest one's mode and system status
    changed_after: float  # wall time of the last heartbeat before its latest change of mode or status
    statustexts: Iterable  # (wall time, severity, text), oldest first
    params: dict  # name -> (value, when it arrived)
    battery_remaining: int | None  # % charge (None: not reported)
    speed_limit: float  # m/s: a position report implying more is not believed (the mission sets its type's)

    @property
    def mode_name(self) -> str: ...

    def heartbeat_age(self, now: float) -> float: ...

    def position_age(self, now: float) -> float: ...

    def link_loss(self, now: float) -> float | None: ...  # share of its messages lost lately (None: no link measure)

    def frame(self, world_origin: GeodeticOrigin) -> VehicleFrame | None: ...

    def world_state(self, frame: VehicleFrame, now: float) -> np.ndarray | None: ...


class Stream(Protocol):
    """A vehicle's setpoint stream, started by the loop before it arms."""

    sent: int  # setpoints sent so far

    def start(self) -> Stream: ...

    def hand_over(self) -> None: ...

    async def stop(self) -> None: ...


class Vehicle(Protocol):
    """One vehicle: what it said (``state``) and what the loop can tell it."""

    sysid: int
    state: VehicleView

    def stream(self, frame: VehicleFrame, source: Source, rate: float, yaw_enu: float, acceleration: bool,
               shaping: Shaping, formation: FormationErrors | None) -> Stream: ...

    async def read_param(self, name: str) -> float: ...

    async def load_fence(self, items: list[FenceItem], params: dict[str, float]) -> None: ...

    async def held_fence(self) -> list[FenceItem]: ...

    async def arm(self) -> None: ...

    async def takeoff(self, altitude_amsl: float) -> None: ...

    async def set_mode(self, mode: tuple[int, int]) -> None: ...

    async def land(self) -> None: ...


class Station(Protocol):
    """Every vehicle heard, by sysid, and why one may not be trusted."""

    @property
    def vehicles(self) -> Mapping[int, Vehicle]: ...

    def signing_problem(self, sysid: int, heard: bool) -> str | None: ...

