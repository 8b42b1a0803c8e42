"""The battery rule flown: preflight refuses a vehicle whose charge cannot fly the mission home with the reserve,
and in flight a vehicle down to its way home plus the reserve leaves for home (PX4's RTL) while the others fly on.

Each flight runs the whole station (in-memory MAVLink hub, mission manager, SQLite store) against a ``sim_bridge``
fleet of 4 simulated PX4 vehicles on virtual time (testbed.virtual.VirtualRig, faults seeded 7), one of them started
with a partial charge (the fleet file's per-vehicle ``battery``).
"""

from __future__ import annotations

import asyncio
import re

import numpy as np
import pytest

from gcs.core import clock
from gcs.core.scenario import parse_scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import State
from gcs.station.manager import MissionConflictError
from sim_bridge.px4 import PARAMETERS
from testbed.virtual import VirtualRig

CYCLE = 0.04  # s of planner compute charged per cycle, as tests/test_leave_join.py charges
# 4 vehicles in a 2 x 2 grid 3 m apart, 200 m east over an open map; the point-mass predictor
DOCUMENT = {"name": "open4", "map": {"min": [0, 0, 0], "max": [240, 50, 40], "resolution": 1.0}, "obstacles": [],
            "formation": {"leader_start": [10, 25, 5],
                          "shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": 2, "quad_b": 2}}},
            "target": [210, 25, 5], "planner": {"method": "mass-point"}}
OPEN4 = parse_scenario(DOCUMENT)
TYPES = load_vehicle_types()
LOW = 3  # the vehicle with little charge


def _fleet(charge: float) -> dict:
    starts = OPEN4.starts()
    return {"vehicles": [{"sysid": v.sysid, "type": v.type, "spawn": [float(starts[k, 0]), float(starts[k, 1]), 0.0]}
                         | ({"battery": charge} if v.sysid == LOW else {})
                         for k, v in enumerate(OPEN4.formation.vehicles)]}


def test_preflight_refuses_a_vehicle_whose_charge_cannot_fly_the_mission_home(tmp_path):
    async def main():
        async with VirtualRig(OPEN4, tmp_path, charge=lambda _: CYCLE, fleet=_fleet(10.0), plots=False) as rig:
            await rig.introduced()
            mission = await rig.manager.upload(DOCUMENT)
            with pytest.raises(MissionConflictError) as refused:
                await rig.manager.start(mission)
            return str(refused.value), (await rig.manager.get(mission))["state"]

    why, state = clock.run_virtual(main)
    assert state == "queued"
    (refusal,) = why.split("; ")  # only the vehicle short of charge
    found = re.fullmatch(r"vehicle 3 has 10 % battery, but this mission needs ([\d.]+) % \((\d+) m flown on at "
                         r"0.0104 %/m and (\d+) s climbing, hovering and descending at 0.0833 %/s, out and home: "
                         r"the (quad_\w) default\) plus the 15 % reserve \(battery_reserve_pct\)", refusal)
    assert found, refusal
    need, metres, seconds, name = float(found[1]), int(found[2]), int(found[3]), found[4]
    # out: 200 m east x the 1.3 detour; home: 200 m back from its point at the target. Aloft otherwise: the climb
    # to 5 m, the 5 s settle, the climb to the simulator's RTL_RETURN_ALT and the descent from it
    vtype, settings, rtl = TYPES[name], MissionSettings(), PARAMETERS["RTL_RETURN_ALT"][0]
    p = vtype.position
    assert metres == round(1.3 * 200 + 200)
    expected_seconds = 5 / p.climb_rate + settings.settle_time + (rtl - 5) / p.climb_rate + rtl / p.descent_rate
    assert seconds == round(expected_seconds)
    assert need == pytest.approx(0.0104 * 460 + 0.0833 * expected_seconds, abs=0.05)


