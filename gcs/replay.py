"""`gcs replay RUN.tlog`: a recorded flight read back through the ground station's own telemetry decoding.

The log is MAVProxy's / QGroundControl's .tlog (ours: :mod:`gcs.recording`; ``.tlog.gz`` is read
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
comes from :func:`gcs.metrics.table6`. A log with no offboard phase (a PX4 mission, a
manual flight) is sampled while any vehicle is armed, else over the whole log.

A truncated or corrupt log is read up to the first damage (a frame cut short, a byte that
starts no frame, a bad checksum, a timestamp that jumps): the replay says where (byte offset
and log time) and measures the part read.
"""

from __future__ import annotations

import json
import math
import struct
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4
from gcs.core.frames import vector_ned_to_enu
from gcs.core.scenario import GeodeticOrigin, Scenario, load_scenario
from gcs.core.settings import find_scenario
from gcs.link.connection import GCS_SYSID
from gcs.link.state import VehicleState
from gcs.metrics import Mission, table6

STEP = 0.01  # s: the executor samples its record every predictor step (cnn_lstm_stream: 10 ms)
MAX_BACKWARDS = 1.0  # s a timestamp may go back (two links' taps interleave by microseconds, never by seconds)
MAX_GAP = 3600.0  # s: a larger jump forwards is a corrupt timestamp, not a pause in the log
POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


@dataclass
class Damage:
    """Where a log stops being readable."""

    offset: int  # byte offset of the first unreadable record
    time: float | None  # s: log time of the last good record, from the log's start (None: nothing read)
    what: str
    unread_bytes: int

    def __str__(self) -> str:
        at = "before any good record" if self.time is None else f"{self.time:.3f} s into the log"
        return f"damaged at byte {self.offset} ({at}): {self.what}; {self.unread_bytes} bytes not read"


@dataclass
class Tlog:
    records: list  # (wall time s, pymavlink message), in log order
    size: int
    damage: Damage | None = None
    unknown: int = 0  # frames of message ids the common dialect does not know (skipped, not damage)
    offsets: list = field(default_factory=list)  # byte offset of each record in ``records``


def _read_bytes(path: Path) -> tuple[bytes, str | None]:
    """The log's bytes, and what is wrong with its compression if anything."""
    raw = path.read_bytes()
    if raw[:2] != b"\x1f\x8b":
        return raw, None
    # gzip: what decompresses is the log, up to the cut when the .gz itself is truncated or damaged
    d = zlib.decompressobj(16 + zlib.MAX_WBITS)
    try:
        data = d.decompress(raw)
    except zlib.error as exc:
        return b"", f"the .gz does not decompress ({exc})"
    return data, None if d.eof else "the .gz ends before its compressed stream does (truncated)"


