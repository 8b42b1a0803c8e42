"""How a mission can be flown without real vehicles, by name: ``gcs plan --path NAME``, ``gcs record``.

Every path flies the same :class:`~gcs.mission.executor.MissionExecutor` state machine, with the
same termination and settle rules and the same Table 6, on virtual time; they differ in the
vehicles behind it:

- ``offline``: the vehicle model directly (:mod:`gcs.mission.direct`), the planner in this
  thread and charged nothing: reproducible bit for bit, the planner and the vehicles alone.
- ``mavlink`` (package ``testbed``): the whole ground station over in-memory MAVLink against
  simulated PX4 vehicles, the planner charged its measured compute time.

Paths other than ``offline`` are found through the ``formation_gcs.flight_paths`` entry points,
so the station never imports the simulator that a path flies against.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable
from importlib.metadata import entry_points
from pathlib import Path

from gcs.core import clock
from gcs.core.progress import progress_bar
from gcs.core.scenario import Scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.mission.direct import DirectFleet
from gcs.mission.executor import MissionExecutor
from gcs.mission.planners import InlinePlanner
from gcs.mission.settings import MissionSettings
from gcs.vehicle.disturbance import Disturbances

ENTRY_POINTS = "formation_gcs.flight_paths"
FlightPath = Callable[..., MissionExecutor]  # (scenario, wind=None (a file), progress=True, **options) -> executor


async def run_mission(executor: MissionExecutor, progress: bool) -> MissionExecutor:
    """Fly ``executor`` to its end on the running loop, with a progress bar of its cycles."""
    task = executor.start()
    s = executor.scenario.planner
    with progress_bar(desc=f"{executor.scenario.name} ({s.method})", unit="cycle", disable=not progress) as bar:
        while not task.done():
            await asyncio.wait([task], timeout=0.5)
            p = executor.progress
            bar.n = p.cycles
            bar.set_postfix_str(f"{p.phase}, to go {p.to_go_m or 0:.0f} m, late {p.late_cycles}", refresh=True)
    await task
    return executor


def fly_offline(scenario: Scenario, wind: str | Path | None = None, progress: bool = True,
                settings: MissionSettings | None = None) -> MissionExecutor:
    """The mission on the vehicle model directly, on virtual time; the planner charged nothing.

    ``wind``: a disturbance file (configs/wind/*.yaml)."""
    settings = settings or MissionSettings()
    disturbances = Disturbances.load(wind) if wind else None
    async def main() -> MissionExecutor:
        types = scenario.formation.vehicle_types(load_vehicle_types())
        fleet = DirectFleet([v.sysid for v in scenario.formation.vehicles], types, scenario.starts(),
                            scenario.origin.altitude, disturbances)
        executor = MissionExecutor(scenario, fleet, settings, lambda state, reason: None,
                                   planner=lambda sc, leader: InlinePlanner(sc, leader, charge=None))
        physics = fleet.start()
        try:
            return await run_mission(executor, progress)
        finally:
            physics.cancel()

    return clock.run_virtual(main)


@functools.cache
def flight_paths() -> dict[str, Callable[[], FlightPath]]:
    """Every path by name, each as a loader (importing a path's package only when it is chosen); the installed
    entry points are read once a process, not at every command's set-up."""
    found = {"offline": lambda: fly_offline}
    for ep in entry_points(group=ENTRY_POINTS):
        found.setdefault(ep.name, ep.load)
    return found
