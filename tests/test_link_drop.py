"""A vehicle's link cut for 2 s mid-flight, on virtual time: marked silent, kept if heard again within the lost
timeout, handled as lost (it leaves the formation, the others fly on) if not.

tests.test_executor_mavlink's SMALL mission (two vehicles) on a VirtualRig; vehicle 2's link is down both ways
from 8 s of the fleet's life (1 s pre-arm, 3 s take-off: mid-flight) for 2 s. Its PX4 waits COM_OF_LOSS_T = 3 s
without setpoints before failing safe, so that the station's rule is what is tested (with PX4's default 1 s the
vehicle fails safe first: test_executor_mavlink's test_a_failsafe_on_one_vehicle_fails_the_mission_naming_it).
"""

from __future__ import annotations

import asyncio

import pytest

from gcs.core import clock
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import TERMINAL, State
from gcs.mission.watch import FRESH
from testbed.virtual import VirtualRig
from tests.test_executor_mavlink import CYCLE, SMALL, _vehicle

CUT_S = 2.0
SAMPLE = 0.02  # s between the test's looks at the mission's progress


def _fly(tmp_path, lost_timeout: float, min_vehicles: int | None = None):
    """The mission's end, and every change of its progress' ``silent`` as (s into the flight, sysids)."""
    fleet = {"params": {"COM_OF_LOSS_T": 3.0}, "vehicles": [
        _vehicle(1), _vehicle(2, faults={"cuts": [{"start": 8.0, "duration": CUT_S}]})]}
    settings = MissionSettings(lost_timeout=lost_timeout, min_vehicles=min_vehicles)

    async def main():
        async with VirtualRig(SMALL, tmp_path, charge=lambda _: CYCLE, settings=settings, fleet=fleet) as r:
            flight = asyncio.get_running_loop().create_task(r.fly())
            marks, start = [], None
            while not flight.done():
                await asyncio.sleep(SAMPLE)
                ex = next(iter(r.manager.live.values()), None)
                if ex is None or (ex.state != State.FLYING and start is None):
                    continue
                start = start or clock.now() - ex.progress.elapsed_s
                silent = [s["sysid"] for s in ex.progress.silent]
                if not marks or marks[-1][1] != silent:
                    marks.append((clock.now() - start, silent))
            ex = await flight
            assert ex.state in TERMINAL
            return ex, marks
    return clock.run_virtual(main)


@pytest.mark.slow
def test_a_two_second_drop_within_the_lost_timeout_keeps_the_vehicle_in_the_formation(tmp_path):
    ex, marks = _fly(tmp_path, lost_timeout=3.0)
    assert ex.state == State.COMPLETED, ex.reason
    assert ex.progress.departed == ()
    [back] = ex.progress.recovered
    assert back["sysid"] == 2
    # from its last report before the cut to its first after: the cut, plus up to a report's period each side
    assert CUT_S <= back["silent_s"] <= CUT_S + 0.1
    [(marked, two), (cleared, none)] = marks[1:] if marks[0][1] == [] else marks
    assert two == [2] and none == []
    # marked FRESH after its last report (the test looks every SAMPLE; the executor every predictor step, 0.1 s)
    assert CUT_S - FRESH - 0.15 <= cleared - marked <= CUT_S - FRESH + 0.15
    assert cleared == pytest.approx(back["at_s"], abs=0.15)
    assert ex.result["reached_target"] and not ex.result["collision"]


@pytest.mark.slow
def test_a_two_second_drop_past_the_lost_timeout_is_a_lost_vehicle_that_leaves(tmp_path):
    ex, marks = _fly(tmp_path, lost_timeout=1.5, min_vehicles=1)
    assert ex.state == State.COMPLETED, ex.reason  # vehicle 1 flies on alone: min_vehicles 1
    [left] = ex.progress.departed
    assert left["sysid"] == 2 and left["why"].startswith("lost: no ")
    assert ex.progress.recovered == ()  # heard again after it left: not back in the formation
    marked = next(t for t, s in marks if s == [2])
    # marked FRESH after its last position; lost 1.5 s after its last heartbeat, which at 1 Hz came up to a second
    # before that position; departures are looked at every cycle (0.1 s)
    assert 0.0 <= left["at_s"] - marked <= 1.5 - FRESH + 0.25
    assert not ex.result["collision"]
