"""The REST API against a real uvicorn server and SQLite file: bad input, auth, restarts, and the preflight
checks that refuse a start against a simulated fleet that does not match the mission."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.core.settings import CONFIGS, PAPER_SCENARIO
from gcs.station.config import ServeConfig, load_config
from gcs.station.serve import Server, check_bind
from gcs.station.store import Store
from tests.conftest import free_port_block

TOKEN = "s3cret-token-0123456789"  # a public bind needs 16 characters


def _server(tmp_path: Path, token: str = "", database: Path | None = None, links: tuple[str, ...] = ()) -> Server:
    """A server on a free port; another process may take the port between the check and the bind: try another."""
    for attempt in range(3):
        config = ServeConfig(api={"host": "127.0.0.1", "port": free_port_block(1)}, links=list(links),
                             database=database or tmp_path / "gcs.sqlite", runs=tmp_path / "runs")
        try:
            return Server(config, token=token).start_thread()
        except RuntimeError:
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


@pytest.fixture
def api(tmp_path):
    server = _server(tmp_path)
    with httpx.Client(base_url=server.url, timeout=30) as client:  # s: the first upload spawns the request worker
        yield client
    server.stop_thread()


def paper_doc() -> dict:
    return yaml.safe_load(PAPER_SCENARIO.read_text())


def test_upload_list_get_and_health(api):
    r = api.post("/missions", content=PAPER_SCENARIO.read_bytes(), headers={"content-type": "application/yaml"})
    assert r.status_code == 201, r.text
    mission = r.json()["id"]
    assert api.post("/missions", json=paper_doc()).status_code == 201  # JSON works as well as YAML
    listed = api.get("/missions").json()
    assert [m["state"] for m in listed["missions"]] == ["queued", "queued"] and listed["total"] == 2
    got = api.get(f"/missions/{mission}").json()
    assert got["name"] == "paper" and got["transitions"][0]["state"] == "queued"
    assert api.get("/health").json() == {"status": "ok", "vehicles": 0, "live_missions": 0}
    assert api.get("/vehicles").json() == []


def test_bad_input_gets_a_clear_4xx(api):
    r = api.post("/missions", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and "not valid JSON" in r.json()["detail"][0]["msg"]
    r = api.post("/missions", json=[1, 2])
    assert r.status_code == 422 and "expected a mapping" in r.json()["detail"][0]["msg"]
    doc = paper_doc()
    doc["formation"]["vehicles"][0]["sysid"] = "one"
    doc["target"] = [1.0, 2.0]
    r = api.post("/missions", json=doc)
    assert r.status_code == 422
    assert {e["loc"] for e in r.json()["detail"]} >= {"formation.vehicles.0.sysid", "target"}
    doc = paper_doc()
    doc["target"] = [35.0, 35.0, 50.0]  # inside the first cylinder
    r = api.post("/missions", json=doc)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == "target"
    assert api.get("/missions/nope").status_code == 404
    assert api.post("/missions/nope/start").status_code == 404
    assert api.get("/vehicles/7").status_code == 404
    assert api.get("/vehicles/x").status_code == 422


def test_start_without_vehicles_and_twice(api):
    mission = api.post("/missions", json=paper_doc()).json()["id"]
    r = api.post(f"/missions/{mission}/start")
    assert r.status_code == 409 and "vehicle 1 is not connected" in r.json()["detail"]
    assert api.get(f"/missions/{mission}").json()["state"] == "queued"  # a refused start changes nothing
    assert api.post(f"/missions/{mission}/abort").json()["state"] == "aborted"
    r = api.post(f"/missions/{mission}/start")
    assert r.status_code == 409 and "aborted" in r.json()["detail"]
    assert api.post(f"/missions/{mission}/abort").status_code == 409
    assert api.get("/health").status_code == 200  # nothing broke


def test_shipped_configs_load_and_the_containers_needs_a_token():
    root = Path(__file__).parents[1]
    configs = sorted(CONFIGS.glob("gcs*.yaml"))
    assert len(configs) >= 2 and all(load_config(p).links for p in configs)
    cmd = next(line for line in (root / "Dockerfile").read_text().splitlines() if line.startswith("CMD"))
    docker = load_config(root / json.loads(cmd.removeprefix("CMD"))[-1])  # the image's default config
    assert docker.api.host == "0.0.0.0" and all(url.startswith("udpin:0.0.0.0:") for url in docker.urls)
    with pytest.raises(SystemExit, match="without GCS_API_TOKEN"):
        check_bind(docker.api.host, None)


def test_token_required_everywhere(tmp_path):
    server = _server(tmp_path, token=TOKEN)
    try:
        with httpx.Client(base_url=server.url, timeout=10) as client:
            calls = [("GET", "/health"), ("GET", "/missions"), ("POST", "/missions"), ("GET", "/missions/x"),
                     ("POST", "/missions/x/start"), ("POST", "/missions/x/abort"), ("GET", "/vehicles"),
                     ("GET", "/vehicles/1")]
            for method, path in calls:
                assert client.request(method, path).status_code == 401, path
                bad = {"authorization": "Bearer wrong"}
                assert client.request(method, path, headers=bad).status_code == 401, path
            good = {"authorization": f"Bearer {TOKEN}"}
            assert client.get("/health", headers=good).status_code == 200
            assert client.get("/openapi.json").status_code == 200  # the schema itself is public
    finally:
        server.stop_thread()


@pytest.mark.slow
def test_concurrent_uploads_are_all_stored_by_the_worker(api):
    """Uploads are stored by the request worker, beside the station's own writes to the same file: none lost."""
    from concurrent.futures import ThreadPoolExecutor

    doc = paper_doc()
    with ThreadPoolExecutor(12) as pool:
        replies = list(pool.map(lambda k: api.post("/missions", json=doc | {"name": f"upload-{k}"}), range(24)))
    assert [r.status_code for r in replies] == [201] * 24, [r.text for r in replies if r.status_code != 201]
    ids = [r.json()["id"] for r in replies]
    page = api.get("/missions", params={"limit": 50}).json()
    assert page["total"] == 24 and sorted(m["id"] for m in page["missions"]) == sorted(ids)
    assert [api.get(f"/missions/{i}").json()["name"] for i in ids] == [f"upload-{k}" for k in range(24)]


