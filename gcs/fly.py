"""Headless closed-loop formation flight: the vehicles follow a virtual leader with offsets.

No MAVLink here: the fleet is stepped directly, as the data generator and the tests do.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.formation import Formation
from gcs.metrics import formation_summary, tracking_error
from gcs.trajectories import Trajectory
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.dynamics import rotor_speed_from_throttle
from gcs.vehicle.params import VehicleType
from gcs.vehicle.simulation import Fleet

CHUNK_STEPS = 1000  # 1 s of flight per compiled call: Python overhead is nil, memory modest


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
