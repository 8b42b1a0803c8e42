"""A fleet of PX4-like vehicles: the fleet file's schema and one batched step of physics + MAVLink.

:class:`SimFleet` owns the batch (:class:`gcs.vehicle.simulation.Fleet`), one
:class:`~sim_bridge.px4.Autopilot`, :class:`~sim_bridge.endpoint.Endpoint` and stream
:class:`~sim_bridge.telemetry.Schedule` per vehicle. :meth:`SimFleet.step` advances one chunk
of simulated time (10 ms by default): read what arrived, run the commanders, fly the chunk
at 1 kHz with the references held, keep the vehicles on the ground, look for collisions,
send what is due. Pacing against the wall clock is the runner's business (``run.py``).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import frames
from gcs.core import px4 as protocol
from gcs.core.configfile import load_model
from gcs.core.geofence import FenceGeometry, FenceItem, Geofence
from gcs.core.scenario import GeodeticOrigin, Scenario, load_scenario
from gcs.core.vehicle_types import GRAVITY, load_vehicle_types
from gcs.vehicle.controller import ControllerState
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.params import P
from gcs.vehicle.simulation import Fleet
from sim_bridge import px4, telemetry
from sim_bridge.endpoint import Endpoint, MemoryTransport, SharedSocket, UdpTransport
from sim_bridge.faults import FaultConfig, LinkFaults
from sim_bridge.missions import MissionServer
from sim_bridge.response import GAINS, Px4Response

ma = mavlink
Port = Annotated[int, Field(ge=1024, le=65535)]
Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]
GROUND_CONTACT = 0.05  # m above the ground (and of reference above it) that counts as landed
LANDED_SPEED = 0.5  # m/s: faster than this at ground height is a touch-down still in progress
IDLE_THROTTLE = 0.1  # armed on the ground the motors idle (PX4's MPC_THR_MIN is 0.12)
BATTERY_HOVER_MINUTES = 20.0  # minutes of hover a full battery holds: the remaining share falls with throttle
Charge = Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)]  # % of a full battery
# how a vehicle follows its reference: the paper's sliding-mode tracker, or PX4's position controller (response.py)
Response = Literal["sliding_mode", "px4"]
# per_vehicle: each vehicle its own socket, sending to base_port + i (PX4 SITL's instances); shared: one socket for
# the fleet, every vehicle sending to base_port (a MAVLink router's one port)
Ports = Literal["per_vehicle", "shared"]
MESSAGE_IDS = {build.__name__.upper(): mid for mid, (build, _) in telemetry.STREAMS.items()}  # name -> msg id
MISSION_PROTOCOL = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                              "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL"})


class FleetConfigError(ValueError):
    """A fleet file that cannot be flown; the message names the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FleetVehicle(_Strict):
    sysid: Annotated[int, Field(ge=1, le=255)]
    type: Annotated[str, Field(min_length=1)]
    spawn: Annotated[list[Coordinate], Field(min_length=3, max_length=3)]  # world ENU, m; on the ground
    heading: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)] = 0.0  # deg from north, clockwise
    gcs_port: Port | None = None  # default: base_port + index
    faults: FaultConfig | None = None  # replaces the fleet's faults for this vehicle
    response: Response | None = None  # replaces the fleet's response for this vehicle
    battery: Charge | None = None  # % charge it starts with; default: the fleet's


