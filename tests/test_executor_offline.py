"""The mission executor on virtual time against the vehicle model (the offline path): seconds, not minutes.

The same state machine that flies PX4 vehicles: here its schedule, its planner-lateness
handling, abort, settle and landing, with the planner in-process and charged a chosen
compute time on the virtual clock.
"""

import asyncio

import numpy as np
import pytest

from gcs.core import clock, px4
from gcs.core.scenario import parse_scenario
from gcs.mission.direct import DirectFleet
from gcs.mission.executor import MissionExecutor
from gcs.mission.flight_paths import fly_offline, run_mission
from gcs.mission.planners import InlinePlanner
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import State
from tests.test_planning_pieces import _small


def _scenario(**changes):
    """The small scenario planned with the point-mass predictor: a fraction of the CNN-LSTM's real time a cycle,
    and the executor, not the predictor, is what these tests are about."""
    return parse_scenario(_small(planner={"method": "mass-point"}, **changes))


def _fly(charge=None, land=False, abort_at=None, **settings):
    """Fly the small scenario; ``charge``: virtual seconds each planning cycle costs (None: nothing)."""
    scenario = _scenario()
    types = scenario.formation.vehicle_types()
    transitions = []

    async def main():
        fleet = DirectFleet([1, 2], types, scenario.starts(), scenario.origin.altitude)
        executor = MissionExecutor(scenario, fleet, MissionSettings(**settings),
                                   lambda state, reason: transitions.append((clock.now(), state, reason)), land=land,
                                   planner=lambda sc, leader: InlinePlanner(
                                       sc, leader, None if charge is None else lambda _: charge))
        physics = fleet.start()
        if abort_at is not None:
            asyncio.get_running_loop().call_later(abort_at, lambda: asyncio.ensure_future(executor.abort()))
        try:
            await run_mission(executor, progress=False)
        finally:
            physics.cancel()
        return executor, fleet

    executor, fleet = clock.run_virtual(main)
    return executor, fleet, transitions


def test_offline_flight_is_reproducible_bit_for_bit():
    near = _scenario(target=[25, 20, 5])  # 20 m past the start, short of the cylinder at x = 30
    a, b = fly_offline(near, progress=False), fly_offline(near, progress=False)
    assert a.state == b.state == State.COMPLETED and a.result["reached_target"]
    assert np.array_equal(a.mission.state, b.mission.state) and np.array_equal(a.mission.targets, b.mission.targets)


def test_each_cycle_is_timed_on_the_wall_clock_and_on_its_threads_processor_clock():
    executor = fly_offline(_scenario(target=[25, 20, 5]), progress=False)
    wall, cpu = executor.mission.cycle_seconds, executor.mission.cycle_cpu_seconds
    assert len(cpu) == len(wall) == executor.result["cycles"] > 10
    # the thread's processor time is the wall time less what other work took of the core: never more, up to the two
    # clocks' disagreement. They have different sources (the scheduler's clock, CLOCK_MONOTONIC), which on a virtual
    # machine run apart by up to 0.08 % of an interval (5 us in a 6 ms cycle, measured under load); 0.5 % and 10 us
    # for two readings each cover that with room
    assert np.all(cpu > 0.0) and np.all(cpu <= wall * 1.005 + 1e-5)
    assert executor.result["planning_cycle_cpu_ms"]["p95"] == pytest.approx(np.percentile(1e3 * cpu, 95))


def test_a_planner_slower_than_the_cycle_flies_late_segments_without_jumps():
    executor, _, _ = _fly(charge=0.15)  # every cycle 150 ms of compute for a 100 ms segment
    assert executor.state == State.COMPLETED, executor.reason
    assert executor.result["reached_target"] and not executor.result["collision"]
    # each cycle is planned for a later start: at least half of them late (the first one has nothing to be late for)
    assert executor.progress.late_cycles >= executor.progress.cycles // 2
    # the streams carry the last segment on at its velocity meanwhile: the targets never jump (at most 10 m/s x 10 ms
    # between samples, plus the segment's own step)
    steps = np.linalg.norm(np.diff(executor.mission.targets, axis=0), axis=-1)
    assert steps.max() < 0.15


def test_a_planner_later_than_stale_after_fails_the_mission_and_holds():
    executor, fleet, transitions = _fly(charge=0.8)  # longer than stale_after (0.5 s): the streams would go quiet
    assert executor.state == State.FAILED
    assert "the planner fell behind" in executor.reason and "stale_after 0.5 s" in executor.reason
    assert all(v.state.mode == px4.HOLD for v in fleet.vehicles.values())
    assert [s for _, s, _ in transitions] == [State.PREFLIGHT, State.FLYING, State.FAILED]


def test_abort_holds_every_vehicle_where_it_is():
    executor, fleet, transitions = _fly(abort_at=6.0)
    assert executor.state == State.ABORTED and executor.reason == "aborted by the operator"
    assert transitions[-1][0] == pytest.approx(6.0, abs=0.01)  # aborted when asked, on the virtual clock
    assert all(v.state.mode == px4.HOLD and v.state.armed for v in fleet.vehicles.values())
    # holding: a second of virtual time later nobody has moved more than the hold's settling (0.3 m)
    held = np.array([v.hold_at for v in fleet.vehicles.values()])
    assert np.linalg.norm(fleet.physics.state[:, :3] - held, axis=1).max() < 0.3


def test_landing_at_the_end_lands_and_disarms_every_vehicle():
    executor, fleet, _ = _fly(land=True)
    assert executor.state == State.COMPLETED, executor.reason
    assert executor.result["reached_target"]
    assert not any(v.state.armed for v in fleet.vehicles.values())
    # down at the spawn height (the small map's ground is at the start's 5 m), within the land detector's 5 cm
    assert np.abs(fleet.physics.state[:, 2] - fleet.spawn[:, 2]).max() < 0.05 + 1e-9


def test_the_flight_ends_only_when_every_vehicle_has_settled():
    executor, _, _ = _fly()
    final = np.asarray(executor.scenario.target) + executor.scenario.formation.offsets
    last = executor.mission.state[-1]
    # settled: within 0.8 of the 1 m arrival tolerance and slower than 1 m/s (the executor's SETTLED, SETTLE_SPEED)
    assert np.linalg.norm(last[:, :3] - final, axis=1).max() <= 0.8 + 0.1  # + the last segment flown out
    assert np.linalg.norm(last[:, 3:6], axis=1).max() <= 1.0 + 0.5
