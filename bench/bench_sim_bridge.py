"""The largest simulated fleet that holds real time, and CPU per vehicle, with PX4's default telemetry, for each
way of giving the vehicles ports (a socket each, or one shared socket: the fleet file's ``ports``).

    .venv/bin/python bench/bench_sim_bridge.py [--sizes 4 16 32 64] [--ports per_vehicle shared]
                                               [--json bench/results/sim_bridge.json]

Each fleet flies (armed, taken off, holding at 2.5 m) and streams every default stream (about
260 messages a second a vehicle) to UDP ports where nobody listens, so the kernel drops them: the
cost measured is the simulator's alone. Two measurements per size: unpaced (as fast as it
goes: simulated seconds per wall second and CPU seconds per simulated second), then paced at
speed 1.0 for a few seconds, where "holds real time" means that no chunk finished more than
HELD_LAG behind the wall clock (then no telemetry is late by more than that: a chunk finishing
a millisecond late is scheduling jitter on a shared machine, not a fleet too large).
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

from pymavlink.dialects.v20 import common as ma

from sim_bridge.fleet import FleetConfig, SimFleet
from sim_bridge.run import Runner

HELD_LAG = 0.05  # s: five chunks
PORT = 29500  # nobody listens here; vehicles send into the void, which the kernel drops


def airborne_fleet(size: int, ports: str = "per_vehicle") -> SimFleet:
    """``size`` vehicles of both paper types in a grid 3 m apart, armed and climbing to hold at 2.5 m."""
    vehicles = [{"sysid": k + 1, "type": ("quad_a", "quad_b")[k % 2], "spawn": [3.0 * (k % 8), 3.0 * (k // 8), 0.0],
                 "gcs_port": PORT} for k in range(size)]
    fleet = SimFleet(FleetConfig.model_validate({"name": f"bench{size}", "prearm_delay": 0.0, "ports": ports,
                                                 "vehicles": vehicles}))
    for ap in fleet.autopilots:
        ap.command(ma.MAV_CMD_NAV_TAKEOFF, (float("nan"),) * 7, 0.0)
        ap.command(ma.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0) + (float("nan"),) * 5, 0.0)
    return fleet


def measure(size: int, ports: str, unpaced_s: float, paced_s: float) -> dict:
    fleet = airborne_fleet(size, ports)
    try:
        runner = Runner(fleet, speed=1e9)  # no sleeping: as fast as it goes
        runner.run(2.0)  # take off and settle outside the timings
        fast = Runner(fleet, speed=1e9).run(unpaced_s)
        paced = Runner(fleet, speed=1.0).run(paced_s)
    finally:
        fleet.close()
    return {
        "vehicles": size,
        "ports": ports,
        "real_time_factor": unpaced_s / fast.wall_s,
        "cpu_s_per_sim_s": fast.cpu_s / unpaced_s,
        "cpu_ms_per_vehicle_per_sim_s": 1e3 * fast.cpu_s / unpaced_s / size,
        "paced_late_share": paced.late_chunks / paced.chunks,
        "paced_resyncs": paced.resyncs,
        "paced_max_lag_s": paced.max_lag_s,
        "paced_cpu_share": paced.cpu_s / paced.wall_s,
        "messages_per_s": fleet.counts().get("sent", 0) / fleet.now,
        "send_errors": fleet.counts().get("send_errors", 0),
        "holds_real_time": paced.resyncs == 0 and paced.max_lag_s <= HELD_LAG,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 32, 64])
    parser.add_argument("--ports", nargs="+", choices=["per_vehicle", "shared"], default=["per_vehicle", "shared"])
    parser.add_argument("--unpaced", type=float, default=5.0, help="simulated seconds timed unpaced")
    parser.add_argument("--paced", type=float, default=8.0, help="seconds run at speed 1.0")
    parser.add_argument("--json", type=Path, default=Path("bench/results/sim_bridge.json"))
    args = parser.parse_args()

    airborne_fleet(1).step()  # compile (or load the cache) outside the timings
    print(f"cpu: {platform.processor() or platform.machine()}; default PX4 onboard telemetry, 10 ms chunks")
    print(f"{'vehicles':>8} {'ports':>11} {'x real time':>11} {'CPU s/sim s':>11} {'CPU ms/veh/s':>12} {'msgs/s':>8} "
          f"{'late @1x':>8} {'max lag':>8} {'holds 1x':>8}")
    rows = []
    for n, ports in ((n, ports) for n in args.sizes for ports in args.ports):
        rows.append(r := measure(n, ports, args.unpaced, args.paced))
        print(f"{r['vehicles']:>8} {r['ports']:>11} {r['real_time_factor']:>11.2f} {r['cpu_s_per_sim_s']:>11.3f} "
              f"{r['cpu_ms_per_vehicle_per_sim_s']:>12.2f} {r['messages_per_s']:>8.0f} "
              f"{100 * r['paced_late_share']:>7.1f}% {1e3 * r['paced_max_lag_s']:>6.1f}ms "
              f"{'yes' if r['holds_real_time'] else 'no':>8}", flush=True)
    largest = {}
    for ports in args.ports:
        held = [r["vehicles"] for r in rows if r["holds_real_time"] and r["ports"] == ports]
        largest[ports] = max(held) if held else 0
        print(f"largest fleet that holds real time, ports {ports}: {largest[ports] or 'none'} vehicles")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"rows": rows, "largest_real_time_fleet": largest}, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
