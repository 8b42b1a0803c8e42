"""End to end: a mission uploaded over HTTP to a real `gcs serve`, flown by a real `sim-bridge run` over UDP.

Each test starts its own fleet and ground station on ports of their own and stops both.
The flights are real time (speed 1.0): about 10 s of boot and take-off, then the flight. They
measure what only real time shows: the setpoint stream as the vehicles receive it, the
planner in its own process, a ground station killed for real. The executor's behaviours
(refusals, lost vehicle, failsafe, abort, late planner, packet loss, landing) are tested on
virtual time in tests/test_executor_mavlink.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml
from pymavlink import mavutil

from gcs.core.settings import PAPER_SCENARIO
from gcs.processes import stop
from tests.conftest import free_port_block

BIN = Path(sys.executable).parent
pytestmark = [pytest.mark.realtime, pytest.mark.subprocess]  # sim-bridge and gcs serve fly in real time
VEHICLES = 4
NOMINAL_GAP = 0.02  # s: the 50 Hz setpoint rate of the ground station's config below


class Rig:
    """sim-bridge fleet + gcs serve, as child processes, with an HTTP client on the API."""

    def __init__(self, tmp: Path, faults: dict | None = None, vehicle_faults: dict | None = None,
                 mission: dict | None = None):
        self.tmp, self.base = tmp, free_port_block(VEHICLES)
        self.api_port = free_port_block(1)
        vehicles = [{"sysid": v["sysid"], "type": v["type"],
                     "spawn": (np.asarray(v["offset"][:2] + [0.0])).tolist()} | (
                        {"faults": vehicle_faults[v["sysid"]]} if vehicle_faults and v["sysid"] in vehicle_faults
                        else {})
                    for v in yaml.safe_load(PAPER_SCENARIO.read_text())["formation"]["vehicles"]]
        fleet = {"name": "e2e", "scenario": str(PAPER_SCENARIO), "vehicles": vehicles, "prearm_delay": 1.0,
                 "seed": 7} | ({"faults": faults} if faults else {})
        (tmp / "fleet.yaml").write_text(yaml.safe_dump(fleet))
        self.config = {"links": [f"udpin:127.0.0.1:{self.base + i}" for i in range(VEHICLES)],
                       "api": {"host": "127.0.0.1", "port": self.api_port}, "database": str(tmp / "gcs.sqlite"),
                       "runs": str(tmp / "runs"),
                       "mission": {"setpoint_rate": 50, "lost_timeout": 2.0} | (mission or {})}
        (tmp / "gcs.yaml").write_text(yaml.safe_dump(self.config))
        self.sim = subprocess.Popen([str(BIN / "sim-bridge"), "run", str(tmp / "fleet.yaml"), "--base-port",
                                     str(self.base), "--stats", str(tmp / "sim_stats.json")],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.gcs = self.http = None
        self.start_gcs()

    def start_gcs(self) -> None:
        env = os.environ | {"GCS_API_TOKEN": ""}
        with open(self.tmp / "gcs.err", "ab") as err:
            self.gcs = subprocess.Popen([str(BIN / "gcs"), "serve", "--config", str(self.tmp / "gcs.yaml")],
                                        stdout=subprocess.DEVNULL, stderr=err, env=env)
        if getattr(self, "http", None) is not None:
            self.http.close()
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.api_port}/api/v1", timeout=20)
        self.until(lambda: self._answers(), 60, "the API did not start")

    def _answers(self) -> bool:
        try:
            return self.http.get("/health").status_code == 200
        except httpx.TransportError:
            return False

    def until(self, ready, timeout: float, failure: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = ready()
            if value:
                return value
            time.sleep(0.25)
        raise AssertionError(f"{failure} within {timeout} s")

    def fleet_ready(self) -> None:
        self.until(lambda: sum(bool(v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"])
                               for v in self.http.get("/vehicles").json()) == VEHICLES, 30, "the fleet was not ready")

    def fly(self, land: bool = False) -> str:
        mission = self.http.post("/missions", params={"land": land}, content=PAPER_SCENARIO.read_bytes(),
                                 headers={"content-type": "application/yaml"}).json()["id"]
        r = self.http.post(f"/missions/{mission}/start")
        assert r.status_code == 202, r.text
        return mission

    def finished(self, mission: str, timeout: float = 150.0) -> dict:
        return self.until(lambda: (m := self.http.get(f"/missions/{mission}").json())["recording"] and m,
                          timeout, "the mission did not finish")

    def stop_sim(self) -> dict:
        """Stop the fleet; what it measured on the vehicles' side (sim-bridge run --stats)."""
        stop(self.sim)
        return json.loads((self.tmp / "sim_stats.json").read_text())

    def close(self) -> None:
        self.http.close()
        for p in (self.gcs, self.sim):
            stop(p)


