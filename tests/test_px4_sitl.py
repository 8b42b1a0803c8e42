"""The ground station against real PX4 SITL autopilots: a real `gcs serve` (uvicorn, a child process) with its
links on a PX4 fleet's API ports, driven over HTTP.

What PX4 does that sim_bridge does not (docs/px4.md): 28+ message types, some that pymavlink cannot decode
(ids 8, 380, 410, 411), system status UNINIT for about 5 s after boot, pre-arm passed 4.5-7 s after boot.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml

from gcs.core.processes import stop
from gcs.core.px4 import SIH_QUADX
from gcs.core.scenario import parse_scenario
from gcs.core.settings import CONFIGS, PAPER_SCENARIO
from tests.conftest import free_port_block, until
from tests.px4 import FIRST_INSTANCE, READY_TIMEOUT, px4_root

BIN = Path(sys.executable).parent
pytestmark = [pytest.mark.px4, pytest.mark.realtime, pytest.mark.subprocess]
LOST_TIMEOUT = 2.0  # s: the station's lost_timeout in these tests

# two PX4 SIH quadrotors 4 m apart, 30 m to a target 8 m up, one cylinder on the way; the mass-point method needs no
# learned model of the type
SHORT = {
    "name": "px4-short", "description": "two PX4 SIH quadrotors 30 m past a cylinder",
    "origin": yaml.safe_load(PAPER_SCENARIO.read_text())["origin"],
    "map": {"min": [-10.0, -10.0, -5.0], "max": [40.0, 40.0, 30.0], "resolution": 1.0},
    "obstacles": [{"kind": "cylinder", "center": [12.0, 12.0], "radius": 2.0, "top": 30.0}],
    "formation": {"leader_start": [0.0, 0.0, 0.0], "vehicles": [
        {"sysid": 1, "type": "px4_sih_quadx", "offset": [-2.0, 0.0, 0.0]},
        {"sysid": 2, "type": "px4_sih_quadx", "offset": [2.0, 0.0, 0.0]}]},
    "target": [25.0, 25.0, 8.0],
    "planner": {"method": "mass-point"},
}


class Station:
    """`gcs serve` listening on ``ports`` (one PX4 instance each), with an HTTP client on its API."""

    def __init__(self, tmp: Path, ports: list[int], env: dict[str, str]):
        api_port = free_port_block(1)
        config = {"links": [f"udpin:127.0.0.1:{p}" for p in ports], "api": {"host": "127.0.0.1", "port": api_port},
                  "database": str(tmp / "gcs.sqlite"), "runs": str(tmp / "runs"),
                  "mission": {"setpoint_rate": 50, "lost_timeout": LOST_TIMEOUT}}
        (tmp / "gcs.yaml").write_text(yaml.safe_dump(config))
        with open(tmp / "gcs.err", "ab") as err:
            self.process = subprocess.Popen([str(BIN / "gcs"), "serve", "--config", str(tmp / "gcs.yaml")],
                                            stdout=subprocess.DEVNULL, stderr=err,
                                            env=os.environ | {"GCS_API_TOKEN": ""} | env)
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{api_port}/api/v1", timeout=20)
        until(self._answers, 60, "the API did not start")

    def _answers(self) -> bool:
        try:
            return self.http.get("/health").status_code == 200
        except httpx.TransportError:
            return False

    def vehicles(self) -> list[dict]:
        return self.http.get("/vehicles").json()

    def close(self) -> None:
        self.http.close()
        stop(self.process)


@pytest.fixture
def station(tmp_path):
    made = []

    def make(ports: list[int], **env: str) -> Station:
        made.append(Station(tmp_path, ports, env))
        return made[-1]

    yield make
    for s in made:
        s.close()


def console_views(url: str) -> list[dict]:
    """The vehicles of one frame of the web console's telemetry view."""
    from websockets.sync.client import connect

    with connect(url) as ws:
        return json.loads(ws.recv(timeout=5))["views"]


def stamp(at: str) -> float:
    """A transition's time (ISO 8601; SQLite keeps it in UTC without its offset) in Unix seconds."""
    t = datetime.fromisoformat(at)
    return (t if t.tzinfo else t.replace(tzinfo=UTC)).timestamp()


