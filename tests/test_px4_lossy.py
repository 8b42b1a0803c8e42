"""PX4 SITL behind a lossy, jittery radio (testbed.lossy_relay): 10 % of the datagrams lost each way and each held
up to 50 ms, on every vehicle's link. The mission completes; the station measures the loss it sees."""

from __future__ import annotations

import os
import subprocess

import httpx
import pytest
import yaml

from gcs.core.processes import stop
from gcs.core.scenario import parse_scenario
from testbed.lossy_relay import LossyRelay
from tests.conftest import free_port_block, until
from tests.px4 import READY_TIMEOUT
from tests.test_px4_sitl import BIN, SHORT, ready

pytestmark = [pytest.mark.px4, pytest.mark.realtime, pytest.mark.subprocess]
SHIFT = 1000  # the station listens this far above PX4's ports, the relay between
# s: at 10 % loss three heartbeats in a row are lost 0.1 % of the seconds, five 0.001 % (docs/ground-station.md)
LOST_TIMEOUT = 5.0


def test_px4_flies_a_mission_through_ten_percent_loss_and_50_ms_jitter(px4_fleet, tmp_path):
    fleet = px4_fleet(parse_scenario(SHORT))
    relay = LossyRelay(fleet.ports, SHIFT, 0.1, seed=11, jitter=0.05).start()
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
        mission = http.post("/missions", json=SHORT).json()["id"]
        r = http.post(f"/missions/{mission}/start")
        assert r.status_code == 202, r.text
        m = until(lambda: (m := http.get(f"/missions/{mission}").json())["state"] not in ("queued", "preflight",
                                                                                         "flying") and m,
                  180, "the mission did not end")
        vehicles = http.get("/vehicles").json()
    finally:
        http.close()
        stop(gcs)
        relay.stop()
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
