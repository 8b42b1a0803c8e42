"""A vehicle heard mid-mission and added over the REST API joins the flying formation: it takes off where it stands,
waits for the formation to come by and runs up into a free slot (gcs.mission.joining, gcs.mission.reform.run_up).

The flight runs the whole station (in-memory MAVLink hub, mission manager, SQLite store, the REST API over ASGI)
against a ``sim_bridge`` fleet of 17 simulated PX4 vehicles on virtual time (testbed.virtual.VirtualRig): 15 fly a
15-slot grid, a 16th stands ahead of them beside their way and joins, a 17th stands in their way and is refused.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np
import pytest

from gcs.core import clock
from gcs.core.formation import Shape
from gcs.core.scenario import parse_scenario
from gcs.mission.joining import beside_the_way, way_blocked
from gcs.mission.reform import JOINING_SPEED, RUN_UP_ACCEL, Blend, run_up
from gcs.mission.snapshot import State
from testbed.virtual import VirtualRig

CYCLE = 0.04  # s of planner compute charged per cycle, as tests/test_leave_join.py charges
# 15 vehicles in a grid 3 m apart, 230 m east over an open map; the point-mass predictor: what is tested is the
# executor's joining, not the prediction
DOCUMENT = {"name": "open15", "map": {"min": [0, 0, 0], "max": [260, 50, 20], "resolution": 1.0}, "obstacles": [],
            "formation": {"leader_start": [12, 25, 5],
                          "shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": 8, "quad_b": 7}}},
            "target": [242, 25, 5], "planner": {"method": "mass-point"}}
OPEN15 = parse_scenario(DOCUMENT)
# the same 15 given by offsets, and the newcomer's slot the 4 x 4 grid's free one, at its north-west corner
BY_OFFSETS = DOCUMENT | {"formation": {"leader_start": [12, 25, 5], "vehicles": [
    {"sysid": v.sysid, "type": v.type, "offset": v.offset} for v in OPEN15.formation.vehicles]}}
NEW_OFFSET = [-4.5, 4.5, 0.0]
NEWCOMER, IN_THE_WAY = 16, 17
# the newcomer 130 m along the way and 9 m to its north, beyond the grid's 4.5 m half width; the other on its line
SPAWNS = {NEWCOMER: [142.0, 34.0, 0.0], IN_THE_WAY: [120.0, 25.0, 0.0]}


def _fleet() -> dict:
    starts = OPEN15.starts()
    vehicles = [{"sysid": v.sysid, "type": v.type, "spawn": [float(starts[k, 0]), float(starts[k, 1]), 0.0]}
                for k, v in enumerate(OPEN15.formation.vehicles)]
    return {"vehicles": vehicles + [{"sysid": s, "type": "quad_b", "spawn": p} for s, p in SPAWNS.items()]}


@pytest.mark.slow
@pytest.mark.parametrize("given", ["shape", "offsets"])
def test_a_vehicle_heard_mid_flight_joins_a_free_slot(tmp_path, caplog, given):
    document = DOCUMENT if given == "shape" else BY_OFFSETS
    slot = {} if given == "shape" else {"offset": NEW_OFFSET}
    wrong = {"offset": [0, 9, 0]} if given == "shape" else {}  # an offset for a shape, none for offsets

    async def main():
        async with VirtualRig(OPEN15, tmp_path, charge=lambda _: CYCLE, fleet=_fleet(), plots=False) as rig:
            await rig.introduced()
            mission = await rig.manager.upload(document)
            api = rig.api()
            url = f"/api/v1/missions/{mission}/vehicles"
            async with api:
                early = await api.post(url, json={"sysid": NEWCOMER, "type": "quad_b"} | slot)
                await rig.manager.start(mission)
                ex = rig.manager.live[mission]
                flight = ex.start()
                while ex.state != State.FLYING:
                    await asyncio.sleep(0.05)
                await asyncio.sleep(1.0)
                answers = [await api.post(url, json=body) for body in (
                    {"sysid": NEWCOMER, "type": "quad_b"} | slot,
                    {"sysid": NEWCOMER, "type": "quad_b"} | slot,  # again: already in
                    {"sysid": 99, "type": "quad_b"} | slot,  # never heard
                    {"sysid": IN_THE_WAY, "type": "hexa"} | slot,  # a type the mission does not fly
                    {"sysid": IN_THE_WAY, "type": "quad_b"} | wrong,
                    {"sysid": IN_THE_WAY, "type": "quad_b", "extra": 1} | slot,  # not part of the body
                    {"sysid": IN_THE_WAY, "type": "quad_b", "offset": [1.5, 2.5, 0.0]},  # 1 m from a slot
                    {"sysid": IN_THE_WAY, "type": "quad_b"} | slot,  # in the formation's way
                )]
                phases = []
                while not flight.done():
                    shown = (await api.get(f"/api/v1/missions/{mission}")).json()["progress"]["joins"][0]["phase"]
                    if not phases or phases[-1] != shown:
                        phases.append(shown)
                    await asyncio.sleep(0.2)
                row = (await api.get(f"/api/v1/missions/{mission}")).json()
            return ex, early, answers, phases, row

    with caplog.at_level(logging.INFO, logger="gcs.mission.executor"):
        ex, early, answers, phases, row = clock.run_virtual(main)
    assert early.status_code == 409 and "only while it flies" in early.json()["detail"]
    joined, again, stranger, hexa, offset, extra, near, in_the_way = answers
    assert joined.status_code == 202, joined.text
    assert again.status_code == 409 and "already in this mission" in again.json()["detail"]
    assert stranger.status_code == 404 and "never been heard" in stranger.json()["detail"]
    assert hexa.status_code == 422 and hexa.json()["detail"][0]["loc"] == "body.type"
    assert offset.status_code == 422 and offset.json()["detail"][0]["loc"] == "body.offset"
    assert extra.status_code == 422
    # a shape takes no offset; among offsets one 1 m from a slot is nearer than the pair's separation minimum
    assert near.status_code == 422 and near.json()["detail"][0]["loc"] == "body.offset"
    assert ("takes no offset" if given == "shape" else "nearer than their separation minimum") in near.text
    assert in_the_way.status_code == 409 and "stands in the formation's way" in in_the_way.json()["detail"]

    assert ex.state == State.COMPLETED, ex.reason
    assert ex.result["reached_target"] and not ex.result["collision"]
    assert phases == ["taking off", "waiting for the formation", "running up", "joined"], phases
    (join,) = row["progress"]["joins"]
    assert join["sysid"] == NEWCOMER and join["why"] is None and 0.0 < join["asked_s"] < join["at_s"]
    # the formation flown at the end: the 16-slot grid, or the 15 offsets and the newcomer's; each at its final point
    assert ex.sysids[-1] == NEWCOMER and len(ex.present) == 16
    if given == "shape":
        assert ex.flying.shape.size == 16
        nominal = Shape(kind="grid", spacing=3.0, types=["quad_a"] * 16).offsets()
    else:
        nominal = np.vstack([OPEN15.formation.offsets, NEW_OFFSET])
    assert sorted(map(tuple, ex.flying.offsets.round(6))) == sorted(map(tuple, nominal.round(6)))
    last = ex.mission.state[-1, ex.present, :3]
    final = np.asarray(OPEN15.target) + ex.flying.offsets
    assert np.linalg.norm(last - final, axis=1).max() <= OPEN15.planner.arrival_tolerance
    assert ex.result["min_separation_excess_m"] >= 0.0  # never nearer another than its minimum, run-up included
    # the record: NaN for the newcomer before its run-up, its setpoints without a jump from its first on (between
    # samples no faster than a vehicle flies: 10 m/s an axis)
    column = ex.mission.targets[:, -1]
    started = int(np.flatnonzero(np.isfinite(column[:, 0]))[0])
    assert started > 0 and np.isnan(ex.mission.state[0, -1]).all()
    speed = np.linalg.norm(np.diff(column[started:], axis=0), axis=-1).max() / ex.mission.step
    assert speed <= np.sqrt(3) * 10.0
    # ... and its first setpoint where it hovered: the run-up starts from a standstill
    assert np.linalg.norm(column[started, :2] - np.asarray(SPAWNS[NEWCOMER][:2])) < 0.5
    assert any("running up into its slot" in r.getMessage() for r in caplog.records)
    assert any("joined the formation" in r.getMessage() for r in caplog.records)


def test_a_run_up_starts_standing_and_ends_in_its_slot_as_fast_as_it():
    velocity = np.array([8.0, 0.0, 0.0])
    delta = np.array([40.0, 6.0, 0.5])  # ahead of its slot and beside it
    run = run_up(10.0, delta, velocity, max_velocity=10.0)
    t = np.linspace(10.0, run.end, 2001)
    offset, rate, turn = (a[:, 0] for a in run.at(t))
    own = velocity + rate  # its own velocity: the slot's plus its way
    np.testing.assert_allclose(offset[0], delta, atol=1e-9)
    np.testing.assert_allclose(own[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(offset[-1], 0.0, atol=1e-9)
    np.testing.assert_allclose(own[-1], velocity, atol=1e-9)
    assert own[:, 0].min() >= -1e-9 and np.abs(own).max() <= 10.0 + 1e-9  # never against the way, within limits
    along = t <= run.along.end
    assert np.abs(turn[along, 0]).max() <= RUN_UP_ACCEL + 1e-6
    # across only once as fast as the formation, and at most JOINING_SPEED
    np.testing.assert_allclose(offset[along, 1:] - delta[1:], 0.0, atol=1e-9)
    assert np.linalg.norm(rate[~along, 1:], axis=1).max() <= JOINING_SPEED + 1e-6
    # its position is the integral of its velocity: the parts agree
    np.testing.assert_allclose(np.diff(offset, axis=0) / np.diff(t)[:, None],
                               (rate[1:] + rate[:-1]) / 2, atol=2e-3)


def test_no_run_up_for_a_formation_already_past_or_too_fast_to_meet():
    velocity = np.array([8.0, 0.0, 0.0])
    assert run_up(0.0, np.array([-5.0, 6.0, 0.0]), velocity, 10.0) is None  # behind: it would have to catch up
    assert run_up(0.0, np.array([0.0, 6.0, 0.0]), velocity, 10.0) is None  # abreast at 8 m/s: 4/3 of it, 10.7
    assert run_up(0.0, np.array([400.0, 6.0, 0.0]), velocity, 10.0) is None  # longer than LONGEST_RUN_UP
    slow = run_up(0.0, np.array([0.0, 6.0, 0.0]), np.array([3.0, 0.0, 0.0]), 10.0)  # abreast of a slow one: 4 m/s
    assert slow is not None


def test_a_blend_without_a_velocity_step_is_the_closing_smoothstep():
    delta = np.array([[3.0, 0.0, 0.0], [0.0, -1.5, 0.0]])
    closing = Blend.closing(2.0, delta)
    t = np.linspace(2.0, closing.end, 11)
    offset, rate, _ = closing.at(t)
    u = (t - 2.0) / closing.duration
    np.testing.assert_allclose(offset, (1 - u * u * (3 - 2 * u))[:, None, None] * delta, atol=1e-12)
    assert np.linalg.norm(rate, axis=-1).max() <= 1.0 + 1e-9  # CLOSING_SPEED at its fastest
    still = Blend(0.0, 1.0, np.zeros((1, 3)), np.array([[2.0, 0.0, 0.0]])).at(np.zeros(1))
    np.testing.assert_allclose(still[1][0, 0], [2.0, 0.0, 0.0])  # a velocity step is the start's rate


def test_a_vehicle_in_the_formations_way_is_told_where_to_stand():
    offsets = Shape(kind="grid", spacing=3.0, types=["quad_a"] * 16).offsets()  # 4.5 m either side of its line
    way, leader = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 5.0])
    why = beside_the_way(np.array([60.0, 3.0, 5.0]), leader, way, offsets, clearance=2.0)
    assert "3.0 m from its line" in why and "at least 6.5 m to one side" in why
    assert beside_the_way(np.array([60.0, 7.0, 5.0]), leader, way, offsets, clearance=2.0) is None
    assert beside_the_way(np.array([-30.0, 0.0, 5.0]), leader, way, offsets, clearance=2.0) is None  # behind it
    # a way into a slot past another vehicle's is blocked; one from beside the formation is not
    slots = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    through = np.linspace([10.0, 0.0, 0.0], [0.0, 0.0, 0.0], 50)
    assert way_blocked(through, slots[1:], np.array([1.3])) == 0
    beside = np.linspace([10.0, 6.0, 0.0], [0.0, 6.0, 0.0], 50)
    assert way_blocked(beside, slots[1:], np.array([1.3])) is None
