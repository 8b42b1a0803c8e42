"""``gcs``: the Formation ground-control station.

Commands:
  fly             headless closed-loop formation flight behind a virtual leader (no MAVLink)
  demo            fly the paper mission through the ground station and its REST API against a
                  simulated PX4-like fleet (or, with --px4, real PX4 SITL autopilots), live; print the
                  Table 6 row, the .tlog and the plot
  serve           run the ground station (configs/gcs.yaml): MAVLink links, missions, REST API
  warmup          compile the numba kernels into the cache, once (the install runs it; any command that
                  needs them runs it too)
  vehicle-types   list and validate the vehicle types (the settings' folders, then the packaged ones)
  datagen         fly simulated training/test data for one vehicle type
  train           train a trajectory-predictor network
  evaluate-predictors  the paper's Tables 3-5 for every predictor
  calibrate       fly a bounded excitation on live vehicles and record it for learning
  campaign        many missions (or trainings) from one document, on a local Ray instance or a Ray cluster
  learn           learn a vehicle's closed-loop response from its flight logs (.ulg, .tlog)
  plan            fly a scenario offline with the receding-horizon planner (Table 6)
  record          fly a scenario (offline, or over MAVLink) and keep it as a regression recording
  replay          read a recorded .tlog back: paths, Table 6 metrics, damage
  logs            what flight logs (PX4 .ulg, MAVLink .tlog) hold for learning a vehicle
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import get_args

from pydantic import ValidationError

from gcs.core.configfile import describe
from gcs.core.settings import STATION_CONFIG, LogLevel, configure
from gcs.core.vehicle_types import VehicleConfigError, load_vehicle_type, load_vehicle_types

# the commands that never run a numba kernel; every other one has them compiled before it starts
NO_KERNELS = {"vehicle-types", "logs", "warmup"}


def demo(args: argparse.Namespace) -> int:
    from gcs.demo import run_demo
    from gcs.link.px4_sitl import Px4SitlError, sitl_dir

    try:
        px4 = None if args.px4 is None else sitl_dir(args.px4 or None)  # --px4 alone: PX4_SITL_DIR
    except Px4SitlError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return run_demo(args.out, args.base_port, args.api_port, args.speed, px4, args.px4_first_instance)


def serve(args: argparse.Namespace) -> int:
    from gcs.station.serve import serve as run

    return run(args.config, args.host, args.log_level)


def warmup(args: argparse.Namespace) -> int:
    from gcs.core.jit import CACHE_DIR
    from gcs.planning.warmup import compile_kernels

    if not compile_kernels():
        print(f"the kernels are compiled, in {CACHE_DIR}")
    return 0


def vehicle_types(args: argparse.Namespace) -> int:
    try:
        types = ([load_vehicle_type(p) for p in args.files] if args.files
                 else list(load_vehicle_types(args.dir).values()))
    except VehicleConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    width = max([10, *(len(t.name) for t in types)])
    print(f"{'name':<{width}} {'mass (kg)':>9} {'hover w (rad/s)':>15} {'hover throttle':>14} {'max T/W':>7}  "
          "description")
    for t in types:
        print(f"{t.name:<{width}} {t.airframe.mass:>9.3f} {t.hover_speed:>15.1f} {t.hover_throttle:>14.3f} "
              f"{t.max_thrust_to_weight:>7.2f}  {t.description}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gcs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--settings", type=Path, metavar="FILE", dest="settings_file",
                        help="settings file (default: $FORMATION_GCS_SETTINGS, "
                        "else ~/.config/formation-gcs/settings.yaml)")
    for name, what in (("vehicle-types", "vehicle-type files"), ("scenarios", "scenario files"),
                       ("models", "trained predictors")):
        parser.add_argument(f"--{name}", type=Path, action="append", metavar="DIR",
                            dest=f"settings_{name.replace('-', '_')}",  # subcommands have options of these names
                            help=f"a folder of {what}, searched before the packaged ones (repeatable; "
                            f"overrides $FORMATION_GCS_{name.upper().replace('-', '_')} and the settings file)")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="fly the paper mission through the ground station against a simulated fleet",
                       description="Start a sim-bridge fleet of the paper's four vehicles, the ground station and "
                       "its API; upload the paper scenario over REST, fly it in real time with live "
                       "progress, print the Table 6 row and where the .tlog and plot are. The headless "
                       "closed-loop flight is `gcs fly`.")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="database and runs folder (default: out/demo)")
    p.add_argument("--base-port", type=int, default=24540, help="vehicle i sends to this + i (default: 24540)")
    p.add_argument("--api-port", type=int, default=8601, help="API port on 127.0.0.1 (default: 8601)")
    p.add_argument("--speed", type=float, default=1.0, help="simulator speed factor (default: real time)")
    p.add_argument("--px4", nargs="?", const="", metavar="DIR",
                   help="fly real PX4 SITL autopilots (SIH) from the PX4 build DIR (default: $PX4_SITL_DIR; a "
                   "`make px4_sitl` build's build/px4_sitl_default) instead of sim-bridge, the scenario paper_px4 "
                   "(found in the scenario folders); instance k sends to UDP 14540 + k (--base-port is unused)")
    p.add_argument("--px4-first-instance", type=int, default=0, metavar="K",
                   help="with --px4: the first PX4 instance number (default 0: UDP 14540-14543)")
    p.set_defaults(func=demo)
    p = sub.add_parser("serve", help="run the ground station: MAVLink links, missions, REST API",
                       description="Run the ground station from a config file (links, API bind, database, "
                       "mission settings). With GCS_API_TOKEN set, every request needs it as a bearer token.")
    p.add_argument("--config", type=Path, default=STATION_CONFIG, help="default: the packaged gcs.yaml")
    p.add_argument("--host", help="bind the API here instead of the config's api.host (not loopback: needs a token)")
    p.add_argument("--log-level", choices=get_args(LogLevel),
                   help="the operational log's level, on stderr and in each mission's runs/<id>/mission.log "
                   "(default: the settings' log_level, else info)")
    p.set_defaults(func=serve)
    p = sub.add_parser("warmup", help="compile the numba kernels into the cache, once",
                       description="Compile the vehicle model's and the planner's numba kernels into the cache "
                       "folder (under $NUMBA_CACHE_DIR, else $XDG_CACHE_HOME or ~/.cache), with progress, unless "
                       "they are there. The install runs it, and every command that flies or plans runs it "
                       "first, so that no flight and no readiness timeout waits on the compiler.")
    p.set_defaults(func=warmup)
    p = sub.add_parser("vehicle-types", help="list and validate vehicle-type files",
                       description="Validate vehicle-type YAML files and show hover rotor speed, hover "
                       "throttle and thrust-to-weight of each.")
    p.add_argument("files", nargs="*", type=Path, help="files to check (default: every file in --dir)")
    p.add_argument("--dir", type=Path, help="folder of types (default: the settings' folders, then the packaged one)")
    p.set_defaults(func=vehicle_types)
    from gcs.calibration.cli import add_commands as add_calibration
    from gcs.campaign.cli import add_commands as add_campaign
    from gcs.logs.cli import add_commands as add_logs
    from gcs.mission.cli import add_commands as add_planning
    from gcs.mission.recordings import add_commands as add_recording
    from gcs.mission.recordings import add_replay_command as add_replay
    from gcs.prediction.cli import add_commands, run
    from gcs.vehicle.fly import add_commands as add_fly

    add_calibration(sub)
    add_campaign(sub)
    add_fly(sub)
    add_logs(sub)
    add_commands(sub)
    add_planning(sub)
    add_recording(sub)
    add_replay(sub)
    args = parser.parse_args(argv)
    try:
        configure(args.settings_vehicle_types, args.settings_scenarios, args.settings_models, args.settings_file)
    except ValidationError as exc:
        parser.error(f"settings: {describe(exc)}")
    except FileNotFoundError as exc:
        parser.error(str(exc))
    return run(_with_kernels, args)


def _with_kernels(args: argparse.Namespace) -> int:
    if args.command not in NO_KERNELS:
        from gcs.planning.warmup import compile_kernels

        compile_kernels()
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
