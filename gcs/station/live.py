"""What the operator console draws, built from the station and the missions' executors (read, never changed).

Three pieces, all plain JSON-ready dicts:

- :func:`scene`: the static picture of one mission (map bounds, obstacles, target, formation), sent once.
- :func:`vehicle_views`: every heard vehicle in the world frame (ENU, m) with its heading, tracking error and
  link figures, for the live map and the per-vehicle panel.
- :class:`LiveFeed`: per WebSocket connection, each live mission's current picture (leader, the planned segment
  of the current cycle) and only what is new since the last frame of the growing series (flown trails, J1-J4
  and planning-cycle time per cycle, formation distance error over time), so a frame stays small at 10+ Hz.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.core import clock
from gcs.core.frames import VehicleFrame, yaw_ned_to_enu
from gcs.core.metrics import FORMATION_TOLERANCE, pairwise_distance_error
from gcs.core.scenario import GeodeticOrigin, Scenario

TRAIL_PERIOD = 0.1  # s between trail and formation-error samples sent to the console
SEGMENT_POINTS = 11  # points of the current 100-point planned segment sent (ends included)
LOST_AFTER = 3.0  # s without a heartbeat: the vehicle is shown lost (the summary's "connected" uses the same)
BUDGET_S = 0.1  # the planner's real-time budget per cycle


def _r(a, nd: int = 2) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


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
        "target": list(scenario.target), "leader_start": list(f.leader_start), "lift": round(lift, 3),
        "vehicles": [{"sysid": v.sysid, "type": v.type, "offset": list(v.offset)} for v in f.vehicles],
        "formation_tolerance_m": FORMATION_TOLERANCE, "cycle_budget_ms": BUDGET_S * 1e3,
    }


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


def vehicle_views(station, executors: dict, origin: GeodeticOrigin | None = None) -> list[dict[str, Any]]:
    """Every heard vehicle: world position and heading, type and tracking error when in a live mission.

    A vehicle of a mission uses that mission's frame (its origin against the scenario's geodetic origin);
    any other uses ``origin`` (the latest mission's, else PX4 SITL's default home).
    """
    now = clock.now()
    origin = origin or GeodeticOrigin()
    owner: dict[int, tuple] = {}
    for mid, ex in executors.items():  # later missions win: the newest is the one flying
        frames = getattr(ex, "frames", None)
        for k, v in enumerate(ex.scenario.formation.vehicles):
            owner[v.sysid] = (mid, ex, k, None if frames is None else frames[k], v.type)
    out = []
    for sysid, vehicle in sorted(station.vehicles.items()):
        st = vehicle.state
        mid, ex, k, frame, vtype = owner.get(sysid, (None, None, None, None, None))
        pos, yaw = _world(st, ex.scenario.origin if ex is not None else origin, frame, now)
        age = st.heartbeat_age(now)
        q = st.quality
        seen = q.received + q.dropped
        error = None
        if ex is not None and pos is not None and ex.state.value == "flying":
            point = ex.track.sample(now)
            if point is not None:
                error = round(float(np.linalg.norm(np.asarray(pos) - point[0][k])), 3)
        out.append({
            "sysid": sysid, "type": vtype, "mission": mid, "pos": pos,
            "yaw": None if yaw is None else round(yaw, 3),
            "lost": not math.isfinite(age) or age >= LOST_AFTER,
            "heartbeat_age_s": None if not math.isfinite(age) else round(age, 2),
            "armed": st.armed, "mode": st.mode_name, "landed": _landed(st.landed_state),
            "battery_pct": st.battery_remaining, "battery_v": st.battery_voltage,
            "tracking_error_m": error,
            "packet_loss": None if seen == 0 else round(q.dropped / seen, 4),
            "received": q.received, "corrupt": q.corrupt,
        })
    return out


def _landed(code: int) -> str:
    from gcs.link.state import LANDED_NAMES
    return LANDED_NAMES.get(code, "?")


# ---------------------------------------------------------------------------------------------- live missions
class LiveFeed:
    """One console connection's view of the live missions: the whole history on the first frame, then only
    what is new. ``frame(executors)`` -> list of per-mission dicts."""

    def __init__(self):
        self.cursor: dict[str, dict[str, int]] = {}

    def frame(self, executors: dict) -> list[dict[str, Any]]:
        return [self.mission(mid, ex) for mid, ex in executors.items()]

    def mission(self, mid: str, ex) -> dict[str, Any]:
        c = self.cursor.setdefault(mid, {"sample": 0, "cycle": 0, "next_t": -math.inf})
        r = ex.record
        out: dict[str, Any] = {"id": mid, "state": ex.state.value, "reason": ex.reason,
                               "progress": ex.progress.as_dict(), "reset": c["cycle"] == 0 and c["sample"] == 0}
        if c.get("scene_lift") != getattr(ex, "lift", 0.0):
            c["scene_lift"] = getattr(ex, "lift", 0.0)
            out["scene"] = scene(ex.scenario, c["scene_lift"])
        # growing per-cycle series: J1..J4 and the cycle time
        n_cycles = min(len(r.costs), len(r.leader))
        if n_cycles > c["cycle"]:
            times = r.cycle_seconds
            ks = range(c["cycle"], n_cycles)
            out["cycles"] = {"first": c["cycle"],
                             "costs": [_r(r.costs[k], 4) for k in ks],
                             "cycle_ms": [round(times[k] * 1e3, 2) if k < len(times) else None for k in ks],
                             "leader": [_r(r.leader[k][-1]) for k in ks]}
            c["cycle"] = n_cycles
        # growing per-sample series: trails and the formation distance error, thinned to TRAIL_PERIOD
        n = min(len(r.time), len(r.state), len(r.targets))
        if n > c["sample"] and n:
            t0 = r.time[0]
            picks = []
            for k in range(c["sample"], n):
                if r.time[k] - t0 >= c["next_t"] - 1e-6:
                    picks.append(k)
                    c["next_t"] = r.time[k] - t0 + TRAIL_PERIOD
            if picks:
                pos = np.array([r.state[k][:, :3] for k in picks])
                tgt = np.array([r.targets[k] for k in picks])
                pair = pairwise_distance_error(pos, tgt).max(axis=1) if pos.shape[1] > 1 else np.zeros(len(picks))
                out["samples"] = {"t": _r([r.time[k] - t0 for k in picks], 2), "pos": _r(pos),
                                  "formation_error_m": _r(pair, 3),
                                  "tracking_error_m": _r(np.linalg.norm(pos - tgt, axis=-1).max(axis=1), 3)}
            c["sample"] = n
        # the current picture: the leader's planned segment and every vehicle's, of the latest cycle
        if r.leader:
            seg = np.asarray(r.leader[-1])
            idx = np.linspace(0, len(seg) - 1, SEGMENT_POINTS).round().astype(int)
            out["leader"] = _r(seg[-1])
            out["segment"] = {"leader": _r(seg[idx])}
            targets = ex.track.latest
            if targets is not None:
                out["segment"]["vehicles"] = _r(np.swapaxes(np.asarray(targets)[idx], 0, 1))
        return out
