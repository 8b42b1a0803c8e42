"""Fleet-wide return and land over the REST API: every vehicle told at once, each one's answer tracked, a live
mission ended first; the return's altitudes staggered so that no two vehicles come near each other on the way home.

The flights run the whole station (in-memory MAVLink hub, mission manager, SQLite store, the REST API over ASGI)
against a ``sim_bridge`` fleet of 16 simulated PX4 vehicles on virtual time (testbed.virtual.VirtualRig), whose RTL
climbs to RTL_RETURN_ALT, flies home and lands as PX4's does.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from gcs.core import clock
from gcs.core.scenario import parse_scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.mission.snapshot import State
from gcs.station.fleet_commands import return_levels
from testbed.virtual import VirtualRig

CYCLE = 0.04  # s of planner compute charged per cycle, as tests/test_leave_join.py charges
# 16 vehicles in a 4 x 4 grid 3 m apart, 100 m east over an open map; the point-mass predictor
DOCUMENT = {"name": "open16", "map": {"min": [0, 0, 0], "max": [130, 50, 40], "resolution": 1.0}, "obstacles": [],
            "formation": {"leader_start": [12, 25, 5],
                          "shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": 8, "quad_b": 8}}},
            "target": [112, 25, 5], "planner": {"method": "mass-point"}}
OPEN16 = parse_scenario(DOCUMENT)
TYPES = load_vehicle_types()
# the largest pair of any known type with the default margin: what the station keeps them apart by
MINIMUM = 2.0 * max(t.reach for t in TYPES.values()) + 0.5
RETURN_AT = 6.0  # s into the flight: every vehicle over 10 m (RTL_MIN_DIST) from home, where PX4 lands in place


def _positions(rig) -> dict[int, np.ndarray]:
    """Every vehicle's position in one frame (the scenario's world), now."""
    now = clock.now()
    return {s: v.state.world_state(v.state.frame(OPEN16.origin), now)[:3] for s, v in rig.station.vehicles.items()}


@pytest.mark.slow
def test_fleet_return_lands_every_vehicle_at_its_launch_point_and_none_near_another_on_the_way(tmp_path):
    async def main():
        async with VirtualRig(OPEN16, tmp_path, charge=lambda _: CYCLE, plots=False) as rig:
            await rig.introduced()
            launch = _positions(rig)
            mission = await rig.manager.upload(DOCUMENT)
            api = rig.api()
            async with api:
                one_on_ground = await api.post("/api/v1/vehicles/3/land")  # nothing flies yet
                await rig.manager.start(mission)
                ex = rig.manager.live[mission]
                flight = ex.start()
                while ex.state != State.FLYING:
                    await asyncio.sleep(0.05)
                await asyncio.sleep(RETURN_AT)
                in_mission = await api.post("/api/v1/vehicles/3/return")
                stranger = await api.post("/api/v1/vehicles/99/return")
                answer = await api.post("/api/v1/fleet/return")
                await flight
                nearest, track = np.inf, []
                deadline = clock.now() + 180.0
                while any(v.state.armed for v in rig.station.vehicles.values()) and clock.now() < deadline:
                    at = _positions(rig)
                    points = np.array(list(at.values()))
                    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points)) * 1e9
                    nearest = min(nearest, float(gaps.min()))
                    track.append(points)
                    await asyncio.sleep(0.1)
                landed = _positions(rig)
                armed = [s for s, v in rig.station.vehicles.items() if v.state.armed]
                row = (await api.get(f"/api/v1/missions/{mission}")).json()
            return launch, one_on_ground, in_mission, stranger, answer, nearest, np.array(track), landed, armed, row

    launch, one_on_ground, in_mission, stranger, answer, nearest, track, landed, armed, row = clock.run_virtual(main)
    assert one_on_ground.status_code == 200 and one_on_ground.json()["skipped"] == [
        {"sysid": 3, "why": "not armed: on the ground"}]
    assert in_mission.status_code == 409 and "release it from the formation first" in in_mission.json()["detail"]
    assert stranger.status_code == 404
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert body["acknowledged"] == list(range(1, 17)) and body["failed"] == [] and body["skipped"] == []
    assert body["seconds"] <= 0.5  # the call to the last acknowledgement, all 16 at once
    altitudes = sorted(set(body["return_altitudes_m"].values()))
    assert len(altitudes) == 4 and min(np.diff(altitudes)) >= 2.0  # four lanes deep: a level each row
    assert row["state"] == "aborted" and row["reason"] == "aborted by the operator: the fleet told to return"
    assert armed == []  # every vehicle landed and disarmed
    misses = {s: float(np.linalg.norm(landed[s][:2] - launch[s][:2])) for s in launch}
    assert max(misses.values()) <= 1.0, misses
    assert track[:, :, 2].max() >= altitudes[-1] - 0.5  # the last lane's rear climbed to the top return altitude
    assert nearest >= MINIMUM, nearest


def test_return_levels_stack_each_lane_from_the_front_and_share_levels_across_lanes():
    # a 3 x 2 block going home to the west: three deep along the way, two lanes 3 m apart across it
    here = np.array([[x, y, 10.0] for x in (0.0, 3.0, 6.0) for y in (0.0, 3.0)])
    home = here - [100.0, 0.0, 10.0]
    levels = return_levels(here, home, minimum=1.3)
    np.testing.assert_array_equal(levels, [0, 0, 1, 1, 2, 2])  # the front (west) lowest, each lane alike
    # six in a slanted line, 0.5 m apart across the way: one lane, each one's leg over the climbs of those ahead
    slanted = np.array([[3.0 * k, 0.5 * k, 10.0] for k in range(6)])
    np.testing.assert_array_equal(return_levels(slanted, slanted - [100.0, 0.0, 10.0], minimum=1.3), range(6))
    assert np.all(return_levels(home, home, minimum=1.3) == 0)  # home already