class FleetConfig(_Strict):
    """A fleet file (``configs/fleets/*.yaml``)."""

    name: Annotated[str, Field(min_length=1, max_length=100)]
    scenario: Path | None = None  # origin, obstacles and (if ``vehicles`` is absent) the formation
    origin: GeodeticOrigin | None = None  # default: the scenario's, else PX4 SITL's default home
    host: str = "127.0.0.1"
    base_port: Port = 14540  # vehicle i sends to base_port + i (PX4 SITL's offboard/API link); shared: all to it
    ports: Ports = "per_vehicle"
    # vehicle i listens on listen_port + i (shared: the fleet's one socket on listen_port), where a station's udpout
    # link finds it (PX4 SITL: 14580 + i); default: a port the system picks
    listen_port: Port | None = None
    prearm_delay: Annotated[float, Field(ge=0, le=600, allow_inf_nan=False)] = 5.0  # s to pass pre-arm (SITL 4.5-7)
    chunk_ms: Annotated[int, Field(ge=1, le=50)] = 10  # simulated ms per batch step with held setpoints
    telemetry: dict[str, Annotated[float, Field(ge=0, le=1000, allow_inf_nan=False)]] = {}  # message -> Hz
    faults: FaultConfig = FaultConfig()
    signing_key: str | None = None  # 64 hex digits or a passphrase; then unsigned commands are rejected
    wind: Path | None = None  # disturbance file (configs/wind/*.yaml)
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0  # faults' random streams
    params: dict[str, float] = {}  # PX4 parameter defaults for every vehicle (e.g. COM_OBL_RC_ACT)
    # default: px4 for a type PX4 flies (its vehicle type has a px4 section), else the sliding-mode tracker
    response: Response | None = None
    battery: Charge = 100.0  # % charge every vehicle starts with (a vehicle's own battery replaces it)
    estimator_errors: bool = False  # PX4 SITL's estimator offsets and noise in what the vehicles report (docs/px4.md)
    vehicles: Annotated[list[FleetVehicle], Field(max_length=255)] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> FleetConfig:
        for name in self.telemetry:
            if name not in MESSAGE_IDS:
                raise ValueError(f"telemetry.{name}: unknown stream (known: {', '.join(MESSAGE_IDS)})")
        for name in self.params:
            if name not in px4.PARAMETERS:
                raise ValueError(f"params.{name}: unknown parameter")
        if self.vehicles is None and self.scenario is None:
            raise ValueError("vehicles: needed when no scenario gives the formation")
        seen: dict[int, int] = {}
        for k, v in enumerate(self.vehicles or []):
            if v.sysid in seen:
                raise ValueError(f"vehicles.{k}.sysid: {v.sysid} is already used by vehicles.{seen[v.sysid]}")
            seen[v.sysid] = k
        return self


def load_fleet(path: str | Path) -> tuple[FleetConfig, Scenario | None]:
    """Read a fleet file and the scenario it names (relative paths are relative to the fleet file)."""
    path = Path(path)
    config = load_model(path, FleetConfig, FleetConfigError)
    updates = {k: path.parent / getattr(config, k) for k in ("scenario", "wind")
               if getattr(config, k) is not None and not getattr(config, k).is_absolute()}
    config = config.model_copy(update=updates)
    scenario = None
    if config.scenario is not None:
        try:
            scenario = load_scenario(config.scenario)
        except (OSError, ValueError) as exc:
            raise FleetConfigError(f"{path}: scenario: {exc}") from exc
    if config.vehicles is None:
        starts = scenario.starts()
        vehicles = [FleetVehicle(sysid=v.sysid, type=v.type, spawn=list(starts[k]))
                    for k, v in enumerate(scenario.formation.vehicles)]
        config = config.model_copy(update={"vehicles": vehicles})
    return config, scenario


