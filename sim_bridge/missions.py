"""A vehicle's side of MAVLink's mission protocol, as PX4's mission manager answers it; only the fence is kept.

Clock-driven like :class:`sim_bridge.px4.Autopilot`: every input carries the simulated time, and the answers are
pymavlink messages for the vehicle's endpoint. What PX4 SITL did, and this does (docs/px4.md):

- one transfer at a time: a MISSION_COUNT while another is under way is refused with MAV_MISSION_ERROR; the same
  count again before the first item is a resend and asks for item 0 again;
- an upload asks for each item in turn with MISSION_REQUEST_INT, asks again every :data:`RETRY` s of silence, and
  gives up silently after :data:`TIMEOUT` s; an item of another seq or mission type is ignored (asked for again);
- a fence of more than :data:`PX4_FENCE_POINTS` items is refused at its count with MAV_MISSION_NO_SPACE, the fence
  held kept; a count of 0, or MISSION_CLEAR_ALL, clears it;
- an item in a local frame is refused with MAV_MISSION_UNSUPPORTED_FRAME, a polygon vertex of fewer than 3 vertices
  with MAV_MISSION_ERROR;
- a download answers MISSION_COUNT, then each MISSION_REQUEST_INT with MISSION_ITEM_INT in MAV_FRAME_GLOBAL_INT
  (MISSION_REQUEST with MISSION_ITEM in MAV_FRAME_GLOBAL), a request past the end with MAV_MISSION_ERROR, and it
  lasts, an empty one too, until the station's MISSION_ACK (or :data:`TIMEOUT` s);
- a mission type it cannot store is refused at its count with MAV_MISSION_NO_SPACE (PX4's answer for
  MAV_MISSION_TYPE_ALL and unknown types; PX4 stores missions and rally points, which this simulator does not
  fly), and its download is a MISSION_COUNT of 0.

``store(items)`` takes a complete upload and returns its MAV_MISSION_RESULT: the vehicle refuses a fence it
cannot enforce.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as ma

from gcs.core.geofence import PX4_FENCE_POINTS, FenceItem

FENCE = ma.MAV_MISSION_TYPE_FENCE
RETRY = 0.25  # s of silence after which an upload asks for its item again (PX4 SITL: every 0.26 s)
TIMEOUT = 5.0  # s of silence after which a transfer is dropped (PX4 SITL: the last request 5.05 s after the first)
LOCAL_FRAMES = frozenset({ma.MAV_FRAME_LOCAL_NED, ma.MAV_FRAME_LOCAL_ENU, ma.MAV_FRAME_LOCAL_OFFSET_NED,
                          ma.MAV_FRAME_BODY_NED, ma.MAV_FRAME_BODY_OFFSET_NED, ma.MAV_FRAME_BODY_FRD,
                          ma.MAV_FRAME_LOCAL_FRD, ma.MAV_FRAME_LOCAL_FLU})
POLYGON_VERTICES = frozenset({ma.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                              ma.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION})
IDLE, RECEIVING, SENDING = range(3)


@dataclass
class MissionServer:
    """One vehicle's mission manager; ``fence`` is what it holds."""

    store: Callable[[list[FenceItem]], int]
    fence: list[FenceItem] = field(default_factory=list)
    state: int = IDLE
    _type: int = FENCE
    _count: int = 0
    _next: int = 0  # the item an upload asks for
    _got: list[FenceItem] = field(default_factory=list)
    _partner: tuple[int, int] = (0, 0)
    _heard: float = 0.0  # when the partner last moved the transfer on
    _asked: float = 0.0  # when the upload last asked

    def handle(self, mav, msg, now: float) -> list:
        """The answers to a mission-protocol message addressed to this vehicle."""
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", ma.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_COUNT":
            return self._count_of(mav, msg.count, mission_type, partner, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(mav, msg, mission_type, partner, now)
        if kind == "MISSION_REQUEST_LIST":  # again while sending the same type: a resend, answered again
            if not (self.state == IDLE or (self.state == SENDING and mission_type == self._type)):
                return [self._ack(mav, partner, ma.MAV_MISSION_ERROR, mission_type)]
            self.state, self._type, self._partner, self._heard = SENDING, mission_type, partner, now
            self._count = len(self.fence) if mission_type == FENCE else 0
            return [mav.mission_count_encode(*partner, self._count, mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.state != SENDING or mission_type != self._type:
                return []
            self._heard = now
            if not 0 <= msg.seq < self._count:
                self.state = IDLE
                return [self._ack(mav, partner, ma.MAV_MISSION_ERROR, mission_type)]
            return [self._send_item(mav, partner, msg.seq, kind == "MISSION_REQUEST")]
        if kind == "MISSION_ACK":
            if self.state == SENDING and mission_type == self._type:
                self.state = IDLE
            return []
        if kind == "MISSION_CLEAR_ALL":
            if mission_type in (FENCE, ma.MAV_MISSION_TYPE_ALL):
                self.fence = []
                self.store([])
            return [self._ack(mav, partner, ma.MAV_MISSION_ACCEPTED, mission_type)]
        return []

    def update(self, mav, now: float) -> list:
        """An upload's request again after silence; a transfer dropped after :data:`TIMEOUT` s of it."""
        if self.state != IDLE and now - self._heard > TIMEOUT:
            self.state = IDLE
        if self.state == RECEIVING and now - self._asked >= RETRY:
            self._asked = now
            return [mav.mission_request_int_encode(*self._partner, self._next, self._type)]
        return []

    def _count_of(self, mav, count: int, mission_type: int, partner, now: float) -> list:
        if self.state == RECEIVING and partner == self._partner and self._next == 0 and count == self._count:
            self._asked = now
            return [mav.mission_request_int_encode(*partner, 0, mission_type)]  # the count again: a resend
        if self.state != IDLE:
            return [self._ack(mav, partner, ma.MAV_MISSION_ERROR, mission_type)]
        if mission_type != FENCE or count > PX4_FENCE_POINTS:
            return [self._ack(mav, partner, ma.MAV_MISSION_NO_SPACE, mission_type)]
        if count == 0:
            return [self._ack(mav, partner, self._commit([]), mission_type)]
        self.state, self._type, self._count, self._next, self._got = RECEIVING, mission_type, count, 0, []
        self._partner, self._heard, self._asked = partner, now, now
        return [mav.mission_request_int_encode(*partner, 0, mission_type)]

    def _item(self, mav, msg, mission_type: int, partner, now: float) -> list:
        if self.state != RECEIVING or partner != self._partner or mission_type != self._type or msg.seq != self._next:
            return []  # asked for again on the retry
        if msg.frame in LOCAL_FRAMES:
            self.state = IDLE
            return [self._ack(mav, partner, ma.MAV_MISSION_UNSUPPORTED_FRAME, mission_type)]
        if msg.command in POLYGON_VERTICES and msg.param1 < 3:
            self.state = IDLE
            return [self._ack(mav, partner, ma.MAV_MISSION_ERROR, mission_type)]
        lat, lon = (msg.x, msg.y) if msg.get_type() == "MISSION_ITEM_INT" else (round(msg.x * 1e7), round(msg.y * 1e7))
        self._got.append(FenceItem(msg.command, float(msg.param1), int(lat), int(lon)))
        self._next, self._heard, self._asked = self._next + 1, now, now
        if self._next < self._count:
            return [mav.mission_request_int_encode(*partner, self._next, mission_type)]
        self.state = IDLE
        return [self._ack(mav, partner, self._commit(self._got), mission_type)]

    def _commit(self, items: list[FenceItem]) -> int:
        result = self.store(items)
        if result == ma.MAV_MISSION_ACCEPTED:
            self.fence = list(items)
        return result

    def _send_item(self, mav, partner, seq: int, floats: bool):
        item = self.fence[seq]
        if floats:
            return mav.mission_item_encode(*partner, seq, ma.MAV_FRAME_GLOBAL, item.command, int(seq == 0), 0,
                                           item.param1, 0.0, 0.0, 0.0, item.lat_e7 / 1e7, item.lon_e7 / 1e7, 0.0,
                                           FENCE)
        return mav.mission_item_int_encode(*partner, seq, ma.MAV_FRAME_GLOBAL_INT, item.command, int(seq == 0), 0,
                                           item.param1, 0.0, 0.0, 0.0, item.lat_e7, item.lon_e7, 0.0, FENCE)

    @staticmethod
    def _ack(mav, partner, result: int, mission_type: int):
        return mav.mission_ack_encode(*partner, result, mission_type)
