"""Vehicles flown on the vehicle model in this process, without MAVLink: the fleet of the offline path.

They answer the executor as PX4 vehicles do, in the few ways it asks: armed at once, a takeoff
that climbs at PX4's default takeoff speed and then holds, hold, land, and OFFBOARD following
the executor's setpoint source sampled at every physics step (1 ms) instead of a 50 Hz stream,
so that an offline flight measures the planner and the vehicles, not the link. The batch steps
on the running loop's clock in 10 ms chunks. There is no ground: a vehicle that has not taken
off hovers at its spawn point, at rest, which is all the planner can see of a landed vehicle.
"""

from __future__ import annotations

import asyncio
from collections import deque

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4
from gcs.core.frames import VehicleFrame
from gcs.core.geofence import FenceItem
from gcs.core.px4 import ParamError
from gcs.core.setpoints import Shaping
from gcs.core.vehicle_types import VehicleType
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.simulation import Fleet

CHUNK = 10  # ms of physics per step of the batch
TAKEOFF_SPEED = 1.5  # m/s: PX4's MPC_TKO_SPEED default
LAND_SPEED = 0.7  # m/s: PX4's MPC_LAND_SPEED default
LANDED = 0.05  # m above the spawn height that counts as down


class DirectState:
    """What the executor reads of a vehicle, straight from the physics (world ENU already)."""

    autopilot, vehicle_type = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_QUADROTOR
    prearm_ok = booted = True
    system_status = mavlink.MAV_STATE_STANDBY
    changed_after = 0.0  # it never changes mode or status of its own accord
    speed_limit = float("inf")  # what the physics says is believed, at any speed
    battery_remaining = None  # the vehicle model keeps no battery: its missions go unchecked for charge

    def __init__(self, fleet: DirectFleet, index: int, autostart: int | None):
        self._fleet, self._index = fleet, index
        self.params = {} if autostart is None else {"SYS_AUTOSTART": (autostart, 0.0)}
        self.armed = False
        self.mode = px4.HOLD
        self.statustexts: deque = deque()

    @property
    def mode_name(self) -> str:
        return px4.mode_name(self.mode)

    alike = 1 << 31  # heartbeats in a row alike: its state is the physics' own, always evidence enough

    def heartbeat_age(self, now: float) -> float:
        return 0.0

    def position_age(self, now: float) -> float:
        return 0.0

    def link_loss(self, now: float) -> None:
        return None  # no link

    def frame(self, world_origin) -> VehicleFrame:
        """The local origin is the spawn point, as a PX4 vehicle's is where its estimator started."""
        return VehicleFrame(self._fleet.spawn[self._index].copy())

    def world_state(self, frame: VehicleFrame, now: float) -> np.ndarray:
        return self._fleet.physics.state[self._index].copy()


class DirectStream:
    """The executor's setpoint source, handed to the vehicle for every physics step while OFFBOARD."""

    def __init__(self, vehicle: DirectVehicle, source):
        self.vehicle, self.source = vehicle, source
        self.sent = 0  # physics steps it gave a setpoint for

    def start(self) -> DirectStream:
        self.vehicle.stream_source = self
        return self

    def hand_over(self) -> None:
        """Nothing to hand over: the model's Hold and Land start from the vehicle's state, not the last setpoint."""

    async def stop(self) -> None:
        if self.vehicle.stream_source is self:
            self.vehicle.stream_source = None


