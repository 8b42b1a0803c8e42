"""`gcs replay RUN.tlog`: a recorded flight read back through the ground station's own telemetry decoding.

The log is MAVProxy's / QGroundControl's .tlog (ours: :mod:`gcs.logs.tlog`; ``.tlog.gz`` is read
as well): each MAVLink frame after a big-endian uint64 timestamp in microseconds. Every frame
from a vehicle is folded into that vehicle's :class:`gcs.link.state.VehicleState`, as the
station does live, with the log's timestamp as the arrival time; positions reach the world
frame through each vehicle's own local origin (GPS_GLOBAL_ORIGIN, else HOME_POSITION less its
local xyz; :mod:`gcs.core.frames`) against the scenario's geodetic origin, or the first
vehicle's origin when no scenario is given.

The executor's way of recording a flight is reproduced (:meth:`MissionExecutor._sample` and
``_finalise_result``): every vehicle's world state is sampled on one clock every ``step`` (the
predictor step, 10 ms) over the offboard flight (from the plan's first setpoint after every vehicle
reports OFFBOARD: the station holds them until the plan begins, maybe gathering the formation at its
start points, to the ground station's first command after it: hold, land or a mode change), each
position extrapolated at its velocity from its last LOCAL_POSITION_NED; the targets are the
SET_POSITION_TARGET_LOCAL_NED setpoints the ground station sent, each the plan half a setpoint
period after it was sent, carried along its velocity (and acceleration) feed-forward. Table 6
comes from :func:`gcs.core.metrics.table6`. A log with no offboard phase (a PX4 mission, a
manual flight) is sampled while any vehicle is armed, else over the whole log.

A truncated or corrupt log is read up to the first damage (a frame cut short, a byte that
starts no frame, a bad checksum, a timestamp that jumps): the replay says where (byte offset
and log time) and measures the part read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4
from gcs.core.frames import vector_ned_to_enu
from gcs.core.metrics import Mission, table6
from gcs.core.scenario import GeodeticOrigin, Scenario
from gcs.link.state import VehicleState
from gcs.logs.tlog import POSITION_TARGET_LOCAL_NED, Damage, Tlog, flight_window, median_setpoint_period, read_tlog

STEP = 0.01  # s: the executor samples its record every predictor step (cnn_lstm_stream: 10 ms)
# s a setpoint stands for once sent: PX4's offboard-loss timeout (COM_OF_LOSS_T, 1 s by default); an older one is
# a stream that has stopped, not a plan
SETPOINT_LIFE = 1.0


# ---------------------------------------------------------------------------------------------- setpoints
@dataclass
class _Setpoint:
    at: float  # s (log time) the setpoint stands for: sent + half a setpoint period
    pos: np.ndarray  # world ENU
    vel: np.ndarray
    acc: np.ndarray

    def at_time(self, t: float) -> np.ndarray:
        dt = t - self.at
        return self.pos + self.vel * dt + 0.5 * self.acc * dt * dt


@dataclass
class _Vehicle:
    state: VehicleState
    frame: object = None
    setpoint_times: list = field(default_factory=list)
    pending: list = field(default_factory=list)  # setpoints before the frame was known: (t, msg)
    setpoint: _Setpoint | None = None


@dataclass
class Replay:
    """A flight read back: what the executor's record would have held, and its metrics."""

    sysids: list[int]
    time: np.ndarray  # (T,) s from the flight's start
    positions: np.ndarray  # (T, N, 3) world ENU
    targets: np.ndarray | None  # (T, N, 3), None unless every sample has every vehicle's setpoint
    setpoints: np.ndarray  # (T, N, 3) each vehicle's setpoint where it had a live one (SETPOINT_LIFE), else NaN
    start_wall: float  # s since the epoch (log clock) of the first sample
    window: str  # how the flight was found: offboard / armed / whole log
    metrics: dict
    damage: Damage | None
    messages: int
    warnings: list[str]

    def summary(self) -> dict:
        return {"sysids": self.sysids, "window": self.window, "samples": len(self.time),
                "start_wall_s": self.start_wall, "messages": self.messages,
                "damage": None if self.damage is None else {**self.damage.__dict__, "text": str(self.damage)},
                "warnings": self.warnings, "metrics": self.metrics}


def _world_origin(vehicles: dict[int, _Vehicle]) -> GeodeticOrigin | None:
    for sysid in sorted(vehicles):
        st = vehicles[sysid].state
        if st.local_origin is not None:
            return GeodeticOrigin(latitude=st.local_origin[0], longitude=st.local_origin[1],
                                  altitude=st.local_origin[2])
        if st.home is not None:
            return GeodeticOrigin(latitude=st.home[0], longitude=st.home[1], altitude=st.home[2])
    return None


def _setpoint_from(msg, frame, t: float, period: float) -> _Setpoint | None:
    if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED or msg.type_mask & px4.POSITION_IGNORE:
        return None
    zero = np.zeros(3)
    pos = frame.to_world([msg.x, msg.y, msg.z])
    vel = zero if msg.type_mask & px4.VELOCITY_IGNORE else vector_ned_to_enu([msg.vx, msg.vy, msg.vz])
    acc = zero if msg.type_mask & px4.ACCELERATION_IGNORE else vector_ned_to_enu([msg.afx, msg.afy, msg.afz])
    return _Setpoint(t + period / 2, pos, vel, acc)


def vehicle_sysids(records: list) -> list[int]:
    """Who is a vehicle in a log: the senders of a component-1 HEARTBEAT that is not a ground station's."""
    return sorted({m.get_srcSystem() for _, m in records if m.get_type() == "HEARTBEAT"
                   and m.type != mavlink.MAV_TYPE_GCS and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                   and m.get_srcSystem() != px4.GCS_SYSID})


