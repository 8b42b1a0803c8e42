"""``gcs``: the Formation ground-control station.

Commands:
  demo            fly the paper's four-vehicle formation (closed loop, gusty wind) and
                  print its tracking and formation summary; writes JSON and a plot
  vehicle-types   list and validate the vehicle types in configs/vehicles
  datagen         fly simulated training/test data for one vehicle type
  train           train a trajectory-predictor network
  evaluate-predictors  the paper's Tables 3-5 for every predictor
  plan            fly a scenario offline with the receding-horizon planner (Table 6)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gcs.paths import GUSTY_WIND, VEHICLES_DIR
from gcs.vehicle.params import VehicleConfigError, load_vehicle_type, load_vehicle_types


def demo(args: argparse.Namespace) -> int:
    """Until the ground station flies over MAVLink, the demo is the closed-loop formation flight."""
    from sim_bridge.cli import add_fly_arguments, run_fly

    fly = argparse.ArgumentParser()
    add_fly_arguments(fly)
    out = args.out
    run_fly(fly.parse_args([
        "--leader", "figure8", "--speed", "10", "--duration", "30",
        "--wind", str(GUSTY_WIND),
        "--json", str(out / "demo.json"), "--plot", str(out / "demo.png"),
    ]))
    return 0


def vehicle_types(args: argparse.Namespace) -> int:
    try:
        types = ([load_vehicle_type(p) for p in args.files] if args.files
                 else list(load_vehicle_types(args.dir).values()))
    except VehicleConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{'name':<10} {'mass (kg)':>9} {'hover w (rad/s)':>15} {'hover throttle':>14} {'max T/W':>7}  description")
    for t in types:
        print(f"{t.name:<10} {t.airframe.mass:>9.3f} {t.hover_speed:>15.1f} {t.hover_throttle:>14.3f} "
              f"{t.max_thrust_to_weight:>7.2f}  {t.description}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gcs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="fly the paper formation closed-loop and print its summary",
                       description="Fly the paper's A-B-A-B formation on a 10 m/s figure-eight for 30 s "
                       "in gusty wind (configs/wind/gusty.yaml) and print tracking and formation statistics.")
    p.add_argument("--out", type=Path, default=Path("out"), help="folder for demo.json and demo.png (default: out)")
    p.set_defaults(func=demo)
    p = sub.add_parser("vehicle-types", help="list and validate vehicle-type files",
                       description="Validate vehicle-type YAML files and show hover rotor speed, hover "
                       "throttle and thrust-to-weight of each.")
    p.add_argument("files", nargs="*", type=Path, help="files to check (default: every file in --dir)")
    p.add_argument("--dir", type=Path, default=VEHICLES_DIR, help="folder of types (default: %(default)s)")
    p.set_defaults(func=vehicle_types)
    from gcs.planning.cli import add_commands as add_planning
    from gcs.prediction.cli import add_commands, run

    add_commands(sub)
    add_planning(sub)
    args = parser.parse_args(argv)
    return run(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
