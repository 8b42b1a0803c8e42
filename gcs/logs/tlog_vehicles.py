"""MAVLink telemetry logs (.tlog, .tlog.gz: ours, QGroundControl's, MAVProxy's), one :class:`Streams` per vehicle.

From each vehicle: LOCAL_POSITION_NED, ATTITUDE, its HEARTBEAT's mode (OFFBOARD, PX4's custom
mode), SYS_AUTOSTART where a PARAM_VALUE carried it. The setpoints are the
SET_POSITION_TARGET_LOCAL_NED a ground station sent it (in MAV_FRAME_LOCAL_NED, with a
position); a log that has none of those (another station flew the vehicle) uses the
POSITION_TARGET_LOCAL_NED the vehicle reported instead.

Everything is put on the vehicle's own clock (``time_boot_ms``), by which it flies: the link's
jitter does not shake it, and PX4 SITL's clock may run slow against the station's (at 0.6 %: 0.6 s over a
110 s log, a metre at 8 m/s, and a vehicle that seems to fly 0.6 % faster than it does). What the
station sent and the heartbeats (which carry no time) come over by a straight line from log time
to boot time, the least-squares fit to the vehicle's stamped messages (on PX4 SITL their log times
scatter +-20 ms about it, both ways: PX4's sending and the station's reading jitter alike).

A vehicle's OFFBOARD runs from its first heartbeat in OFFBOARD to its last one: heartbeats
come once a second, and the setpoints before a switch (PX4 wants them first) belong to another mode.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4
from gcs.logs.flight import LogError, Series, Streams, gains_of, ned_attitude, ned_vector
from gcs.logs.tlog import read_tlog

NAMES = {"position": "LOCAL_POSITION_NED", "attitude": "ATTITUDE",
         "ref_position": "SET_POSITION_TARGET_LOCAL_NED or POSITION_TARGET_LOCAL_NED with a position",
         "offboard": "HEARTBEAT in OFFBOARD"}
VEHICLE_MESSAGES = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED", "PARAM_VALUE")


def read_tlog_vehicles(path: str | Path) -> list[Streams]:
    """Every vehicle that flew in the log; a damaged log is read up to its damage."""
    path = Path(path)
    try:
        log = read_tlog(path)
    except OSError as exc:
        raise LogError(f"{path}: {exc.strerror or exc}") from exc
    own: dict[int, dict[str, list]] = defaultdict(lambda: defaultdict(list))  # sysid -> type -> [(t, msg)]
    sent: dict[int, list] = defaultdict(list)  # target sysid -> [(t, SET_POSITION_TARGET_LOCAL_NED)]
    for t, msg in log.records:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            sent[msg.target_system].append((t, msg))
        elif kind in VEHICLE_MESSAGES and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
            own[msg.get_srcSystem()][kind].append((t, msg))
    vehicles = [sysid for sysid, m in own.items() if any(_is_vehicle(hb) for _, hb in m["HEARTBEAT"])]
    if not vehicles:
        damage = f" (read up to its damage: {log.damage})" if log.damage else ""
        raise LogError(f"{path}: no vehicle's HEARTBEAT in {len(log.records)} messages{damage}")
    streams = [_streams(str(path), sysid, own[sysid], sent.get(sysid, [])) for sysid in sorted(vehicles)]
    for s in streams:
        s.damage = None if log.damage is None else str(log.damage)
    return streams


def _is_vehicle(hb) -> bool:
    return hb.type != mavlink.MAV_TYPE_GCS and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID


def _streams(source: str, sysid: int, own: dict[str, list], sent: list) -> Streams:
    streams = Streams(source, sysid=sysid, names=NAMES)
    to_boot = _boot_clock(own)
    if lp := own["LOCAL_POSITION_NED"]:
        t = np.array([m.time_boot_ms for _, m in lp]) / 1e3
        streams.position = ned_vector(t, *np.array([(m.x, m.y, m.z) for _, m in lp]).T)
        streams.velocity = ned_vector(t, *np.array([(m.vx, m.vy, m.vz) for _, m in lp]).T)
    if att := own["ATTITUDE"]:
        t = np.array([m.time_boot_ms for _, m in att]) / 1e3
        streams.attitude = ned_attitude(t, *np.array([(m.roll, m.pitch, m.yaw) for _, m in att]).T)
    targets = [(to_boot(t), m) for t, m in sent if _usable(m)]
    if not targets:
        targets = [(m.time_boot_ms / 1e3, m) for _, m in own["POSITION_TARGET_LOCAL_NED"] if _usable(m)]
    if targets:
        t = np.array([t for t, _ in targets])
        streams.ref_position = ned_vector(t, *np.array([(m.x, m.y, m.z) for _, m in targets]).T)
        streams.ref_velocity = _feed_forward(t, targets, px4.VELOCITY_IGNORE, ("vx", "vy", "vz"))
        streams.ref_acceleration = _feed_forward(t, targets, px4.ACCELERATION_IGNORE, ("afx", "afy", "afz"))
    beats = [(to_boot(t), m) for t, m in own["HEARTBEAT"] if _is_vehicle(m)]
    streams.offboard = _offboard(beats)
    params = {m.param_id: m.param_value for _, m in own["PARAM_VALUE"]}  # the last value of each
    if "SYS_AUTOSTART" in params:
        streams.airframe = int(px4.decode_param(params["SYS_AUTOSTART"], is_int=True))
    streams.gains = gains_of(params)
    return streams


def _boot_clock(own: dict[str, list]):
    """Log time (s) to the vehicle's boot time: the least-squares line from boot time to log time, inverted."""
    stamped = np.array([(m.time_boot_ms / 1e3, t) for kind in ("LOCAL_POSITION_NED", "ATTITUDE",
                                                                  "POSITION_TARGET_LOCAL_NED") for t, m in own[kind]])
    if len(stamped) < 2:  # nothing stamped: log time is all there is
        return lambda t: t
    boot, t = stamped.T
    rate, start = np.polyfit(boot, t, 1)
    return lambda log_time: (log_time - start) / rate


def _usable(m) -> bool:
    return m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and not m.type_mask & px4.POSITION_IGNORE


def _feed_forward(t: np.ndarray, targets: list, ignore: int, fields: tuple[str, ...]) -> Series | None:
    values = np.array([[getattr(m, f) for f in fields] if not m.type_mask & ignore else [np.nan] * 3
                       for _, m in targets])
    return None if np.isnan(values).all() else ned_vector(t, *values.T)


def _offboard(beats: list) -> list[tuple[float, float]]:
    """(first, last) heartbeat time of each run of heartbeats in OFFBOARD."""
    runs, start, last = [], None, None
    for t, hb in beats:
        on = (hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
              and px4.decode_mode(hb.custom_mode) == px4.OFFBOARD_MODE)
        if on and start is None:
            start = t
        elif not on and start is not None:
            runs.append((start, last))
            start = None
        if on:
            last = t
    if start is not None:
        runs.append((start, last))
    return [(a, b) for a, b in runs if b > a]