def read_tlog(path: str | Path) -> Tlog:
    """Every frame of a .tlog up to its first damage."""
    data, packing = _read_bytes(Path(path))
    codec = mavlink.MAVLink(None)
    records, offsets, unknown, offset, n = [], [], 0, 0, len(data)
    first = last = None
    damage = None

    def stop(what: str) -> Damage:
        return Damage(offset, None if last is None else last - first, what, n - offset)

    while offset < n:
        if n - offset < 8 + 3:
            damage = stop("the log ends inside a record (truncated)")
            break
        (stamp,) = struct.unpack_from(">Q", data, offset)
        t = stamp / 1e6
        magic, length = data[offset + 8], data[offset + 9]
        if magic == mavlink.PROTOCOL_MARKER_V2:
            frame_len = 12 + length + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if data[offset + 10] & 1 else 0)
            header = 10
        elif magic == mavlink.PROTOCOL_MARKER_V1:
            frame_len, header = 8 + length, 6
        else:
            damage = stop(f"byte 0x{magic:02x} after the timestamp starts no MAVLink frame")
            break
        if offset + 8 + frame_len > n:
            damage = stop("the log ends inside a frame (truncated)")
            break
        if last is not None and not (last - MAX_BACKWARDS <= t <= last + MAX_GAP):
            damage = stop(f"timestamp {t:.6f} s jumps {t - last:+.3f} s from the previous record")
            break
        frame = bytearray(data[offset + 8:offset + 8 + frame_len])
        if magic == mavlink.PROTOCOL_MARKER_V2 and len(frame) >= header:
            msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        else:
            msg_id = frame[5]
        if msg_id not in mavlink.mavlink_map:
            unknown += 1  # another dialect's message: its checksum cannot be checked here, so it is skipped
        else:
            try:
                msg = codec.decode(frame)
            except Exception as exc:  # pymavlink raises MAVError, struct.error, ... on a bad frame
                damage = stop(f"frame does not decode ({exc})")
                break
            msg._timestamp = t
            records.append((t, msg))
            offsets.append(offset)
        if first is None:
            first = t
        last = t
        offset += 8 + frame_len
    if damage is None and packing is not None:  # the decompressed part ended on a record boundary
        damage = stop(packing + "; offsets count the decompressed log")
    elif damage is not None and packing is not None:
        damage.what += f"; {packing}, offsets count the decompressed log"
    return Tlog(records, len(data), damage, unknown, offsets)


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
    targets: np.ndarray | None  # (T, N, 3), None without setpoints in the log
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


def replay(log: Tlog | str | Path, scenario: Scenario | None = None, step: float = STEP,
           setpoint_period: float | None = None) -> Replay:
    """Read a flight back (see the module's docstring); ``scenario`` gives origin, formation and obstacles.

    ``setpoint_period``: the ground station's setpoint period (each setpoint is the plan half of it ahead);
    default: the median gap between a vehicle's setpoints in the log (give it for a log with setpoints decimated).
    """
    tlog = log if isinstance(log, Tlog) else read_tlog(log)
    warnings = [f"{tlog.damage}; the metrics are of the part before it"] if tlog.damage else []
    if tlog.unknown:
        warnings.append(f"{tlog.unknown} frames of message ids outside MAVLink's common set were skipped")
    records = tlog.records
    wanted = [v.sysid for v in scenario.formation.vehicles] if scenario is not None else None
    # who is a vehicle: a component-1 HEARTBEAT that is not a ground station's
    seen = sorted({m.get_srcSystem() for _, m in records if m.get_type() == "HEARTBEAT"
                   and m.type != mavlink.MAV_TYPE_GCS and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                   and m.get_srcSystem() != GCS_SYSID})
    sysids = wanted if wanted is not None else seen
    missing = [s for s in sysids if s not in seen]
    if missing:
        raise ValueError(f"vehicles {missing} of the scenario send no heartbeat in the log (it has {seen})")
    if not sysids:
        raise ValueError("no vehicle in the log: no HEARTBEAT from a vehicle's autopilot component")
    window, start, end = flight_window(records, sysids)
    period = median_setpoint_period(records, sysids) if setpoint_period is None else setpoint_period
    vehicles = {s: _Vehicle(VehicleState(s)) for s in sysids}
    origin = scenario.origin if scenario is not None else None
    times, positions, targets = [], [], []
    have_targets = False
    k = 0
    grid = start
    for t, msg in records:
        while grid <= t and grid <= end:
            row = _sample(vehicles, grid)
            if row is not None:
                times.append(grid)
                positions.append(row[0])
                targets.append(row[1])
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
    tgt = np.array(targets) if have_targets and all(r is not None for r in targets) else None
    metrics = _metrics(scenario, t, pos, tgt, step)
    return Replay(sysids, t - t[0], pos, tgt, float(t[0]), window, metrics, tlog.damage, len(records), warnings)