def ready(vehicles: list[dict], n: int) -> bool:
    return sum(bool(v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"]) for v in vehicles) == n


def test_vehicles_lists_only_the_px4_vehicles_there_are(px4_fleet, station, tmp_path):
    """Every list of GET /vehicles, from boot through pre-arm and 5 s beyond, holds sysids 1 and 2 and no other:
    PX4's messages that pymavlink cannot decode must not make a vehicle of sysid 0 (or any other). Then a mission
    of a user's own vehicle type (from FORMATION_GCS_VEHICLE_TYPES) for another airframe is refused by the
    airframe check, with the reason and the fix."""
    fleet = px4_fleet(parse_scenario(SHORT))
    mine = yaml.safe_load((CONFIGS / "vehicles" / "px4_sih_quadx.yaml").read_text())
    mine |= {"name": "my_x500", "description": "a user's own PX4 airframe", "autostart": 4001}  # PX4's x500
    (tmp_path / "types").mkdir()
    (tmp_path / "types" / "my_x500.yaml").write_text(yaml.safe_dump(mine))
    gcs = station(fleet.ports, FORMATION_GCS_VEHICLE_TYPES=str(tmp_path / "types"))
    seen: set[int] = set()

    def listed() -> list[dict]:
        vehicles = gcs.vehicles()
        seen.update(v["sysid"] for v in vehicles)
        return vehicles

    until(lambda: ready(listed(), 2), READY_TIMEOUT, "the two PX4 vehicles were not ready")
    deadline = time.monotonic() + 5.0  # PX4 keeps sending its whole message set: long enough for every id to arrive
    while time.monotonic() < deadline:
        vehicles = listed()
        time.sleep(0.25)
    assert seen == {1, 2}, f"GET /vehicles listed sysids {sorted(seen)}: only 1 and 2 exist"
    assert [(v["sysid"], v["airframe"], v["connected"], v["prearm_ok"]) for v in vehicles] == [
        (1, SIH_QUADX, True, True), (2, SIH_QUADX, True, True)]
    doc = SHORT | {"formation": SHORT["formation"] | {"vehicles": [
        v | {"type": "my_x500"} for v in SHORT["formation"]["vehicles"]]}}
    r = gcs.http.post("/missions", json=doc)
    assert r.status_code == 201, r.text  # the station knows the user's type
    r = gcs.http.post(f"/missions/{r.json()['id']}/start")
    assert r.status_code == 409
    for sysid in (1, 2):
        assert (f"vehicle {sysid} is not a my_x500: its SYS_AUTOSTART is {SIH_QUADX}, my_x500's is 4001 (if it is "
                "one, set the type's autostart to its airframe") in r.json()["detail"]


def test_a_px4_killed_in_flight_fails_the_mission_and_the_other_holds(px4_fleet, station):
    """Vehicle 2's PX4 is killed 2 s into the flight (a crashed autopilot): the station fails the mission within
    its lost_timeout of the last heartbeat, naming vehicle 2, and vehicle 1 holds where it is, armed, in the air."""
    fleet = px4_fleet(parse_scenario(SHORT))
    gcs = station(fleet.ports)
    until(lambda: ready(gcs.vehicles(), 2), READY_TIMEOUT, "the two PX4 vehicles were not ready")
    r = gcs.http.post("/missions", json=SHORT)
    assert r.status_code == 201, r.text
    mission = r.json()["id"]
    r = gcs.http.post(f"/missions/{mission}/start")
    assert r.status_code == 202, r.text
    until(lambda: gcs.http.get(f"/missions/{mission}").json()["state"] == "flying", 60, "not flying")
    time.sleep(2.0)
    killed = time.time()
    fleet.kill(1)
    m = until(lambda: (m := gcs.http.get(f"/missions/{mission}").json())["state"] != "flying" and m,
              LOST_TIMEOUT + 5, "the mission went on")
    failed = stamp(m["transitions"][-1]["at"])
    print(m["state"], m["reason"], f"{failed - killed:.2f} s after the kill")
    assert m["state"] == "failed" and m["reason"].startswith("vehicle 2 lost: no heartbeat for ")
    # the last heartbeat came 0-1 s (PX4 sends them at 1 Hz) before the kill, and the executor checks every 100 ms
    # cycle: the failure follows the kill by lost_timeout less up to 1 s, plus up to a cycle and its record
    assert LOST_TIMEOUT - 1.0 <= failed - killed <= LOST_TIMEOUT + 0.3
    # the hold command's ACK, then PX4's next 1 Hz heartbeat shows the mode: Hold within 1.5 s of the failure
    until(lambda: gcs.http.get("/vehicles/1").json()["mode"] == "Hold", 1.5, "vehicle 1 did not hold")
    # PX4's Hold brakes jerk-limited from the formation's 4-5 m/s, then holds its point as it hovers, with SIH's
    # hover wander (0.2-0.9 m about a setpoint, a swing of about 8 s: tests/test_sim_bridge_mavsdk.py). Judged over
    # 20 s from the failure, sampled at 4 Hz: in Hold, armed and in the air throughout; at rest over the last 3 s
    # (within 2 m: the wander and its swing); at rest within 15 m, or 2.5 s of flight at the speed it had when Hold
    # showed, of where it was then (braking at 3 m/s^2, jerk-limited, after the hand-over: measured 5-11.5 m from
    # 5 m/s, 15.5 m from 6.8 m/s); and within 2 m of that height throughout (measured 0.3-1.1 m). Hold starts its
    # trajectory from the last setpoint: from the plan's, PX4 would climb past it and come back metres; from the
    # station's hand-over (what the vehicle gets), it comes back 0-3 m.
    trace = []
    while (t := time.time()) < failed + 20.0:
        trace.append((t - failed, gcs.http.get("/vehicles/1").json()))
        time.sleep(0.25)
    positions = np.array([v["position_ned"] for _, v in trace])
    for (t, v), p in zip(trace[::4], positions[::4], strict=True):
        print(f"{t:5.1f} s {v['mode']} armed={v['armed']} {v['landed_state']} at {p.round(2).tolist()}")
    assert all(v["mode"] == "Hold" and v["armed"] and v["landed_state"] == "in_air" for _, v in trace)
    last = positions[[t >= 17.0 for t, _ in trace]]
    assert np.linalg.norm(last - last[0], axis=1).max() <= 2.0
    speed = np.linalg.norm(positions[1, :2] - positions[0, :2]) / (trace[1][0] - trace[0][0])
    assert np.linalg.norm(last[-1] - positions[0]) <= max(15.0, 2.5 * speed), speed
    assert np.abs(positions[:, 2] - positions[0, 2]).max() <= 2.0
    assert positions[:, 2].max() < -3.0  # still up: the mission had climbed to 5 m and more
    assert not gcs.http.get("/vehicles/2").json()["connected"]


def test_gcs_demo_px4_flies_the_paper_map_on_four_px4_vehicles(tmp_path):
    """`gcs demo --px4 DIR` as a user runs it: the packaged paper_px4 (the paper's map and formation, four
    px4_sih_quadx, the proposed method with the physics predictor). While it flies, what the web console reads
    shows the four PX4 vehicles."""
    root = px4_root()
    api = free_port_block(1)
    demo = subprocess.Popen([str(BIN / "gcs"), "demo", "--px4", str(root), "--px4-first-instance",
                             str(FIRST_INSTANCE), "--out", str(tmp_path / "out"), "--api-port", str(api)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{api}/api/v1", timeout=20) as http:
            def flying():
                try:
                    missions = http.get("/missions").json()["missions"]
                except httpx.TransportError:
                    return None
                return next((m for m in missions if m["state"] == "flying"), None)

            mission = until(flying, 120, "the demo's mission was not flying")
            scene = http.get(f"/missions/{mission['id']}/scene").json()
            views = console_views(f"ws://127.0.0.1:{api}/api/v1/telemetry?rate=15&view=console")
        out, _ = demo.communicate(timeout=300)
    finally:
        stop(demo)
    print(out[-3000:])
    assert scene["name"] == "paper_px4" and [v["type"] for v in scene["vehicles"]] == ["px4_sih_quadx"] * 4
    assert [(v["sysid"], v["type"], v["mission"], v["mode"], v["lost"]) for v in views] == [
        (k, "px4_sih_quadx", mission["id"], "Offboard", False) for k in (1, 2, 3, 4)]
    assert all(v["pos"] is not None and v["pos"][2] > 1.0 for v in views)  # placed on the map, in the air
    assert f"PX4 SITL {root}: instances 4..7, UDP 14544-14547" in out
    assert "uploaded paper_px4.yaml as mission" in out
    assert demo.returncode == 0 and "mission completed" in out
    runs = list((tmp_path / "out" / "runs").iterdir())
    result = json.loads((runs[0] / "result.json").read_text())
    print({k: result[k] for k in ("reached_target", "mean_speed_mps", "tracking_error_m", "formation_stability",
                                  "flight_time_s")})
    # the PX4 bars are 7.5 m/s, 0.5 m, 95 %, which bench/px4_paper.py judges over several flights (docs/px4.md
    # gives their spread); one flight here asserts what every one of them meets, not a single flight's chance of
    # meeting all three
    assert result["state"] == "completed" and result["reached_target"] and not result["collision"]
    assert result["mean_speed_mps"] >= 7.2 and result["tracking_error_m"] <= 0.7
    assert result["formation_stability"] >= 0.85
    logs = sorted((tmp_path / "out" / "px4").glob("i*/log/*/*.ulg"))
    assert len(logs) == 4 and "PX4 flight logs (ULog)" in out  # every PX4 logged its armed flight


def test_px4_fleet_returns_home_after_a_mission(px4_fleet, station):
    """Two PX4 vehicles fly SHORT to its end and hold there; the fleet's return then brings each to land within 2 m
    of where it took off, both acknowledging within 0.5 s. PX4's RTL ends its way home within its acceptance
    radius (measured 0.8-1.4 m; sim_bridge lands on the point: tests/test_fleet_commands.py)."""
    fleet = px4_fleet(parse_scenario(SHORT))
    gcs = station(fleet.ports)
    until(lambda: ready(gcs.vehicles(), 2), READY_TIMEOUT, "the two PX4 vehicles were not ready")
    launch = {v["sysid"]: np.array(v["position_ned"][:2]) for v in gcs.vehicles()}
    mission = gcs.http.post("/missions", json=SHORT).json()["id"]
    assert gcs.http.post(f"/missions/{mission}/start").status_code == 202
    m = until(lambda: (m := gcs.http.get(f"/missions/{mission}").json())["state"] not in ("queued", "preflight",
                                                                                         "flying") and m,
              120, "the mission did not end")
    assert m["state"] == "completed" and m["result"]["reached_target"] and not m["result"]["collision"], m["reason"]
    answer = gcs.http.post("/fleet/return").json()
    print("return:", answer)
    assert answer["acknowledged"] == [1, 2] and answer["failed"] == [] and answer["seconds"] <= 0.5
    until(lambda: not any(v["armed"] for v in gcs.vehicles()), 120, "the fleet did not land and disarm")
    for v in gcs.vehicles():
        miss = float(np.linalg.norm(np.array(v["position_ned"][:2]) - launch[v["sysid"]]))
        print(f"vehicle {v['sysid']} landed {miss:.2f} m from its launch point")
        assert miss <= 2.0


def test_px4_fleet_flies_a_fenced_mission_with_the_fence_loaded_on_every_vehicle(px4_fleet, station, tmp_path):
    """SHORT inside a geofence (a square, a circle excluded beside the way, a 20 m ceiling, land on a breach): the
    station loads the fence on both PX4 vehicles before they arm and reads it back equal; the flight keeps the
    safety distance inside it, and PX4, enforcing the same fence, never takes over (its GF_ACTION leaves OFFBOARD,
    which would have failed the mission)."""
    doc = SHORT | {"geofence": {"inclusion": [[-8, -8], [38, -8], [38, 38], [-8, 38]], "max_altitude": 20,
                                "exclusions": [{"center": [22.0, 8.0], "radius": 2.0}], "action": "land"}}
    fleet = px4_fleet(parse_scenario(doc))
    gcs = station(fleet.ports)
    until(lambda: ready(gcs.vehicles(), 2), READY_TIMEOUT, "the two PX4 vehicles were not ready")
    mission = gcs.http.post("/missions", json=doc).json()["id"]
    assert gcs.http.post(f"/missions/{mission}/start").status_code == 202
    m = until(lambda: (m := gcs.http.get(f"/missions/{mission}").json())["state"] not in ("queued", "preflight",
                                                                                         "flying") and m,
              120, "the mission did not end")
    assert m["state"] == "completed", m["reason"]
    result = m["result"]
    print("fenced on PX4:", {k: result[k] for k in ("min_geofence_margin_m", "tracking_error_m", "reached_target")})
    assert result["reached_target"] and not result["left_geofence"]
    assert result["min_geofence_margin_m"] >= parse_scenario(doc).safety_distance
    log = (tmp_path / "runs" / mission / "mission.log").read_text()
    items = len(parse_scenario(doc).geofence.items(parse_scenario(doc).origin))
    assert f"geofence of {items} items loaded on 2 vehicles, read back equal (land on a breach)" in log, log[-2000:]


def test_px4_pauses_beside_the_cylinder_holds_and_resumes_to_the_target(px4_fleet, station, tmp_path):
    """Two PX4 vehicles fly SHORT, paused 2 s into the flight beside the cylinder: every one has braked within 5 s
    and holds (from 5 s on within 2 m of where it was then, below 1 m/s), the formation's shape held while it does;
    resumed, the mission completes. sim_bridge's vehicles are below 0.3 m/s within 3 s (tests/test_pause.py); PX4
    follows the leader's braking about 1.5 s behind (2.4 m/s at 3 s, 0.8 m/s at 4 s, from 7 m/s), and SIH's hover
    wanders 0.2-0.9 m about its setpoint in a swing of about 8 s, up to 0.7 m/s."""
    fleet = px4_fleet(parse_scenario(SHORT))
    gcs = station(fleet.ports)
    until(lambda: ready(gcs.vehicles(), 2), READY_TIMEOUT, "the two PX4 vehicles were not ready")
    mission = gcs.http.post("/missions", json=SHORT).json()["id"]
    assert gcs.http.post(f"/missions/{mission}/start").status_code == 202
    until(lambda: gcs.http.get(f"/missions/{mission}").json()["state"] == "flying", 60, "not flying")
    time.sleep(2.0)
    paused = time.time()
    assert gcs.http.post(f"/missions/{mission}/pause").status_code == 202
    trace = []  # (s since the pause, each vehicle's horizontal position and speed), from PX4's own reports
    while (t := time.time()) < paused + 8.0:
        vehicles = sorted(gcs.vehicles(), key=lambda v: v["sysid"])
        trace.append((t - paused, [v["position_ned"][:2] for v in vehicles],
                      [float(np.linalg.norm(v["velocity_ned"][:2])) for v in vehicles]))
        time.sleep(0.2)
    times = np.array([t for t, _, _ in trace])
    where, speed = np.array([p for _, p, _ in trace]), np.array([v for _, _, v in trace])
    print("fastest after the pause:", np.column_stack([times, speed.max(axis=1)])[::5].round(2).tolist())
    m = gcs.http.get(f"/missions/{mission}").json()
    log = tmp_path / "runs" / mission / "mission.log"
    assert m["state"] == "paused", (m["state"], m["reason"], log.read_text()[-1500:])
    held = times >= 5.0
    assert speed[held].max() < 1.0  # SIH's hover wander: up to 0.7 m/s
    assert np.linalg.norm(where[held] - where[held][0], axis=-1).max() <= 2.0  # it stays where it stopped
    assert gcs.http.post(f"/missions/{mission}/resume").status_code == 202
    m = until(lambda: (m := gcs.http.get(f"/missions/{mission}").json())["state"] not in ("flying", "paused") and m,
              90, "the resumed mission did not end")
    assert m["state"] == "completed" and m["result"]["reached_target"] and not m["result"]["collision"], m["reason"]
