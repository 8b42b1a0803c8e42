"""Compile the planner's kernels once, by planning the paper's mission with each predictor that has kernels.

The station (``gcs serve``, ``gcs demo``, ``gcs plan``) calls :func:`compile_kernels` before its first mission,
so that no planning cycle of a flight waits on the compiler.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import IO

import numpy as np

from gcs.core.jit import CompileJob, compile_once, compiled
from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.planner import Problem, build_problem, warm_up
from gcs.vehicle import warmup as vehicle

GROUP = "planner"
ABOUT_S = 20  # s on one core of a 2-core machine (bench/cold_start.py)


def paper_problem(predictor: str) -> tuple[Problem, np.ndarray, np.ndarray]:
    """The paper's mission planned with ``predictor``: (problem, leader start, history of vehicles at rest)."""
    scenario = load_scenario(PAPER_SCENARIO)
    scenario = scenario.model_copy(update={"planner": scenario.planner.model_copy(update={"predictor": predictor})})
    problem = build_problem(scenario, scenario.formation.vehicle_types(load_vehicle_types()))
    history = np.zeros((len(scenario.formation.vehicles), problem.predictor.history_length, 12))
    history[:, :, :3] = scenario.starts()[:, None]
    return problem, np.asarray(scenario.formation.leader_start, dtype=np.float64), history


def _plan_with(predictor: str) -> Callable[[], None]:
    """A job that builds the paper's problem (obstacle map, guide) and runs the untimed cycles with ``predictor``."""
    return lambda: warm_up(*paper_problem(predictor))


# the physics predictor flies the vehicle model's fleet: last, so that it finds the vehicle's kernels compiled
JOBS = (CompileJob("map, guide, leader paths, point-mass predictor", _plan_with("mass_point")),
        CompileJob("learned predictor's controller and nominal dynamics", _plan_with("cnn_lstm_stream")),
        CompileJob("physics predictor", _plan_with("physics")))


def _vehicle_quietly() -> float:
    with open(os.devnull, "w") as quiet:
        return vehicle.compile_kernels(quiet)


def compile_kernels(file: IO[str] | None = None) -> float:
    """Compile the vehicle's and the planner's kernels unless they are cached; the seconds it took.

    When neither is cached and there is a second core, the vehicle's compile in a second process while this one
    compiles the planner's, whose last job (the physics predictor flies the vehicle model) waits for it.
    """
    if compiled(vehicle.GROUP) or compiled(GROUP) or len(os.sched_getaffinity(0)) < 2:
        return vehicle.compile_kernels(file) + compile_once(GROUP, JOBS, ABOUT_S, file)
    file = sys.stderr if file is None else file
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        beside = pool.submit(_vehicle_quietly)
        print(f"compiling the vehicle kernels (first run only, about {vehicle.ABOUT_S:.0f} s) in a second process",
              file=file, flush=True)
        jobs = (*JOBS[:-1], CompileJob("waiting for the vehicle's", beside.result), JOBS[-1])
        seconds = compile_once(GROUP, jobs, ABOUT_S + 5, file)
        vehicle_s = beside.result()
    if vehicle_s:
        print(f"compiled the vehicle kernels in {vehicle_s:.0f} s, in a second process", file=file, flush=True)
    return seconds + vehicle_s
