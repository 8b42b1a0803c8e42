"""The operational log: each mission's lines in its run folder with its id, vehicles found and lost with their sysid,
the level option, and unhandled API errors with their request."""

from __future__ import annotations

import asyncio
import logging
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import httpx
import pytest
import yaml

from gcs.core import clock
from gcs.core.settings import PAPER_SCENARIO
from gcs.link.state import VehicleState
from gcs.mission.snapshot import State
from gcs.station import oplog
from tests.conftest import free_port_block, until
from tests.test_api_requests import _server
from tests.test_executor_mavlink import _fly, _vehicle

LOST_TIMEOUT = 3.0  # s: the station's lost_timeout (MissionSettings' default)
LINE = re.compile(r"^\S+Z (?P<level>[A-Z]+) (?P<logger>\S+) mission=(?P<mission>\S+) sysid=(?P<sysid>\S+) "
                  r"(?P<message>.*)$")


@pytest.fixture
def log_level():
    """oplog.configure for one test; the ``gcs`` logger as it was afterwards."""
    handlers, level = list(oplog.ROOT.handlers), oplog.ROOT.level
    yield oplog.configure
    oplog.ROOT.handlers[:] = handlers
    oplog.ROOT.setLevel(level)


def _lines(path: Path) -> list[dict]:
    lines = path.read_text().splitlines()
    parsed = [LINE.match(line) for line in lines]
    assert all(parsed), [line for line, m in zip(lines, parsed, strict=True) if not m]
    return [m.groupdict() for m in parsed]


@pytest.mark.slow
def test_a_flight_logs_its_transitions_in_its_run_folder_each_line_with_its_mission_id(tmp_path, log_level):
    log_level("info")
    ex, rig, _, row = _fly(tmp_path)
    assert ex.state == State.COMPLETED, ex.reason
    lines = _lines(rig.run_folder / "mission.log")
    assert {line["mission"] for line in lines} == {rig.mission_id}
    transitions = [line["message"] for line in lines if line["message"].startswith("mission ")]
    assert transitions == ["mission preflight", "mission flying", "mission completed"]
    assert row["state"] == "completed" and row["result"] is not None  # the end is stored with its result


@pytest.mark.slow
def test_a_lost_vehicle_is_logged_with_its_sysid_and_warning_suppresses_info(tmp_path, log_level):
    log_level("warning")
    # vehicle 2 hangs 8 s into the fleet's life (mid-flight, as in tests/test_executor_mavlink.py) and stays silent
    ex, rig, _, _ = _fly(tmp_path, fleet={"vehicles": [_vehicle(1), _vehicle(2, faults={
        "hang": {"start": 8.0, "duration": 60.0}})]})
    assert ex.state == State.FAILED and ex.reason.startswith("vehicle 2 lost")
    lines = _lines(rig.run_folder / "mission.log")
    assert [line["level"] for line in lines if line["level"] in ("DEBUG", "INFO")] == []  # 3 at info: see above
    lost = [line for line in lines if line["message"].startswith("vehicle 2 lost")]  # the executor's
    assert [line["sysid"] for line in lost] == ["2"], lines
    failed = [line for line in lines if line["message"].startswith("mission failed: vehicle 2 lost")]
    assert [line["level"] for line in failed] == ["ERROR"]


def test_vehicles_found_lost_and_heard_again_are_logged_with_their_sysid(caplog):
    vehicle = SimpleNamespace(link=SimpleNamespace(url="udpin:127.0.0.1:14540"), state=VehicleState(3))
    station = SimpleNamespace(vehicles={3: vehicle})

    async def main():
        watch = asyncio.get_running_loop().create_task(oplog.watch_vehicles(station, LOST_TIMEOUT))
        vehicle.state.last_heartbeat = clock.now()  # heard at t = 0, then silent for 5 s, then heard again
        await asyncio.sleep(5.0)
        vehicle.state.last_heartbeat = clock.now()
        await asyncio.sleep(1.0)
        watch.cancel()
    with caplog.at_level(logging.INFO, logger="gcs.station.oplog"):
        clock.run_virtual(main)
    records = [r for r in caplog.records if r.name == "gcs.station.oplog"]
    assert [(r.levelname, r.getMessage(), r.sysid) for r in records] == [
        ("INFO", "vehicle 3 found on udpin:127.0.0.1:14540", 3),
        # lost at the first look past the timeout (3 s): 3.5 s with looks every WATCH_PERIOD (0.5 s) from t = 0
        ("WARNING", "vehicle 3 lost: no heartbeat for 3.5 s", 3),
        ("INFO", "vehicle 3 heard again", 3)]


def test_an_unhandled_api_error_is_logged_with_method_path_and_client(tmp_path, caplog):
    server = _server(tmp_path)
    try:
        async def broken(limit, offset):
            raise RuntimeError("the store broke")
        server.manager.summaries = broken
        with caplog.at_level(logging.ERROR, logger="gcs"), httpx.Client(base_url=server.url, timeout=10) as client:
            r = client.get("/missions")
            assert r.status_code == 500 and "log" in r.json()["detail"]
            assert client.get("/health").status_code == 200  # the server still answers
    finally:
        server.stop_thread()
    [record] = [r for r in caplog.records if r.name == "gcs.station.api.errors"]
    head, *frames = record.getMessage().splitlines()
    assert re.fullmatch(r"unhandled error in GET /api/v1/missions from 127\.0\.0\.1:\d+: RuntimeError: the store "
                        r"broke", head)
    assert frames[-1] == "RuntimeError: the store broke"  # the traceback's innermost frames follow


@pytest.mark.subprocess
@pytest.mark.parametrize("level", ["info", "warning"])
def test_gcs_serve_log_level_decides_what_reaches_stderr(tmp_path, level):
    port = free_port_block(1)
    (tmp_path / "gcs.yaml").write_text(yaml.safe_dump({"api": {"port": port}, "database": str(tmp_path / "db.sqlite"),
                                                       "runs": str(tmp_path / "runs")}))
    err = tmp_path / "err.txt"
    with err.open("wb") as sink:
        gcs = subprocess.Popen([str(Path(sys.executable).with_name("gcs")), "serve", "--config",
                                str(tmp_path / "gcs.yaml"), "--log-level", level], stdout=subprocess.DEVNULL,
                               stderr=sink)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}/api/v1", timeout=10) as client:
            until(lambda: _answers(client), 60, "the API did not start")
            r = client.post("/missions", content=PAPER_SCENARIO.read_bytes(),
                            headers={"content-type": "application/yaml"})
            assert r.status_code == 201
    finally:
        gcs.terminate()
        gcs.wait(30)
    uploaded = [line for line in err.read_text().splitlines() if "mission uploaded: paper" in line]
    if level == "info":
        assert len(uploaded) == 1 and f"mission={r.json()['id']}" in uploaded[0]
    else:
        assert uploaded == []


def _answers(client: httpx.Client) -> bool:
    try:
        return client.get("/health").status_code == 200
    except httpx.TransportError:
        return False