def _sample(vehicles: dict[int, _Vehicle], now: float):
    rows, aims = [], []
    for v in vehicles.values():
        if v.frame is None:
            return None
        state = v.state.world_state(v.frame, now)
        if state is None:
            return None
        rows.append(state[:3])
        aims.append(None if v.setpoint is None else v.setpoint.at_time(now))
    if any(a is None for a in aims):
        return np.array(rows), None
    return np.array(rows), np.array(aims)


def flight_window(records: list, sysids: list[int]) -> tuple[str, float, float]:
    """(how, start, end) in log time: the offboard flight if there is one (from the plan's first setpoint after the
    heartbeat that shows every vehicle in OFFBOARD, which holds before it, maybe at the formation's start points,
    to the station's next command to one of them, or to the first heartbeat out of OFFBOARD; from that heartbeat
    in a log without a moving setpoint), else while any vehicle is armed, else the whole log."""
    modes = dict.fromkeys(sysids)
    armed = dict.fromkeys(sysids, False)
    offboard_start = armed_start = armed_end = None
    setpoints: dict[int, tuple] = {}  # per vehicle after OFFBOARD: its last setpoint's position, when it moved there
    plan_start = None
    for t, m in records:
        src = m.get_srcSystem()
        kind = m.get_type()
        if (offboard_start is not None and plan_start is None and m.get_msgId() == POSITION_TARGET_LOCAL_NED
                and m.target_system in modes):
            here = (m.x, m.y, m.z)
            before, moved_at = setpoints.get(m.target_system, (here, None))
            if here != before and moved_at is not None:  # moving twice in a row: the plan (a hold moves once)
                plan_start = moved_at
            setpoints[m.target_system] = (here, t if here != before else None)
        if (kind == "HEARTBEAT" and src in modes and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                and m.type != mavlink.MAV_TYPE_GCS):
            modes[src] = px4.decode_mode(m.custom_mode)
            armed[src] = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if offboard_start is None and all(md == px4.OFFBOARD_MODE for md in modes.values()):
                offboard_start = t
            elif offboard_start is not None and modes[src] != px4.OFFBOARD_MODE:
                return "offboard", plan_start or offboard_start, t  # a vehicle left OFFBOARD (no station command)
            if any(armed.values()):
                armed_start = t if armed_start is None else armed_start
                armed_end = None
            elif armed_start is not None and armed_end is None:
                armed_end = t
        elif (offboard_start is not None and kind == "COMMAND_LONG" and src == GCS_SYSID
              and m.target_system in modes and _ends_flight(m)):
            return "offboard", plan_start or offboard_start, t  # the station's first command after OFFBOARD ends it
    last = records[-1][0] if records else 0.0
    if offboard_start is not None:
        return "offboard", plan_start or offboard_start, last
    if armed_start is not None:
        return "armed", armed_start, armed_end if armed_end is not None else last
    return "whole log", records[0][0] if records else 0.0, last


ENDING_COMMANDS = {mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                   mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_NAV_TAKEOFF}


def _ends_flight(m) -> bool:
    """A command that ends an offboard flight: a mode other than OFFBOARD, land, return, disarm, ... (a retried
    OFFBOARD request, or a stream-rate or message request, does not)."""
    if m.command == mavlink.MAV_CMD_DO_SET_MODE:
        return int(m.param2) != px4.MainMode.OFFBOARD
    return m.command in ENDING_COMMANDS


def median_setpoint_period(records: list, sysids: list[int]) -> float:
    """The median gap between one vehicle's setpoints (0 without setpoints)."""
    times: dict[int, list[float]] = {}
    for t, m in records:
        if m.get_msgId() == POSITION_TARGET_LOCAL_NED and m.get_srcSystem() == GCS_SYSID:
            times.setdefault(m.target_system, []).append(t)
    gaps = [np.diff(v) for s, v in times.items() if s in sysids and len(v) > 1]
    return float(np.median(np.concatenate(gaps))) if gaps else 0.0


