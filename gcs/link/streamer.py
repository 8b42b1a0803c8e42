"""A vehicle's offboard setpoint stream: SET_POSITION_TARGET_LOCAL_NED at a fixed rate from a source.

The source gives the world-frame point, velocity and acceleration for a time, or None
when it has nothing current (the planner stopped, or fell too far behind): then nothing
is sent, so that PX4's offboard-loss failsafe sees a dead ground station instead of a
stale setpoint resent forever. Each setpoint is the plan half a period ahead: PX4 holds a
setpoint until the next, so this centres the hold on the plan. The heading is held (the
planner plans positions only): a formation that turns its heads mid-flight only loses height.

For PX4's own controllers (a vehicle type's ``px4`` section, :class:`Shaping`) the stream
also sends the plan's mean acceleration over a window (the plan's own changes every
millisecond, which PX4's attitude loop cannot follow and only shakes the vehicle), adds the
airframe's drag to the acceleration feed-forward (which PX4's controller otherwise leaves
its velocity integrator to learn), can close a loop of its own on the vehicle's distance from
the plan in OFFBOARD (PX4's stock position gain, 0.95 /s, is soft), harder on the part of that
distance which the formation's other vehicles do not share (:class:`FormationErrors`: the
formation's shape suffers from it, not from a lag they all have), and can lead the plan by a
link's latency.

Before the station hands a flying vehicle to one of PX4's own modes (Hold, Land) the stream
hands over: it sends where the vehicle is and how fast it goes, with no acceleration. PX4's
automatic modes start their trajectory from the last setpoint, and from the plan's (its
feed-forward, the station's correction) PX4 SIH would fly on metres past a 5 m/s stop and come back.
"""

from __future__ import annotations

import asyncio
import math
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4
from gcs.core.frames import VehicleFrame, vector_enu_to_ned, yaw_enu_to_ned
from gcs.core.setpoints import AS_PLANNED, CORRECTION_LIMIT, SETPOINT_RATE, FormationErrors, Shaping, Source
from gcs.link.state import VehicleState

# position, velocity and acceleration feed-forward, yaw; yaw rate ignored; never FORCE_SET
TYPE_MASK = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


class Addressee(Protocol):
    """What a stream needs of its vehicle: whom it addresses, what the vehicle last said, and a way to send."""

    sysid: int
    state: VehicleState

    def send(self, msg) -> None: ...


class SetpointStreamer:
    def __init__(self, vehicle: Addressee, frame: VehicleFrame, source: Source, rate: float = SETPOINT_RATE,
                 yaw_enu: float = 0.0, acceleration: bool = True, shaping: Shaping = AS_PLANNED,
                 formation: FormationErrors | None = None):
        self.vehicle, self.frame, self.source, self.shaping = vehicle, frame, source, shaping
        self.formation = formation if formation is not None else FormationErrors()
        self.type_mask = TYPE_MASK if acceleration else TYPE_MASK | px4.ACCELERATION_IGNORE
        self.period = 1.0 / rate
        self.ahead = self.period / 2 + shaping.lead  # s: how far ahead of now each setpoint is sampled
        self.drag = np.asarray(shaping.drag, dtype=np.float64)
        self.integral = np.zeros(3)  # m s of distance from the plan, while in OFFBOARD
        self.yaw_ned = float(yaw_enu_to_ned(yaw_enu))
        self.handing_over = False
        self.sent = 0
        self.skipped = 0  # periods with nothing current to send
        self._task: asyncio.Task | None = None

    def start(self) -> SetpointStreamer:
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None

    def hand_over(self) -> None:
        """From now on send the vehicle's own state (position, velocity, no acceleration), starting now."""
        self.handing_over = True
        self.send_once(clock.now())

    def send_once(self, now: float) -> bool:
        if self.handing_over:
            return self._send_state(now)
        point = self.source(now + self.ahead)
        if point is None:
            self.skipped += 1
            return False
        pos, vel, acc = point
        sh = self.shaping
        if sh.window > 0:
            at = now + self.ahead
            before, after = self.source(at - sh.window / 2), self.source(at + sh.window / 2)
            if before is not None and after is not None:
                acc = (after[1] - before[1]) / sh.window
        acc = acc + self.drag * vel
        if sh.position_gain > 0 or sh.integral_gain > 0 or sh.formation_gain > 0:
            vel = vel + self._correction(now)
        self._send(now, self.frame.to_local(pos), vector_enu_to_ned(vel), vector_enu_to_ned(acc), self.type_mask)
        return True

    def _send_state(self, now: float) -> bool:
        st = self.vehicle.state
        if st.position_ned is None:
            self.skipped += 1
            return False
        self._send(now, st.position_now_ned(now), np.asarray(st.velocity_ned), np.zeros(3),
                   self.type_mask | px4.ACCELERATION_IGNORE)
        return True

    def _send(self, now: float, p: np.ndarray, v: np.ndarray, a: np.ndarray, type_mask: int) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED in the vehicle's local NED frame."""
        boot_ms = int(now * 1e3) & 0xFFFFFFFF
        self.vehicle.send(mavlink.MAVLink_set_position_target_local_ned_message(
            boot_ms, self.vehicle.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_FRAME_LOCAL_NED, type_mask,
            *p, *v, *a, self.yaw_ned, 0.0))
        self.sent += 1

    def _correction(self, now: float) -> np.ndarray:
        """The station's own loop on the vehicle's distance from the plan now, in OFFBOARD only (else reset)."""
        st = self.vehicle.state
        here = st.world_state(self.frame, now) if st.mode == px4.OFFBOARD_MODE else None
        planned = self.source(now)
        if here is None or planned is None:
            self.integral[:] = 0.0
            self.formation.forget(self.vehicle.sysid)
            return np.zeros(3)
        error = planned[0] - here[:3]
        self.integral += error * self.period
        sh = self.shaping
        out = (sh.position_gain * error + sh.integral_gain * self.integral
               + sh.formation_gain * self.formation.own_part(self.vehicle.sysid, error))
        norm = float(np.linalg.norm(out))
        if norm > CORRECTION_LIMIT:
            self.integral -= error * self.period  # saturated: no wind-up
            out *= CORRECTION_LIMIT / norm
        return out

    async def _run(self) -> None:
        start = clock.now()
        k = 0
        while True:
            now = clock.now()
            self.send_once(now)
            k = max(k + 1, math.floor((now - start) / self.period) + 1)  # a late tick is skipped, never doubled
            await clock.sleep_until(start + k * self.period)
