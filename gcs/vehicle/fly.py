"""Headless closed-loop formation flight (``gcs fly``): the vehicles follow a virtual leader with offsets.

No MAVLink here: the fleet is stepped directly, as the data generator and the tests do. It is
the station's offline tool for the formation controller, so it lives on the station's side.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.core.formation import Formation, FormationError, load_formation
from gcs.core.metrics import formation_summary, tracking_error
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import VehicleConfigError, VehicleType, load_vehicle_types
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.dynamics import rotor_speed_from_throttle
from gcs.vehicle.simulation import Fleet
from gcs.vehicle.trajectories import Circle, FigureEight, Trajectory, Waypoints, curve_size_for, line

CHUNK_STEPS = 1000  # 1 s of flight per compiled call: Python overhead is nil, memory modest
SETTLE_TIME = 3.0  # s flown after a rest-to-rest leader stops, so the summary sees the vehicles settle


@dataclass
class FormationFlight:
    """Time series of one flight: per step, the state at its start and the inputs applied."""

    time: np.ndarray  # (T,) s
    leader: np.ndarray  # (T, 3) virtual-leader position
    target: np.ndarray  # (T, N, 3) each vehicle's reference point
    state: np.ndarray  # (T, N, 12)
    throttle: np.ndarray  # (T, N, 4)
    rotor_speed: np.ndarray  # (T, N, 4) rad/s
    sysids: list[int]
    types: list[str]
    offsets: np.ndarray  # (N, 3)

    @property
    def position(self) -> np.ndarray:
        return self.state[:, :, :3]

    def summary(self) -> dict:
        err = tracking_error(self.position, self.target)
        dt = float(self.time[1] - self.time[0])
        acc = np.diff(self.state[:, :, 3:6], axis=0) / dt
        vehicles = [
            {
                "sysid": sid,
                "type": vtype,
                "rms_tracking_error_m": float(np.sqrt(np.mean(err[:, k] ** 2))),
                "max_tracking_error_m": float(err[:, k].max()),
                "max_axis_speed_mps": float(np.abs(self.state[:, k, 3:6]).max()),
                "max_axis_acceleration_mps2": float(np.abs(acc[:, k]).max()),
                "mean_throttle": float(self.throttle[:, k].mean()),
            }
            for k, (sid, vtype) in enumerate(zip(self.sysids, self.types, strict=True))
        ]
        return {
            "duration_s": float(self.time[-1] + dt),
            "steps": len(self.time),
            "leader_distance_m": float(np.linalg.norm(np.diff(self.leader, axis=0), axis=1).sum()),
            "vehicles": vehicles,
            "formation": formation_summary(self.position, self.offsets),
        }

    def write_json(self, path: str | Path, every: int = 20) -> None:
        """Summary plus the series decimated to every ``every`` steps (50 Hz by default)."""
        s = slice(None, None, every)
        doc = {
            "summary": self.summary(),
            "series": {
                "time": self.time[s].tolist(),
                "leader": self.leader[s].tolist(),
                "target": self.target[s].tolist(),
                "state": self.state[s].tolist(),
                "throttle": self.throttle[s].tolist(),
                "rotor_speed": self.rotor_speed[s].tolist(),
            },
        }
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(doc))


def fly_formation(
    formation: Formation,
    types: list[VehicleType],
    leader: Trajectory,
    duration: float,
    disturbances: Disturbances | None = None,
    observers: bool | None = None,
) -> FormationFlight:
    """Fly ``duration`` seconds; vehicles start at rest at leader(0) + offset."""
    offsets = formation.offsets
    start, _, _ = leader.sample(np.zeros(1))
    fleet = Fleet(types, Fleet.hovering_at(start[0] + offsets), disturbances, observers=observers)
    steps = round(duration / fleet.dt)
    if steps < 2:
        raise ValueError(f"duration {duration} s is shorter than two steps")
    time = np.arange(steps) * fleet.dt
    pos, vel, acc = leader.sample(time)
    target = pos[:, None, :] + offsets[None]
    chunks = []
    for a in range(0, steps, CHUNK_STEPS):
        b = min(a + CHUNK_STEPS, steps)
        n = b - a
        chunks.append(fleet.run(target[a:b],
                                np.broadcast_to(vel[a:b, None], (n, fleet.size, 3)),
                                np.broadcast_to(acc[a:b, None], (n, fleet.size, 3))))
    state = np.concatenate([c.state for c in chunks])
    throttle = np.concatenate([c.throttle for c in chunks])
    return FormationFlight(
        time=time, leader=pos, target=target, state=state, throttle=throttle,
        rotor_speed=rotor_speed_from_throttle(throttle, fleet.params),
        sysids=[v.sysid for v in formation.vehicles], types=[t.name for t in types], offsets=offsets,
    )


# ---------------------------------------------------------------------------------------------- gcs fly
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
            raise SystemExit("gcs fly: --leader waypoints needs --waypoints 'x,y,z x,y,z ...'")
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
    p.add_argument("--wind", type=Path, default=None, help="disturbance file (e.g. configs/wind/gusty.yaml)")
    p.add_argument("--seed", type=int, default=None, help="override the disturbance file's seed")
    p.add_argument("--no-observer", action="store_true", help="switch the RBF disturbance observers off")
    p.add_argument("--json", type=Path, default=None, help="write summary and 50 Hz series as JSON here")
    p.add_argument("--plot", type=Path, default=None, help="write a PNG of paths and errors here")


def run_fly(args: argparse.Namespace) -> int:
    """Fly as the options say; print the summary, write the JSON and plot asked for."""
    from gcs.core.plots import plot_formation_flight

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
    return 0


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




def add_commands(sub) -> None:
    """``gcs fly`` on the ``gcs`` command's subparsers."""
    p = sub.add_parser("fly", help="headless closed-loop formation flight (no MAVLink)",
                       description="Fly the formation of a scenario behind a virtual leader with the "
                       "paper's dynamics and sliding-mode controller; print tracking and formation statistics.")
    add_fly_arguments(p)
    p.set_defaults(func=run_fly)
