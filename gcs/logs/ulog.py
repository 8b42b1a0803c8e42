"""PX4's own flight logs (.ulg), read with pyulog.

The topics: ``vehicle_local_position`` (the estimate the controller flies by: position and
velocity, NED), ``vehicle_attitude`` (quaternion), ``trajectory_setpoint`` (what the offboard
setpoints became: position, velocity and acceleration feed-forward; PX4's default logger keeps
it at 5 Hz, ``SDLOG_PROFILE`` with high rate keeps more) and ``vehicle_status`` (``nav_state``:
when the vehicle was in OFFBOARD). ``SYS_AUTOSTART`` and ``MAV_SYS_ID`` come from the log's
parameters. One log is one vehicle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pyulog import ULog

from gcs.core.frames import quaternion_to_euler
from gcs.logs.flight import LogError, Series, Streams, gains_of, ned_attitude, ned_vector

NAV_STATE_OFFBOARD = 14  # vehicle_status.nav_state (PX4's NAVIGATION_STATE_OFFBOARD)
TOPICS = ("vehicle_local_position", "vehicle_attitude", "trajectory_setpoint", "vehicle_status")
NAMES = {"position": "vehicle_local_position", "attitude": "vehicle_attitude",
         "ref_position": "trajectory_setpoint", "offboard": "vehicle_status in OFFBOARD (nav_state 14)"}


def read_ulog(path: str | Path) -> Streams:
    path = Path(path)
    try:
        log = ULog(str(path), list(TOPICS), parse_header_only=False)
    except Exception as exc:  # pyulog raises struct.error, IndexError, TypeError... on a file that is no ULog
        raise LogError(f"{path}: not a readable ULog ({type(exc).__name__}: {exc})") from exc
    topics = {d.name: d.data for d in log.data_list if d.multi_id == 0}
    params = log.initial_parameters
    streams = Streams(str(path), sysid=_int(params.get("MAV_SYS_ID")), airframe=_int(params.get("SYS_AUTOSTART")),
                      names=NAMES, every_setpoint=False,
                      gains=gains_of(params))
    if (lp := topics.get("vehicle_local_position")) is not None:
        t = lp["timestamp"] / 1e6
        streams.position = ned_vector(t, lp["x"], lp["y"], lp["z"])
        streams.velocity = ned_vector(t, lp["vx"], lp["vy"], lp["vz"])
    if (att := topics.get("vehicle_attitude")) is not None:
        q = np.stack([att[f"q[{k}]"] for k in range(4)], axis=-1)
        streams.attitude = ned_attitude(att["timestamp"] / 1e6, *quaternion_to_euler(q))
    if (sp := topics.get("trajectory_setpoint")) is not None:
        t = sp["timestamp"] / 1e6
        streams.ref_position = _vector(sp, "position", t)
        streams.ref_velocity = _vector(sp, "velocity", t)
        streams.ref_acceleration = _vector(sp, "acceleration", t)
    if (status := topics.get("vehicle_status")) is not None:
        streams.offboard = _intervals(status["timestamp"] / 1e6, status["nav_state"] == NAV_STATE_OFFBOARD,
                                      log.last_timestamp / 1e6)
    return streams


def _vector(topic: dict, name: str, t: np.ndarray) -> Series | None:
    """A NED vector field of the setpoint (NaN where PX4 was not given it); None when never given."""
    if f"{name}[0]" not in topic:
        return None
    s = ned_vector(t, *(topic[f"{name}[{k}]"] for k in range(3)))
    return None if np.isnan(s.values).all() else s


def _intervals(t: np.ndarray, on: np.ndarray, last: float) -> list[tuple[float, float]]:
    """(start, end) of each run of ``on``; vehicle_status is published on change and at 1-2 Hz."""
    edges = np.flatnonzero(np.diff(np.concatenate([[False], on, [False]]).astype(np.int8)))
    ends = np.append(t, last)
    return [(float(t[a]), float(ends[b])) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _int(value) -> int | None:
    return None if value is None else int(value)
