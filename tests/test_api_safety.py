"""The API against hostile browsers, bad documents and its own edges, on a real uvicorn server and SQLite file:
every refusal asserted with its status and what it says."""

from __future__ import annotations

import asyncio
import json
import logging
import os

import httpx
import pytest
import yaml

from gcs.core import clock
from gcs.core.settings import PAPER_SCENARIO
from gcs.mission.snapshot import TERMINAL
from gcs.station.api.documents import MAX_DEPTH
from gcs.station.api.errors import TRACEBACK_FRAMES
from gcs.station.config import ServeConfig
from gcs.station.serve import Server, check_bind
from gcs.station.store import Store
from testbed.virtual import VirtualRig
from tests.conftest import free_port_block, until
from tests.test_api_requests import TOKEN, paper_doc
from tests.test_executor_mavlink import CYCLE, SMALL


def _serve(tmp_path, token: str = "", **api) -> Server:
    config = ServeConfig(api={"host": "127.0.0.1", "port": free_port_block(1)} | api,
                         database=tmp_path / "gcs.sqlite", runs=tmp_path / "runs")
    return Server(config, token=token).start_thread()


@pytest.fixture
def server(tmp_path):
    s = _serve(tmp_path, max_websockets=2)
    yield s
    s.stop_thread()


@pytest.fixture
def api(server):
    with httpx.Client(base_url=server.url, timeout=30) as client:  # s: the first upload spawns the request worker
        yield client


def _yaml(api, text: str) -> httpx.Response:
    return api.post("/missions", content=text.encode(), headers={"content-type": "application/yaml"})


def _paper_with(field: str) -> str:
    """paper.yaml with its name line replaced by ``field`` (a YAML line)."""
    return PAPER_SCENARIO.read_text().replace("name: paper\n", field + "\n", 1)


