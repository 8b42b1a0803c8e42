"""The planner in a process of its own, so that neither the event loop nor the planner waits on the other's GIL.

The worker builds the mission's Problem once (and warms it up, untimed, as `gcs plan`
does), then plans one cycle per call, keeping the MOPSO memory, the random generator and
the leader's point between calls. Only the vehicles' histories go in and one cycle's
targets come out (a few kB per call).
"""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

_worker = {}


def _init(scenario_doc: dict, leader: list[float]) -> None:
    from gcs.core.scenario import parse_scenario
    from gcs.core.vehicle_types import load_vehicle_types
    from gcs.planning.planner import Problem, plan_cycle, single_threaded
    from gcs.planning.runner import WARM_UP_CYCLES
    from gcs.prediction.predictors import load_predictor

    single_threaded()
    scenario = parse_scenario(scenario_doc)
    types = scenario.formation.vehicle_types(load_vehicle_types())
    s = scenario.planner
    problem = Problem.build(scenario, types, load_predictor(
        "mass_point" if s.method == "mass-point" else s.predictor, types))
    history = np.zeros((len(types), problem.predictor.history_length, 12))
    history[:, :, :3] = scenario.starts()[:, None]
    memory = None
    for _ in range(WARM_UP_CYCLES):
        memory = plan_cycle(problem, leader, history, np.random.default_rng(s.mopso.seed), memory).memory
    _worker.update(problem=problem, rng=np.random.default_rng(s.mopso.seed), memory=None,
                   leader=np.asarray(leader, dtype=np.float64), plan_cycle=plan_cycle)


def _shape() -> tuple[int, int]:
    p = _worker["problem"].predictor
    return p.stride, p.history_length


def _plan(history: np.ndarray, skip: float):
    w = _worker
    started = time.perf_counter()
    if skip > 0 and w["memory"] is not None and w["memory"].velocity is not None:
        w["leader"] = w["leader"] + w["memory"].velocity * skip  # as the streams extrapolate the last segment
    plan = w["plan_cycle"](w["problem"], w["leader"], history, w["rng"], w["memory"])
    w["memory"], w["leader"] = plan.memory, plan.leader[-1]
    return (plan.leader, plan.targets, plan.velocity, plan.acceleration, plan.costs, (plan.step, plan.rp),
            time.perf_counter() - started)


class PlannerProcess:
    """``await loop.run_in_executor(None, ...)``-free: the methods return concurrent futures of the pool."""

    def __init__(self, scenario_doc: dict, leader):
        self.pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_init,
                                        initargs=(scenario_doc, list(map(float, leader))))

    def shape(self):
        """(predictor stride in ms, history length); waits for the build and warm-up."""
        return self.pool.submit(_shape)

    def plan(self, history: np.ndarray, skip: float = 0.0):
        """(leader (100, 3), targets, velocity, acceleration (100, N, 3), costs (4,), (Delta_r, k_rep), seconds).

        ``skip`` s: the segment starts that long after the previous one ended, the leader
        carried on at its end velocity meanwhile (a planner that cannot keep up)."""
        return self.pool.submit(_plan, history, skip)

    def close(self) -> None:
        """Stop the worker now, even mid-build or mid-cycle: a mission that ends leaves no planner behind."""
        workers = list((getattr(self.pool, "_processes", None) or {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for w in workers:  # shutdown alone lets a worker finish its warm-up, and outlive a stopped ground station
            w.terminate()
