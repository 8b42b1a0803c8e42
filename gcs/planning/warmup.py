"""Compile the planner's kernels once, by planning the paper's mission with each predictor that has kernels.

The station (``gcs serve``, ``gcs demo``, ``gcs plan``) calls :func:`compile_kernels` before its first mission,
so that no planning cycle of a flight waits on the compiler.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import IO

import numpy as np

from gcs.core.jit import CompileJob, compile_once
from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.planner import build_problem, warm_up
from gcs.vehicle import warmup as vehicle

GROUP = "planner"
ABOUT_S = 20  # s on one core of a 2-core machine, after the vehicle's (bench/cold_start.py)


def _plan_with(predictor: str) -> Callable[[], None]:
    """A job that builds the paper's problem (obstacle map, guide) and runs the untimed cycles with ``predictor``."""
    def run() -> None:
        scenario = load_scenario(PAPER_SCENARIO)
        scenario = scenario.model_copy(update={"planner": scenario.planner.model_copy(update={"predictor": predictor})})
        problem = build_problem(scenario, scenario.formation.vehicle_types(load_vehicle_types()))
        history = np.zeros((len(scenario.formation.vehicles), problem.predictor.history_length, 12))
        history[:, :, :3] = scenario.starts()[:, None]
        warm_up(problem, np.asarray(scenario.formation.leader_start, dtype=np.float64), history)
    return run


JOBS = (CompileJob("map, guide, leader paths, point-mass predictor", _plan_with("mass_point")),
        CompileJob("physics predictor", _plan_with("physics")),
        CompileJob("learned predictor's nominal dynamics", _plan_with("cnn_lstm_stream")))


def compile_kernels(file: IO[str] | None = None) -> float:
    """Compile the vehicle's and the planner's kernels unless they are cached; the seconds it took."""
    return vehicle.compile_kernels(file) + compile_once(GROUP, JOBS, ABOUT_S, file)
