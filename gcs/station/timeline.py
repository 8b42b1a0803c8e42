"""A recording as a timeline the console scrubs: every vehicle's flown and planned position, its mode and state,
the formation error and the mission's events, on one clock.

The positions are :func:`gcs.link.replay.replay`'s over the whole log (the station's own telemetry decoding, each
position extrapolated from its last LOCAL_POSITION_NED to the sample's time), in the world frame (ENU, m) of the
mission's origin, or, for a log with no mission, of the local origin of the first vehicle whose home the log gives;
sampled every ``1 / RATE`` s, coarser for a log so long that its samples would pass MAX_POINTS. The planned position
is the setpoint the ground station streamed to the vehicle, where one was live; the formation error is the worst
pair's distance error against the planned positions (:func:`gcs.core.metrics.pairwise_distance_error`, as the live
view plots it).

The events come from the .tlog alone: a mode change, arming and disarming (take-off and landing are the change to
PX4's Takeoff and Land modes), a STATUSTEXT that names a failsafe, and a heartbeat that stops for ``lost_timeout``
(loss, and heard again). A mission recorded by this station has its operational log beside it (``mission.log``,
:mod:`gcs.station.oplog`), whose judgements replace what the .tlog can only guess: its losses (the station's own, at
the same timeout), the formation's reshaping as vehicles leave or join, pause, resume and the mission's states.
"""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4
from gcs.core.metrics import json_safe, pairwise_distance_error
from gcs.core.scenario import Scenario, parse_scenario
from gcs.link.replay import replay, vehicle_sysids
from gcs.logs.tlog import Tlog, TlogTooLargeError, parse_tlog, read_tlog

RATE = 10.0  # Hz: the console's own telemetry is 15 Hz; a replay is read by eye, and 10 Hz keeps a long log small
MAX_POINTS = 200_000  # vehicle samples: 4 vehicles for 83 min at 10 Hz; a longer or larger log is sampled coarser
MAX_UPLOAD = 32 << 20  # bytes of .tlog (unpacked, for a .tlog.gz) an upload may hold: some 2.5 hours of 4 vehicles
CHECK = 0.1  # s of log time between looks for vehicles gone silent
LOST_TIMEOUT = 3.0  # s without a heartbeat that make a vehicle lost (the station's lost_timeout, by default)
EVENT_KINDS = ("takeoff", "landing", "reshape", "failsafe", "loss", "regained", "arming", "mode", "mission")
OPLOG_LINE = re.compile(r"^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3})Z (\w+) \S+ mission=\S+ sysid=(\S+) (.*)$")


class TimelineError(ValueError):
    """A recording that gives no timeline; the message says why (the API's 422)."""


def mission_timeline(folder: str, document: dict, lost_timeout: float = LOST_TIMEOUT) -> dict:
    """The timeline of a mission this station recorded: ``folder``'s flight.tlog in its scenario's frame, with the
    events of its mission.log where it has one."""
    folder = Path(folder)
    oplog = folder / "mission.log"
    text = oplog.read_text(encoding="utf-8", errors="replace") if oplog.is_file() and not oplog.is_symlink() else None
    return timeline(read_tlog(folder / "flight.tlog"), parse_scenario(document), text, lost_timeout)


def upload_timeline(raw: bytes, lost_timeout: float = LOST_TIMEOUT) -> dict:
    """The timeline of a .tlog (or .tlog.gz) from elsewhere: no scenario, no operational log."""
    try:
        log = parse_tlog(raw, MAX_UPLOAD)
    except TlogTooLargeError as exc:
        raise TimelineError(str(exc)) from None
    if not log.records:
        raise TimelineError(f"not a .tlog: no MAVLink record in its first bytes ({log.damage})")
    return timeline(log, None, None, lost_timeout)


def timeline(log: Tlog, scenario: Scenario | None, oplog: str | None, lost_timeout: float = LOST_TIMEOUT) -> dict:
    """The timeline (see the module's docstring) as the API answers it."""
    if not log.records:
        raise TimelineError("the log holds no MAVLink record" + (f" ({log.damage})" if log.damage else ""))
    span = log.records[-1][0] - log.records[0][0]
    vehicles = len(scenario.formation.vehicles) if scenario is not None else len(vehicle_sysids(log.records))
    step = max(1.0 / RATE, span * vehicles / MAX_POINTS)
    try:
        r = replay(log, scenario, step=step, whole_log=True)
    except (ValueError, ArithmeticError) as exc:  # a log from elsewhere may hold anything MAVLink can carry
        raise TimelineError(str(exc)) from None
    start = r.start_wall
    pos, planned = r.positions, r.setpoints
    speed = np.linalg.norm(np.gradient(pos, r.time, axis=0), axis=-1) if len(r.time) > 1 else np.zeros(pos.shape[:2])
    if pos.shape[1] > 1 and not np.isnan(planned).all():
        formation = np.fmax.reduce(pairwise_distance_error(pos, planned), axis=1)
    else:
        formation = None
    states, events = _heartbeats(log, r.sysids, start, lost_timeout)
    events += _statustexts(log, r.sysids, start)
    if oplog is not None:
        events = [e for e in events if e["kind"] not in ("loss", "regained")] + _oplog_events(oplog, start)
    events.sort(key=lambda e: e["t"])  # one before the first sample (a take-off before every position was known): < 0
    types = {v.sysid: v.type for v in scenario.formation.vehicles} if scenario is not None else {}
    return {
        "name": scenario.name if scenario is not None else None,
        "sysids": r.sysids,
        "frame": "ENU m from the mission's origin" if scenario is not None else "ENU m from the local origin of the "
                                                                                 "first vehicle whose home is known",
        "start_wall_s": start,
        "step_s": round(step, 3),
        "duration_s": round(float(r.time[-1]), 2),
        "t": _rounded(r.time, 2),
        "positions": _rounded(pos, 2),
        "planned": None if np.isnan(planned).all() else _rounded(planned, 2),
        "speed_mps": _rounded(speed, 2),
        "formation_error_m": None if formation is None else _rounded(formation, 3),
        "vehicles": [{"sysid": s, "type": types.get(s), "states": states[s]} for s in r.sysids],
        "events": events,
        "metrics": json_safe(r.metrics),
        "warnings": r.warnings,
    }