@pytest.fixture
def rig(tmp_path):
    rigs = []

    def make(**faults) -> Rig:
        rigs.append(Rig(tmp_path, **faults))
        return rigs[-1]
    yield make
    for r in rigs:
        r.close()


def setpoint_gaps(tlog: str) -> dict[int, np.ndarray]:
    """Per vehicle: the time between successive SET_POSITION_TARGET_LOCAL_NED the ground station sent."""
    log = mavutil.mavlink_connection(tlog)
    times: dict[int, list[float]] = {}
    while (m := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        times.setdefault(m.target_system, []).append(m._timestamp)
    return {k: np.diff(v) for k, v in times.items()}


def test_paper_mission_flies_over_mavlink(rig):
    r = rig()
    r.fleet_ready()
    started = time.monotonic()
    mission = r.fly()
    # while it flies: starting it again, or a second mission on the same vehicles, is refused and changes nothing
    r.until(lambda: r.http.get(f"/missions/{mission}").json()["state"] == "flying", 60, "not flying")
    again = r.http.post(f"/missions/{mission}/start")
    assert again.status_code == 409 and "only a queued mission can start" in again.json()["detail"]
    other = r.http.post("/missions", content=PAPER_SCENARIO.read_bytes(),
                        headers={"content-type": "application/yaml"}).json()["id"]
    clash = r.http.post(f"/missions/{other}/start")
    assert clash.status_code == 409 and f"fly mission {mission}" in clash.json()["detail"]
    m = r.finished(mission)
    wall = time.monotonic() - started
    res = m["result"]
    print({k: res[k] for k in ("reached_target", "collision", "mean_speed_mps", "tracking_error_m",
                               "formation_stability", "flight_time_s", "planning_cycle_ms", "late_cycles")},
          "wall", round(wall, 1))
    assert m["state"] == "completed", m["reason"]
    assert [t["state"] for t in m["transitions"]] == ["queued", "preflight", "flying", "completed"]
    assert res["reached_target"] and not res["collision"]
    # the planner issue's bars, within what the MAVLink path measurably costs: the same plan flew 8.06-8.71 m/s over
    # MAVLink against 8.58 m/s offline (telemetry latency, 20 ms setpoints, and the settle at the end counts as flight
    # time), so speed gets 0.5 m/s of the 8 m/s bar; tracking and stability meet theirs unchanged (0.12-0.16 m, 100 %)
    assert res["mean_speed_mps"] >= 7.5
    assert res["tracking_error_m"] <= 0.5
    assert res["formation_stability"] >= 0.95
    # real time: boot, warm-up and take-off (about 15 s) plus the flight
    assert wall <= res["flight_time_s"] + 30
    # the setpoint streams as each vehicle received them (kernel arrival stamps), from preflight to the end
    sent = setpoint_gaps(m["recording"])
    received = r.stop_sim()["setpoint_streams"]
    assert sorted(sent) == [1, 2, 3, 4] and sorted(received) == ["1", "2", "3", "4"]
    for sysid, stream in received.items():
        p99_sent = 1e3 * float(np.percentile(sent[int(sysid)], 99))
        print(f"vehicle {sysid}: {stream['setpoints']} setpoints received, gap p50 {stream['gap_p50_ms']:.1f} ms "
              f"p99 {stream['gap_p99_ms']:.1f} ms max {stream['gap_max_ms']:.1f} ms (p99 as sent {p99_sent:.1f} ms)")
        assert stream["setpoints"] == len(sent[int(sysid)]) + 1  # loopback loses nothing: every one sent arrived
        assert stream["gap_p99_ms"] <= 1.5 * 1e3 * NOMINAL_GAP


def test_killed_ground_station_leaves_vehicles_to_px4_and_restarts_interrupted(rig):
    r = rig()
    r.fleet_ready()
    mission = r.fly()
    r.until(lambda: r.http.get(f"/missions/{mission}").json()["state"] == "flying", 60, "not flying")
    time.sleep(3.0)
    r.gcs.kill()  # SIGKILL: no chance to tell anyone
    r.gcs.wait()
    r.start_gcs()
    m = r.http.get(f"/missions/{mission}").json()
    assert m["state"] == "interrupted" and "stopped while the mission was flying" in m["reason"]
    # PX4: no offboard setpoints for COM_OF_LOSS_T (1 s) -> failsafe, RTL without RC (docs/px4.md)
    modes = r.until(lambda: (vs := r.http.get("/vehicles").json()) and all(v["mode"] in ("Return", "Land")
                                                                             for v in vs) and vs, 15, "no failsafe")
    assert len(modes) == VEHICLES and all(v["armed"] or v["landed_state"] == "on_ground" for v in modes)
