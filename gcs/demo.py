"""`gcs demo`: the whole product in one command, the way a user drives it.

A `sim-bridge run` child process flies the paper's four PX4-like vehicles; the ground
station and its API run in this process; the demo uploads gcs/core/data/scenarios/paper.yaml
over REST, starts it, shows progress live and prints the Table 6 row, the setpoint streams
as the vehicles received them, and where the .tlog and the plot are. Ports are the demo's
own (base 24540), not PX4's 14540.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import httpx

from gcs.core.settings import PAPER_FLEET, PAPER_SCENARIO
from gcs.mission.executor import TERMINAL
from gcs.mission.settings import MissionSettings
from gcs.planning.cli import TABLE6
from gcs.processes import sim_bridge_command, stop
from gcs.serve import ServeConfig, Server

FLEET = PAPER_FLEET
SCENARIO = PAPER_SCENARIO
VEHICLES = 4
READY_TIMEOUT = 60.0  # s for the fleet to boot and pass its pre-arm checks (PX4 SITL: 4.5-7 s)


def _wait_ready(client: httpx.Client, sim: subprocess.Popen) -> None:
    deadline = time.monotonic() + READY_TIMEOUT
    while time.monotonic() < deadline:
        if sim.poll() is not None:
            raise SystemExit(f"sim-bridge exited with {sim.returncode}")
        vehicles = client.get("/vehicles").json()
        ready = [v for v in vehicles if v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"]]
        print(f"\rwaiting for the fleet: {len(ready)}/{VEHICLES} vehicles ready", end="", flush=True)
        if len(ready) == VEHICLES:
            print()
            return
        time.sleep(0.5)
    raise SystemExit(f"the fleet was not ready within {READY_TIMEOUT:g} s")


def _show(mission: dict) -> None:
    p = mission.get("progress") or {}
    to_go = p.get("to_go_m")
    print(f"\r{mission['state']:<10} {p.get('phase', ''):<24} cycle {p.get('cycles', 0):>4}  "
          f"t {p.get('elapsed_s', 0.0):5.1f} s  to go {'-' if to_go is None else f'{to_go:6.1f} m'}  "
          f"{100 * p.get('fraction', 0.0):5.1f} %", end="", flush=True)


def run_demo(out: Path, base_port: int = 24540, api_port: int = 8601, speed: float = 1.0) -> int:
    mission, streams = fly(out, base_port, api_port, speed)
    return _report(mission, streams)


def fly(out: Path, base_port: int = 24540, api_port: int = 8601, speed: float = 1.0) -> tuple[dict, dict]:
    """Fly the paper mission as the demo does: (the mission as the API shows it, the fleet's setpoint streams)."""
    out = out.resolve()
    stats = out / "sim_stats.json"
    stats.unlink(missing_ok=True)
    config = ServeConfig(links=[f"udpin:127.0.0.1:{base_port + i}" for i in range(VEHICLES)],
                         api={"host": "127.0.0.1", "port": api_port}, database=out / "gcs.sqlite",
                         runs=out / "runs", mission=MissionSettings())
    server = Server(config, token="").start_thread()
    sim = subprocess.Popen([*sim_bridge_command(), "run", str(FLEET), "--base-port", str(base_port),
                            "--speed", str(speed), "--stats", str(stats)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with httpx.Client(base_url=server.url, timeout=30) as client:
            print(f"ground station API: {server.url} (OpenAPI at {server.url}/docs)")
            print(f"web console: {server.url.removesuffix('/api/v1')}/ (open it in a browser to watch the flight)")
            _wait_ready(client, sim)
            r = client.post("/missions", content=SCENARIO.read_bytes(), headers={"content-type": "application/yaml"})
            r.raise_for_status()
            mission_id = r.json()["id"]
            print(f"uploaded {SCENARIO.name} as mission {mission_id}")
            r = client.post(f"/missions/{mission_id}/start")
            if r.status_code != 202:
                raise SystemExit(f"start refused: {r.json()['detail']}")
            while True:
                mission = client.get(f"/missions/{mission_id}").json()
                _show(mission)
                if mission["state"] in TERMINAL and mission["recording"]:  # recorded: result and plot written
                    break
                time.sleep(0.5)
            print()
    finally:
        stop(sim)  # the fleet stops and writes its statistics
        server.stop_thread()
    return mission, json.loads(stats.read_text())["setpoint_streams"] if stats.exists() else {}


def _report(mission: dict, streams: dict) -> int:
    print(f"mission {mission['state']}" + (f": {mission['reason']}" if mission["reason"] else ""))
    m = mission["result"] or {}
    for key, label, fmt in TABLE6:
        if key in m:
            print(f"{label:<24} {fmt.format(m[key])}")
    if "planning_cycle_ms" in m:
        c = m["planning_cycle_ms"]
        print(f"{'planning cycle (ms)':<24} p50 {c['p50']:.1f}  p95 {c['p95']:.1f}  max {c['max']:.1f}")
    for sysid, s in streams.items():
        if s["setpoints"] > 1:
            print(f"{f'setpoints at vehicle {sysid}':<24} {s['setpoints']} received, gap p50 {s['gap_p50_ms']:.1f}  "
                  f"p99 {s['gap_p99_ms']:.1f}  max {s['gap_max_ms']:.1f} ms")
    if mission["recording"]:
        folder = Path(mission["recording"]).parent
        print(f"telemetry log            {mission['recording']}  (pymavlink: mavlogdump.py {mission['recording']})")
        print(f"result and plot          {folder / 'result.json'}  {folder / 'flight.png'}")
    return 0 if mission["state"] == "completed" else 1
