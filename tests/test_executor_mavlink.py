"""The mission executor flying simulated PX4 vehicles through the whole station, on virtual time.

Every test runs the real station (links on an in-memory MAVLink hub, mission manager,
SQLite store, .tlog recorder) against a ``sim_bridge`` fleet with its PX4 commanders
(testbed.virtual.VirtualRig); a flight of tens of seconds takes a few. Failures here are
failures of the executor's state machine, not of a busy machine: time is virtual, and the
planner is charged a fixed 40 ms per cycle (about a typical cycle's compute time) unless a test says otherwise.
"""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from gcs.core import clock, px4
from gcs.core.scenario import parse_scenario
from gcs.mission.executor import AFTER_SEARCH, ASSEMBLED, ASSEMBLED_SPEED
from gcs.mission.planners import InlinePlanner
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import State
from gcs.station.manager import MissionConflictError
from testbed.virtual import VirtualRig
from tests.test_planning_pieces import _small

CYCLE = 0.04  # s of planner compute charged per cycle
# 2 vehicles (quad_a, quad_b), 50 m past one cylinder; planned with the point-mass predictor, whose cycle costs a
# fraction of the CNN-LSTM's real time: what is tested here is the executor, and the charge is fixed anyway
SMALL = parse_scenario(_small(planner={"method": "mass-point"}))


def _vehicle(sysid: int, **changes) -> dict:
    start = SMALL.starts()[sysid - 1]
    kind = SMALL.formation.vehicles[sysid - 1].type
    return {"sysid": sysid, "type": kind, "spawn": [float(start[0]), float(start[1]), 0.0]} | changes


def _fly(tmp_path, charge=CYCLE, land=False, abort_at=None, settings=None, **rig):
    """Fly SMALL on a VirtualRig; (executor, rig, {sysid: vehicle state} at the end, the stored mission row)."""
    async def main():
        async with VirtualRig(SMALL, tmp_path, charge=lambda _: charge, settings=settings, **rig) as r:
            ex = await r.fly(land=land, abort_at=abort_at)
            await asyncio.sleep(1.5)  # a heartbeat or so after the end: the modes the vehicles were left in
            return ex, r, {s: v.state for s, v in r.station.vehicles.items()}, await r.manager.get(r.mission_id)
    return clock.run_virtual(main)


def test_small_mission_completes_reached_and_holds(tmp_path):
    ex, rig, states, row = _fly(tmp_path)
    assert ex.state == State.COMPLETED, ex.reason
    assert [t["state"] for t in row["transitions"]] == ["queued", "preflight", "flying", "completed"]
    res = ex.result
    assert res["reached_target"] and not res["collision"]
    assert res["tracking_error_m"] <= 0.3  # m: the offline path flies 0.06 here; the link adds a setpoint's age
    assert res["formation_stability"] >= 0.95
    assert res["late_cycles"] == 0  # 40 ms of compute in a 100 ms cycle planned 80 ms ahead is never late
    assert all(s.mode == px4.HOLD and s.armed for s in states.values())  # left holding at the target
    # the record: result.json as the executor computed it, a .tlog of both directions, a plot
    stored = json.loads((rig.run_folder / "result.json").read_text())
    assert stored["state"] == "completed" and stored["mean_speed_mps"] == pytest.approx(res["mean_speed_mps"])
    assert (rig.run_folder / "flight.tlog").stat().st_size > 100_000 and (rig.run_folder / "flight.png").exists()
    # every setpoint sent arrived (no loss here), and at the 50 Hz rate on the vehicles' (virtual) clock
    gaps = rig.fleet.setpoint_streams()
    for sysid, sent in res["setpoints_sent"].items():
        assert gaps[int(sysid)]["setpoints"] == sent
        assert gaps[int(sysid)]["gap_p99_ms"] == pytest.approx(20.0, abs=10.0)  # the 10 ms chunk the fleet reads in


@pytest.mark.slow
def test_landing_at_the_end_lands_and_disarms(tmp_path):
    ex, rig, states, _ = _fly(tmp_path, land=True)
    assert ex.state == State.COMPLETED, ex.reason
    assert all(not s.armed and s.landed_state == px4.mavlink.MAV_LANDED_STATE_ON_GROUND for s in states.values())
    assert np.abs(rig.fleet.physics.state[:, 2]).max() < 0.05  # m: on the ground (spawned at z = 0)


