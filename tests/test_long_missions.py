"""A station that flies mission after mission holds a bounded number of them: a finished mission's executor (its
record of every sample) is let go once its record is stored, and its live view (in every telemetry frame) once
FINISHED_KEPT newer missions have finished. How its memory, gaps and files behave over half an hour is
bench/soak.py's to say.

The whole station (in-memory MAVLink hub, mission manager, SQLite store) against a ``sim_bridge`` fleet of 4 vehicles
on virtual time (testbed.virtual.VirtualRig) flies laps: 50 m out and landed, 50 m back and landed.
"""

from __future__ import annotations

import asyncio

from gcs.core import clock
from gcs.core.scenario import parse_scenario
from gcs.mission.flight_paths import run_mission
from gcs.station.manager import FINISHED_KEPT, MissionConflictError
from testbed.virtual import VirtualRig

CYCLE = 0.04  # s of planner compute charged per cycle, as tests/test_battery_mission.py charges
OUT = {"name": "lap", "map": {"min": [0, 0, 0], "max": [80, 50, 40], "resolution": 1.0}, "obstacles": [],
       "formation": {"leader_start": [10, 25, 5],
                     "shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": 2, "quad_b": 2}}},
       "target": [60, 25, 5], "planner": {"method": "mass-point"}}
BACK = OUT | {"formation": OUT["formation"] | {"leader_start": OUT["target"]},
              "target": OUT["formation"]["leader_start"]}
LAPS = FINISHED_KEPT + 2


async def _start(rig: VirtualRig, mission: str) -> None:
    """Started once the last lap's vehicles are down and ready to arm again (within a minute)."""
    for _ in range(600):
        try:
            return await rig.manager.start(mission)
        except MissionConflictError:
            await asyncio.sleep(0.1)
    await rig.manager.start(mission)


def test_a_station_flying_lap_after_lap_keeps_only_the_newest_finished_missions(tmp_path):
    async def main():
        async with VirtualRig(parse_scenario(OUT), tmp_path, charge=lambda _: CYCLE, plots=False) as rig:
            await rig.introduced()
            held, ids = [], []
            for k in range(LAPS):
                mission = await rig.manager.upload(BACK if k % 2 else OUT, land=True)
                await _start(rig, mission)
                await run_mission(rig.manager.live[mission], False)
                while rig.manager.store.get(mission)["recording"] is None:  # its record stored
                    await asyncio.sleep(0.1)
                ids.append(mission)
                held.append((set(rig.manager.live), set(rig.manager.views)))
            return ids, held, [rig.manager.store.get(m)["state"] for m in ids]

    ids, held, states = clock.run_virtual(main)
    assert states == ["completed"] * LAPS
    for k, (live, views) in enumerate(held):  # no executor, the newest FINISHED_KEPT views
        assert live == set() and views == set(ids[max(0, k + 1 - FINISHED_KEPT):k + 1]), k
