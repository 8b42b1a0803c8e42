"""The planner as a mission's executor sees it: build and warm up once, then one cycle per call.

One :class:`PlanningSession` keeps what passes from cycle to cycle (the MOPSO memory, the
random generator, the leader's point). It runs in one of two places:

- :class:`PlannerProcess`, a process of its own, for flights on the wall clock: neither the
  event loop nor the planner waits on the other's GIL, and only the vehicles' histories go in
  and one cycle's targets come out (a few kB per call).
- :class:`InlinePlanner`, in the event loop's own thread, for flights on virtual time: the
  cycle runs while virtual time stands still, then the planner sleeps for what it is charged
  (what it measured, by default), so that a slow cycle is late on the virtual clock as it
  would be on the wall clock.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from typing import NamedTuple, Protocol

import numpy as np

from gcs.core.processes import die_with_parent
from gcs.core.scenario import Scenario, parse_scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.planner import Problem, build_problem, plan_cycle, single_threaded, warm_up
from gcs.vehicle.dynamics import DT


class Plan(NamedTuple):
    leader: np.ndarray  # (100, 3) one point per ms
    targets: np.ndarray  # (100, N, 3)
    velocity: np.ndarray  # (100, N, 3)
    acceleration: np.ndarray  # (100, N, 3)
    costs: np.ndarray  # (4,) J1..J4 as predicted
    params: tuple[float, float]  # chosen (Delta_r, k_rep)
    seconds: float  # the cycle's compute time, as measured where it ran
    cpu_seconds: float  # and the processor time its thread took: what the machine's load does not add to
    cut_short: bool  # the budget stopped the swarm's search before its iterations were done


class Planner(Protocol):
    async def start(self) -> tuple[int, int]:
        """Build and warm up; (predictor stride in ms, history length)."""

    async def plan(self, history: np.ndarray, skip: float = 0.0, budget: float | None = None,
                   max_speed: float = np.inf) -> Plan:
        """The next cycle from the vehicles' histories (N, L, 12).

        ``skip`` s: the segment starts that long after the previous one ended, the leader
        carried on at its end velocity meanwhile (a planner that cannot keep up). ``budget`` s:
        the search stops with the best plans found by then (None: the full search). ``max_speed`` m/s: the leader
        flies its path no faster (0: it brakes along it at the acceleration limit and stays, a pause)."""

    async def reform(self, scenario: Scenario, keep: list[int | None], moved: np.ndarray) -> None:
        """Plan the next cycles for ``scenario``'s formation: the vehicles ``keep`` (indices into the last one's;
        None: one that joins), each moved on to its new slot by ``moved`` (M, 3; a newcomer's row: its new slot's
        point)."""

    def close(self) -> None:
        """Stop now, even mid-build or mid-cycle."""


PlannerFactory = Callable[[Scenario, np.ndarray], Planner]  # (scenario, the leader's start point) -> planner


def expected_wait(waits: list[float]) -> float:
    """How long the next plan will take to come back: the slowest of the last ten, plus 10 ms.

    Measured on the loop's clock, round trip included, not the planner's own compute time:
    on virtual time a planner charged nothing is never late, whatever the machine's load."""
    return max(waits[-10:], default=0.0) + 0.01


class PlanningSession:
    """The mission's planning problem and what each cycle hands to the next."""

    def __init__(self, scenario: Scenario, leader):
        single_threaded()
        types = scenario.formation.vehicle_types(load_vehicle_types())
        self.problem = build_problem(scenario, types)
        history = np.zeros((len(types), self.problem.predictor.history_length, 12))
        history[:, :, :3] = scenario.starts()[:, None]
        self.leader = np.asarray(leader, dtype=np.float64)
        warm_up(self.problem, self.leader, history)
        self.rng = np.random.default_rng(scenario.planner.mopso.seed)
        self.memory = None
        self.moved = np.zeros(3)  # m/s: how the leader moved at the end of the last cycle

    @property
    def shape(self) -> tuple[int, int]:
        p = self.problem.predictor
        return p.stride, p.history_length

    def reform(self, scenario: Scenario, keep: list[int | None], moved: np.ndarray) -> None:
        """The formation after vehicles left or joined (see :meth:`Planner.reform`). The map, the guide and the
        predictor's networks stay: the guide keeps the margin of the formation as it was (a newcomer is one of the
        mission's types, so the predictor has its networks)."""
        p = self.problem
        named = scenario.formation.vehicle_types(load_vehicle_types())
        self.problem = Problem(scenario, p.gridmap, p.guide,
                               [named[row] if k is None else p.types[k] for row, k in enumerate(keep)], p.predictor)
        if self.memory is not None:
            self.memory = self.memory.kept(keep, moved)

    def plan(self, history: np.ndarray, skip: float, budget: float | None = None, max_speed: float = np.inf) -> Plan:
        started, cpu = time.perf_counter(), time.thread_time()
        deadline = None if budget is None else started + budget
        if skip > 0 and self.memory is not None and self.memory.velocity is not None:
            # as the streams carry the last segment on: each point at the velocity it moved with last (a leader held
            # at the map's edge keeps a velocity it does not move with)
            self.leader = self.leader + self.moved * skip
            self.memory = replace(self.memory, targets=self.memory.targets + self.memory.target_velocity * skip)
        cycle = plan_cycle(self.problem, self.leader, history, self.rng, self.memory, deadline, max_speed)
        self.memory, self.leader = cycle.memory, cycle.leader[-1]
        self.moved = (cycle.leader[-1] - cycle.leader[-2]) / DT
        return Plan(cycle.leader, cycle.targets, cycle.velocity, cycle.acceleration, cycle.costs,
                    (cycle.step, cycle.rp), time.perf_counter() - started, time.thread_time() - cpu, cycle.cut_short)