class SimFleet:
    """Every vehicle of a fleet, stepped as one batch; ``base_port`` overrides the file's.

    ``memory``: the name of an in-process hub (:mod:`gcs.core.wire`) every vehicle attaches to
    instead of its UDP port, for a ground station on ``memory:NAME`` in the same process.
    """

    def __init__(self, config: FleetConfig, scenario: Scenario | None = None, base_port: int | None = None,
                 memory: str | None = None):
        known = load_vehicle_types()
        vehicles = config.vehicles
        for k, v in enumerate(vehicles):
            if v.type not in known:
                raise FleetConfigError(f"vehicles.{k}.type: unknown vehicle type {v.type!r} "
                                       f"(known: {', '.join(sorted(known))})")
        self.config = config
        self.origin = config.origin or (scenario.origin if scenario else GeodeticOrigin())
        self.obstacles = scenario if scenario is not None and scenario.obstacles else None
        self.sysids = [v.sysid for v in vehicles]
        self.spawn = np.array([v.spawn for v in vehicles], dtype=np.float64)
        heading = np.radians([v.heading for v in vehicles])
        types = [known[v.type] for v in vehicles]
        disturbances = Disturbances.load(config.wind) if config.wind else None
        self.physics = Fleet(types, Fleet.hovering_at(self.spawn, frames.yaw_ned_to_enu(heading)), disturbances,
                             streams=self.sysids)
        self.hover_throttle = np.array([t.hover_throttle for t in types])
        self.radius = self.physics.params[:, P.ARM]  # m: a vehicle touches what is closer than its arm
        self.homes = telemetry.home_of(self.spawn, self.origin)
        self.estimator = (telemetry.EstimatorErrors(self.homes, config.seed, self.sysids) if config.estimator_errors
                          else None)
        if self.estimator is not None:
            self.homes = self.estimator.homes
        rates = {mid: hz for mid, (_, hz) in telemetry.STREAMS.items()}
        rates |= {MESSAGE_IDS[name]: hz for name, hz in config.telemetry.items()}
        key = protocol.signing_key(config.signing_key) if config.signing_key else None
        base = config.base_port if base_port is None else base_port
        shared = config.ports == "shared"
        for field, first in ({} if shared else {"base_port": base, "listen_port": config.listen_port}).items():
            if first is not None and first + len(vehicles) - 1 > 65535:
                raise FleetConfigError(f"{field}: {first} + {len(vehicles)} vehicles passes port 65535")
        self.shared = (SharedSocket(config.host, config.listen_port or 0) if shared and memory is None else None)
        self.autopilots, self.endpoints, self.schedules, self.missions = [], [], [], []
        for k, v in enumerate(vehicles):
            ap = px4.Autopilot(v.sysid, config.prearm_delay, home_alt=self.homes[k].alt / 1e3,
                               params={"SYS_AUTOSTART": types[k].autostart or 0} | dict(config.params),
                               fence_origin=self.spawn[k].copy())
            self.missions.append(MissionServer(lambda items, ap=ap: self._store_fence(ap, items)))
            faults = LinkFaults(v.faults or config.faults, seed=config.seed * 1000 + v.sysid)
            ap.params |= {"SIM_LOSS_PCT": faults.loss * 100, "SIM_LAT_MS": faults.latency * 1e3,
                          "SIM_JITTER_MS": faults.jitter * 1e3}
            gcs_port = v.gcs_port if v.gcs_port is not None else base + (0 if shared else k)
            if memory is not None:
                transport = MemoryTransport(memory)
            elif self.shared is not None:
                transport = self.shared.port(v.sysid, gcs_port)
            else:
                transport = UdpTransport(config.host, gcs_port,
                                         0 if config.listen_port is None else config.listen_port + k)
            self.autopilots.append(ap)
            self.endpoints.append(Endpoint(v.sysid, transport, faults, key=key))
            self.schedules.append(telemetry.Schedule(rates))
        n = len(vehicles)
        self.time_ms = 0
        self.on_ground = np.ones(n, dtype=bool)
        self.throttle = np.zeros((n, 4))
        self.battery = np.array([(config.battery if v.battery is None else v.battery) / 100.0 for v in vehicles])
        self.colliding = np.zeros(n, dtype=bool)
        self._text_ids = itertools.count(1)
        self.collisions = [0] * n
        self.setpoint_arrivals: list[list[float]] = [[] for _ in range(n)]  # wall times of accepted setpoints
        self.refs = [px4.Reference(np.zeros(3), np.zeros(3), np.zeros(3), float(h), False) for h in heading]
        by_type = ["px4" if t.px4 is not None else "sliding_mode" for t in types]
        responses = [v.response or config.response or d for v, d in zip(vehicles, by_type, strict=True)]
        self.px4_rows = np.flatnonzero(np.array(responses) == "px4")
        self.response = Px4Response(self.physics.params[self.px4_rows])
        # PX4's command already holds the airframe's velocity, tilt and thrust limits: the tracker that flies it
        # must not cut it again with the sliding-mode loop's own (tighter) limits
        self.physics.params[self.px4_rows, P.A_MAX] = 2.0 * GRAVITY
        self.physics.params[self.px4_rows, P.V_MAX] = 100.0
        for i in self.px4_rows:
            self.autopilots[i].hold_setpoints = True
        self.snap = self._snapshot()

    @property
    def size(self) -> int:
        return len(self.sysids)

    @property
    def now(self) -> float:
        return self.time_ms / 1e3

    def close(self) -> None:
        for ep in self.endpoints:
            ep.close()

    def counts(self) -> dict[str, int]:
        """Datagram and message counters summed over the fleet."""
        total: dict[str, int] = {}
        for ep in self.endpoints:
            for k, n in ep.counts.items():
                total[k] = total.get(k, 0) + n
        return total

    def setpoint_streams(self) -> dict[int, dict]:
        """Per sysid: how many setpoints the vehicle took and the gaps between their arrivals (ms).

        The vehicle's side of the ground station's setpoint stream: what a PX4 offboard
        failsafe (COM_OF_LOSS_T) and the position controller actually get.
        """
        out = {}
        for sysid, arrivals in zip(self.sysids, self.setpoint_arrivals, strict=True):
            gaps = 1e3 * np.diff(arrivals)
            out[sysid] = {"setpoints": len(arrivals)} | (
                {f"gap_{k}_ms": round(float(v), 2) for k, v in
                 (("p50", np.median(gaps)), ("p99", np.percentile(gaps, 99)), ("max", gaps.max()))}
                if gaps.size else {})
        return out

    # ---------------------------------------------------------------- one chunk
    def step(self) -> None:
        now = self.now
        for i, ep in enumerate(self.endpoints):
            if ep.faults.hung(now):
                ep.receive(now)  # what arrives while hung is read and thrown away, as a frozen process would lose it
                continue
            for msg in ep.receive(now):
                self._handle(i, msg, now)
        dt = self.config.chunk_ms / 1e3
        snap = self.snap
        for i, ap in enumerate(self.autopilots):
            self.refs[i] = ap.update(now, dt, snap.pos[i], snap.vel[i], float(snap.euler[i, 2]),
                                     bool(self.on_ground[i]))
        self._fly(self.config.chunk_ms)
        self.time_ms += self.config.chunk_ms
        self._collide()
        self.snap = self._snapshot()
        self._send_due()

    def _fly(self, steps: int) -> None:
        refs = self.refs
        ref_pos = np.array([r.pos for r in refs])  # in the frame the vehicle estimates itself in
        if self.estimator is not None:
            ref_pos -= self.estimator.offset
        pos = frames.VehicleFrame(self.spawn).to_world(ref_pos)
        vel = frames.vector_ned_to_enu(np.array([r.vel for r in refs]))
        acc = frames.vector_ned_to_enu(np.array([r.acc for r in refs]))
        yaw = frames.yaw_ned_to_enu(np.array([r.yaw for r in refs]))
        motors = np.array([r.motors for r in refs])
        ref_agl = pos[:, 2] - self.spawn[:, 2]
        pinned = self.on_ground & (~motors | (ref_agl <= GROUND_CONTACT))
        offset = None
        if np.any(~motors & ~self.on_ground):  # motors off in the air (a crash, a forced disarm): it falls
            offset = np.zeros((steps, self.size, 4))
            offset[:, ~motors] = -1.0
        t = (np.arange(steps) * 1e-3)[:, None, None]
        track_pos = pos[None] + t * vel[None]  # the reference moves on within the chunk
        track_vel, track_acc = np.repeat(vel[None], steps, axis=0), np.repeat(acc[None], steps, axis=0)
        if self.px4_rows.size:
            self._px4_track(ref_pos, t, track_pos, track_vel, track_acc, motors)
        chunk = self.physics.run(track_pos, track_vel, track_acc, np.repeat(yaw[None], steps, axis=0), offset)
        self.throttle = np.where(motors[:, None], chunk.throttle.mean(axis=0), 0.0)
        state = self.physics.state
        ground = self.spawn[:, 2]
        below = state[:, 2] < ground
        state[below, 2] = ground[below]
        state[below, 5] = np.maximum(state[below, 5], 0.0)
        speed = np.linalg.norm(state[:, 3:6], axis=1)
        touching = (state[:, 2] - ground < GROUND_CONTACT) & (speed < LANDED_SPEED) & (ref_agl <= GROUND_CONTACT)
        self.on_ground = pinned | touching | (~motors & below)
        rest = self.on_ground
        if np.any(rest):
            self._rest(rest, motors)
        self.battery = np.maximum(0.0, self.battery - self.throttle.mean(axis=1) / self.hover_throttle
                                  * (steps / 1e3) / (BATTERY_HOVER_MINUTES * 60.0))

    def _px4_track(self, ref_pos: np.ndarray, t: np.ndarray, track_pos: np.ndarray, track_vel: np.ndarray,
                   track_acc: np.ndarray, motors: np.ndarray) -> None:
        """For the vehicles PX4's position controller flies: the chunk's track is the acceleration it commands,
        held from the measured state (a constant-acceleration arc that the tracker flies)."""
        rows = self.px4_rows
        state = self.physics.state[rows]
        refs = [self.refs[i] for i in rows]
        gains = {name: np.array([self.autopilots[i].params[name] for i in rows]) for name in GAINS}
        idle = ~motors[rows] | self.on_ground[rows]
        self.response.reset(idle, gains["MPC_THR_HOVER"])
        acc = self.response.accelerate(gains, ref_pos[rows], np.array([r.vel for r in refs]),
                                       np.array([r.acc for r in refs]), frames.VehicleFrame(self.spawn[rows])
                                       .to_local(state[:, :3]), frames.vector_enu_to_ned(state[:, 3:6]),
                                       self.config.chunk_ms / 1e3)
        acc = frames.vector_ned_to_enu(acc)
        fly = rows[~idle]  # on the ground the usual reference lifts it off; PX4's loop takes over in the air
        a, p, v = acc[~idle][None], state[~idle, :3][None], state[~idle, 3:6][None]
        track_pos[:, fly] = p + t * v + 0.5 * t * t * a
        track_vel[:, fly] = v + t * a
        track_acc[:, fly] = a

    def _rest(self, rest: np.ndarray, motors: np.ndarray) -> None:
        """Vehicles on the ground stand still, level, where they are; their controller restarts at rest."""
        state = self.physics.state
        state[rest, 2] = self.spawn[rest, 2]
        state[rest, 3:8] = 0.0
        state[rest, 9:12] = 0.0
        c = self.physics.controller
        fresh = ControllerState.at_rest(state[rest], self.physics.params[rest], self.physics.centres[rest])
        c.observer_rate[rest] = fresh.observer_rate
        c.observer_weights[rest] = fresh.observer_weights
        c.command_filter[rest] = fresh.command_filter
        c.applied_speed[rest] = fresh.applied_speed
        self.throttle[rest] = np.where(motors[rest, None], IDLE_THROTTLE, 0.0)

    def _collide(self) -> None:
        if self.obstacles is None:
            return
        pos = self.physics.state[:, :3]
        hit = self.obstacles.clearance(pos) < self.radius
        for i in np.flatnonzero(hit & ~self.colliding):
            self.collisions[i] += 1
            ap = self.autopilots[i]
            p = pos[i]
            ap.say(ma.MAV_SEVERITY_EMERGENCY, f"Collision with an obstacle at {p[0]:.1f} {p[1]:.1f} {p[2]:.1f}",
                   event=False)
            self.physics.state[i, 3:6] = 0.0  # an inelastic hit: the airframe stops at the obstacle ...
            if ap.armed:
                ap.disarm("collision")  # ... its motors stop and it falls
        self.colliding = hit

    def _snapshot(self) -> telemetry.Snapshot:
        snap = telemetry.snapshot(self.time_ms, self.physics.state, self.spawn, self.origin, self.throttle,
                                  self.battery)
        if self.estimator is not None:
            self.estimator.apply(snap)
        return snap

    def _view(self, i: int) -> telemetry.View:
        return telemetry.View(self.snap, i, self.autopilots[i], self.refs[i], self.homes[i])

    def _send_due(self) -> None:
        now, now_us = self.now, self.time_ms * 1000
        for i, ep in enumerate(self.endpoints):
            if ep.faults.hung(now):
                continue
            self._say(i)
            for msg in self.missions[i].update(ep.mav, now):
                ep.send(msg, now)
            view = self._view(i)
            for mid in self.schedules[i].due(now_us):
                ep.send(telemetry.STREAMS[mid][0](ep.mav, view), now)
            ep.flush(now)

    def _say(self, i: int) -> None:
        ap, ep = self.autopilots[i], self.endpoints[i]
        for severity, text in ap.outbox:
            for msg in telemetry.statustexts(ep.mav, severity, text, self._text_ids):
                ep.send(msg, self.now)
        ap.outbox.clear()

    # ---------------------------------------------------------------- what arrives
    def _for_me(self, i: int, msg) -> bool:
        return (msg.target_system in (0, self.sysids[i])
                and getattr(msg, "target_component", 0) in (0, ma.MAV_COMP_ID_AUTOPILOT1))

    def _handle(self, i: int, msg, now: float) -> None:
        kind = msg.get_type()
        ap, ep = self.autopilots[i], self.endpoints[i]
        if kind == "HEARTBEAT":
            if msg.type == ma.MAV_TYPE_GCS:
                ap.gcs_heartbeat(now)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_me(i, msg):
                self._command(i, msg, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_me(i, msg):
                sp = self._setpoint(i, msg)
                if sp is None or not ap.offer_setpoint(sp, now):
                    ep.counts["setpoints_rejected"] += 1
                else:
                    self.setpoint_arrivals[i].append(msg._timestamp)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if self._for_me(i, msg):
                self._param(i, msg, now)
        elif kind in MISSION_PROTOCOL:
            if self._for_me(i, msg):
                for answer in self.missions[i].handle(ep.mav, msg, now):
                    ep.send(answer, now)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            ep.send(ep.mav.timesync_encode(self.time_ms * 1_000_000, msg.ts1), now)
        self._say(i)

    def _setpoint(self, i: int, msg) -> px4.Setpoint | None:
        """The setpoint in local NED with NaN for ignored fields; None for a frame PX4 would not take."""
        mask = msg.type_mask

        def part(bit: int, values) -> np.ndarray:
            return np.full(3, np.nan) if mask & bit == bit else np.array(values, dtype=np.float64)

        pos = part(protocol.POSITION_IGNORE, (msg.x, msg.y, msg.z))
        vel = part(protocol.VELOCITY_IGNORE, (msg.vx, msg.vy, msg.vz))
        acc = part(protocol.ACCELERATION_IGNORE, (msg.afx, msg.afy, msg.afz))
        if msg.coordinate_frame == ma.MAV_FRAME_BODY_NED:
            if not np.all(np.isnan(pos)):
                return None
            yaw = float(self.snap.euler[i, 2])
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            vel, acc = rot @ vel, rot @ acc
        elif msg.coordinate_frame != ma.MAV_FRAME_LOCAL_NED:
            return None
        yaw = math.nan if mask & ma.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
        yaw_rate = math.nan if mask & ma.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
        if not all(math.isfinite(x) or math.isnan(x) for x in (*pos, *vel, *acc, yaw, yaw_rate)):
            return None
        return px4.Setpoint(pos, vel, acc, yaw, yaw_rate, mask)

    def _command(self, i: int, msg, now: float) -> None:
        ap, ep, schedule = self.autopilots[i], self.endpoints[i], self.schedules[i]
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        cmd, reply = msg.command, None
        if cmd in (ma.MAV_CMD_REQUEST_MESSAGE, ma.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = ma.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == ma.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else int(p[0])
            known = mid in telemetry.STREAMS
            result = ma.MAV_RESULT_ACCEPTED if known else ma.MAV_RESULT_DENIED
            reply = telemetry.STREAMS[mid][0](ep.mav, self._view(i)) if known else None
        elif cmd == ma.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if mid in telemetry.STREAMS:
                schedule.set(mid, int(p[1]), self.time_ms * 1000)
                result = ma.MAV_RESULT_ACCEPTED
            else:
                result = ma.MAV_RESULT_FAILED  # SITL's answer for a message it does not stream
        elif cmd == ma.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = ma.MAV_RESULT_ACCEPTED
            reply = ep.mav.message_interval_encode(int(p[0]), schedule.get(int(p[0])))
        else:
            result = ap.command(cmd, p, now)
        ack = ep.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        for _ in range(2 if cmd == ma.MAV_CMD_DO_SET_MODE else 1):  # PX4 answers every DO_SET_MODE twice
            ep.send(ack, now)
        if reply is not None:
            ep.send(reply, now)

    def _store_fence(self, ap: px4.Autopilot, items: list[FenceItem]) -> int:
        """An uploaded fence into the autopilot's geometry, about the fleet's origin; one it cannot enforce (what a
        :class:`Geofence` cannot hold) refused with MAV_MISSION_ERROR."""
        if not items:
            ap.fence = None
            return ma.MAV_MISSION_ACCEPTED
        try:
            ap.fence = FenceGeometry(Geofence.from_items(items, self.origin))
        except ValueError:
            return ma.MAV_MISSION_ERROR
        return ma.MAV_MISSION_ACCEPTED

    def _param(self, i: int, msg, now: float) -> None:
        ap, ep = self.autopilots[i], self.endpoints[i]
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            names = px4.PARAM_NAMES
        else:
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            index = getattr(msg, "param_index", -1)
            if kind == "PARAM_REQUEST_READ" and index >= 0:
                name = px4.PARAM_NAMES[index] if index < len(px4.PARAM_NAMES) else None
            if name not in px4.PARAMETERS:
                return  # PX4 does not answer a name it does not have
            if kind == "PARAM_SET":
                is_int = px4.PARAMETERS[name][1]
                value = protocol.decode_param(msg.param_value, is_int)
                if not math.isfinite(value):
                    return
                ap.params[name] = value
                ep.faults.apply(name, value, now)
            names = [name]
        for name in names:
            is_int = px4.PARAMETERS[name][1]
            ep.send(ep.mav.param_value_encode(name.encode(), protocol.encode_param(ap.params[name], is_int),
                                              protocol.param_type(is_int),
                                              len(px4.PARAM_NAMES), px4.PARAM_NAMES.index(name)), now)
