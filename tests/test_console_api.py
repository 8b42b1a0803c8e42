"""What the web console needs from the API, without a browser: static files, the recorded-file endpoint, the
scene, the console's WebSocket view and its token, the live feed's increments and the fleet table's clearances
(gcs.station.live)."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from gcs.core.scenario import parse_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.mission.record import Recorder
from gcs.mission.snapshot import MissionSnapshot, Progress, Segment, State, frozen
from gcs.station.config import ServeConfig
from gcs.station.live import TRAIL_PERIOD, LiveFeed, LiveMission, airframe_type, clearances
from gcs.station.serve import Server
from tests.conftest import free_port_block

TOKEN = "console-token"
YAML = {"content-type": "application/yaml"}


@pytest.fixture
def server(tmp_path):
    s = Server(ServeConfig(api={"host": "127.0.0.1", "port": free_port_block(1)}, database=tmp_path / "gcs.sqlite",
                           runs=tmp_path / "runs"), token=TOKEN).start_thread()
    yield s
    s.stop_thread()


def client(server, token: str | None = TOKEN) -> httpx.Client:
    return httpx.Client(base_url=server.url, timeout=30,  # s: the first upload spawns the request worker
                        headers={"Authorization": f"Bearer {token}"} if token else {})


def test_console_is_served_at_the_root_without_the_token(server):
    root = server.url.removesuffix("/api/v1")
    r = httpx.get(root + "/")
    assert r.status_code == 200 and "<title>Formation GCS console</title>" in r.text
    js = httpx.get(root + "/app.js")
    assert js.status_code == 200 and "javascript" in js.headers["content-type"]  # ES modules need a JS type
    assert httpx.get(root + "/style.css").headers["content-type"].startswith("text/css")
    # no file of the console comes from elsewhere
    for name in ("index.html", "app.js", "api.js", "draw.js", "fleet.js", "plots.js", "locate.js"):
        text = httpx.get(f"{root}/{name}").text
        assert "http://" not in text and "https://" not in text, name
    assert httpx.get(server.url + "/health").status_code == 401  # the data is not public


def test_recorded_files_endpoint_is_in_openapi_protected_and_limited_to_three_files(server, tmp_path):
    with client(server) as api:
        spec = api.get("/openapi.json").json()
        op = spec["paths"]["/api/v1/missions/{mission_id}/files/{name}"]["get"]
        name = next(p for p in op["parameters"] if p["name"] == "name")
        assert name["schema"]["enum"] == ["flight.tlog", "result.json", "mission.log"]
        assert "/api/v1/missions/{mission_id}/scene" in spec["paths"]
        mission = api.post("/missions", content=PAPER_SCENARIO.read_bytes(), headers=YAML).json()["id"]
        assert api.get(f"/missions/{mission}/files/flight.tlog").status_code == 404  # queued: nothing recorded
        for bad in ("gcs.sqlite", "..%2Fgcs.sqlite", "flight.png"):
            assert api.get(f"/missions/{mission}/files/{bad}").status_code in (404, 422), bad
        assert api.get("/missions/nope/files/result.json").status_code == 404
        assert api.post(f"/missions/{mission}/abort").json()["state"] == "aborted"
        folder = tmp_path / "runs" / mission
        folder.mkdir(parents=True)
        (folder / "flight.tlog").write_bytes(b"\x00\x01tlog bytes")
        (folder / "result.json").write_text(json.dumps({"state": "aborted"}))
        r = api.get(f"/missions/{mission}/files/flight.tlog")
        assert r.status_code == 200 and r.content == b"\x00\x01tlog bytes"
        assert f'filename="{mission}-flight.tlog"' in r.headers["content-disposition"]
        assert api.get(f"/missions/{mission}/files/result.json").json() == {"state": "aborted"}
        (folder / "mission.log").write_text("a line of the mission's log\n")
        r = api.get(f"/missions/{mission}/files/mission.log")
        assert r.status_code == 200 and r.text == "a line of the mission's log\n"
        assert r.headers["content-type"].startswith("text/plain")
        scene = api.get(f"/missions/{mission}/scene").json()
        assert scene["name"] == "paper" and len(scene["obstacles"]) == 9 and scene["target"] == [175.0, 175.0, 50.0]
        assert [v["type"] for v in scene["vehicles"]] == ["quad_a", "quad_b", "quad_a", "quad_b"]
    with client(server, token=None) as anonymous:
        assert anonymous.get(f"/missions/{mission}/files/flight.tlog").status_code == 401
        assert anonymous.get(f"/missions/{mission}/scene").status_code == 401


@pytest.mark.realtime
def test_console_websocket_view_at_its_rate_with_the_token_as_a_query(server):
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    ws_url = server.url.replace("http://", "ws://") + "/telemetry"
    with connect(f"{ws_url}?rate=15&view=console&token={TOKEN}") as ws:
        frames = [json.loads(ws.recv(timeout=5)) for _ in range(16)]
    assert all(f["views"] == [] and f["live"] == [] for f in frames)
    rate = 15 / (frames[-1]["time"] - frames[0]["time"])
    assert 13.0 <= rate <= 17.0, rate  # on schedule: 15 Hz asked
    with connect(f"{ws_url}?token={TOKEN}") as ws:  # the old view and rate by default
        f = json.loads(ws.recv(timeout=5))
        assert "views" not in f and "live" not in f
    for bad in ("wrong", ""):
        with pytest.raises((InvalidStatus, ConnectionClosed)), connect(f"{ws_url}?token={bad}&view=console") as ws:
            ws.recv(timeout=5)


def test_live_feed_sends_the_history_once_then_only_what_is_new():
    """The console's feed is built from published snapshots alone: a recorder's new part after every cycle."""
    scenario = parse_scenario(__import__("yaml").safe_load(PAPER_SCENARIO.read_text()))
    record, live = Recorder(), LiveMission(MissionSnapshot.first(scenario))
    rng = np.random.default_rng(0)
    offsets = scenario.formation.offsets
    t0 = 100.0

    def fly(k0, k1):  # 10 ms samples and a cycle every 100 ms, the formation exact but for a little noise
        for k in range(k0, k1):
            pos = np.array([k * 0.08, k * 0.08, 3.0]) + offsets
            record.time.append(t0 + 0.01 * k)
            record.state.append(np.column_stack([pos + rng.normal(0, 0.01, pos.shape), np.zeros((4, 9))]))
            record.targets.append(pos)
            if k % 10 == 0:
                record.cycle_seconds.append(0.0421)
                record.costs.append(np.array([1.0, 2.0, 0.0, 3.0]))
                record.leader.append(np.tile([k * 0.08, k * 0.08, 3.0], (100, 1)))
                s = live.snapshot
                samples, cycles = record.since(s, 4)
                segment = Segment(t0 + 0.01 * k, 1e-3, frozen(record.leader[-1]),
                                  frozen(record.leader[-1][:, None] + offsets))
                live.add(s.next(state=State.FLYING, progress=Progress(phase="flying"), lift=3.0, segment=segment,
                                samples=samples, cycles=cycles))

    feed = LiveFeed()
    fly(0, 200)
    first = feed.frame({"m": live})[0]
    assert first["reset"] and first["scene"]["lift"] == 3.0 and len(first["scene"]["obstacles"]) == 9
    assert len(first["cycles"]["costs"]) == 20 and first["cycles"]["cycle_ms"] == [42.1] * 20
    assert len(first["samples"]["t"]) == round(2.0 / TRAIL_PERIOD)  # 2 s thinned to 10 samples a second
    assert np.asarray(first["samples"]["pos"]).shape == (20, 4, 3)
    assert max(first["samples"]["formation_error_m"]) < 0.1
    assert len(first["segment"]["leader"]) == 11 and np.asarray(first["segment"]["vehicles"]).shape == (4, 11, 3)
    assert live.snapshot.sequence == 20 and live.snapshot.samples.first == 181  # the 20th cycle's ten new samples
    again = feed.frame({"m": live})[0]
    assert "scene" not in again and "cycles" not in again and "samples" not in again and not again["reset"]
    fly(200, 250)
    more = feed.frame({"m": live})[0]
    assert more["cycles"]["first"] == 20 and len(more["cycles"]["costs"]) == 5
    assert more["samples"]["t"][0] >= first["samples"]["t"][-1] + TRAIL_PERIOD - 1e-9
    assert len(LiveFeed().frame({"m": live})[0]["cycles"]["costs"]) == 25  # a new console gets it all


def test_clearances_to_the_nearest_obstacle_of_its_scenario_and_to_the_nearest_other_vehicle():
    """The fleet table's clearance columns: the paper's first obstacle is a cylinder of radius 7 m about (35, 35)."""
    scenario = parse_scenario(__import__("yaml").safe_load(PAPER_SCENARIO.read_text()))
    points = np.array([[45.0, 35.0, 10.0],  # 3 m east of its surface
                       [35.0, 26.5, 10.0],  # 1.5 m south of it
                       [45.0, 39.0, 10.0],  # in no mission: no obstacles known for it
                       [np.nan] * 3])  # no position yet
    obstacle, vehicle = clearances(points, [scenario, scenario, None, scenario])
    assert obstacle == [3.0, 1.5, None, None]
    assert vehicle == [4.0, round(np.hypot(10.0, 8.5), 2), 4.0, None]
    assert clearances(points[:1], [None]) == ([None], [None])  # alone: no other vehicle


def test_a_vehicle_in_no_mission_has_the_type_its_airframe_names_if_one_type_alone_has_it():
    assert (airframe_type(4901), airframe_type(4902.0)) == ("quad_a", "quad_b")  # PARAM_VALUE carries a float
    assert airframe_type(10040) is None  # px4_sih_quadx and px4_sih_heavy: which one cannot be told
    assert airframe_type(None) is None and airframe_type(1234) is None  # not read yet; no known type
