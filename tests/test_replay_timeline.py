"""A recording as the console's replay timeline (gcs.station.timeline) and its endpoints, GET
/missions/{id}/replay and POST /replays, against a real uvicorn server and SQLite file.

The recording is tests/recordings/paper_mavlink_abort: the paper mission flown over MAVLink through the station's
links and aborted 12 s in (`gcs record`), its .tlog kept decimated; its mission is stored as the station stores a
finished one, with a mission.log written by the station's own handler (gcs.station.oplog.MissionLog).
"""

from __future__ import annotations

import gzip
import logging
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from pymavlink import mavutil

from gcs.core.scenario import load_scenario
from gcs.logs.tlog import read_tlog
from gcs.station.oplog import MissionLog
from gcs.station.store import Store
from gcs.station.timeline import MAX_UPLOAD, TimelineError, mission_timeline, timeline, upload_timeline
from tests.test_api_requests import _server

RECORDING = Path(__file__).parent / "recordings" / "paper_mavlink_abort"


def recorded_mission(root: Path) -> tuple[str, Path]:
    """The recording stored as a finished mission of a station whose database and runs are under ``root``, with its
    operational log: vehicle 2 leaving the formation 5 s into the log and the abort at its end. (id, its .tlog)"""
    doc = yaml.safe_load((RECORDING / "scenario.yaml").read_text())
    store = Store(root / "gcs.sqlite")
    mission = store.add(doc["name"], doc, {"land": False})
    folder = root / "runs" / mission
    folder.mkdir(parents=True)
    tlog = folder / "flight.tlog"
    tlog.write_bytes(gzip.decompress((RECORDING / "flight.tlog.gz").read_bytes()))
    first = read_tlog(tlog).records[0][0]
    handler = MissionLog(folder / "mission.log", mission, [1, 2, 3, 4])
    for at, sysid, level, text in ((first + 5.0, 2, logging.WARNING, "vehicle 2 left the formation: released"),
                                   (first + 13.5, None, logging.WARNING, "mission aborted: aborted by the operator")):
        record = logging.LogRecord("gcs.mission.executor", level, __file__, 0, text, None, None)
        record.created, record.msecs, record.mission = at, (at % 1) * 1000, mission
        if sysid is not None:
            record.sysid = sysid
        handler.handle(record)
    handler.close()
    store.transition(mission, "preflight")
    store.transition(mission, "flying")
    store.finish(mission, "aborted", "aborted by the operator", None, str(tlog))
    return mission, tlog


EARTH = 6378137.0  # m: WGS-84's equatorial radius


