"""PX4 SITL behind a lossy, jittery radio (testbed.lossy_relay) on every vehicle's link, each datagram held up to
50 ms: at 10 % lost each way the mission completes, and the station measures the loss it sees; at 30 % preflight
refuses it (max_link_loss, 20 %), naming each vehicle's loss, and nothing arms."""

from __future__ import annotations

import contextlib
import os
import subprocess
import time

import httpx
import pytest
import yaml

from gcs.core.processes import stop
from gcs.core.scenario import parse_scenario
from gcs.link.state import LOSS_WINDOW
from testbed.lossy_relay import LossyRelay
from tests.conftest import free_port_block, until
from tests.px4 import READY_TIMEOUT
from tests.test_px4_sitl import BIN, SHORT, ready

pytestmark = [pytest.mark.px4, pytest.mark.realtime, pytest.mark.subprocess]
SHIFT = 1000  # the station listens this far above PX4's ports, the relay between
# s: at 10 % loss three heartbeats in a row are lost 0.1 % of the seconds, five 0.001 % (docs/ground-station.md)
LOST_TIMEOUT = 5.0


@contextlib.contextmanager
def _lossy_station(px4_fleet, tmp_path, loss: float):
    """Two PX4 vehicles of SHORT, a relay losing ``loss`` with 50 ms of jitter, `gcs serve` behind it: (its API
    client, the relay) once both vehicles are ready."""
    fleet = px4_fleet(parse_scenario(SHORT))
    relay = LossyRelay(fleet.ports, SHIFT, loss, seed=11, jitter=0.05).start()
    api_port = free_port_block(1)
    config = {"links": relay.links, "api": {"host": "127.0.0.1", "port": api_port},
              "database": str(tmp_path / "gcs.sqlite"), "runs": str(tmp_path / "runs"),
              "mission": {"setpoint_rate": 50, "lost_timeout": LOST_TIMEOUT}}
    (tmp_path / "gcs.yaml").write_text(yaml.safe_dump(config))
    with open(tmp_path / "gcs.err", "ab") as err:
        gcs = subprocess.Popen([str(BIN / "gcs"), "serve", "--config", str(tmp_path / "gcs.yaml")],
                               stdout=subprocess.DEVNULL, stderr=err, env=os.environ | {"GCS_API_TOKEN": ""})
    http = httpx.Client(base_url=f"http://127.0.0.1:{api_port}/api/v1", timeout=20)
    try:
        def answers() -> bool:
            try:
                return http.get("/health").status_code == 200
            except httpx.TransportError:
                return False
        until(answers, 60, "the API did not start")
        until(lambda: ready(http.get("/vehicles").json(), 2), 2 * READY_TIMEOUT, "the PX4 vehicles were not ready")
        yield http, relay
    finally:
        http.close()
        stop(gcs)
        relay.stop()


def test_px4_flies_a_mission_through_ten_percent_loss_and_50_ms_jitter(px4_fleet, tmp_path):
    with _lossy_station(px4_fleet, tmp_path, 0.1) as (http, relay):
        mission = http.post("/missions", json=SHORT).json()["id"]
        r = http.post(f"/missions/{mission}/start")
        assert r.status_code == 202, r.text
        m = until(lambda: (m := http.get(f"/missions/{mission}").json())["state"] not in ("queued", "preflight",
                                                                                         "flying") and m,
                  180, "the mission did not end")
        vehicles = http.get("/vehicles").json()
    print("result:", {k: m["result"].get(k) for k in ("reached_target", "collision", "tracking_error_m",
                                                       "mean_speed_mps", "flight_time_s")} if m["result"] else None)
    print("links:", [(v["sysid"], v["link"]) for v in vehicles])
    assert m["state"] == "completed" and m["result"]["reached_target"] and not m["result"]["collision"], m["reason"]
    for v in vehicles:
        q = v["link"]
        # what the station saw lost over the run: 10 % +- 3 % (binomial over thousands of messages; PX4's own
        # sequence numbers never skip); the late ones, reordered by the jitter, are not among them
        assert 0.07 <= q["dropped"] / (q["received"] + q["dropped"]) <= 0.13, q
        assert q["reordered"] > 0
    assert 0.08 <= relay.lost / (relay.lost + relay.passed) <= 0.12


def test_px4_behind_thirty_percent_loss_is_refused_at_preflight(px4_fleet, tmp_path):
    with _lossy_station(px4_fleet, tmp_path, 0.3) as (http, _):
        time.sleep(LOSS_WINDOW)  # a whole window measured
        mission = http.post("/missions", json=SHORT).json()["id"]
        r = http.post(f"/missions/{mission}/start")
        vehicles = http.get("/vehicles").json()
    print("refused:", r.status_code, r.text)
    assert r.status_code == 409
    for v in vehicles:
        loss = v["link"]["recent_loss"]
        assert 0.25 <= loss <= 0.35, loss  # 30 % +- 5 % over thousands of messages
        assert f"vehicle {v['sysid']}'s link loses " in r.json()["detail"] and not v["armed"]
    assert "more than max_link_loss 20%" in r.json()["detail"]
