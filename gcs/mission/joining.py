"""A vehicle joining a formation in flight: it takes off beside the formation's way, waits for the formation to come
by, and runs up into a free slot.

A vehicle standing still cannot catch a formation at 8 m/s from behind or abreast: it would have to fly faster than
the formation for as long as it took to speed up. So it waits ahead of the formation and to one side of its way, and
starts its run-up (:func:`gcs.mission.reform.run_up`) as soon as the formation is near enough for it to speed up to
the formation's speed within its limits, never flying against the formation; once it is as fast as its slot it moves
across into it. The planner takes the newcomer in when it is in its slot: until then the executor streams it its slot
(the formation's planned translation plus its offset) with the run-up added, and the way is checked in the
formation's frame against every other vehicle's slot.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from gcs.core import clock, px4
from gcs.core.formation import Formation
from gcs.core.frames import VehicleFrame
from gcs.core.vehicle_types import VehicleType
from gcs.mission.fleet import Stream, Vehicle
from gcs.mission.reform import RunUp
from gcs.mission.track import Track
from gcs.mission.watch import MissionError

log = logging.getLogger(__name__)
ARRIVED = 0.3  # m: this close to the height it took off to, it is up
POLL = 0.05  # s between checks while it takes off
OFFBOARD_TIMEOUT = 5.0  # s for it to enter OFFBOARD once up
WAY_CLEARANCE = 0.5  # m beyond the separation minimum its run-up keeps from every other vehicle's slot


class NewcomerError(ValueError):
    """A type or offset the formation cannot take: ``field`` says which."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


class Hold:
    """A newcomer's stream source: its own point until the track has a column for it (``column``, set as its run-up
    starts), then its part of the track."""

    def __init__(self, point: np.ndarray, track: Track):
        self.point, self.track, self.column = point, track, None
        self._zero = np.zeros(3)

    def __call__(self, t: float):
        if self.column is not None:
            point = self.track.sample(t)
            if point is not None and point[0].shape[0] > self.column:
                return point[0][self.column], point[1][self.column], point[2][self.column]
        return self.point, self._zero, self._zero


@dataclass
class Newcomer:
    """One vehicle asked to join, from the operator's request to its slot."""

    vehicle: Vehicle
    vtype: VehicleType
    offset: list[float] | None  # its slot in a formation given by offsets (None: a shape's, made again)
    asked_s: float  # s into the flight
    phase: str = "taking off"  # then "waiting for the formation", "running up", "joined" or "failed"
    why: str | None = None  # why it failed
    frame: VehicleFrame | None = None
    hold: Hold | None = None
    stream: Stream | None = None
    column: int | None = None  # its index in the mission's vehicles, once its run-up starts
    slot: np.ndarray | None = None  # (3,) its offset from the leader, once its run-up starts
    formation: Formation | None = None  # the formation with it, once its run-up starts
    run_up: RunUp | None = None
    at_s: float | None = None  # s into the flight it joined
    task: asyncio.Task | None = field(default=None, repr=False)

    @property
    def sysid(self) -> int:
        return self.vehicle.sysid

    def view(self) -> dict:
        """What the mission's progress shows of it."""
        return {"sysid": self.sysid, "type": self.vtype.name, "asked_s": round(self.asked_s, 3), "phase": self.phase,
                "at_s": self.at_s, "why": self.why}

    async def take_off(self, origin, height: float, amsl: float, rate: float, feed_forward: bool, shaping,
                       errors, track: Track, takeoff_timeout: float) -> None:
        """Stream it its own position, arm, take off to ``height`` (world; ``amsl`` for PX4), OFFBOARD; a MissionError
        why not."""
        v = self.vehicle
        self.frame = v.state.frame(origin)
        v.state.speed_limit = math.sqrt(3) * self.vtype.position.max_velocity  # its limit is per axis
        start = v.state.world_state(self.frame, clock.now())
        self.hold = Hold(np.array([start[0], start[1], height]), track)
        self.stream = v.stream(self.frame, self.hold, rate, float(start[8]), feed_forward, shaping, errors).start()
        log.info("vehicle %d joining: arming, taking off to %.1f m", self.sysid, height, extra={"sysid": self.sysid})
        await v.arm()
        await v.takeoff(amsl)
        deadline = clock.now() + takeoff_timeout
        while abs(v.state.world_state(self.frame, clock.now())[2] - height) >= ARRIVED:
            if clock.now() > deadline:
                raise MissionError(f"it did not reach {height:.1f} m within {takeoff_timeout:g} s")
            await asyncio.sleep(POLL)
        await v.set_mode(px4.OFFBOARD_MODE)
        deadline = clock.now() + OFFBOARD_TIMEOUT
        while v.state.mode != px4.OFFBOARD_MODE:
            if clock.now() > deadline:
                raise MissionError(f"it did not enter OFFBOARD within {OFFBOARD_TIMEOUT:g} s")
            await asyncio.sleep(POLL)

    async def stand_down(self, why: str | None) -> None:
        """Out of the mission (``why``: it failed, logged): told to hold where it is, its stream stopped."""
        if why is not None:
            self.phase, self.why = "failed", why
            log.warning("vehicle %d could not join: %s", self.sysid, why, extra={"sysid": self.sysid})
        if self.stream is not None:
            self.stream.hand_over()
            await asyncio.gather(self.vehicle.set_mode(px4.HOLD), return_exceptions=True)
            await self.stream.stop()
            self.stream = None


def beside_the_way(point: np.ndarray, leader: np.ndarray, way: np.ndarray, offsets: np.ndarray,
                   clearance: float) -> str | None:
    """Why a vehicle at ``point`` stands where the formation (``offsets`` from the leader at ``leader``, flying along
    the unit vector ``way``) would fly into it while it waits: nearer the line of the formation's widest vehicle than
    ``clearance`` across the way, and ahead of its last vehicle. None: it stands clear."""
    def across(p: np.ndarray) -> np.ndarray:
        return p - np.outer(p @ way, way)

    rel = point - leader
    side = across(rel[None])[0]
    reach = float(np.linalg.norm(across(offsets), axis=1).max(initial=0.0))
    distance = float(np.linalg.norm(side))
    if rel @ way < float((offsets @ way).min(initial=0.0)) or distance >= reach + clearance:
        return None
    return (f"it stands in the formation's way: {distance:.1f} m from its line, which its vehicles fly up to "
            f"{reach:.1f} m from; it must stand at least {reach + clearance:.1f} m to one side of it to join")


def way_blocked(path: np.ndarray, slots: np.ndarray, minimum: np.ndarray) -> int | None:
    """The first of ``slots`` (M, 3) the run-up ``path`` (S, 3; both in the formation's frame) comes nearer than its
    ``minimum`` (M,) plus WAY_CLEARANCE; None: it keeps clear of all of them."""
    gaps = np.linalg.norm(path[:, None, :] - slots[None, :, :], axis=-1).min(axis=0) - minimum - WAY_CLEARANCE
    blocked = np.flatnonzero(gaps < 0)
    return int(blocked[0]) if len(blocked) else None