def test_preflight_refuses_another_airframe_and_a_vehicle_off_its_start(tmp_path):
    async def main():
        swapped = [_vehicle(1, type="quad_b"), _vehicle(2, spawn=[float(SMALL.starts()[1, 0]) + 3.0,
                                                                    float(SMALL.starts()[1, 1]), 0.0])]
        async with VirtualRig(SMALL, tmp_path, fleet={"vehicles": swapped}) as r:
            await r.introduced()
            mission = await r.manager.upload(SMALL.model_dump(mode="json"))
            with pytest.raises(MissionConflictError) as refused:
                await r.manager.start(mission)
            await asyncio.sleep(1.0)
            return str(refused.value), {s: v.state.armed for s, v in r.station.vehicles.items()}
    why, armed = clock.run_virtual(main)
    assert "vehicle 1 is not a quad_a: its SYS_AUTOSTART is 4902, quad_a's is 4901" in why
    assert "vehicle 2 is 3.0 m from its formation start" in why
    assert armed == {1: False, 2: False}  # nothing was armed


@pytest.mark.slow
def test_a_vehicle_beside_its_start_is_brought_to_it_before_the_plan_begins(tmp_path):
    # 0.8 m east of its start: inside the start tolerance (1.5 m), as PX4's GPS origin and take-off drift leave one
    start = SMALL.starts()[1]
    fleet = {"vehicles": [_vehicle(1), _vehicle(2, spawn=[float(start[0]) + 0.8, float(start[1]), 0.0])]}
    ex, _, _, _ = _fly(tmp_path, fleet=fleet)
    assert ex.state == State.COMPLETED, ex.reason
    first = ex.mission.state[0]  # the flight's first sample: every vehicle assembled (0.80 m off without), at rest
    assert np.linalg.norm(first[:, :2] - SMALL.starts()[:, :2], axis=1).max() <= ASSEMBLED
    assert np.linalg.norm(first[:, 3:6], axis=1).max() <= ASSEMBLED_SPEED
    assert ex.result["tracking_error_m"] <= 0.3  # m: as the small mission from its start points


@pytest.mark.slow
def test_a_silent_vehicle_fails_the_mission_and_the_other_holds(tmp_path):
    # vehicle 2 hangs 8 s into the fleet's life (1 s pre-arm, 3 s take-off: mid-flight) and stays silent
    ex, _, states, _ = _fly(tmp_path, fleet={"vehicles": [_vehicle(1), _vehicle(2, faults={
        "hang": {"start": 8.0, "duration": 60.0}})]})
    assert ex.state == State.FAILED and ex.reason.startswith("vehicle 2 lost: no heartbeat for")
    assert states[1].mode == px4.HOLD and states[1].armed


@pytest.mark.slow
def test_a_vanished_fleet_is_a_lost_link_not_a_vehicle_off_the_formation(tmp_path):
    # every vehicle hangs 8 s into the fleet's life (mid-flight): their last positions, extrapolated at their
    # velocities, leave the formation's 5 m within a second or two, but they are not evidence (executor.FRESH)
    hang = {"hang": {"start": 8.0, "duration": 60.0}}
    ex, _, _, _ = _fly(tmp_path, fleet={"vehicles": [_vehicle(1, faults=hang), _vehicle(2, faults=hang)]})
    assert ex.state == State.FAILED and ex.reason.startswith("vehicle 1 lost: no heartbeat for 3."), ex.reason


@pytest.mark.slow
def test_a_failsafe_on_one_vehicle_fails_the_mission_naming_it(tmp_path):
    # vehicle 2's link is cut for 2 s mid-flight: PX4's offboard-loss failsafe (COM_OF_LOSS_T 1 s) sends it home
    # (COM_OBL_RC_ACT 0 without RC: Return); the link is back before the 3 s lost timeout, so the station sees it
    ex, _, states, _ = _fly(tmp_path, fleet={"vehicles": [_vehicle(1), _vehicle(2, faults={
        "cuts": [{"start": 8.0, "duration": 2.0}]})]})
    # PX4 says so by its mode (Return, with CRITICAL), not by a text (what it said during the cut never came)
    # one heartbeat is not evidence enough (executor.EVIDENCE): the second, or the flight home, which left the
    # formation first here, confirms it
    assert ex.state == State.FAILED and ex.reason.startswith("vehicle 2 is failing safe: it switched to Return, ")
    assert states[1].mode == px4.HOLD


