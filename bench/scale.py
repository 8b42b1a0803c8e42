"""How the station's cost grows with the fleet: 4 to 64 simulated vehicles, and 1 to 8 PX4 SITL vehicles.

    .venv/bin/python bench/scale.py [--sizes 4 8 16 32 64] [--px4 1 2 4 8] [--virtual] [--json bench/results/scale.json]

Every size flies the same cluttered map (configs/scenarios/fleet64.yaml's seven cylinders) in a grid of
half type A, half type B, 3 m apart. Live rows fly as `gcs demo` does: a `sim-bridge run` fleet over UDP, one port per
vehicle, `gcs serve`'s station and API in this process, the planner in its own process, in real time. Each row gives:

- the outcome (reached, collision, the nearest pair beyond its separation minimum), speed, tracking and stability;
- the planning cycle p50 / p95 (wall clock, ms) and the setpoint gap p99 at the worst vehicle (kernel arrival stamps);
- the CPU per vehicle per second of the run (upload to result, wall clock), ms: the station (this process: the event
  loop, links, API), the planner (its process) and the simulator (PX4's instances, for PX4 rows, with the planner);
- for sim rows, the fleet landed at the end with POST /fleet/land: ms from the call to the last vehicle's
  acknowledgement (every vehicle told at once).

``--virtual`` adds `gcs plan --path mavlink` (the whole station over in-memory MAVLink on virtual time) for each
size, as wall seconds per second of flight per vehicle, and its ratio to the 4-vehicle paper mission's. ``--px4``
flies the same shape on PX4 SITL (SIH) instances (needs PX4_SITL_DIR). The table ends with the cost's growth: the
exponent b of cost ~ vehicles^b fitted over the sizes (1: linear, flat per vehicle).
Run it on a quiet machine: the live rows are real time.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.demo import fly
from gcs.mission.flight_paths import flight_paths

MAP = Path(__file__).parents[1] / "configs" / "scenarios" / "fleet64.yaml"
COLUMNS = (  # key, header, format
    ("vehicles", "N", "{:d}"), ("reached_target", "reached", "{}"), ("collision", "collided", "{}"),
    ("min_separation_excess_m", "sep+ m", "{:+.2f}"), ("mean_speed_mps", "m/s", "{:.2f}"),
    ("tracking_error_m", "track m", "{:.2f}"), ("formation_stability", "stab", "{:.0%}"),
    ("cycle_p50_ms", "cyc p50", "{:.0f}"), ("cycle_p95_ms", "cyc p95", "{:.0f}"),
    ("setpoint_gap_p99_ms", "gap p99", "{:.1f}"), ("station_cpu_ms", "stn ms/v/s", "{:.1f}"),
    ("planner_cpu_ms", "plan ms/v/s", "{:.1f}"), ("sim_cpu_ms", "sim ms/v/s", "{:.1f}"),
    ("land_ack_ms", "land ack ms", "{:.0f}"),
)


def scenario_doc(n: int, px4: bool = False) -> dict:
    """The map's scenario with an n-vehicle grid, half of each type; for ``px4`` PX4's stock SIH quadrotor, as
    configs/scenarios/paper_px4.yaml flies it."""
    doc = yaml.safe_load(MAP.read_text())
    doc["name"] = f"scale{n}"
    doc["formation"]["shape"]["types"] = ({"px4_sih_quadx": n} if px4 else
                                          {"quad_a": n - n // 2, "quad_b": n // 2} if n > 1 else {"quad_a": 1})
    if px4:
        doc["planner"]["predictor"] = "response"
    return doc


def fleet_file(folder: Path, n: int) -> Path:
    scenario = folder / f"scale{n}.yaml"
    scenario.write_text(yaml.safe_dump(scenario_doc(n)))
    fleet = folder / f"fleet{n}.yaml"
    fleet.write_text(yaml.safe_dump({"name": f"scale{n}", "scenario": scenario.name, "base_port": 14540,
                                     "prearm_delay": 5.0}))
    return fleet


def cpu() -> tuple[float, float]:
    """CPU seconds of this process and of its finished children."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def row_of(n: int, result: dict, wall_s: float, station_s: float, planner_s: float, sim_s: float,
           gaps: list[float]) -> dict:
    per = 1e3 / max(n * wall_s, 1e-9)  # ms per vehicle per second of the run
    cycle = result.get("planning_cycle_ms", {})
    return {"vehicles": n, **{k: result.get(k) for k in ("reached_target", "collision", "min_separation_excess_m",
                                                         "mean_speed_mps", "tracking_error_m",
                                                         "formation_stability", "flight_time_s")},
            "cycle_p50_ms": cycle.get("p50"), "cycle_p95_ms": cycle.get("p95"),
            "setpoint_gap_p99_ms": max(gaps) if gaps else None,
            "station_cpu_ms": station_s * per, "planner_cpu_ms": planner_s * per, "sim_cpu_ms": sim_s * per}


