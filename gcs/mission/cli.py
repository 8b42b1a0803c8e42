"""``gcs plan``: fly a scenario on virtual time, by a flight path (offline, or over MAVLink), and print Table 6."""

from __future__ import annotations

import json
from pathlib import Path

from gcs.core.methods import METHOD_NAMES
from gcs.core.scenario import load_scenario, parse_scenario
from gcs.core.settings import find_scenario
from gcs.mission.flight_paths import flight_paths

TABLE6 = (  # metric, label, format: the paper's Table 6 rows, then ours
    ("reached_target", "reach target", "{}"),
    ("collision", "collision", "{}"),
    ("vehicle_contact", "two vehicles touched", "{}"),
    ("under_safety_distance", "under safety distance", "{}"),
    ("min_obstacle_clearance_m", "min clearance (m)", "{:.2f}"),
    ("min_geofence_margin_m", "min inside geofence (m)", "{:.2f}"),
    ("min_vehicle_distance_m", "min vehicle distance (m)", "{:.2f}"),
    ("min_separation_excess_m", "beyond separation (m)", "{:+.2f}"),
    ("total_distance_m", "total distance (m)", "{:.2f}"),
    ("flight_time_s", "flight time (s)", "{:.2f}"),
    ("mean_speed_mps", "speed (m/s)", "{:.2f}"),
    ("tracking_error_m", "tracking error (m)", "{:.2f}"),
    ("formation_stability", "formation stability", "{:.2%}"),
    ("compute_time_s", "calculation time (s)", "{:.1f}"),
    ("realtime_ratio", "compute / flight time", "{:.2f}"),
    ("planner_ready_s", "planner start (s)", "{:.1f}"),
)


def print_cycles(m: dict) -> None:
    """The planning cycle's times: on the wall clock (what the deadline sees) and on its thread's processor clock
    (what the planner costs, whatever else the machine runs)."""
    for key, label in (("planning_cycle_ms", "planning cycle (ms)"), ("planning_cycle_cpu_ms", "  processor time")):
        if key in m:
            c = m[key]
            print(f"{label:<24} p50 {c['p50']:.1f}  p95 {c['p95']:.1f}  max {c['max']:.1f}")


def plan_command(args) -> int:
    path = find_scenario(args.scenario)
    scenario = load_scenario(path)
    updates = {k: v for k, v in (("method", args.method), ("predictor", args.predictor),
                                 ("fixed_step", args.step), ("fixed_rp", args.rp),
                                 ("time_limit", args.time_limit)) if v is not None}
    if updates:  # validated as the file was: a value out of the schema's range is an error naming field and limit
        doc = scenario.model_dump(mode="json")
        scenario = parse_scenario({**doc, "planner": {**doc["planner"], **updates}},
                                  source=f"{path} with the command line's options")
    flown = flight_paths()[args.path]()(scenario, wind=args.wind)
    mission = flown.mission
    print(f"mission {flown.state.value}" + (f": {flown.reason}" if flown.reason else ""))
    if mission is None:
        return 1
    m = mission.metrics
    for key, label, fmt in TABLE6:
        if key in m:  # None: nothing to measure it by (no obstacle's clearance on a map without any)
            print(f"{label:<24} {'none' if m[key] is None else fmt.format(m[key])}")
    print_cycles(m)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"scenario": scenario.name, "method": scenario.planner.method,
                                         "predictor": scenario.planner.predictor, "path": args.path,
                                         "state": flown.state.value, "reason": flown.reason, **m}, indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        from gcs.core.plots import plot_mission

        plot_mission(scenario, mission, args.plot)
        print(f"wrote {args.plot}")
    return 0 if flown.state.value == "completed" else 1


def add_commands(sub) -> None:
    p = sub.add_parser("plan", help="fly a scenario on virtual time: offline, or the whole station over MAVLink",
                       description="Fly a scenario through the ground station's mission executor on virtual time, "
                       "planning cycle by cycle (100 ms); prints the paper's Table 6 row. --path offline flies the "
                       "vehicle model directly (reproducible bit for bit); --path mavlink flies simulated PX4 "
                       "vehicles over in-memory MAVLink, the planner charged its measured compute time.")
    p.add_argument("scenario", help="scenario file, or a name in the scenario folders (the packaged: paper, pocket)")
    p.add_argument("--path", choices=sorted(flight_paths()), default="offline", help="default: offline")
    p.add_argument("--method", choices=METHOD_NAMES)
    p.add_argument("--predictor", help="proposed method's predictor (default: the scenario's)")
    p.add_argument("--step", type=float, help="apf-fixed Delta_r (paper: 0.01 or 0.005)")
    p.add_argument("--rp", type=float, help="apf-fixed k_rep (paper: 20)")
    p.add_argument("--time-limit", type=float, help="s of flight before giving up")
    p.add_argument("--wind", type=Path, help="disturbance file for the simulated flight (default: calm)")
    p.add_argument("--json", type=Path)
    p.add_argument("--plot", type=Path, help="PNG: 3-D paths among the obstacles, x/y/z, J1-J4 and cycle time")
    p.set_defaults(func=plan_command)