@pytest.mark.slow
def test_abort_holds_every_vehicle(tmp_path):
    ex, _, states, row = _fly(tmp_path, abort_at=3.0)
    assert ex.state == State.ABORTED and ex.reason == "aborted by the operator"
    assert [t["state"] for t in row["transitions"]] == ["queued", "preflight", "flying", "aborted"]
    # when the operator asked, on the virtual clock: the last cycle planned began at most one cycle (0.1 s) before
    assert ex.progress.elapsed_s == pytest.approx(3.0, abs=0.1)
    assert all(s.mode == px4.HOLD and s.armed for s in states.values())


@pytest.mark.slow
def test_a_planner_slower_than_the_cycle_still_completes_over_mavlink(tmp_path):
    ex, _, _, _ = _fly(tmp_path, charge=0.13)  # 130 ms a cycle: every segment planned for a later start
    assert ex.state == State.COMPLETED, ex.reason
    assert ex.result["reached_target"] and ex.progress.late_cycles >= ex.progress.cycles // 2


@pytest.mark.slow
def test_each_cycle_but_the_first_searches_until_its_segment_boundary_less_the_hand_over(tmp_path, monkeypatch):
    """The budget the executor gives each cycle (InlinePlanner runs the full search whatever it is, so here the
    planner reports every budgeted cycle cut short): on time, a cycle starts plan_lead before its boundary."""
    budgets, plan = [], InlinePlanner.plan

    async def recorded(self, history, skip=0.0, budget=None, max_speed=np.inf):
        budgets.append(budget)
        return (await plan(self, history, skip, budget, max_speed))._replace(cut_short=budget is not None)

    monkeypatch.setattr(InlinePlanner, "plan", recorded)
    ex, _, _, _ = _fly(tmp_path)
    assert ex.state == State.COMPLETED, ex.reason
    assert budgets[0] is None  # the first segment starts when it is ready
    lead = MissionSettings().plan_lead
    assert budgets[1:] == pytest.approx([lead - AFTER_SEARCH] * (len(budgets) - 1), abs=1e-9)
    assert ex.result["short_searches"] == ex.progress.short_searches == len(budgets) - 1


@pytest.mark.slow
def test_a_stalled_planner_fails_the_mission_before_px4s_offboard_loss(tmp_path):
    ex, _, states, _ = _fly(tmp_path, charge=0.7)  # past stale_after (0.5 s), under COM_OF_LOSS_T (1 s)
    assert ex.state == State.FAILED and "the planner fell behind" in ex.reason
    assert all(s.mode == px4.HOLD for s in states.values())  # told to hold before PX4 failed safe on its own


@pytest.mark.slow
def test_ten_percent_loss_completes_and_lands(tmp_path):
    ex, _, states, _ = _fly(tmp_path, loss=0.1, land=True, settings=MissionSettings(lost_timeout=5.0))
    assert ex.state == State.COMPLETED, ex.reason
    assert ex.result["reached_target"] and ex.result["tracking_error_m"] <= 0.3
    assert all(not s.armed for s in states.values())
    # the station's sequence-gap counter measures the loss: 10 % +- 3 % (binomial over > 2000 messages)
    lost = [s.quality.dropped / (s.quality.received + s.quality.dropped) for s in states.values()]
    assert all(0.07 <= x <= 0.13 for x in lost), lost


@pytest.mark.slow
def test_a_flying_mission_cannot_start_again_nor_another_on_its_vehicles(tmp_path):
    async def main():
        async with VirtualRig(SMALL, tmp_path, charge=lambda _: CYCLE) as r:
            await r.introduced()
            doc = SMALL.model_dump(mode="json")
            first = await r.manager.upload(doc)
            await r.manager.start(first)
            while r.manager.live[first].state != State.FLYING:
                await asyncio.sleep(0.1)
            refusals = []
            for mission in (first, await r.manager.upload(doc)):
                with pytest.raises(MissionConflictError) as refused:
                    await r.manager.start(mission)
                refusals.append(str(refused.value))
            ex = r.manager.live[first]
            await ex.start()
            return first, refusals, ex.state
    first, refusals, state = clock.run_virtual(main)
    assert refusals[0] == f"mission {first} is flying: only a queued mission can start"
    assert refusals[1] == f"vehicles of this mission fly mission {first}"
    assert state == State.COMPLETED  # neither refusal changed the flight