def test_deep_documents_are_422_with_the_path_not_a_recursion_error(api):
    deep_json = '{"a":' * 1000 + "1" + "}" * 1000  # 6 kB: json's C parser recurses once a level
    r = api.post("/missions", content=deep_json, headers={"content-type": "application/json"})
    assert r.status_code == 422 and f"deeper than {MAX_DEPTH} levels" in r.json()["detail"][0]["msg"]
    r = api.post("/missions", content='{"a":' * 100 + "1" + "}" * 100, headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ".".join(["a"] * MAX_DEPTH)
    r = _yaml(api, "a: " + "[" * 700 + "]" * 700)  # PyYAML's composer recurses twice a level
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == "a" + ".0" * (MAX_DEPTH - 1) and "deeper" in r.json()["detail"][0]["msg"]
    ok = paper_doc()
    ok["planner"]["apf"] = {}  # the deepest a real document goes, obstacles.0.center.0, is 4 levels: far within
    assert api.post("/missions", json=ok).status_code == 201


@pytest.mark.parametrize(("line", "loc", "what"), [
    ("name: !!binary aGVsbG8=", "name", "binary (!!binary)"),
    ("name: 2026-12-16", "name", "date"),
    ("name: 2026-12-16T21:00:00Z", "name", "timestamp"),
    ("name: !!set {a: null}", "name", "set (!!set)"),
    ("name: paper\n7: seven", "7", "a key must be a string, not a int"),
])
@pytest.mark.slow
def test_yaml_types_json_has_not_are_422_where_they_stand(api, line, loc, what):
    r = _yaml(api, _paper_with(line))
    assert r.status_code == 422, r.text
    (error,) = r.json()["detail"]
    assert error["loc"] == loc and what in error["msg"]
    binary_type = PAPER_SCENARIO.read_text().replace("type: quad_a", "type: !!binary cXVhZF9h", 1)
    r = _yaml(api, binary_type)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == "formation.vehicles.0.type"
    assert api.get("/missions").json()["total"] == 0  # nothing reached the database


def test_only_json_and_yaml_bodies_are_parsed(api):
    for kind in ("text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"):
        r = api.post("/missions", content=PAPER_SCENARIO.read_bytes(), headers={"content-type": kind})
        assert r.status_code == 415 and "application/json or application/yaml" in r.json()["detail"][0]["msg"], kind
    r = api.post("/missions", content=b"x" * ((1 << 20) + 1), headers={"content-type": "application/yaml"})
    assert r.status_code == 413
    assert _yaml(api, PAPER_SCENARIO.read_text()).status_code == 201


def test_a_500_logs_one_line_and_a_short_traceback_not_thousands(server, api, caplog, monkeypatch):
    async def down(limit, offset, n=700):  # a bug 700 calls deep
        return await down(limit, offset, n - 1) if n else 1 / 0
    monkeypatch.setattr(server.manager, "summaries", down)
    with caplog.at_level(logging.ERROR):
        r = api.get("/missions")
    assert r.status_code == 500 and "ZeroDivisionError" in r.json()["detail"]
    lines = caplog.text.splitlines()
    assert "GET /api/v1/missions from 127.0.0.1:" in caplog.text and "division by zero" in caplog.text
    assert len(lines) <= 4 * TRACEBACK_FRAMES, len(lines)  # 2 lines a frame and the heads; 700 frames: 1,400+


def test_cross_site_requests_and_rebound_hosts_are_refused(server, api):
    own = server.url.removesuffix("/api/v1")
    doc = json.dumps(paper_doc())
    created = api.post("/missions", content=doc, headers={"content-type": "application/json", "origin": own})
    assert created.status_code == 201  # the console's own origin
    mission = created.json()["id"]
    evil = {"origin": "http://evil.example"}
    r = api.post("/missions", content=doc, headers={"content-type": "application/json"} | evil)
    assert r.status_code == 403 and "evil.example" in r.json()["detail"]
    assert api.post(f"/missions/{mission}/abort", headers=evil).status_code == 403
    assert api.post(f"/missions/{mission}/abort", headers={"origin": "null"}).status_code == 403  # sandboxed frame
    assert api.post(f"/missions/{mission}/abort", headers={"sec-fetch-site": "cross-site"}).status_code == 403
    assert api.get(f"/missions/{mission}").json()["state"] == "queued"  # none of them aborted it
    read = api.get("/missions", headers=evil)  # a page may send it, but cannot read it: no CORS header
    assert read.status_code == 200 and "access-control-allow-origin" not in read.headers
    rebound = api.get("/health", headers={"host": f"evil.example:{server.config.api.port}"})
    assert rebound.status_code == 400 and "api.allowed_hosts" in rebound.json()["detail"]
    assert api.get("/health", headers={"host": f"localhost:{server.config.api.port}"}).status_code == 200


def test_telemetry_websocket_refuses_other_origins_and_clients_past_the_limit(server):
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    url = server.url.replace("http://", "ws://") + "/telemetry"
    with pytest.raises((InvalidStatus, ConnectionClosed)), connect(url, origin="http://evil.example") as ws:
        ws.recv(timeout=5)
    own = server.url.removesuffix("/api/v1")
    with connect(url, origin=own) as first, connect(url) as second:  # api.max_websockets: 2
        assert json.loads(first.recv(timeout=5))["vehicles"] == [] and json.loads(second.recv(timeout=5))
        with connect(url) as third, pytest.raises(ConnectionClosed) as refused:
            third.recv(timeout=5)
        assert refused.value.rcvd.code == 1013 and "too many telemetry clients: 2" in refused.value.rcvd.reason
    def admitted():  # the server sees a client gone at its next frame, 0.2 s on: room again then
        with connect(url) as again:
            try:
                return json.loads(again.recv(timeout=5))
            except ConnectionClosed:
                return None
    assert until(admitted, 5, "no room after two clients left")["missions"] == []


def test_token_strength_and_the_bearer_scheme_in_any_case(tmp_path):
    for weak, why in ((" ", "blank"), ("short-token", "16"), ("a token with spaces..", "whitespace")):
        with pytest.raises(SystemExit, match=why):
            check_bind("0.0.0.0", weak)
    check_bind("0.0.0.0", TOKEN)
    with pytest.raises(SystemExit, match="blank"):
        check_bind("127.0.0.1", " ")
    s = _serve(tmp_path, token=TOKEN)
    try:
        for scheme in ("Bearer", "bearer", "BEARER"):
            assert httpx.get(s.url + "/health", headers={"authorization": f"{scheme} {TOKEN}"}).status_code == 200
        assert httpx.get(s.url + "/health", headers={"authorization": f"Basic {TOKEN}"}).status_code == 401
    finally:
        s.stop_thread()


def test_openapi_has_the_document_schema_the_security_scheme_and_405s_say_allow(api):
    spec = api.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["HTTPBearer"] == {
        "type": "http", "scheme": "bearer", "description": spec["components"]["securitySchemes"]["HTTPBearer"]
        ["description"]}
    body = spec["paths"]["/api/v1/missions"]["post"]["requestBody"]["content"]
    assert body["application/json"]["schema"] == {"$ref": "#/components/schemas/Scenario"}
    scenario = spec["components"]["schemas"]["Scenario"]
    assert set(scenario["required"]) == {"name", "map", "formation", "target"}
    assert scenario["properties"]["obstacles"]["maxItems"] == 2000
    assert {"Formation", "MapBounds", "PlannerSettings"} <= set(spec["components"]["schemas"])
    for method, path, allow in (("DELETE", "/missions", "GET, POST"), ("PUT", "/missions/x/start", "POST"),
                                ("DELETE", "/health", "GET"), ("POST", "/missions/x", "GET")):
        r = api.request(method, path)
        assert r.status_code == 405 and r.headers["allow"] == allow, (method, path, r.headers.get("allow"))
    console = httpx.post(api.base_url.copy_with(path="/index.html"))
    assert console.status_code == 405 and console.headers["allow"] == "GET, HEAD"


def test_missions_list_is_pages_of_summaries_newest_first(tmp_path):
    store = Store(tmp_path / "gcs.sqlite")
    ids = [store.add(f"m{k}", paper_doc(), {}) for k in range(7)]
    s = _serve(tmp_path)
    try:
        with httpx.Client(base_url=s.url, timeout=30) as api:
            page = api.get("/missions", params={"limit": 3}).json()
            assert page["total"] == 7 and page["limit"] == 3 and [m["id"] for m in page["missions"]] == ids[:-4:-1]
            assert "document" not in page["missions"][0] and "transitions" not in page["missions"][0]
            assert [m["name"] for m in api.get("/missions", params={"offset": 6}).json()["missions"]] == ["m0"]
            assert len(api.get("/missions").json()["missions"]) == 7  # the default page, 50, holds them all
            for bad in ({"limit": 201}, {"limit": 0}, {"offset": -1}):
                r = api.get("/missions", params=bad)
                assert r.status_code == 422 and r.json()["detail"][0]["loc"].startswith("query."), bad
            assert api.get(f"/missions/{ids[0]}").json()["document"]["name"] == "paper"  # on request
    finally:
        s.stop_thread()


def test_recorded_files_no_symlinks_and_an_interrupted_mission_says_so(tmp_path):
    store = Store(tmp_path / "gcs.sqlite")
    flying = store.add("paper", paper_doc(), {})
    store.transition(flying, "preflight")
    store.transition(flying, "flying")
    done = store.add("paper", paper_doc(), {})
    store.finish(done, "completed", None, {"flight_time_s": 1.0}, None)
    secret = tmp_path / "secret.txt"
    secret.write_text("not a recording")
    (tmp_path / "runs" / done).mkdir(parents=True)
    os.symlink(secret, tmp_path / "runs" / done / "result.json")
    s = _serve(tmp_path)  # its start finds `flying` interrupted
    try:
        with httpx.Client(base_url=s.url, timeout=30) as api:
            r = api.get(f"/missions/{done}/files/result.json")
            assert r.status_code == 404 and "symbolic link" in r.json()["detail"] and "not a recording" not in r.text
            r = api.get(f"/missions/{flying}/files/result.json")
            assert r.status_code == 404
            assert "ended interrupted (the ground station stopped while the mission was flying)" in r.json()["detail"]
    finally:
        s.stop_thread()


@pytest.mark.slow
def test_a_mission_reads_completed_only_with_its_result_stored(tmp_path):
    """Every read of the store during and after a flight: an ended mission always has its result and record."""
    async def main():
        async with VirtualRig(SMALL, tmp_path, charge=lambda _: CYCLE, plots=False) as r:
            await r.introduced()
            mission = await r.manager.upload(SMALL.model_dump(mode="json"))
            await r.manager.start(mission)
            seen = []
            while not seen or seen[-1]["state"] not in {s.value for s in TERMINAL}:
                seen.append(r.manager.store.get(mission))
                await asyncio.sleep(0.02)
            return seen
    seen = clock.run_virtual(main)
    states = [m["state"] for m in seen]
    assert "flying" in states and states[-1] == "completed", states[-1]
    assert seen[-1]["result"]["reached_target"] and seen[-1]["recording"].endswith("flight.tlog")
    assert [t["state"] for t in seen[-1]["transitions"]] == ["queued", "preflight", "flying", "completed"]


def test_yaml_document_error_names_where(api):
    r = _yaml(api, yaml.safe_dump(paper_doc()).replace("quad_b", "[quad_b", 1))
    assert r.status_code == 422 and "not valid YAML" in r.json()["detail"][0]["msg"] and "line" in r.text