def replay(log: Tlog | str | Path, scenario: Scenario | None = None, step: float = STEP,
           setpoint_period: float | None = None, whole_log: bool = False) -> Replay:
    """Read a flight back (see the module's docstring); ``scenario`` gives origin, formation and obstacles.

    ``setpoint_period``: the ground station's setpoint period (each setpoint is the plan half of it ahead);
    default: the median gap between a vehicle's setpoints in the log (give it for a log with setpoints decimated).
    ``whole_log``: sampled from the first moment every vehicle's position is known to the log's end (take-off and
    landing too: what a replay to watch shows), not over the flight alone.
    """
    tlog = log if isinstance(log, Tlog) else read_tlog(log)
    warnings = [f"{tlog.damage}; the metrics are of the part before it"] if tlog.damage else []
    if tlog.unknown:
        warnings.append(f"{tlog.unknown} frames of message ids outside MAVLink's common set were skipped")
    records = tlog.records
    wanted = [v.sysid for v in scenario.formation.vehicles] if scenario is not None else None
    seen = vehicle_sysids(records)
    sysids = wanted if wanted is not None else seen
    missing = [s for s in sysids if s not in seen]
    if missing:
        raise ValueError(f"vehicles {missing} of the scenario send no heartbeat in the log (it has {seen})")
    if not sysids:
        raise ValueError("no vehicle in the log: no HEARTBEAT from a vehicle's autopilot component")
    window, start, end = ("whole log", records[0][0], records[-1][0]) if whole_log else flight_window(records, sysids)
    period = median_setpoint_period(records, sysids) if setpoint_period is None else setpoint_period
    vehicles = {s: _Vehicle(VehicleState(s)) for s in sysids}
    origin = scenario.origin if scenario is not None else None
    times, positions, aims = [], [], []
    have_targets = False
    k = 0
    grid = start
    for t, msg in records:
        while grid <= t and grid <= end:
            row = _sample(vehicles, grid)
            if row is not None:
                times.append(grid)
                positions.append(row[0])
                aims.append(row[1])
            k += 1
            grid = start + k * step
        if grid > end:
            break
        src = msg.get_srcSystem()
        if src in vehicles:
            v = vehicles[src]
            v.state.update(msg, t)
            if v.frame is None and (v.state.local_origin is not None or v.state.home is not None):
                origin = origin or _world_origin(vehicles)
                v.frame = v.state.frame(origin)
                for ts, sp in v.pending:
                    v.setpoint = _setpoint_from(sp, v.frame, ts, period) or v.setpoint
                v.pending.clear()
        elif msg.get_msgId() == POSITION_TARGET_LOCAL_NED and msg.target_system in vehicles:
            have_targets = True
            v = vehicles[msg.target_system]
            if v.frame is None:
                v.pending.append((t, msg))
            else:
                v.setpoint = _setpoint_from(msg, v.frame, t, period) or v.setpoint
    if not times:
        raise ValueError("the log holds no sample of every vehicle's position in its flight"
                         + (f" ({tlog.damage})" if tlog.damage else ""))
    t = np.array(times)
    pos = np.array(positions)
    setpoints = np.array(aims)
    tgt = setpoints if have_targets and not np.isnan(setpoints).any() else None
    metrics = metrics_of(scenario, t, pos, tgt, step)
    return Replay(sysids, t - t[0], pos, tgt, setpoints, float(t[0]), window, metrics, tlog.damage, len(records),
                  warnings)


def _sample(vehicles: dict[int, _Vehicle], now: float):
    """(positions, setpoints) of every vehicle at ``now``, a setpoint NaN where there is none or it has lapsed; None
    while a vehicle's position is not known."""
    rows, aims = [], []
    for v in vehicles.values():
        if v.frame is None:
            return None
        state = v.state.world_state(v.frame, now)
        if state is None:
            return None
        rows.append(state[:3])
        live = v.setpoint is not None and now - v.setpoint.at <= SETPOINT_LIFE
        aims.append(v.setpoint.at_time(now) if live else np.full(3, np.nan))
    return np.array(rows), np.array(aims)


def metrics_of(scenario: Scenario | None, t: np.ndarray, pos: np.ndarray, targets: np.ndarray | None,
             step: float) -> dict:
    """Table 6 as the executor computes it (:func:`gcs.core.metrics.table6`), less what a log cannot know."""
    n = pos.shape[1]
    state = np.zeros((len(t), n, 12))
    state[:, :, :3] = pos
    planned = targets if targets is not None else np.full_like(pos, np.nan)  # NaN: no setpoints in the log
    mission = Mission(t - t[0], state, planned, pos[:, 0], np.zeros((0, 4)), np.zeros((0, 2)), np.zeros(0), {}, step)
    # a log knows where the formation ended, not whether the planner's leader arrived: reached is settled
    m = table6(mission, scenario, True)
    if targets is None:
        m.pop("tracking_error_m", None)
    else:
        m["tracking_error_per_vehicle_m"] = np.linalg.norm(pos - targets, axis=-1).mean(axis=0).round(3).tolist()
    return m


# ---------------------------------------------------------------------------------------------- the command
def plot_replay(result: Replay, path: str | Path, scenario: Scenario | None = None, title: str = "") -> None:
    from gcs.core.plots import plot_paths

    plot_paths(result.time, result.positions, result.targets, result.sysids, path, scenario=scenario,
               title=title or f"replay: {result.window} flight, {result.metrics['flight_time_s']:.1f} s")
