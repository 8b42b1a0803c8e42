"""The planner's worker process: its errors come back as they are, and its death is reported as one."""

from __future__ import annotations

import asyncio
import os
import signal

import numpy as np
import pytest

from gcs.core.scenario import ScenarioError, load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.mission.planners import PlannerDiedError, PlannerProcess

pytestmark = pytest.mark.subprocess  # each test spawns a planner process


def _planner(**planner) -> PlannerProcess:
    scenario = load_scenario(PAPER_SCENARIO)
    scenario = scenario.model_copy(update={"planner": scenario.planner.model_copy(update=planner)})
    return PlannerProcess(scenario, scenario.formation.leader_start)


def test_a_killed_planner_process_is_reported_with_its_pid_and_signal():
    planner = _planner()

    async def main():
        start = asyncio.ensure_future(planner.start())
        await asyncio.sleep(0.5)  # submitted: the worker runs (the warm-up takes seconds)
        pid = planner.workers[0].pid
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(PlannerDiedError) as died:
            await start
        return pid, str(died.value)

    try:
        pid, reason = asyncio.run(main())
    finally:
        planner.close()
    assert reason.startswith(f"the planner process (pid {pid}) was killed by SIGKILL"), reason


def test_a_cycle_searches_within_its_budget_in_the_worker():
    """The paper mission's first cycles from its start: with no budget the swarm runs its iterations; with none left
    the worker still answers, with the plan of the swarm's first evaluation, and says that it cut the search."""
    planner, starts = _planner(), load_scenario(PAPER_SCENARIO).starts()

    async def main():
        _, length = await planner.start()
        history = np.zeros((len(starts), length, 12))
        history[:, :, :3] = starts[:, None]
        return [await planner.plan(history, 0.0, budget) for budget in (None, 0.0)]

    try:
        full, cut = asyncio.run(main())
    finally:
        planner.close()
    assert not full.cut_short and cut.cut_short
    assert cut.targets.shape == full.targets.shape == (100, 4, 3) and np.isfinite(cut.targets).all()


def test_the_planners_own_error_comes_back_not_a_broken_pool():
    planner = _planner(predictor="no_such_predictor")  # past the schema, as a document stored before it refused one
    try:
        with pytest.raises(ScenarioError) as refused:
            asyncio.run(planner.start())
    finally:
        planner.close()
    assert [loc for loc, _ in refused.value.errors] == ["planner.predictor"]  # whole, through the worker's pickle


def test_an_answer_that_cannot_be_read_is_reported_as_such():
    async def main():
        planner = PlannerProcess(load_scenario(PAPER_SCENARIO), [0.0, 0.0, 0.0])
        try:
            with pytest.raises(PlannerDiedError) as died:
                await planner._call(_unreadable)
        finally:
            planner.close()
        return str(died.value)
    reason = asyncio.run(main())
    assert reason.startswith("the planner process's answer could not be read (TypeError: "), reason


class _UnreadableError(Exception):
    def __init__(self, a, b):  # pickled as its message only: unpickling calls it with one argument
        super().__init__(f"{a} {b}")


def _unreadable():
    raise _UnreadableError(1, 2)
