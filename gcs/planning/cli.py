"""``gcs plan``: fly a scenario offline, planner cycle by cycle against the simulator."""

from __future__ import annotations

import json
from pathlib import Path

from gcs.core.settings import find_scenario
from gcs.planning.runner import fly_mission
from gcs.planning.scenario import load_scenario, parse_scenario
from gcs.vehicle.disturbance import Disturbances

TABLE6 = (  # metric, label, format: the paper's Table 6 rows, then ours
    ("reached_target", "reach target", "{}"),
    ("collision", "collision", "{}"),
    ("min_obstacle_clearance_m", "min clearance (m)", "{:.2f}"),
    ("total_distance_m", "total distance (m)", "{:.2f}"),
    ("flight_time_s", "flight time (s)", "{:.2f}"),
    ("mean_speed_mps", "speed (m/s)", "{:.2f}"),
    ("tracking_error_m", "tracking error (m)", "{:.2f}"),
    ("formation_stability", "formation stability", "{:.2%}"),
    ("compute_time_s", "calculation time (s)", "{:.1f}"),
    ("realtime_ratio", "compute / flight time", "{:.2f}"),
    ("warm_up_s", "start-up, not counted (s)", "{:.1f}"),
)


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
    wind = Disturbances.load(args.wind) if args.wind else None
    mission = fly_mission(scenario, wind)
    m = mission.metrics
    for key, label, fmt in TABLE6:
        print(f"{label:<24} {fmt.format(m[key])}")
    c = m["planning_cycle_ms"]
    print(f"{'planning cycle (ms)':<24} p50 {c['p50']:.1f}  p95 {c['p95']:.1f}  max {c['max']:.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"scenario": scenario.name, "method": scenario.planner.method,
                                         "predictor": scenario.planner.predictor, **m}, indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        from gcs.plots import plot_mission

        plot_mission(scenario, mission, args.plot)
        print(f"wrote {args.plot}")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("plan", help="fly a scenario offline: receding-horizon planner against the simulator",
                       description="Plan a scenario cycle by cycle (100 ms) while the simulated formation flies "
                       "it; prints the paper's Table 6 row.")
    p.add_argument("scenario", help="scenario file, or a name in the scenario folders (the packaged: paper, pocket)")
    p.add_argument("--method", choices=["proposed", "apf-fixed", "mass-point"])
    p.add_argument("--predictor", help="proposed method's predictor (default: the scenario's)")
    p.add_argument("--step", type=float, help="apf-fixed Delta_r (paper: 0.01 or 0.005)")
    p.add_argument("--rp", type=float, help="apf-fixed k_rep (paper: 20)")
    p.add_argument("--time-limit", type=float, help="s of flight before giving up")
    p.add_argument("--wind", type=Path, help="disturbance file for the simulated flight (default: calm)")
    p.add_argument("--json", type=Path)
    p.add_argument("--plot", type=Path, help="PNG: 3-D paths among the obstacles, x/y/z, J1-J4 and cycle time")
    p.set_defaults(func=plan_command)
