"""The station's event loop with a 64-vehicle fleet: what receiving its telemetry and streaming its setpoints costs,
and whether the loop (which the planner and the API share) ever stalls.

    .venv/bin/python -m bench.bench_links [--vehicles 64] [--ports shared per_vehicle] [--seconds 10]
                                          [--json bench/results/links.json]

`sim-bridge run` serves the fleet in its own process (PX4's onboard telemetry, which the station turns down to
its STREAM_RATES once it hears each vehicle); the station hears every vehicle on one udpin link (shared ports) or
one udpin link per vehicle, then streams SET_POSITION_TARGET_LOCAL_NED to all of them at SETPOINT_RATE. Over the
timed seconds: the station process's CPU share, its CPU per message received, the messages and setpoints per
second, and how late a 10 ms timer on the same loop fired (a stall delays every task on the loop by as much).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from gcs.core.frames import VehicleFrame
from gcs.core.setpoints import SETPOINT_RATE
from gcs.link.station import GroundStation

PORT = 28000  # the fleet sends here (shared) or to PORT + i (per vehicle)
TICK = 0.01  # s: the loop-lag probe's period
HEARD_TIMEOUT = 120.0  # s for every vehicle to be heard and introduced


def fleet_file(folder: Path, vehicles: int, ports: str) -> Path:
    spec = [{"sysid": k + 1, "type": ("quad_a", "quad_b")[k % 2], "spawn": [3.0 * (k % 8), 3.0 * (k // 8), 0.0]}
            for k in range(vehicles)]
    path = folder / f"fleet-{ports}.yaml"
    path.write_text(yaml.safe_dump({"name": f"links{vehicles}", "ports": ports, "base_port": PORT,
                                    "prearm_delay": 0.0, "vehicles": spec}))
    return path


async def probe(lags: list[float]) -> None:
    """How late each TICK's wake-up comes: the loop's stalls."""
    while True:
        due = time.perf_counter() + TICK
        await asyncio.sleep(TICK)
        lags.append(time.perf_counter() - due)


async def measure(vehicles: int, ports: str, seconds: float) -> dict:
    urls = ([f"udpin:127.0.0.1:{PORT}"] if ports == "shared"
            else [f"udpin:127.0.0.1:{PORT + k}" for k in range(vehicles)])
    station = await GroundStation(urls).start()
    streams = []
    try:
        deadline = time.monotonic() + HEARD_TIMEOUT
        while not (len(station.vehicles) == vehicles and all(
                "SYS_AUTOSTART" in v.state.params for v in station.vehicles.values())):
            if time.monotonic() > deadline:
                raise TimeoutError(f"heard {len(station.vehicles)} of {vehicles} vehicles")
            await asyncio.sleep(0.2)
        await asyncio.sleep(2.0)  # the stream rates set, the telemetry settled
        hold = (np.zeros(3), np.zeros(3), np.zeros(3))
        streams = [v.stream(VehicleFrame(np.zeros(3)), lambda t: hold, SETPOINT_RATE, 0.0, True).start()
                   for v in station.vehicles.values()]
        lags: list[float] = []
        ticker = asyncio.create_task(probe(lags))
        received0 = sum(v.state.quality.received for v in station.vehicles.values())
        sent0 = sum(s.sent for s in streams)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        await asyncio.sleep(seconds)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        ticker.cancel()
        received = sum(v.state.quality.received for v in station.vehicles.values()) - received0
        sent = sum(s.sent for s in streams) - sent0
        return {"vehicles": vehicles, "ports": ports, "links": len(urls), "cpu_share": cpu / wall,
                "messages_per_s": received / wall, "setpoints_per_s": sent / wall,
                "cpu_us_per_message": 1e6 * cpu / (received + sent),
                "loop_lag_p99_ms": 1e3 * float(np.percentile(lags, 99)), "loop_lag_max_ms": 1e3 * max(lags)}
    finally:
        for s in streams:
            await s.stop()
        await station.stop()


def run(vehicles: int, ports: str, seconds: float, folder: Path) -> dict:
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "run", str(fleet_file(folder, vehicles, ports))],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           env=os.environ | {"PYTHONUNBUFFERED": "1"})
    try:
        for line in sim.stdout:
            if line.startswith("sim-bridge: serving"):
                break
        return asyncio.run(measure(vehicles, ports, seconds))
    finally:
        sim.terminate()
        sim.communicate(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--vehicles", type=int, default=64)
    parser.add_argument("--ports", nargs="+", choices=["shared", "per_vehicle"], default=["shared", "per_vehicle"])
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds timed with every stream running")
    parser.add_argument("--json", type=Path, default=Path("bench/results/links.json"))
    args = parser.parse_args()
    print(f"{'vehicles':>8} {'ports':>11} {'links':>5} {'CPU':>6} {'msgs/s':>7} {'setpts/s':>8} {'us/msg':>7} "
          f"{'lag p99':>8} {'lag max':>8}")
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for ports in args.ports:
            rows.append(r := run(args.vehicles, ports, args.seconds, Path(folder)))
            print(f"{r['vehicles']:>8} {r['ports']:>11} {r['links']:>5} {100 * r['cpu_share']:>5.0f}% "
                  f"{r['messages_per_s']:>7.0f} {r['setpoints_per_s']:>8.0f} {r['cpu_us_per_message']:>7.1f} "
                  f"{r['loop_lag_p99_ms']:>6.1f}ms {r['loop_lag_max_ms']:>6.1f}ms", flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"rows": rows}, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