def live_sim(n: int, folder: Path, base_port: int, api_port: int) -> dict:
    own0, children0 = cpu()
    started = time.monotonic()
    mission, stats = fly(folder / f"live{n}", base_port, api_port, fleet=fleet_file(folder, n), land_after=True)
    own1, children1 = cpu()
    result = mission.get("result") or {}
    wall = time.monotonic() - started
    sim_s = float(stats.get("cpu_s", 0.0))
    gaps = [s["gap_p99_ms"] for s in stats.get("setpoint_streams", {}).values() if s["setpoints"] > 1]
    # the planner's process and the simulator are this process's children, both finished by now
    row = row_of(n, result, wall, own1 - own0, children1 - children0 - sim_s, sim_s, gaps)
    landed = stats.get("fleet_land") or {}
    # the fleet landed at the end (POST /fleet/land): from the call to the last vehicle's acknowledgement
    acked = len(landed.get("acknowledged", [])) == n
    return row | {"state": mission["state"], "reason": mission["reason"],
                  "land_ack_ms": 1e3 * landed["seconds"] if acked else None, "land_acknowledged": acked}


def live_px4(n: int, folder: Path, api_port: int) -> dict:
    from gcs.demo import fly_through_the_api, serve
    from gcs.link.px4_sitl import Px4Fleet, sitl_dir

    path = folder / f"px4_{n}.yaml"
    path.write_text(yaml.safe_dump(scenario_doc(n, px4=True)))
    scenario = load_scenario(path)
    fleet = Px4Fleet.for_scenario(sitl_dir(), folder / f"px4_{n}", scenario)
    server = serve(folder / f"px4_{n}", fleet.links, api_port)
    own0, children0 = cpu()
    started = time.monotonic()
    try:
        fleet.start()
        mission = fly_through_the_api(server, path, fleet.processes, "PX4 instance", n)
    finally:
        fleet.stop()
        server.stop_thread()
    own1, children1 = cpu()
    # PX4's own CPU is its children's: the planner's share is not told apart from it here
    return row_of(n, mission.get("result") or {}, time.monotonic() - started, own1 - own0, 0.0,
                  children1 - children0, []) | {
        "state": mission["state"], "reason": mission["reason"]}


def virtual(scenario) -> dict:
    started = time.monotonic()
    flown = flight_paths()["mavlink"]()(scenario, progress=False)
    wall = time.monotonic() - started
    result = flown.result or {}
    n = len(scenario.formation.vehicles)
    flight = float(result.get("flight_time_s") or 1.0)
    return {"vehicles": n, "state": flown.state.value, "wall_s": wall, "flight_time_s": flight,
            "wall_per_vehicle_second": wall / (n * flight), "reached_target": result.get("reached_target")}


def growth(rows: list[dict], key: str) -> float | None:
    """b of key ~ vehicles^b, least squares in log-log over the rows that have it."""
    pts = [(r["vehicles"], r[key]) for r in rows if r.get(key) and r["vehicles"] > 0]
    if len(pts) < 2:
        return None
    n, y = np.log(np.array(pts, dtype=np.float64)).T
    return float(np.polyfit(n, y, 1)[0])


def show(title: str, rows: list[dict]) -> None:
    print(f"\n{title}")
    print("  ".join(f"{h:>10}" for _, h, _ in COLUMNS))
    for r in rows:
        print("  ".join(f"{'-' if r.get(k) is None else f.format(r[k]):>10}" for k, _, f in COLUMNS))
    for key in ("cycle_p50_ms", "station_cpu_ms", "planner_cpu_ms", "sim_cpu_ms", "land_ack_ms"):
        b = growth(rows, key)
        if b is not None:
            print(f"  {key}: grows as vehicles^{b:.2f}" + (" per vehicle" if key.endswith("cpu_ms") else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="*", default=[4, 8, 16, 32, 64])
    parser.add_argument("--px4", type=int, nargs="*", default=[])
    parser.add_argument("--virtual", action="store_true", help="also time gcs plan --path mavlink per size")
    parser.add_argument("--json", type=Path, default=Path("bench/results/scale.json"))
    args = parser.parse_args()
    out: dict = {"sim": [], "px4": [], "virtual": []}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for k, n in enumerate(args.sizes):
            print(f"live: {n} sim-bridge vehicles over UDP through gcs serve", flush=True)
            out["sim"].append(live_sim(n, folder, 26000 + 100 * k, 8700 + k))
        show("sim-bridge vehicles, live over UDP", out["sim"])
        for k, n in enumerate(args.px4):
            print(f"live: {n} PX4 SITL vehicles through gcs serve", flush=True)
            out["px4"].append(live_px4(n, folder, 8750 + k))
        if out["px4"]:
            show("PX4 SITL vehicles, live over UDP", out["px4"])
        if args.virtual:
            paper = virtual(load_scenario(PAPER_SCENARIO))
            out["virtual"].append(paper | {"scenario": "paper"})
            for n in args.sizes:
                print(f"virtual time: {n} vehicles, gcs plan --path mavlink", flush=True)
                path = folder / f"virtual{n}.yaml"
                path.write_text(yaml.safe_dump(scenario_doc(n)))
                out["virtual"].append(virtual(load_scenario(path)) | {"scenario": path.stem})
            print(f"\n{'virtual time':<14}{'N':>4}{'wall s':>9}{'flight s':>10}{'wall/(N s)':>12}{'x paper':>9}")
            for r in out["virtual"]:
                ratio = r["wall_per_vehicle_second"] / paper["wall_per_vehicle_second"]
                r["ratio_to_paper"] = ratio
                print(f"{r['scenario']:<14}{r['vehicles']:>4}{r['wall_s']:>9.1f}{r['flight_time_s']:>10.1f}"
                      f"{r['wall_per_vehicle_second']:>12.3f}{ratio:>9.2f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
