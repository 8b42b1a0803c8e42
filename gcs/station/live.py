"""What the operator console draws, built from the station's vehicles and the missions' snapshots
(:class:`gcs.mission.snapshot.MissionSnapshot`), never from an executor.

- :func:`scene`: the static picture of one mission (map bounds, obstacles, target, formation), sent once.
- :class:`LiveMission`: one mission as its snapshots told it: the latest snapshot, and the growing series the
  console plots (flown trails thinned to TRAIL_PERIOD with the formation and tracking errors, J1-J4 and the
  planning-cycle time per cycle), gathered once for every console.
- :func:`vehicle_views`: every vehicle of :func:`fleet` in the world frame (ENU, m) with its heading, tracking
  error, link figures, signing, clearances (:func:`clearances`) and whether it is lost
  (:func:`gcs.mission.watch.lost`), for the live map and the fleet table.
- :class:`LiveFeed`: per WebSocket connection, each live mission's current picture (leader, the planned segment
  of the latest cycle) and only what is new since its last frame of the growing series, so a frame stays small
  at 10+ Hz. All plain JSON-ready dicts.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from gcs.core import clock, px4
from gcs.core.frames import VehicleFrame, yaw_ned_to_enu
from gcs.core.metrics import FORMATION_TOLERANCE, json_safe, pairwise_distance_error
from gcs.core.scenario import GeodeticOrigin, Scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.link.state import VehicleState
from gcs.mission.snapshot import MissionSnapshot, State
from gcs.mission.watch import lost

TRAIL_PERIOD = 0.1  # s between trail and formation-error samples sent to the console
SEGMENT_POINTS = 11  # points of the current 100-point planned segment sent (ends included)
BUDGET_S = 0.1  # the planner's real-time budget per cycle


def _r(a, nd: int = 2) -> list:
    """Rounded, as JSON lists; NaN (a vehicle that left its mission's formation) as null, which JSON can carry."""
    return json_safe(np.round(np.asarray(a, dtype=np.float64), nd).tolist())


# ---------------------------------------------------------------------------------------------- the static scene
def scene(scenario: Scenario, lift: float = 0.0) -> dict[str, Any]:
    """Map, obstacles, target and formation of a mission, in the world frame the live positions use.

    ``lift``: the take-off height the executor adds to the whole plan (the paper's scenarios start at z = 0).
    """
    obstacles = []
    for ob in scenario.obstacles:
        if ob.kind == "cylinder":
            obstacles.append({"kind": "cylinder", "center": list(ob.center), "radius": ob.radius,
                              "bottom": ob.bottom, "top": ob.top})
        else:
            obstacles.append({"kind": "box", "min": list(ob.min), "max": list(ob.max)})
    f = scenario.formation
    return {
        "name": scenario.name, "description": scenario.description,
        "map": {"min": list(scenario.map.min), "max": list(scenario.map.max)},
        "obstacles": obstacles, "safety_distance": scenario.safety_distance,
        "geofence": None if scenario.fence is None else _fence(scenario.fence.fence),
        "target": list(scenario.target), "leader_start": list(f.leader_start), "lift": round(lift, 3),
        "vehicles": [{"sysid": v.sysid, "type": v.type, "offset": list(v.offset)} for v in f.vehicles],
        "formation_tolerance_m": FORMATION_TOLERANCE, "cycle_budget_ms": BUDGET_S * 1e3,
    }


def _fence(fence) -> dict[str, Any]:
    """The geofence in local metres, as the live positions are."""
    return {"inclusion": fence.inclusion, "action": fence.action,
            "exclusions": [z.model_dump() for z in fence.exclusions],
            "min_altitude": fence.min_altitude, "max_altitude": fence.max_altitude}


# ---------------------------------------------------------------------------------------------- the vehicles
def _world(state, origin: GeodeticOrigin, frame, now: float) -> tuple[list | None, float | None]:
    """World ENU position and heading (rad, ENU: 0 east, counter-clockwise) of one vehicle, or Nones."""
    if state.position_ned is None:
        return None, None
    yaw = None if state.attitude is None else float(yaw_ned_to_enu(state.attitude[2]))
    if frame is None:
        frame = state.frame(origin)
    if frame is None:  # no home or origin yet: its local frame, as the best there is
        return _r(VehicleFrame(np.zeros(3)).to_world(state.position_ned)), yaw
    if state.attitude is not None:
        row = state.world_state(frame, now)
        return _r(row[:3]), float(row[8])
    return _r(frame.to_world(state.position_ned)), yaw


def fleet(station) -> list[tuple[VehicleState, dict]]:
    """Every vehicle the station knows of, by sysid, with its signing (:meth:`GroundStation.signing`): each one
    heard, and each one only a link's signing dropped messages of, as a state of nothing heard."""
    heard = [(v.state, station.signing(sysid)) for sysid, v in station.vehicles.items()]
    return sorted(heard + [(VehicleState(sysid), station.signing(sysid)) for sysid in station.rejected_unheard()],
                  key=lambda pair: pair[0].sysid)


def vehicle_summary(state, signing: dict, now: float, lost_timeout: float) -> dict[str, Any]:
    """What the API shows of a vehicle: its state's summary, whether it is connected (not lost), its signing."""
    return {"sysid": state.sysid, "connected": lost(state, now, lost_timeout) is None} | state.summary(now) | {
        "signing": signing}


class LiveMission:
    """One mission as its snapshots told it (:meth:`add` each as it is published)."""

    def __init__(self, snapshot: MissionSnapshot):
        self.snapshot = snapshot
        self.costs: list = []  # per cycle: J1..J4
        self.cycle_ms: list = []
        self.leader_ends: list = []  # per cycle: where its leader segment ends
        self.t: list = []  # per trail sample: s from the flight's first sample
        self.trails: list = []  # (N, 3) positions
        self.formation_error: list = []  # m: the worst pair's distance error
        self.tracking_error: list = []  # m: the worst vehicle's distance from its planned point
        self._t0: float | None = None
        self._next_t = -math.inf

    def add(self, snapshot: MissionSnapshot) -> None:
        self.snapshot = snapshot
        c = snapshot.cycles
        self.costs += _r(c.costs, 4)
        self.cycle_ms += [round(s * 1e3, 2) for s in c.seconds.tolist()]
        self.leader_ends += _r(c.leader_ends)
        s = snapshot.samples
        picks = []
        for k, t in enumerate(s.time.tolist()):
            self._t0 = t if self._t0 is None else self._t0
            if t - self._t0 >= self._next_t - 1e-6:
                picks.append(k)
                self._next_t = t - self._t0 + TRAIL_PERIOD
        if picks:
            pos, tgt = s.positions[picks], s.targets[picks]
            # the vehicles still in the formation (those that left are NaN)
            pair = np.fmax.reduce(pairwise_distance_error(pos, tgt), axis=1) if pos.shape[1] > 1 else \
                np.zeros(len(picks))
            self.t += _r(s.time[picks] - self._t0, 2)
            self.trails += _r(pos)
            self.formation_error += _r(pair, 3)
            self.tracking_error += _r(np.fmax.reduce(np.linalg.norm(pos - tgt, axis=-1), axis=1), 3)


def clearances(points: np.ndarray, scenarios: list[Scenario | None]) -> tuple[list, list]:
    """Per point (N, 3), m: the distance to the nearest obstacle of its scenario (None without a scenario or
    obstacles) and to the nearest other point (None when it is alone); a row of NaN is a point not known."""
    known = np.flatnonzero(~np.isnan(points).any(axis=1))
    obstacle: list[float | None] = [None] * len(points)
    nearest: list[float | None] = [None] * len(points)
    for scenario in {id(s): s for s in scenarios if s is not None and s.obstacles}.values():
        ks = [k for k in known if scenarios[k] is scenario]
        for k, gap in zip(ks, scenario.obstacle_clearance(points[ks]).tolist(), strict=True):
            obstacle[k] = round(gap, 2)
    if len(known) > 1:
        p = points[known]
        gaps = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        for k, gap in zip(known, gaps.min(axis=1).tolist(), strict=True):
            nearest[k] = round(gap, 2)
    return obstacle, nearest


@functools.cache
def _types_by_airframe() -> dict[int, str]:
    by: dict[int, list[str]] = {}
    for name, vtype in load_vehicle_types().items():
        if vtype.autostart is not None:
            by.setdefault(vtype.autostart, []).append(name)
    return {airframe: names[0] for airframe, names in by.items() if len(names) == 1}


def airframe_type(airframe: int | None) -> str | None:
    """The vehicle type of an airframe (SYS_AUTOSTART, which the station reads from every vehicle it meets): the
    type of a vehicle in no mission; None where no known type, or more than one, has that airframe."""
    return None if airframe is None else _types_by_airframe().get(int(airframe))


def vehicle_views(station, views: dict[str, LiveMission], lost_timeout: float,
                  scenario: Scenario | None = None) -> list[dict[str, Any]]:
    """Every heard vehicle: world position and heading, type, clearances, and tracking error when in a live mission.

    A vehicle of a mission uses that mission's frame (its origin against the scenario's geodetic origin) and
    obstacles; any other uses ``scenario``'s (the latest mission's; without one, PX4 SITL's default home and no
    obstacles).
    """
    now = clock.now()
    origin = scenario.origin if scenario is not None else GeodeticOrigin()
    owner: dict[int, tuple] = {}
    for mid, view in views.items():  # later missions win: the newest is the one flying
        s = view.snapshot
        for k, v in enumerate(s.scenario.formation.vehicles):
            owner[v.sysid] = (mid, s, k, None if s.frames is None else s.frames[k], v.type)
    out, scenarios = [], []
    for st, signing in fleet(station):
        sysid = st.sysid
        mid, s, k, frame, vtype = owner.get(sysid, (None, None, None, None, None))
        vtype = vtype or airframe_type(st.params.get("SYS_AUTOSTART", (None,))[0])
        scenarios.append(s.scenario if s is not None else scenario)
        pos, yaw = _world(st, scenarios[-1].origin if scenarios[-1] is not None else origin, frame, now)
        age = st.heartbeat_age(now)
        q = st.quality
        seen = q.received + q.dropped
        error = None
        if s is not None and pos is not None and s.state == State.FLYING and s.segment is not None:
            error = json_safe(round(float(np.linalg.norm(np.asarray(pos) - s.segment.at(now)[k])), 3))
        out.append({
            "sysid": sysid, "type": vtype, "mission": mid, "pos": pos,
            "yaw": None if yaw is None else round(yaw, 3),
            "lost": lost(st, now, lost_timeout) is not None,
            "heartbeat_age_s": None if not math.isfinite(age) else round(age, 2),
            "armed": st.armed, "mode": st.mode_name, "landed": px4.LANDED_NAMES.get(st.landed_state, "?"),
            "status": px4.STATE_NAMES.get(st.system_status, "?"),
            "battery_pct": st.battery_remaining, "battery_v": st.battery_voltage,
            "tracking_error_m": error,
            "packet_loss": None if seen == 0 else round(q.dropped / seen, 4),
            "received": q.received, "corrupt": q.corrupt, "bad_input": dict(q.bad), "spoofed": q.spoofed,
            "link_bytes_s": {"received": q.received_bytes_s, "sent": q.sent_bytes_s, "capacity": q.capacity},
            "link_warning": q.link_warning, "signing": signing,
        })
    points = np.array([v["pos"] if v["pos"] is not None else [np.nan] * 3 for v in out]).reshape(-1, 3)
    for v, obstacle, vehicle in zip(out, *clearances(points, scenarios), strict=True):
        v["clearance_m"], v["nearest_vehicle_m"] = obstacle, vehicle
    return out


# ---------------------------------------------------------------------------------------------- live missions
class LiveFeed:
    """One console connection's view of the live missions: the whole history on the first frame, then only
    what is new. ``frame(views)`` -> list of per-mission dicts."""

    def __init__(self):
        self.cursor: dict[str, dict] = {}

    def frame(self, views: dict[str, LiveMission]) -> list[dict[str, Any]]:
        return [self.mission(mid, view) for mid, view in views.items()]

    def mission(self, mid: str, view: LiveMission) -> dict[str, Any]:
        c = self.cursor.setdefault(mid, {"sample": 0, "cycle": 0})
        s = view.snapshot
        out: dict[str, Any] = {"id": mid, "state": s.state.value, "reason": s.reason,
                               "progress": s.progress.as_dict(), "reset": c["cycle"] == 0 and c["sample"] == 0}
        if c.get("scene_lift") != s.lift:
            c["scene_lift"] = s.lift
            out["scene"] = scene(s.scenario, s.lift)
        n_cycles = len(view.costs)  # the growing per-cycle series: J1..J4 and the cycle time
        if n_cycles > c["cycle"]:
            ks = slice(c["cycle"], n_cycles)
            out["cycles"] = {"first": c["cycle"], "costs": view.costs[ks], "cycle_ms": view.cycle_ms[ks],
                             "leader": view.leader_ends[ks]}
            c["cycle"] = n_cycles
        n = len(view.t)  # the growing per-sample series: trails and the formation and tracking errors
        if n > c["sample"]:
            ks = slice(c["sample"], n)
            out["samples"] = {"t": view.t[ks], "pos": view.trails[ks], "formation_error_m": view.formation_error[ks],
                              "tracking_error_m": view.tracking_error[ks]}
            c["sample"] = n
        if s.segment is not None:  # the current picture: the leader's planned segment and every vehicle's
            seg = s.segment
            idx = np.linspace(0, len(seg.leader) - 1, SEGMENT_POINTS).round().astype(int)
            out["leader"] = _r(seg.leader[-1])
            out["segment"] = {"leader": _r(seg.leader[idx]),
                              "vehicles": _r(np.swapaxes(seg.vehicles[idx], 0, 1))}
        return out
