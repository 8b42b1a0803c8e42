"""Training and test data: closed-loop flights of one vehicle type, recorded at 1 kHz.

Every trajectory is one simulated vehicle of the type following a planner-like reference
(:mod:`gcs.prediction.references`) under the SMC controller, in seeded wind; all
trajectories fly as one batch. The recording keeps per step the full state (the paper's
[x, y, z, roll, pitch, yaw] and the velocities and Euler rates that the controller
needs), the throttle applied, and the references, so a test set can be re-flown closed loop.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.core.progress import progress_bar
from gcs.core.vehicle_types import VehicleType
from gcs.prediction.references import planner_like
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.dynamics import DT
from gcs.vehicle.simulation import Fleet

CHUNK_STEPS = 1000  # 1 s of flight per compiled call; one progress tick each
FORMAT = "formation-gcs-flight-data/1"
DITHER = 0.03  # throttle excitation, standard deviation per rotor (see generate)
DITHER_HOLD = 0.01  # s each excitation value is held
# Multiples of the wind file's amplitudes, shared evenly among the flights: calm and light.
# Gusts cannot be predicted from the past, and a model trained on strong ones learns an
# average push that is wrong on calm days (see README, "Trajectory prediction").
WIND_LEVELS = (0.0, 0.25)


class FlightDataError(ValueError):
    """A data file that is missing, unreadable or not flight data."""


@dataclass
class FlightData:
    """Recorded flights of one vehicle type; arrays are (trajectory, step, ...), float32."""

    vehicle_type: str
    dt: float
    state: np.ndarray  # (N, T, 12)
    throttle: np.ndarray  # (N, T, 4)
    ref_position: np.ndarray  # (N, T, 3)
    ref_velocity: np.ndarray  # (N, T, 3)
    ref_yaw: np.ndarray  # (N, T)
    meta: dict = field(default_factory=dict)

    @property
    def trajectories(self) -> int:
        return self.state.shape[0]

    @property
    def steps(self) -> int:
        return self.state.shape[1]

    def subset(self, trajectories: slice | np.ndarray) -> FlightData:
        return FlightData(self.vehicle_type, self.dt, self.state[trajectories], self.throttle[trajectories],
                          self.ref_position[trajectories], self.ref_velocity[trajectories],
                          self.ref_yaw[trajectories], dict(self.meta))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "vehicle_type": self.vehicle_type, "dt": self.dt, **self.meta}
        np.savez(path, meta=np.array(json.dumps(meta)), state=self.state, throttle=self.throttle,
                 ref_position=self.ref_position, ref_velocity=self.ref_velocity, ref_yaw=self.ref_yaw)
        return path

    @classmethod
    def load(cls, path: str | Path) -> FlightData:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                meta = json.loads(str(f["meta"]))
                if meta.get("format") != FORMAT:
                    raise FlightDataError(f"{path}: not flight data (format {meta.get('format')!r}, want {FORMAT!r})")
                arrays = {k: f[k] for k in ("state", "throttle", "ref_position", "ref_velocity", "ref_yaw")}
        except FlightDataError:
            raise
        except (OSError, ValueError, KeyError) as exc:
            raise FlightDataError(f"cannot read flight data {path}: {exc}") from exc
        vehicle_type, dt = meta.pop("vehicle_type"), meta.pop("dt")
        meta.pop("format")
        return cls(vehicle_type, dt, meta=meta, **arrays)


def scaled(disturbances: Disturbances, level: float) -> Disturbances:
    """The same wind with every force and torque amplitude times ``level``."""
    w = disturbances.wind
    wind = w.model_copy(update={
        "mean": [level * v for v in w.mean], "gust_std": [level * v for v in w.gust_std],
        "sinusoids": [s.model_copy(update={"amplitude": [level * a for a in s.amplitude]}) for s in w.sinusoids],
    })
    return disturbances.model_copy(update={"wind": wind})


def generate(vehicle_type: VehicleType, trajectories: int, duration: float, seed: int,
             disturbances: Disturbances | None = None, wind_levels: tuple[float, ...] = WIND_LEVELS,
             dither: float = DITHER, progress: bool = True) -> FlightData:
    """Fly ``trajectories`` planner-like references of ``duration`` s with one vehicle type each.

    The trajectories are shared evenly among ``wind_levels``, multiples of the wind in
    ``disturbances``, so that a model learns to read the wind from the history instead
    of assuming one. ``dither`` is the standard deviation of a random throttle offset per
    rotor, drawn afresh every ``DITHER_HOLD`` s: in closed loop the throttle is nearly a
    function of the state, and the dither makes its effect identifiable. The references,
    the dither and the wind all derive from ``seed``: the same call gives the same data.
    """
    refs = planner_like(trajectories, duration, DT, seed)
    disturbances = (disturbances or Disturbances()).model_copy(update={"seed": seed})
    steps = refs.position.shape[1]
    state = np.empty((trajectories, steps, 12), np.float32)
    throttle = np.empty((trajectories, steps, 4), np.float32)
    level_of = np.asarray(wind_levels)[np.arange(trajectories) * len(wind_levels) // trajectories]
    dither_rng = np.random.default_rng([seed, 1])
    hold = round(DITHER_HOLD / DT)
    with progress_bar(total=trajectories * steps * DT, unit="s", desc=f"datagen {vehicle_type.name}",
                      disable=not progress,
                      bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s flown [{elapsed}<{remaining}]") as bar:
        for level in np.unique(level_of):
            rows = np.flatnonzero(level_of == level)
            fleet = Fleet([vehicle_type] * len(rows), Fleet.hovering_at(refs.position[rows, 0], refs.yaw[rows, 0]),
                          scaled(disturbances, float(level)), streams=rows)
            for t0 in range(0, steps, CHUNK_STEPS):
                t1 = min(t0 + CHUNK_STEPS, steps)

                def window(a, t0=t0, t1=t1, rows=rows):
                    return np.swapaxes(a[rows, t0:t1], 0, 1)

                offset = None
                if dither > 0:
                    blocks = dither_rng.normal(0.0, dither, (-(-(t1 - t0) // hold), len(rows), 4))
                    offset = np.repeat(blocks, hold, axis=0)[:t1 - t0]
                chunk = fleet.run(window(refs.position), window(refs.velocity), None, window(refs.yaw), offset)
                state[rows, t0:t1] = np.swapaxes(chunk.state, 0, 1)
                throttle[rows, t0:t1] = np.swapaxes(chunk.throttle, 0, 1)
                bar.update(len(rows) * (t1 - t0) * DT)
    meta = {"seed": seed, "trajectories": trajectories, "duration_s": duration, "dither": dither,
            "wind": disturbances.wind.model_dump(), "wind_level": level_of.tolist()}
    return FlightData(vehicle_type.name, DT, state, throttle, refs.position.astype(np.float32),
                      refs.velocity.astype(np.float32), refs.yaw.astype(np.float32), meta)
