"""End to end: a mission uploaded over HTTP to a real `gcs serve`, flown by a real `sim-bridge run` over UDP.

Each test starts its own fleet and ground station on ports of their own and stops both.
The flights are real time (speed 1.0): about 10 s of boot and take-off, then the flight. Here
what only real processes show: a `gcs serve` killed for real. The paper mission's real-time flight
over UDP, with the setpoint streams measured at the vehicles, is tests/test_demo.py's; the
executor's behaviours (refusals, lost vehicle, failsafe, abort, late planner, packet loss,
landing) are tested on virtual time in tests/test_executor_mavlink.py.
"""

from __future__ import annotations

import datetime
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

from gcs.core.processes import stop
from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.link.replay import replay
from tests.conftest import free_port_block, until

BIN = Path(sys.executable).parent
ROOT = Path(__file__).parents[1]
# the children import this checkout, as the tests do, whichever checkout the environment's scripts were installed from
CHILD_ENV = os.environ | {"PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
pytestmark = [pytest.mark.realtime, pytest.mark.subprocess]  # sim-bridge and gcs serve fly in real time
VEHICLES = 4


class Rig:
    """sim-bridge fleet + gcs serve, as child processes, with an HTTP client on the API."""

    def __init__(self, tmp: Path, params: dict | None = None, token: str = ""):
        """``params``: PX4 parameter defaults of every vehicle (the fleet file's); ``token``: the API's ("" opens
        it)."""
        self.tmp, self.base, self.token = tmp, free_port_block(VEHICLES), token
        self.api_port = free_port_block(1)
        vehicles = [{"sysid": v["sysid"], "type": v["type"], "spawn": (np.asarray(v["offset"][:2] + [0.0])).tolist()}
                    for v in yaml.safe_load(PAPER_SCENARIO.read_text())["formation"]["vehicles"]]
        fleet = {"name": "e2e", "scenario": str(PAPER_SCENARIO), "vehicles": vehicles, "prearm_delay": 1.0, "seed": 7,
                 "params": params or {}}
        (tmp / "fleet.yaml").write_text(yaml.safe_dump(fleet))
        self.config = {"links": [f"udpin:127.0.0.1:{self.base + i}" for i in range(VEHICLES)],
                       "api": {"host": "127.0.0.1", "port": self.api_port}, "database": str(tmp / "gcs.sqlite"),
                       "runs": str(tmp / "runs"),
                       "mission": {"setpoint_rate": 50, "lost_timeout": 2.0}}
        (tmp / "gcs.yaml").write_text(yaml.safe_dump(self.config))
        self.sim = subprocess.Popen([str(BIN / "sim-bridge"), "run", str(tmp / "fleet.yaml"), "--base-port",
                                     str(self.base)],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=CHILD_ENV)
        self.gcs = self.http = None
        self.start_gcs()

    def start_gcs(self) -> None:
        env = CHILD_ENV | {"GCS_API_TOKEN": self.token}
        with open(self.tmp / "gcs.err", "ab") as err:
            self.gcs = subprocess.Popen([str(BIN / "gcs"), "serve", "--config", str(self.tmp / "gcs.yaml")],
                                        stdout=subprocess.DEVNULL, stderr=err, env=env)
        if getattr(self, "http", None) is not None:
            self.http.close()
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.api_port}/api/v1", timeout=20,
                                 headers={"Authorization": f"Bearer {self.token}"} if self.token else None)
        self.until(lambda: self._answers(), 60, "the API did not start")

    def _answers(self) -> bool:
        try:
            return self.http.get("/health").status_code == 200
        except httpx.TransportError:
            return False

    def until(self, ready, timeout: float, failure: str):
        return until(ready, timeout, failure)

    def fleet_ready(self) -> None:
        self.until(lambda: sum(bool(v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"])
                               for v in self.http.get("/vehicles").json()) == VEHICLES, 30, "the fleet was not ready")

    def fly(self, land: bool = False) -> str:
        mission = self.http.post("/missions", params={"land": land}, content=PAPER_SCENARIO.read_bytes(),
                                 headers={"content-type": "application/yaml"}).json()["id"]
        r = self.http.post(f"/missions/{mission}/start")
        assert r.status_code == 202, r.text
        return mission

    def close(self) -> None:
        self.http.close()
        for p in (self.gcs, self.sim):
            stop(p)


@pytest.fixture
def rig(tmp_path):
    rigs = []

    def make(params: dict | None = None, token: str = "") -> Rig:
        rigs.append(Rig(tmp_path, params, token))
        return rigs[-1]
    yield make
    for r in rigs:
        r.close()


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


def _stat(pid: int) -> tuple[int, str, int] | None:
    """(parent pid, state, start time in clock ticks) from /proc/<pid>/stat; None once the process is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return int(fields[1]), fields[0], int(fields[19])


def _descendants(root: int) -> dict[int, int]:
    """Every process below ``root`` (pid: start time), by a scan of /proc."""
    stats = {int(p.name): s for p in Path("/proc").iterdir() if p.name.isdigit() and (s := _stat(int(p.name)))}
    found, frontier = {}, [root]
    while frontier:
        parent = frontier.pop()
        for pid, (ppid, _, started) in stats.items():
            if ppid == parent and pid not in found:
                found[pid] = started
                frontier.append(pid)
    return found


def _alive(pid: int, started: int) -> bool:
    """The same process (not a reused pid) still runs: a zombie has ended."""
    s = _stat(pid)
    return s is not None and s[2] == started and s[1] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killed_ground_station_leaves_no_process_behind(rig):
    r = rig()
    r.fleet_ready()
    mission = r.fly()
    m = r.until(lambda: (m := r.http.get(f"/missions/{mission}").json())["state"] not in ("queued", "preflight")
                and m, 90, "not flying")  # 90 s: room for boot, warm-up and take-off on a loaded machine
    assert m["state"] == "flying", m["reason"]
    children = _descendants(r.gcs.pid)
    commands = {pid: Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:120]
                for pid in children}
    # the planner's worker and multiprocessing's resource tracker (the queues' locks start it)
    assert len(children) >= 2 and any("resource_tracker" in c for c in commands.values()), commands
    r.gcs.kill()  # SIGKILL: nothing of the ground station's runs to clean up
    r.gcs.wait()
    time.sleep(10.0)  # the bar: nothing of the station alive 10 s later
    alive = {pid: commands[pid] for pid, started in children.items() if _alive(pid, started)}
    assert alive == {}, f"{len(alive)} of {len(children)} child processes alive 10 s after SIGKILL: {alive}"


HOLD = 5  # COM_OBL_RC_ACT: hold on offboard loss
KILL_AT = 20.0  # s into the flight: the bar's moment, the paper mission a third of its way


@pytest.mark.slow
def test_a_station_killed_mid_mission_restarts_and_resumes_it(rig):
    """The bar: `gcs serve` SIGKILLed 20 s into the paper mission's flight, its vehicles set to hold on offboard
    loss; the station started again on the same config and database finds the mission interrupted, every vehicle in
    the air in Hold and none lost, the .tlog up to the kill readable, and resume flies the mission to its target."""
    r = rig({"COM_OBL_RC_ACT": HOLD})
    r.fleet_ready()
    mission = r.fly()
    r.until(lambda: r.http.get(f"/missions/{mission}").json()["state"] not in ("queued", "preflight"), 90,
            "not flying")  # 90 s: room for boot, warm-up and take-off on a loaded machine
    time.sleep(KILL_AT)
    before = r.http.get(f"/missions/{mission}").json()
    assert before["state"] == "flying", before["reason"]
    flown = before["progress"]["fraction"]
    r.gcs.kill()  # SIGKILL: no chance to tell anyone
    killed, killed_wall = time.monotonic(), time.time()
    r.gcs.wait()
    r.start_gcs()
    restarted = time.monotonic() - killed
    m = r.http.get(f"/missions/{mission}").json()
    assert m["state"] == "interrupted" and m["reason"] == "the ground station stopped while the mission was flying"
    found = m["transitions"][-1]
    assert found["state"] == "interrupted"
    assert 0.0 < dt_seconds(found["at"]) - killed_wall < restarted + 1.0  # found so at the restart
    # PX4: no setpoints for COM_OF_LOSS_T (1 s) -> failsafe, COM_OBL_RC_ACT 5: Hold where it is
    hold = r.until(lambda: (vs := r.http.get(f"/missions/{mission}").json()["vehicles"]) and all(
        v["heard"] and v["mode"] == "Hold" for v in vs) and vs, 15, "not every vehicle holding")
    held_after = time.monotonic() - killed
    assert len(hold) == VEHICLES and all(v["lost"] is None and v["armed"] and v["in_air"] for v in hold), hold
    assert min(v["height_m"] for v in hold) > 3.0  # in the air at the flight's height, not sinking to the ground
    tlog = Path(r.config["runs"]) / mission / "flight.tlog"
    size = tlog.stat().st_size
    records = _read_with_pymavlink(tlog)
    assert records["SET_POSITION_TARGET_LOCAL_NED"] > 1000 and records["HEARTBEAT"] > 40, records
    assert killed_wall - records["last"] < 1.0  # the log reaches the kill, its buffer's worth short at most
    read = replay(tlog, load_scenario(PAPER_SCENARIO))
    # read to the kill: at most its last record cut short by it (a frame is at most 280 bytes)
    assert read.window == "offboard" and len(read.time) > 0
    assert read.damage is None or read.damage.unread_bytes <= 288, read.damage
    # each held near where the log last had it: braked within its offboard-loss second (0.27 of the way: ~5 m/s,
    # 5 m of flight, then PX4's braking at ~3 m/s^2, 4 m), not flown home
    last = {sysid: read.positions[np.flatnonzero(~np.isnan(read.positions[:, k, 0]))[-1], k]
            for k, sysid in enumerate(read.sysids)}
    drift = max(float(np.linalg.norm(np.asarray(v["pos"]) - last[v["sysid"]])) for v in hold)
    assert drift < 12.0, drift
    answer = r.http.post(f"/missions/{mission}/resume")
    assert answer.status_code == 202, answer.text
    again = r.http.post(f"/missions/{mission}/resume")
    assert again.status_code == 409  # already under way
    done = r.until(lambda: (d := r.http.get(f"/missions/{mission}").json())["state"] not in (
        "interrupted", "preflight", "flying") and d, 150, "the resumed mission did not end")
    assert done["state"] == "completed", done["reason"]
    assert done["result"]["reached_target"] and not done["result"]["collision"], done["result"]
    states = [(t["state"], t["reason"]) for t in done["transitions"]]
    assert [s for s, _ in states] == ["queued", "preflight", "flying", "interrupted", "preflight", "flying",
                                      "completed"]
    assert states[4][1] == "resumed after the station restarted"
    assert Path(done["recording"]) == Path(r.config["runs"]) / mission / "resumed-1" / "flight.tlog"
    assert tlog.stat().st_size == size  # the interrupted run's log as the crash left it
    print(f"flown {flown:.2f} of the way at the kill; API again {restarted:.1f} s after it; all in Hold "
          f"{held_after:.1f} s after it at {min(v['height_m'] for v in hold):.1f}-"
          f"{max(v['height_m'] for v in hold):.1f} m, at most {drift:.1f} m from the log's last positions; resumed "
          "flight "
          f"{done['result']['flight_time_s']:.1f} s, least clearance "
          f"{done['result']['min_obstacle_clearance_m']:.2f} m")


def dt_seconds(iso: str) -> float:
    return datetime.datetime.fromisoformat(iso).timestamp()


def _read_with_pymavlink(path: Path) -> dict:
    """Message counts by type in a .tlog as pymavlink reads it, and its last record's time ("last")."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    counts: dict = {"last": 0.0}
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        counts["last"] = max(counts["last"], m._timestamp)
    return counts