class DirectVehicle:
    def __init__(self, fleet: DirectFleet, index: int, sysid: int, vehicle_type: VehicleType):
        self.sysid, self.index, self.fleet = sysid, index, fleet
        self.state = DirectState(fleet, index, vehicle_type.autostart)
        self.stream_source: DirectStream | None = None
        self.hold_at = fleet.spawn[index].copy()
        self.fence: list[FenceItem] = []  # what the station gave it (:meth:`load_fence`)
        self.climb: tuple[float, float] | None = None  # (target height, vertical speed) of a takeoff or landing

    def stream(self, frame: VehicleFrame, source, rate: float, yaw_enu: float, acceleration: bool,
               shaping: Shaping | None = None, formation=None) -> DirectStream:
        """The plan itself, every physics step: the model flies its own controller, so setpoints shaped for
        PX4's (``shaping``, and with it the ``formation``'s share) are not applied."""
        return DirectStream(self, source)

    async def read_param(self, name: str) -> float:
        """Of PX4's parameters a vehicle of the physics has its airframe only."""
        if name not in self.state.params:
            raise ParamError(f"vehicle {self.sysid} has no parameter {name}: it is flown offline, by the physics")
        return self.state.params[name][0]

    async def load_fence(self, items: list[FenceItem], params: dict[str, float]) -> None:
        """Kept, not enforced: the physics has no autopilot, so the station's watch alone guards the fence."""
        self.fence = list(items)

    async def held_fence(self) -> list[FenceItem]:
        return list(self.fence)

    async def arm(self) -> None:
        self.state.armed = True

    async def takeoff(self, altitude_amsl: float) -> None:
        self.state.mode = px4.TAKEOFF
        self.climb = (altitude_amsl - self.fleet.origin_altitude, TAKEOFF_SPEED)

    async def set_mode(self, mode: tuple[int, int]) -> None:
        if mode != px4.OFFBOARD_MODE:
            self.hold_at = self.fleet.physics.state[self.index, :3].copy()
            self.climb = None
        self.state.mode = mode

    async def land(self) -> None:
        self.state.mode = px4.LAND
        self.climb = (float(self.fleet.spawn[self.index, 2]), -LAND_SPEED)

    def references(self, times: np.ndarray, position: np.ndarray):
        """(pos, vel, acc) (T, 3) for the chunk's physics steps at ``times``."""
        n = len(times)
        pos, vel, acc = np.tile(self.hold_at, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))
        stream = self.stream_source
        if self.state.mode == px4.OFFBOARD_MODE and stream is not None:
            for k, t in enumerate(times):
                point = stream.source(t)
                if point is not None:
                    pos[k], vel[k], acc[k] = point
                    stream.sent += 1
            return pos, vel, acc
        if self.climb is not None:
            height, speed = self.climb
            z = position[2] + speed * (times - times[0] + 1e-3)
            done = z >= height if speed > 0 else z <= height
            pos[:, :2], pos[:, 2] = self.hold_at[:2], np.where(done, height, z)
            vel[:, 2] = np.where(done, 0.0, speed)
            if abs(position[2] - height) < LANDED:
                self._climbed(height)
        return pos, vel, acc

    def _climbed(self, height: float) -> None:
        self.hold_at = np.array([self.hold_at[0], self.hold_at[1], height])
        self.climb = None
        if self.state.mode == px4.LAND:
            self.state.armed = False  # PX4 disarms once its land detector is sure
        else:
            self.state.mode = px4.HOLD  # PX4's takeoff hands over to hold


class DirectFleet:
    """Station-like: ``vehicles`` by sysid; :meth:`fly` steps the batch on the loop's clock until cancelled."""

    def __init__(self, sysids: list[int], types: list[VehicleType], spawn: np.ndarray, origin_altitude: float,
                 disturbances: Disturbances | None = None):
        """``spawn`` (N, 3) world ENU; ``origin_altitude`` m AMSL of the world origin (takeoffs are AMSL)."""
        self.spawn, self.origin_altitude = np.asarray(spawn, dtype=np.float64), origin_altitude
        self.physics = Fleet(types, Fleet.hovering_at(self.spawn), disturbances)
        self.vehicles = {s: DirectVehicle(self, i, s, t) for i, (s, t) in enumerate(zip(sysids, types, strict=True))}
        self.yaw = np.zeros(len(sysids))

    async def fly(self) -> None:
        start, k = clock.now(), 0
        steps = np.arange(CHUNK) * 1e-3
        vehicles = list(self.vehicles.values())
        while True:
            times = start + k * CHUNK * 1e-3 + steps
            state = self.physics.state
            refs = [v.references(times, state[v.index, :3]) for v in vehicles]
            pos, vel, acc = (np.stack([r[j] for r in refs], axis=1) for j in range(3))  # (T, N, 3)
            self.physics.run(pos, vel, acc, np.broadcast_to(self.yaw, (CHUNK, len(vehicles))))
            k += 1
            await clock.sleep_until(start + k * CHUNK * 1e-3)

    def start(self) -> asyncio.Task:
        return asyncio.get_running_loop().create_task(self.fly())

    def signing_problem(self, sysid: int, heard: bool) -> None:
        """No link, so no signing to disagree on (see GroundStation.signing_problem)."""
