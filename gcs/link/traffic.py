"""A link's traffic: bytes per second each way over the last few seconds, and the bytes per second its vehicles'
setpoint streams need, to hold against what the link can carry (its ``capacity``).

The need is what the station sends when every vehicle on the link streams: SET_POSITION_TARGET_LOCAL_NED at the
setpoint rate per vehicle plus the station's heartbeat, each at the size pymavlink encodes it to (MAVLink 2, signed
where the link signs), so that a radio too slow for its fleet is found before a mission, not by the offboard
failsafe in the air.
"""

from __future__ import annotations

from collections import deque

from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4
from gcs.core.px4 import GCS_COMPID, GCS_SYSID

WINDOW = 5.0  # s a rate is taken over: a few of the station's 1 Hz heartbeats, and 250 setpoints at 50 Hz
BIN = 0.1  # s of traffic added up together; a rate's window starts on one of these


class ByteRate:
    """Bytes counted as they pass (``total``) and their rate over the last WINDOW seconds of the station's clock."""

    def __init__(self):
        self.total = 0
        self._bins: deque[list] = deque()  # [bin number, bytes in it], oldest first

    def add(self, size: int, now: float) -> None:
        self.total += size
        number = int(now // BIN)
        if self._bins and self._bins[-1][0] == number:
            self._bins[-1][1] += size
        else:
            self._bins.append([number, size])

    def rate(self, now: float) -> float:
        """Bytes per second over the WINDOW up to ``now``: of the bins that start within it, the latest partly
        filled."""
        first = int((now - WINDOW) // BIN) + 1
        while self._bins and self._bins[0][0] < first:
            self._bins.popleft()
        return sum(size for _, size in self._bins) / WINDOW


def encoded_size(msg, key: bytes | None) -> int:
    """Bytes ``msg`` takes on the wire from the station, MAVLink 2, signed with ``key`` where there is one."""
    mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    if key is not None:
        px4.enable_signing(mav, key)
    return len(msg.pack(mav))


def setpoint_need(vehicles: int, rate: float, key: bytes | None, heartbeat_period: float) -> float:
    """Bytes per second a link sends when ``vehicles`` stream setpoints at ``rate`` Hz, with the station's heartbeat
    every ``heartbeat_period`` s (fields non-zero: MAVLink 2 drops a payload's trailing zeros)."""
    setpoint = mavlink.MAVLink_set_position_target_local_ned_message(
        1, 1, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_FRAME_LOCAL_NED, 1, *[1.0] * 11)
    heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                  mavlink.MAV_STATE_ACTIVE, 3)
    return vehicles * rate * encoded_size(setpoint, key) + encoded_size(heartbeat, key) / heartbeat_period