async def _fly_until_the_low_one_lands(rig):
    """Vehicle LOW's record says it uses a fifth of what the simulator drains; DOCUMENT flown until LOW has landed
    and disarmed: (mission id, executor, LOW's state)."""
    earlier = rig.manager.store.add("earlier", {}, {})
    rig.manager.store.add_battery_use(earlier, [{"sysid": LOW, "per_metre": 0.002, "per_second": 0.017,
                                                 "metres": 900.0, "seconds": 60.0, "fall": 3.0}])
    await rig.introduced()
    mission = await rig.manager.upload(DOCUMENT)
    await rig.manager.start(mission)
    ex = rig.manager.live[mission]
    await ex.start()
    low = rig.station.vehicles[LOW].state
    async with asyncio.timeout(120.0):  # s: it lands and disarms at home
        while low.armed:
            await asyncio.sleep(0.5)
    return mission, ex, low


@pytest.mark.slow
def test_a_vehicle_at_its_reserve_returns_home_and_the_others_fly_on(tmp_path):
    """Vehicle 3's logs say it uses a fifth of what the simulator drains (an older pack than its record): preflight
    lets it fly on 16.8 %, and in flight its charge comes down to its way home plus the 15 % reserve."""
    async def main():
        async with VirtualRig(OPEN4, tmp_path, charge=lambda _: CYCLE, fleet=_fleet(16.8), plots=False,
                              settings=MissionSettings(min_vehicles=3)) as rig:
            mission, ex, low = await _fly_until_the_low_one_lands(rig)
            row = await rig.manager.get(mission)
            i = rig.fleet.sysids.index(LOW)
            return ex, row, rig.fleet.physics.state[i, :3].copy(), rig.fleet.spawn[i].copy(), low

    ex, row, landed, launch, low = clock.run_virtual(main)
    assert ex.state == State.COMPLETED, ex.reason
    (departed,) = row["progress"]["departed"]
    assert departed["sysid"] == LOW and 0.0 < departed["at_s"] < ex.result["flight_time_s"]
    assert re.fullmatch(r"battery: 1[45] % left, 0\.\d % to return home plus the 15 % reserve \(learned from its 1 "
                        r"logged flight\)", departed["why"]), departed["why"]
    # PX4's RTL descends once within 0.5 m of home (horizontally): it lands within that of its launch point
    assert np.linalg.norm(landed[:2] - launch[:2]) < 0.5 and abs(landed[2] - launch[2]) < 0.05
    assert low.battery_remaining > 7  # above PX4's BAT_CRIT_THR on landing
    # the other three reached the target in their closed-up shape, no pair nearer than its minimum
    assert LOW not in [ex.sysids[k] for k in ex.present] and len(ex.present) == 3
    assert ex.result["reached_target"] and not ex.result["collision"]
    assert ex.result["min_separation_excess_m"] >= 0.0
    final = np.asarray(OPEN4.target) + ex.flying.offsets
    assert np.linalg.norm(ex.mission.state[-1, ex.present, :3] - final, axis=1).max() <= OPEN4.planner.arrival_tolerance


@pytest.mark.slow
def test_a_vehicle_at_its_reserve_still_goes_home_when_the_mission_cannot_fly_on_without_it(tmp_path):
    """Every vehicle is needed (no min_vehicles): vehicle 3 at its reserve ends the mission, the others hold where
    they are, and vehicle 3 returns home and lands instead of holding with them."""
    async def main():
        async with VirtualRig(OPEN4, tmp_path, charge=lambda _: CYCLE, fleet=_fleet(16.8), plots=False) as rig:
            _, ex, _ = await _fly_until_the_low_one_lands(rig)
            i = rig.fleet.sysids.index(LOW)
            others = {s: rig.station.vehicles[s].state for s in rig.fleet.sysids if s != LOW}
            return ex, rig.fleet.physics.state[i, :3].copy(), rig.fleet.spawn[i].copy(), others

    ex, landed, launch, others = clock.run_virtual(main)
    assert ex.state == State.FAILED and re.search(r"vehicle 3 battery: 1[45] % left", ex.reason), ex.reason
    assert np.linalg.norm(landed[:2] - launch[:2]) < 0.5 and abs(landed[2] - launch[2]) < 0.05  # as in RTL above
    assert all(s.armed and s.mode_name == "Hold" for s in others.values()), {k: s.mode_name for k, s in others.items()}
