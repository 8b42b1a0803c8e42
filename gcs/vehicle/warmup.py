"""Compile the vehicle model's kernels once, with the simulator's own work: a fleet of every type in gusty wind.

The simulator (``sim-bridge run``), the data generator and the planner's physics predictor all fly these kernels;
each calls :func:`compile_kernels` before anything waits on them.
"""

from __future__ import annotations

from typing import IO

import numpy as np

from gcs.core.jit import CompileJob, compile_once
from gcs.core.vehicle_types import load_vehicle_types
from gcs.vehicle.disturbance import Disturbances, SensorNoise, Sinusoid, WindConfig, wind_series
from gcs.vehicle.simulation import Fleet

GROUP = "vehicle"
ABOUT_S = 15  # s on one core of a 2-core machine (bench/cold_start.py)
# every term of the wind and sensor models switched on, so that no branch of the kernels is left for later
WIND = Disturbances(seed=1, sensor_noise=SensorNoise(position=0.01, velocity=0.01, attitude=0.001, rate=0.001),
                    wind=WindConfig(mean=[1.0, -0.5, 0.0, 0.0, 0.0, 0.0], gust_std=[0.5, 0.5, 0.2, 0.0, 0.0, 0.0],
                                    sinusoids=[Sinusoid(frequency=0.5, amplitude=[0.2] * 6)]))


def _fly_fleet() -> None:
    types = list(load_vehicle_types().values())
    starts = np.array([[2.0 * i, 0.0, 5.0] for i in range(len(types))])
    fleet = Fleet(types, Fleet.hovering_at(starts), WIND)
    fleet.run(np.repeat(starts[None], 10, axis=0))


def _wind_series() -> None:
    wind_series(WIND, np.arange(2), 10, 1e-3)


JOBS = (CompileJob("a fleet of every type in gusty wind", _fly_fleet),
        CompileJob("wind series", _wind_series))


def compile_kernels(file: IO[str] | None = None) -> float:
    """Compile the vehicle kernels unless they are cached; the seconds it took."""
    return compile_once(GROUP, JOBS, ABOUT_S, file)