class InlinePlanner:
    """The session in this thread; each cycle then waits ``charge(measured seconds)`` on the loop's clock.

    For virtual time only: on the wall clock a cycle here would stall the setpoint streams.
    ``charge=None`` charges nothing (the offline path: plans are ready the moment they are
    asked for, and a flight is reproducible bit for bit). Every cycle runs the full search,
    whatever its budget, so that what is planned does not depend on the machine's speed.
    """

    def __init__(self, scenario: Scenario, leader, charge: Callable[[float], float] | None = float):
        self.scenario, self.leader, self.charge = scenario, leader, charge
        self.session: PlanningSession | None = None

    async def start(self) -> tuple[int, int]:
        self.session = PlanningSession(self.scenario, self.leader)
        return self.session.shape

    async def plan(self, history: np.ndarray, skip: float = 0.0, budget: float | None = None,
                   max_speed: float = np.inf) -> Plan:
        plan = self.session.plan(history, skip, None, max_speed)
        if self.charge is not None:
            await asyncio.sleep(self.charge(plan.seconds))
        return plan

    async def reform(self, scenario: Scenario, keep: list[int | None], moved: np.ndarray) -> None:
        self.session.reform(scenario, keep, moved)

    def close(self) -> None:
        self.session = None


_session: PlanningSession | None = None  # the worker process's


def _start(scenario_doc: dict, leader: list[float]) -> tuple[int, int]:
    """Build the session in the worker: a task, not the pool's initializer, so that its error comes back as it is
    (an initializer's error only breaks the pool: "a process ... terminated abruptly")."""
    global _session
    _session = PlanningSession(parse_scenario(scenario_doc), leader)
    return _session.shape


def _plan(history: np.ndarray, skip: float, budget: float | None, max_speed: float) -> Plan:
    return _session.plan(history, skip, budget, max_speed)


def _reform(scenario_doc: dict, keep: list[int | None], moved: np.ndarray) -> None:
    _session.reform(parse_scenario(scenario_doc), keep, moved)


class PlannerDiedError(RuntimeError):
    """The planner's process ended under the mission (killed, out of memory, crashed)."""


class PlannerProcess:
    """The session in a worker process of its own (spawned: no inherited threads or sockets), which dies with this
    one (gcs.core.processes.die_with_parent)."""

    def __init__(self, scenario: Scenario, leader):
        self.scenario_doc, self.leader = scenario.model_dump(mode="json"), list(map(float, leader))
        self.pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=die_with_parent, initargs=(os.getpid(),))
        self.workers: list[multiprocessing.Process] = []

    async def _call(self, fn, *args):
        future = self.pool.submit(fn, *args)
        self.workers = self.workers or list(self.pool._processes.values())  # started by the first submit
        try:
            return await asyncio.wrap_future(future)
        except BrokenProcessPool as exc:
            raise PlannerDiedError(await self._death(exc)) from None

    async def _death(self, broken: BrokenProcessPool) -> str:
        """How the worker ended, in words: its pid and exit code, or the signal that killed it; or, where the pool
        broke on this side (its cause: a traceback as text), what it could not read from the worker."""
        if broken.__cause__ is not None:
            last = [line for line in str(broken.__cause__).splitlines() if line.strip("'\" ")][-1]
            return f"the planner process's answer could not be read ({last.strip()}), so the pool stopped it"
        for w in self.workers:
            # the pool reports itself broken once the worker's pipe closes, a moment before the kernel has its exit
            # status: 1 s is more than enough, waited for off the event loop
            await asyncio.to_thread(w.join, 1.0)
            if w.exitcode is not None and w.exitcode < 0:
                return (f"the planner process (pid {w.pid}) was killed by {signal.Signals(-w.exitcode).name}"
                        + (" (the kernel's out-of-memory killer sends SIGKILL)" if w.exitcode == -signal.SIGKILL
                           else ""))
            if w.exitcode is not None:
                return f"the planner process (pid {w.pid}) exited with code {w.exitcode}"
        return "the planner process ended unexpectedly"

    async def start(self) -> tuple[int, int]:
        return await self._call(_start, self.scenario_doc, self.leader)

    async def plan(self, history: np.ndarray, skip: float = 0.0, budget: float | None = None,
                   max_speed: float = np.inf) -> Plan:
        return await self._call(_plan, history, skip, budget, max_speed)

    async def reform(self, scenario: Scenario, keep: list[int | None], moved: np.ndarray) -> None:
        await self._call(_reform, scenario.model_dump(mode="json"), keep, moved)

    def close(self) -> None:
        """Stop the worker now, even mid-build or mid-cycle: a mission that ends leaves no planner behind."""
        self.pool.shutdown(wait=False, cancel_futures=True)
        for w in self.workers:  # shutdown alone lets a worker finish its warm-up, and outlive a stopped ground station
            w.terminate()
