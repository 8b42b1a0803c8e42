"""``sim-bridge``: the built-in quadrotor simulator.

Commands:
  fly   headless closed-loop formation flight behind a virtual leader (no MAVLink)
  run   a fleet of simulated vehicles that speak MAVLink like PX4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from gcs.core.settings import PAPER_SCENARIO
from gcs.formation import FormationError, load_formation
from gcs.trajectories import Circle, FigureEight, Trajectory, Waypoints, curve_size_for, line
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.params import VehicleConfigError, load_vehicle_types

SETTLE_TIME = 3.0  # s flown after a rest-to-rest leader stops, so the summary sees the vehicles settle


def parse_points(text: str) -> np.ndarray:
    """'x,y,z x,y,z ...' (or ';'-separated) -> (K, 3) array."""
    try:
        pts = [[float(c) for c in p.split(",")] for p in text.replace(";", " ").split()]
        arr = np.array(pts, dtype=np.float64)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"waypoints must look like '0,0,0 50,0,10': {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise argparse.ArgumentTypeError("every waypoint needs three coordinates x,y,z")
    return arr


def build_leader(args: argparse.Namespace, start: np.ndarray) -> Trajectory:
    """The leader trajectory the options describe, starting at ``start``."""
    if args.leader == "line":
        return line(start, start + np.array([args.length, 0.0, 0.0]), speed=args.speed)
    if args.leader == "waypoints":
        if args.waypoints is None:
            raise SystemExit("sim-bridge fly: --leader waypoints needs --waypoints 'x,y,z x,y,z ...'")
        return Waypoints(np.vstack([start, start + args.waypoints]), speed=args.speed)
    size = args.size if args.size else curve_size_for(args.speed)
    cls = Circle if args.leader == "circle" else FigureEight
    return cls(start=start, speed=args.speed, size=size)


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=Path, default=PAPER_SCENARIO,
                   help="scenario file whose 'formation' section lists the vehicles (default: %(default)s)")
    p.add_argument("--leader", choices=["line", "circle", "figure8", "waypoints"], default="figure8",
                   help="virtual-leader trajectory (default: %(default)s)")
    p.add_argument("--speed", type=float, default=10.0, help="leader cruise/peak speed, m/s (default: %(default)s)")
    p.add_argument("--size", type=float, default=None,
                   help="circle radius or figure-eight half-width, m (default: speed^2 / 4 m/s^2, "
                   "which keeps the per-axis acceleration under the 5 m/s^2 limit)")
    p.add_argument("--length", type=float, default=200.0, help="line length along +x, m (default: %(default)s)")
    p.add_argument("--waypoints", type=parse_points, default=None,
                   help="points relative to the leader start, e.g. '50,0,10 50,50,10'")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to fly (default: 20 for curves, until the leader stops + 3 s otherwise)")
    p.add_argument("--wind", type=Path, default=None, help="disturbance file (e.g. gcs/core/data/wind/gusty.yaml)")
    p.add_argument("--seed", type=int, default=None, help="override the disturbance file's seed")
    p.add_argument("--no-observer", action="store_true", help="switch the RBF disturbance observers off")
    p.add_argument("--json", type=Path, default=None, help="write summary and 50 Hz series as JSON here")
    p.add_argument("--plot", type=Path, default=None, help="write a PNG of paths and errors here")


def run_fly(args: argparse.Namespace) -> dict:
    """Fly as the options say; print and return the summary."""
    from gcs.plots import plot_formation_flight
    from sim_bridge.flight import fly_formation

    try:
        formation = load_formation(args.vehicles)
        types = formation.vehicle_types(load_vehicle_types())
        disturbances = Disturbances.load(args.wind) if args.wind else Disturbances()
    except (FormationError, VehicleConfigError, ValueError) as exc:
        raise SystemExit(f"error: {exc}") from exc
    if args.seed is not None:
        disturbances = disturbances.model_copy(update={"seed": args.seed})
    leader = build_leader(args, np.array(formation.leader_start, dtype=np.float64))
    duration = args.duration or (leader.duration + SETTLE_TIME if np.isfinite(leader.duration) else 20.0)
    flight = fly_formation(formation, types, leader, duration, disturbances,
                           observers=False if args.no_observer else None)
    summary = flight.summary()
    print_summary(summary, f"{args.leader} at {args.speed:g} m/s, {duration:g} s"
                  + (f", wind {args.wind} seed {disturbances.seed}" if args.wind else ", no wind")
                  + (", observers off" if args.no_observer else ""))
    if args.json:
        flight.write_json(args.json)
        print(f"wrote {args.json}")
    if args.plot:
        plot_formation_flight(flight, args.plot, title=f"{args.leader}, {args.speed:g} m/s")
        print(f"wrote {args.plot}")
    return summary


def print_summary(summary: dict, heading: str) -> None:
    print(f"Closed-loop formation flight: {heading}")
    print(f"{'sysid':>5} {'type':<8} {'rms err (m)':>11} {'max err (m)':>11} {'max |v| (m/s)':>13} "
          f"{'max |a| (m/s2)':>14} {'throttle':>8}")
    for v in summary["vehicles"]:
        print(f"{v['sysid']:>5} {v['type']:<8} {v['rms_tracking_error_m']:>11.3f} {v['max_tracking_error_m']:>11.3f} "
              f"{v['max_axis_speed_mps']:>13.2f} {v['max_axis_acceleration_mps2']:>14.2f} {v['mean_throttle']:>8.3f}")
    f = summary["formation"]
    if f:
        print(f"formation: max pair error {f['max_pair_error_m']:.3f} m, rms {f['rms_pair_error_m']:.3f} m, "
              f"all pairs within {f['tolerance_m']} m for {100 * f['all_pairs_within_tolerance']:.2f} % of steps "
              f"(paper's UAV1-UAV2 stability {100 * f['paper_stability']:.2f} %)")


def run_fleet(args: argparse.Namespace) -> int:
    """Serve the fleet until SIGINT/SIGTERM (or --duration); print where each vehicle talks."""
    import signal

    from sim_bridge.fleet import FleetConfigError, SimFleet, load_fleet
    from sim_bridge.run import Runner

    try:
        config, scenario = load_fleet(args.fleet)
        fleet = SimFleet(config, scenario, base_port=args.base_port)
    except (FleetConfigError, VehicleConfigError) as exc:
        raise SystemExit(f"error: {exc}") from exc
    except OSError as exc:
        raise SystemExit(f"error: cannot open the vehicles' UDP sockets: {exc}") from exc
    runner = Runner(fleet, args.speed)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: runner.request_stop())
    print(f"sim-bridge: fleet {config.name!r}, {fleet.size} vehicles, speed {args.speed:g}x"
          + (", MAVLink 2 signing on" if config.signing_key else ""))
    print(f"{'sysid':>5} {'type':<8} {'listens on':<21} {'sends to':<21} {'home (lat, lon, alt)'}")
    for v, ep, home in zip(config.vehicles, fleet.endpoints, fleet.homes, strict=True):
        local, remote = ":".join(map(str, ep.address)), ":".join(map(str, ep.remote))
        print(f"{v.sysid:>5} {v.type:<8} {local:<21} {remote:<21} "
              f"{home.lat / 1e7:.7f}, {home.lon / 1e7:.7f}, {home.alt / 1e3:.2f}", flush=True)
    try:
        stats = runner.run(args.duration)
    finally:
        fleet.close()
    counts = " ".join(f"{k}={n}" for k, n in sorted(fleet.counts().items()))
    print(f"sim-bridge: stopped at t={fleet.now:.2f} s after {stats.wall_s:.2f} s wall, "
          f"{stats.cpu_s:.2f} s CPU, {stats.late_chunks} late chunks; {counts}", flush=True)
    streams = fleet.setpoint_streams()
    for sysid, stream in streams.items():
        if stream["setpoints"] > 1:
            print(f"  vehicle {sysid}: {stream['setpoints']} setpoints, gap p50 {stream['gap_p50_ms']:.1f} ms "
                  f"p99 {stream['gap_p99_ms']:.1f} ms max {stream['gap_max_ms']:.1f} ms", flush=True)
    if args.stats is not None:
        args.stats.parent.mkdir(parents=True, exist_ok=True)
        args.stats.write_text(json.dumps({"sim_time_s": fleet.now, "wall_s": stats.wall_s, "cpu_s": stats.cpu_s,
                                          "late_chunks": stats.late_chunks, "counts": fleet.counts(),
                                          "setpoint_streams": streams}, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim-bridge", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    fly = sub.add_parser("fly", help="headless closed-loop formation flight (no MAVLink)",
                         description="Fly the formation of a scenario behind a virtual leader with the "
                         "paper's dynamics and sliding-mode controller; print tracking and formation statistics.")
    add_fly_arguments(fly)
    run = sub.add_parser("run", help="a fleet of simulated PX4 vehicles over MAVLink 2 / UDP",
                         description="Simulate the fleet of a fleet file: each vehicle a MAVLink 2 endpoint "
                         "(own sysid, compid 1) sending to 127.0.0.1:base_port + i and answering whoever talks "
                         "to it, all stepped as one batch at 1 kHz. Stop with Ctrl-C or SIGTERM.")
    run.add_argument("fleet", type=Path, help="fleet file, e.g. gcs/core/data/fleets/paper4.yaml")
    run.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default: 1)")
    run.add_argument("--base-port", type=int, default=None,
                     help="vehicle i sends to this port + i (default: the file's base_port, 14540)")
    run.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    run.add_argument("--stats", type=Path, default=None,
                     help="on stop, write the link counters and each vehicle's setpoint-stream gaps here (JSON)")
    args = parser.parse_args(argv)
    if args.command == "fly":
        run_fly(args)
        return 0
    if not args.speed > 0:
        parser.error("--speed must be positive")
    return run_fleet(args)


if __name__ == "__main__":
    sys.exit(main())
