"""`gcs demo`: the whole product in one command, the way a user drives it.

A `sim-bridge run` child process flies the paper's four PX4-like vehicles; the ground
station and its API run in this process; the demo uploads configs/scenarios/paper.yaml
over REST, starts it, shows progress live and prints the Table 6 row, the setpoint streams
as the vehicles received them, and where the .tlog and the plot are. Ports are the demo's
own (base 24540), not PX4's 14540.

``gcs demo --px4 [DIR]`` flies real PX4 SITL autopilots instead (a PX4 build, default
``PX4_SITL_DIR``; :class:`gcs.link.px4_sitl.Px4Fleet`): one SIH quadrotor per vehicle of the scenario
PX4_SCENARIO, landed at its formation start, instance k sending to PX4's own port 14540 + k,
and the same upload and flight through the API; it prints where PX4 wrote its flight logs.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import yaml
from tqdm import tqdm

from gcs.core.processes import SimBridge, stop
from gcs.core.progress import status_line
from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_FLEET, find_scenario
from gcs.link.px4_sitl import Px4Fleet
from gcs.mission.cli import TABLE6, print_cycles
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import TERMINAL
from gcs.station import oplog
from gcs.station.config import ServeConfig
from gcs.station.serve import Server

FLEET = PAPER_FLEET
# the scenario `gcs demo --px4` flies, by name: the first paper_px4.yaml of the settings' scenario folders (a
# user's own first, then the packaged one)
PX4_SCENARIO = "paper_px4"
READY_TIMEOUT = 60.0  # s from the fleet serving to every vehicle passing its pre-arm checks (PX4 SITL: 4.5-7 s)


def _wait_ready(client: httpx.Client, processes: list[subprocess.Popen], what: str, vehicles: int) -> None:
    deadline = time.monotonic() + READY_TIMEOUT
    with status_line(file=sys.stdout) as line:
        while time.monotonic() < deadline:
            for k, p in enumerate(processes):
                if p.poll() is not None:
                    raise SystemExit(f"{what}{f' {k}' if len(processes) > 1 else ''} exited with {p.returncode}")
            heard = client.get("/vehicles").json()
            ready = [v for v in heard if v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"]
                     and v["system_status"] == "standby"]  # what a start checks: PX4 is UNINIT till pre-arm passes
            line.set_description_str(f"waiting for the fleet: {len(ready)}/{vehicles} vehicles ready")
            if len(ready) == vehicles:
                return
            time.sleep(0.5)
    raise SystemExit(f"the fleet was not ready within {READY_TIMEOUT:g} s of serving")


def _describe(mission: dict) -> str:
    p = mission.get("progress") or {}
    to_go = p.get("to_go_m")
    return (f"{mission['state']:<10} {p.get('phase', ''):<24} cycle {p.get('cycles', 0):>4}  "
            f"t {p.get('elapsed_s', 0.0):5.1f} s  to go {'-' if to_go is None else f'{to_go:6.1f} m'}  "
            f"{100 * p.get('fraction', 0.0):5.1f} %")


def run_demo(out: Path, base_port: int = 24540, api_port: int = 8601, speed: float = 1.0,
             px4: Path | None = None, first_instance: int = 0) -> int:
    if px4 is not None:
        mission, logs = fly_px4(out, px4, api_port, speed, first_instance)
        code = _report(mission, {})
        if logs:
            print(f"PX4 flight logs (ULog)   {', '.join(map(str, logs))}")
        return code
    mission, stats = fly(out, base_port, api_port, speed)
    return _report(mission, stats.get("setpoint_streams", {}))


def fly(out: Path, base_port: int = 24540, api_port: int = 8601, speed: float = 1.0, fleet: Path = FLEET,
        settings: MissionSettings | None = None, land_after: bool = False) -> tuple[dict, dict]:
    """Fly a fleet file's scenario as the demo does (the paper mission by default), one UDP port per vehicle: (the
    mission as the API shows it, the simulator's statistics: its CPU time and every vehicle's setpoint stream);
    ``land_after``: then land the fleet with POST /fleet/land, its answer in the statistics as ``fleet_land``."""
    out = out.resolve()
    stats = out / "sim_stats.json"
    stats.unlink(missing_ok=True)
    scenario = fleet_scenario(fleet)
    vehicles = len(load_scenario(scenario).formation.vehicles)
    server = serve(out, [f"udpin:127.0.0.1:{base_port + i}" for i in range(vehicles)], api_port, settings)
    sim = SimBridge([str(fleet), "--base-port", str(base_port), "--speed", str(speed), "--stats", str(stats)])
    try:
        sim.wait_serving()
        mission = fly_through_the_api(server, scenario, [sim.process], "sim-bridge", vehicles)
        landed = httpx.post(f"{server.url}/fleet/land", timeout=30).json() if land_after else None
    finally:
        stop(sim.process)  # the fleet stops and writes its statistics
        server.stop_thread()
    return mission, (json.loads(stats.read_text()) if stats.exists() else {}) | ({"fleet_land": landed}
                                                                                  if land_after else {})


def fleet_scenario(fleet: Path) -> Path:
    """The scenario file a fleet file flies (its ``scenario``, relative to the fleet file)."""
    return (Path(fleet).parent / yaml.safe_load(Path(fleet).read_text())["scenario"]).resolve()


def fly_px4(out: Path, root: Path, api_port: int = 8601, speed: float = 1.0,
            first_instance: int = 0) -> tuple[dict, list[Path]]:
    """Fly PX4_SCENARIO on a PX4 SITL fleet from the build ``root``, instances from ``first_instance`` on:
    (the mission as the API shows it, the ULogs PX4 wrote)."""
    out = out.resolve()
    path = find_scenario(PX4_SCENARIO)
    scenario = load_scenario(path)
    fleet = Px4Fleet.for_scenario(root, out / "px4", scenario, first_instance=first_instance, speed=speed)
    server = serve(out, fleet.links, api_port)
    print(f"PX4 SITL {root}: instances {first_instance}..{first_instance + len(fleet.ports) - 1}, "
          f"UDP {fleet.ports[0]}-{fleet.ports[-1]}, consoles and logs under {fleet.work}")
    try:
        fleet.start()
        mission = fly_through_the_api(server, path, fleet.processes, "PX4 instance", len(fleet.ports))
    finally:
        fleet.stop()  # SIGINT: each PX4 closes its log
        server.stop_thread()
    return mission, fleet.logs()


def serve(out: Path, links: list[str], api_port: int, settings: MissionSettings | None = None) -> Server:
    """The ground station and its API on loopback, in a thread, its database and runs under ``out``. Its log goes
    to each mission's runs/<id>/mission.log; the terminal, which shows the flight's progress, gets its warnings."""
    config = ServeConfig(links=links, api={"host": "127.0.0.1", "port": api_port}, database=out / "gcs.sqlite",
                         runs=out / "runs", mission=settings or MissionSettings())
    server = Server(config, token="")
    oplog.console_level("warning")
    return server.start_thread()


def fly_through_the_api(server: Server, scenario: Path, processes: list[subprocess.Popen], what: str,
                        vehicles: int, land: bool = False) -> dict:
    """Wait for the fleet, upload ``scenario`` (to land at the end if ``land``), start it and show it live until
    it ends and is recorded; the mission as the API shows it."""
    with httpx.Client(base_url=server.url, timeout=30) as client:
        print(f"ground station API: {server.url} (OpenAPI at {server.url}/docs)")
        print(f"web console: {server.url.removesuffix('/api/v1')}/ (open it in a browser to watch the flight)")
        _wait_ready(client, processes, what, vehicles)
        r = client.post("/missions", content=scenario.read_bytes(), headers={"content-type": "application/yaml"},
                        params={"land": "true"} if land else None)
        r.raise_for_status()
        mission_id = r.json()["id"]
        print(f"uploaded {scenario.name} as mission {mission_id}")
        r = client.post(f"/missions/{mission_id}/start")
        if r.status_code != 202:
            raise SystemExit(f"start refused: {r.json()['detail']}")
        ready_s = None
        with status_line(file=sys.stdout) as line:
            while True:
                mission = client.get(f"/missions/{mission_id}").json()
                if ready_s is None and (ready_s := (mission.get("progress") or {}).get("planner_ready_s")):
                    tqdm.write(f"planner ready in {ready_s:.1f} s (obstacle map, guide, predictor, untimed cycles)",
                               file=sys.stdout)
                line.set_description_str(_describe(mission))
                if mission["state"] in TERMINAL and mission["recording"]:  # recorded: result and plot written
                    break
                time.sleep(0.5)
    return mission


def _report(mission: dict, streams: dict) -> int:
    print(f"mission {mission['state']}" + (f": {mission['reason']}" if mission["reason"] else ""))
    m = mission["result"] or {}
    for key, label, fmt in TABLE6:
        if key in m:
            print(f"{label:<24} {fmt.format(m[key])}")
    print_cycles(m)
    for sysid, s in streams.items():
        if s["setpoints"] > 1:
            print(f"{f'setpoints at vehicle {sysid}':<24} {s['setpoints']} received, gap p50 {s['gap_p50_ms']:.1f}  "
                  f"p99 {s['gap_p99_ms']:.1f}  max {s['gap_max_ms']:.1f} ms")
    if mission["recording"]:
        folder = Path(mission["recording"]).parent
        print(f"telemetry log            {mission['recording']}  (pymavlink: mavlogdump.py {mission['recording']})")
        print(f"result and plot          {folder / 'result.json'}  {folder / 'flight.png'}")
    return 0 if mission["state"] == "completed" else 1