def test_the_request_worker_runs_below_the_streams_without_the_planners_imports(tmp_path):
    """Niced (the streams and the planner first), yet quick to answer a fresh station's first upload: its imports
    (torch, seconds of them, is the planner's) and the store's first use come before it lowers its priority."""
    import os

    from gcs.station.request_worker import NICE, start_request_worker, validate_and_store

    database = str(tmp_path / "gcs.sqlite")
    Store(database)
    worker = start_request_worker(database)
    try:
        pid = worker.submit(os.getpid).result(60)
        stat = Path(f"/proc/{pid}/stat").read_text()
        assert int(stat[stat.rindex(")") + 2:].split()[16]) == os.nice(0) + NICE  # field 19: nice
        mission, name, vehicles = worker.submit(validate_and_store, database, PAPER_SCENARIO.read_bytes(),
                                                "application/yaml", {"land": False}).result(60)
        assert "libtorch" not in Path(f"/proc/{pid}/maps").read_text()
    finally:
        worker.shutdown()
    assert (name, vehicles) == ("paper", 4) and Store(database).get(mission)["name"] == "paper"


def test_refuses_other_hosts_without_token():
    with pytest.raises(SystemExit, match="GCS_API_TOKEN"):
        check_bind("0.0.0.0", None)
    check_bind("0.0.0.0", TOKEN)
    check_bind("127.0.0.1", None)


def test_restart_marks_flying_missions_interrupted(tmp_path):
    db = tmp_path / "gcs.sqlite"
    store = Store(db)
    flying = store.add("paper", paper_doc(), {})
    store.transition(flying, "preflight")
    store.transition(flying, "flying")
    done = store.add("paper", paper_doc(), {})
    store.transition(done, "completed")
    server = _server(tmp_path, database=db)
    try:
        with httpx.Client(base_url=server.url, timeout=10) as client:
            states = {m["id"]: m["state"] for m in client.get("/missions").json()["missions"]}
            assert states == {flying: "interrupted", done: "completed"}
            history = [t["state"] for t in client.get(f"/missions/{flying}").json()["transitions"]]
            assert history == ["queued", "preflight", "flying", "interrupted"]
    finally:
        server.stop_thread()


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                    max_leaves=20)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=JSON, path_id=st.text(alphabet="abc-019%", max_size=12), sysid=st.integers(-5, 300),
       name=st.sampled_from(["flight.tlog", "result.json"]) | st.text(alphabet="abc./%-", max_size=12))
@pytest.mark.slow
def test_no_5xx_on_any_endpoint(api, body, path_id, sysid, name):
    """Property-based requests on every operation the OpenAPI schema lists: never a server error."""
    spec = api.get("/openapi.json").json()
    assert len(spec["paths"]) >= 7
    responses = [api.post("/missions", content=json.dumps(body), headers={"content-type": "application/yaml"})]
    for path, operations in spec["paths"].items():
        url = path.removeprefix("/api/v1").format(mission_id=path_id, sysid=sysid, name=name)
        for method in operations:
            extra = {"content": json.dumps(body), "headers": {"content-type": "application/json"}} \
                if method == "post" else {}
            responses.append(api.request(method, url, **extra))
    assert all(r.status_code < 500 for r in responses), [(r.request.url, r.status_code) for r in responses]


@pytest.mark.realtime
def test_telemetry_websocket_streams_and_checks_the_token(tmp_path):
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    server = _server(tmp_path, token=TOKEN)
    ws_url = server.url.replace("http://", "ws://") + "/telemetry"
    try:
        with connect(ws_url, additional_headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
            frames = [json.loads(ws.recv(timeout=5)) for _ in range(3)]
        assert all(f["vehicles"] == [] and f["missions"] == [] for f in frames)
        assert 0.3 <= frames[2]["time"] - frames[0]["time"] <= 0.7  # every 0.2 s, give or take the event loop
        with pytest.raises((InvalidStatus, ConnectionClosed)), connect(ws_url) as ws:  # refused without it
            ws.recv(timeout=5)
    finally:
        server.stop_thread()