def _rounded(a: np.ndarray, digits: int) -> list:
    """``a`` as nested lists, NaN (and infinity) as None: JSON has neither."""
    out = np.round(a.astype(float), digits).astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def _event(t: float, kind: str, sysid: int | None, text: str, source: str) -> dict:
    return {"t": round(t, 2), "kind": kind, "sysid": sysid, "text": text, "source": source}


def _heartbeats(log: Tlog, sysids: list[int], start: float, lost_timeout: float) -> tuple[dict, list]:
    """Per vehicle, each change of its mode, arming, MAV_STATE or being heard; and the events they make."""
    states: dict[int, list] = {s: [] for s in sysids}
    last: dict[int, dict] = {}
    heard: dict[int, float] = {}
    events: list = []

    def lose(s: int) -> None:
        at = heard[s] + lost_timeout
        states[s].append({**last[s], "t": round(at - start, 2), "lost": True})
        last[s] = states[s][-1]
        events.append(_event(at - start, "loss", s, f"vehicle {s} lost: no heartbeat for {lost_timeout:g} s",
                             "tlog"))

    due = -np.inf  # the next look for losses: every CHECK s of log time, each loss dated by its last heartbeat
    for t, m in log.records:
        if t >= due:
            due = t + CHECK
            for s in heard:
                if not last[s]["lost"] and t - heard[s] > lost_timeout:
                    lose(s)
        src = m.get_srcSystem()
        if (src not in states or m.get_type() != "HEARTBEAT" or m.type == mavlink.MAV_TYPE_GCS
                or m.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1):
            continue
        heard[src] = t
        now = {"mode": px4.mode_name(px4.decode_mode(m.custom_mode)),
               "armed": bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
               "status": px4.STATE_NAMES.get(m.system_status, str(m.system_status)), "lost": False}
        before = last.get(src)
        if before is not None and all(before[k] == now[k] for k in now):
            continue
        states[src].append({"t": round(t - start, 2), **now})
        last[src] = states[src][-1]
        at = t - start
        kind = {"Takeoff": "takeoff", "Land": "landing"}.get(now["mode"], "mode")
        if before is None:
            if kind != "mode":  # a log that starts with the vehicle taking off or landing
                events.append(_event(at, kind, src, f"vehicle {src}: {now['mode']}", "tlog"))
            continue
        if before["lost"]:
            events.append(_event(at, "regained", src, f"vehicle {src} heard again", "tlog"))
        if before["armed"] != now["armed"]:
            events.append(_event(at, "arming", src, f"vehicle {src} {'armed' if now['armed'] else 'disarmed'}",
                                 "tlog"))
        if before["mode"] != now["mode"]:
            events.append(_event(at, kind, src, f"vehicle {src}: {before['mode']} to {now['mode']}", "tlog"))
    end = log.records[-1][0]
    for s in heard:
        if not last[s]["lost"] and end - heard[s] > lost_timeout:
            lose(s)
    return states, events


def _statustexts(log: Tlog, sysids: list[int], start: float) -> list:
    """A vehicle's STATUSTEXT that names a failsafe (PX4: "Failsafe enabled: ...", "failsafe activated")."""
    return [_event(t - start, "failsafe", m.get_srcSystem(), f"vehicle {m.get_srcSystem()}: {m.text}", "tlog")
            for t, m in log.records
            if m.get_type() == "STATUSTEXT" and m.get_srcSystem() in sysids and "failsafe" in m.text.lower()]


# what the station's own lines say, by their message (gcs.mission.executor, gcs.mission.watch, the manager)
OPLOG_KINDS = (
    (re.compile(r"vehicle \d+ (left the formation: lost|lost)\b"), "loss"),
    (re.compile(r"vehicle \d+ (left|joined) the formation"), "reshape"),
    (re.compile(r"failsafe", re.IGNORECASE), "failsafe"),
    (re.compile(r"^mission (preflight|flying|paused|resumed|completed|failed|aborted|interrupted)\b"), "mission"),
)


def _oplog_events(text: str, start: float) -> list:
    """The events of a mission's operational log, its lines' UTC times on the log's clock."""
    events = []
    for line in text.splitlines():
        m = OPLOG_LINE.match(line)
        if m is None:
            continue
        stamp, _level, sysid, message = m.groups()
        kind = next((k for pattern, k in OPLOG_KINDS if pattern.search(message)), None)
        if kind is None:
            continue
        at = dt.datetime.fromisoformat(stamp).replace(tzinfo=dt.UTC).timestamp()
        events.append(_event(at - start, kind, int(sysid) if sysid.isdigit() else None, message, "mission.log"))
    return events