def world_positions(tlog: Path, origin: tuple[float, float, float] | None = None
                    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Each vehicle's LOCAL_POSITION_NED as pymavlink's own log reader gives it, (log times, ENU m), moved from its
    local frame by its HOME_POSITION (geodetic, and in the local frame): the home's offset from ``origin`` (lat, lon
    deg, alt m; default: the local origin of the vehicle whose home the log gives first) on a flat earth, which over
    the 100 m a formation spans is within a micrometre of the ellipsoid's, less the home's local position."""
    log = mavutil.mavlink_connection(str(tlog), notimestamps=False)
    local: dict[int, list] = {}
    homes: dict[int, tuple] = {}
    while (m := log.recv_match(type=["LOCAL_POSITION_NED", "HOME_POSITION"])) is not None:
        if m.get_type() == "HOME_POSITION":
            homes.setdefault(m.get_srcSystem(), (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3,
                                                 np.array([m.y, m.x, -m.z])))
        else:
            local.setdefault(m.get_srcSystem(), []).append((m._timestamp, m.y, m.x, -m.z))
    if origin is None:
        lat, lon, alt, at = next(iter(homes.values()))  # the first home in the log
        origin = (lat - np.degrees(at[1] / EARTH), lon - np.degrees(at[0] / EARTH / np.cos(np.radians(lat))),
                  alt - at[2])
    lat0, lon0, alt0 = origin
    out = {}
    for s, rows in local.items():
        lat, lon, alt, at = homes[s]
        home = np.array([np.radians(lon - lon0) * EARTH * np.cos(np.radians(lat0)), np.radians(lat - lat0) * EARTH,
                         alt - alt0])
        a = np.array(rows)
        out[s] = (a[:, 0], a[:, 1:] + home - at)
    return out


def test_a_recording_becomes_a_10_hz_timeline_whose_positions_are_the_logs(tmp_path):
    scenario = load_scenario(RECORDING / "scenario.yaml")
    tl = timeline(read_tlog(RECORDING / "flight.tlog.gz"), scenario, None)
    t = np.array(tl["t"])
    assert tl["sysids"] == [1, 2, 3, 4] and tl["step_s"] == 0.1
    assert np.allclose(np.diff(t), 0.1, atol=0.011)  # 10 Hz, rounded to 10 ms
    assert tl["duration_s"] == pytest.approx(t[-1]) and 13.0 < t[-1] < 15.0  # 12 s of flight, 2 s kept either side
    pos = np.array(tl["positions"], dtype=float)
    assert pos.shape == (len(t), 4, 3)
    # at the start every vehicle is at its formation start point, 1 m up (the recording starts mid take-off)
    starts = np.array([v.offset for v in scenario.formation.vehicles])
    assert np.abs(pos[0, :, :2] - starts[:, :2]).max() < 0.1
    # each sample is the log's LOCAL_POSITION_NED moved into the mission's frame, extrapolated from the last report
    # (decimated to 60 ms) at its velocity: within a few cm of the reports interpolated while the vehicle cruises,
    # 0.3 m at the log's last sample, extrapolated at 6 m/s past a report 50 ms old as the vehicle brakes
    (tmp_path / "flight.tlog").write_bytes(gzip.decompress((RECORDING / "flight.tlog.gz").read_bytes()))
    o = scenario.origin
    world = world_positions(tmp_path / "flight.tlog", (o.latitude, o.longitude, o.altitude))
    for k, sysid in enumerate(tl["sysids"]):
        times, enu = world[sysid]
        at = tl["start_wall_s"] + t
        shown = np.column_stack([np.interp(at, times, enu[:, i]) for i in range(3)])
        assert np.abs(pos[:, k] - shown).max() < 0.4
    # the station streams setpoints from before the switch to OFFBOARD (PX4 wants them first) to the abort's hold
    planned = np.array(tl["planned"], dtype=float)
    assert not np.isnan(planned).any()
    assert np.abs(planned[-1] - pos[-1]).max() < 1.0  # the hold: where each vehicle brakes
    error = np.array(tl["formation_error_m"])
    assert len(error) == len(t) and error.max() < 0.5  # the recording's formation held (stability 1.0)
    speed = np.array(tl["speed_mps"])
    assert 5.0 < speed[len(t) // 2].mean() < 9.0  # the paper mission's 6 to 8 m/s cruise
    modes = [(s["t"], s["mode"]) for s in tl["vehicles"][0]["states"]]
    assert modes[0][1] == "Takeoff" and modes[1][1] == "Offboard" and 1.5 < modes[1][0] < 2.5
    kinds = [(e["kind"], e["sysid"]) for e in tl["events"]]
    assert kinds[:4] == [("takeoff", 1), ("takeoff", 2), ("takeoff", 3), ("takeoff", 4)]  # it starts taking off
    assert [k for k, _ in kinds[4:8]] == ["mode"] * 4 and all(e["t"] < 0 for e in tl["events"][:4])


def test_the_mission_log_gives_the_stations_events_and_a_silent_vehicle_is_lost(tmp_path):
    _, tlog = recorded_mission(tmp_path)

    tl = mission_timeline(str(tlog.parent), yaml.safe_load((RECORDING / "scenario.yaml").read_text()))
    logged = [(e["kind"], e["sysid"], round(e["t"] + tl["start_wall_s"] - read_tlog(tlog).records[0][0], 2))
              for e in tl["events"] if e["source"] == "mission.log"]
    assert logged == [("reshape", 2, 5.0), ("mission", None, 13.5)]  # at their times, to the log's 1 ms
    # vehicle 3 falls silent 6 s into the log: lost 3 s (the lost timeout) after its last heartbeat
    log = read_tlog(tlog)
    cut = log.records[0][0] + 6.0
    log.records = [(t, m) for t, m in log.records if m.get_srcSystem() != 3 or t < cut]
    beats = [t for t, m in log.records if m.get_srcSystem() == 3 and m.get_type() == "HEARTBEAT"]
    tl = timeline(log, load_scenario(RECORDING / "scenario.yaml"), None)
    [lost] = [e for e in tl["events"] if e["kind"] == "loss"]
    assert lost["sysid"] == 3 and lost["t"] == pytest.approx(beats[-1] + 3.0 - tl["start_wall_s"], abs=0.01)
    assert tl["vehicles"][2]["states"][-1]["lost"] is True


def _frame(msg, t: float, sysid: int) -> bytes:
    mav = mavutil.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return struct.pack(">Q", int(t * 1e6)) + msg.pack(mav)


def test_uploads_that_hold_no_timeline_say_why():
    with pytest.raises(TimelineError, match=r"not a \.tlog: no MAVLink record"):
        upload_timeline(b"name: paper\nmap: {}\n" * 10)
    gcs_only = _frame(mavutil.mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 1.8e9, 255)
    with pytest.raises(TimelineError, match="no vehicle in the log"):
        upload_timeline(gcs_only * 5)
    quad = mavutil.mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    with pytest.raises(TimelineError, match="no sample of every vehicle's position"):
        upload_timeline(b"".join(_frame(quad, 1.8e9 + k, 1) for k in range(5)))
    bomb = gzip.compress(bytes(MAX_UPLOAD + 1))  # 32 MiB of zeros: 32 KiB gzipped
    with pytest.raises(TimelineError, match=f"more than {MAX_UPLOAD} bytes"):
        upload_timeline(bomb)


@pytest.mark.subprocess
def test_the_endpoints_answer_a_timeline_or_a_4xx_saying_why(tmp_path):
    mission, tlog = recorded_mission(tmp_path)
    server = _server(tmp_path)
    try:
        import httpx

        with httpx.Client(base_url=server.url, timeout=60) as api:
            r = api.get(f"/missions/{mission}/replay")
            assert r.status_code == 200, r.text
            tl = r.json()
            assert tl["name"] == "paper" and len(tl["t"]) > 130 and tl["events"][-1]["kind"] == "mission"
            assert api.get("/missions/nope/replay").status_code == 404
            queued = api.post("/missions", content=(RECORDING / "scenario.yaml").read_bytes(),
                              headers={"content-type": "application/yaml"}).json()["id"]
            r = api.get(f"/missions/{queued}/replay")
            assert r.status_code == 404 and "nothing is recorded before it starts" in r.json()["detail"]
            octet = {"content-type": "application/octet-stream"}
            up = api.post("/replays", content=tlog.read_bytes(), headers=octet)
            # the same log in another frame: vehicle 1's local one, whose origin is the mission's (-2, 0, 0)
            assert up.status_code == 200
            shift = np.array(up.json()["positions"]) - np.array(tl["positions"])
            assert np.abs(shift - [2.0, 0.0, 0.0]).max() <= 0.011  # each rounded to 5 mm
            assert up.json()["name"] is None and not any(e["source"] == "mission.log" for e in up.json()["events"])
            r = api.post("/replays", content=tlog.read_bytes(), headers={"content-type": "text/plain"})
            assert r.status_code == 415 and "application/octet-stream" in r.json()["detail"]
            r = api.post("/replays", content=b"", headers=octet)
            assert r.status_code == 422 and "empty" in r.json()["detail"]
            r = api.post("/replays", content=b"PK\x03\x04 not a log at all" * 100, headers=octet)
            assert r.status_code == 422 and r.json()["detail"].startswith("not a .tlog")
            r = api.post("/replays", content=bytes(MAX_UPLOAD + 1), headers=octet)
            assert r.status_code == 413 and f"larger than {MAX_UPLOAD} bytes" in r.json()["detail"]
    finally:
        server.stop_thread()