def _metrics(scenario: Scenario | None, t: np.ndarray, pos: np.ndarray, targets: np.ndarray | None,
             step: float) -> dict:
    """Table 6 as the executor computes it (:func:`gcs.metrics.table6`), less what a log cannot know."""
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
    from gcs.plots import plot_paths

    plot_paths(result.time, result.positions, result.targets, result.sysids, path, scenario=scenario,
               title=title or f"replay: {result.window} flight, {result.metrics['flight_time_s']:.1f} s")


def replay_recording(folder: Path, step: float = STEP) -> tuple[Replay, Scenario]:
    """A recording's folder (``gcs record``, ``gcs campaign``) read back with its scenario: its .tlog where it kept
    one (a MAVLink flight's), else the trajectory it keeps (every vehicle's position and target at 20 Hz)."""
    from gcs.recordings import SAMPLE_RATE, load_recording

    rec = load_recording(folder)
    if "tlog" in rec.info:
        return replay(folder / rec.info["tlog"]["file"], rec.scenario, step,
                      rec.info["tlog"]["setpoint_period_s"]), rec.scenario
    positions, targets = rec.positions.astype(np.float64), rec.targets.astype(np.float64)
    metrics = _metrics(rec.scenario, rec.time, positions, targets, 1.0 / SAMPLE_RATE)
    return Replay([v.sysid for v in rec.scenario.formation.vehicles], rec.time, positions, targets, 0.0,
                  "recorded trajectory", metrics, None, 0, []), rec.scenario


def replay_command(args) -> int:
    scenario = load_scenario(find_scenario(args.scenario)) if args.scenario else None
    try:
        if args.tlog.is_dir():
            result, scenario = replay_recording(args.tlog, args.step)
        else:
            result = replay(args.tlog, scenario, args.step, args.setpoint_period)
    except (OSError, ValueError) as exc:
        print(f"error: {args.tlog}: {exc}", file=sys.stderr)
        return 2
    for w in result.warnings:
        print(f"warning: {args.tlog}: {w}", file=sys.stderr)
    m = result.metrics
    every = float(np.median(np.diff(result.time))) if len(result.time) > 1 else args.step
    print(f"{args.tlog}: vehicles {result.sysids}, " + (f"{result.messages} messages, " if result.messages else "")
          + f"{result.window} flight of {m['flight_time_s']:.2f} s ({len(result.time)} samples every "
          f"{every * 1e3:.3g} ms)")
    for key, value in m.items():
        if isinstance(value, float):
            print(f"  {key:<28} {value:.4f}" if math.isfinite(value) else f"  {key:<28} {value}")
        else:
            print(f"  {key:<28} {value}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result.summary(), indent=1))
    if args.plot:
        plot_replay(result, args.plot, scenario)
    return 1 if result.damage else 0


def add_commands(sub) -> None:
    p = sub.add_parser("replay", help="read a recorded .tlog back: paths, Table 6 metrics, damage",
                       description="Read a MAVLink telemetry log (ours or any PX4 .tlog; .tlog.gz too) through the "
                       "ground station's telemetry decoding, align the vehicles in time and in the world frame and "
                       "compute the Table 6 metrics of the flight. A damaged log is read up to the damage (exit 1).")
    p.add_argument("tlog", type=Path, help="a .tlog (.tlog.gz), or a recording's folder (gcs record, gcs campaign)")
    p.add_argument("--scenario", help="the mission's scenario (a file or a name): world origin, formation, target, "
                   "obstacles")
    p.add_argument("--json", type=Path, help="write the metrics and what was read here")
    p.add_argument("--plot", type=Path, help="plot the paths here (.png)")
    p.add_argument("--step", type=float, default=STEP, help="sampling step in s (default: the executor's %(default)s)")
    p.add_argument("--setpoint-period", type=float, help="s between the station's setpoints to one vehicle "
                   "(default: the median gap in the log; give it for a log whose setpoints were decimated)")
    p.set_defaults(func=replay_command)
