"""The whole ground station against simulated PX4 vehicles over in-memory MAVLink, on virtual time.

:class:`VirtualRig` is ``gcs serve`` without its HTTP side: the station's links (``memory:``),
mission manager, SQLite store and .tlog recorder, with a ``sim_bridge`` fleet and its PX4
commanders on the same event loop (:class:`~gcs.core.clock.VirtualTimeLoop`). MAVLink 2
encoding, parsing, signing and the link fault model are all there; only the sockets are not.
The planner runs in-process and each cycle is charged its measured compute time on the
virtual clock (or a fixed one, for flights that must repeat bit for bit), so a slow planner
is late here as it would be on the wall clock. A 30 s formation flight takes seconds.

:func:`fly_over_mavlink` is the ``mavlink`` flight path of ``gcs plan`` and ``gcs record``.
"""

from __future__ import annotations

import asyncio
import itertools
import tempfile
from collections.abc import Callable
from pathlib import Path

import httpx

from gcs.core import clock, px4
from gcs.core.scenario import Scenario
from gcs.link.station import GroundStation
from gcs.mission.executor import MissionExecutor
from gcs.mission.flight_paths import run_mission
from gcs.mission.planners import InlinePlanner, PlannerFactory
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import TERMINAL, State
from gcs.station.api.app import create_app
from gcs.station.manager import MissionManager
from gcs.station.store import Store
from sim_bridge.fleet import FleetConfig, SimFleet
from sim_bridge.run import run_on_clock

# ms of simulated time per fleet step: setpoints arrive at 50 Hz, one a step, each stamped when it arrives; telemetry
# goes out at its rates rounded to the step. Twice sim-bridge run's 10 ms: half the steps, so less wall time a flight
CHUNK_MS = 20
READY_TIMEOUT = 30.0  # s (virtual) for every vehicle to be heard, to report its airframe and to pass pre-arm
_hubs = itertools.count(1)


class VirtualRig:
    """``async with VirtualRig(scenario, work) as rig``: a fleet at the formation's start and a station heard by it.

    ``fleet``: fleet-file fields on top of the default (every vehicle landed at its formation start, ``loss`` of
    datagrams lost each way, faults seeded by ``seed``, 1 s pre-arm), e.g. per-vehicle ``vehicles`` overrides or its
    ``signing_key``; ``signing_key`` here is the station's (as gcs.yaml's, see gcs.core.px4.signing_key).
    ``charge(measured seconds)`` is what each planning cycle costs on the virtual clock; ``planner`` builds another
    planner than the mission's own (a calibration's).
    """

    def __init__(self, scenario: Scenario, work: Path, *, loss: float = 0.0, seed: int = 7, wind: Path | None = None,
                 settings: MissionSettings | None = None, charge: Callable[[float], float] | None = float,
                 fleet: dict | None = None, plots: bool = True, signing_key: str | None = None,
                 planner: PlannerFactory | None = None):
        self.scenario, self.work = scenario, Path(work)
        self.settings = settings or MissionSettings()
        starts = scenario.starts()
        document = {"name": f"rig-{scenario.name}", "prearm_delay": 1.0, "seed": seed, "chunk_ms": CHUNK_MS,
                    "origin": scenario.origin.model_dump(), "faults": {"loss": loss},
                    "wind": None if wind is None else str(wind),
                    "vehicles": [{"sysid": v.sysid, "type": v.type, "spawn": [*map(float, starts[k, :2]), 0.0]}
                                 for k, v in enumerate(scenario.formation.vehicles)]}
        self.config = FleetConfig.model_validate(document | (fleet or {}))
        self.charge, self.plots = charge, plots
        self.planner = planner or (lambda sc, leader: InlinePlanner(sc, leader, self.charge))
        self.key = None if signing_key is None else px4.signing_key(signing_key)
        self.hub = f"rig-{next(_hubs)}"

    async def __aenter__(self) -> VirtualRig:
        s = self.settings
        self.work.mkdir(parents=True, exist_ok=True)
        self.fleet = SimFleet(self.config, self.scenario, memory=self.hub)
        url = f"memory:{self.hub}"
        self.station = await GroundStation([url], s.command_timeout, s.command_retries,
                                           {url: self.key} if self.key else None).start()
        self.simulation = asyncio.get_running_loop().create_task(run_on_clock(self.fleet))
        self.manager = MissionManager(self.station, Store(self.work / "gcs.sqlite"), s, self.work / "runs",
                                      planner=self.planner,
                                      plots=self.plots, inline=True)
        return self

    async def __aexit__(self, *exc) -> None:
        await self.manager.shutdown()
        self.simulation.cancel()
        await asyncio.gather(self.simulation, return_exceptions=True)
        await self.station.stop()
        self.fleet.close()

    def api(self) -> httpx.AsyncClient:
        """A client of the station's REST API in this process (ASGI, no token): ``async with rig.api() as api``."""
        return httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(self.manager, None)),
                                 base_url="http://127.0.0.1")

    async def introduced(self, timeout: float = READY_TIMEOUT) -> None:
        await self.station.until_ready([v.sysid for v in self.config.vehicles], timeout)

    async def fly(self, land: bool = False, abort_at: float | None = None, progress: bool = False,
                  timeout: float = 600.0) -> MissionExecutor:
        """Upload the scenario, start it once the fleet is ready, and fly it to its end (and its record stored).

        ``abort_at``: the operator aborts that many seconds into the flying phase."""
        await self.introduced()
        mission_id = await self.manager.upload(self.scenario.model_dump(mode="json"), land=land)
        await self.manager.start(mission_id)
        executor = self.manager.live[mission_id]
        if abort_at is not None:
            asyncio.get_running_loop().create_task(self._abort(executor, mission_id, abort_at))
        await asyncio.wait_for(run_mission(executor, progress), timeout)
        while not self.manager.store.get(mission_id)["recording"]:  # its end and record stored (the plot: at shutdown)
            await asyncio.sleep(0.1)
        self.mission_id = mission_id
        return executor

    async def _abort(self, executor: MissionExecutor, mission_id: str, after: float) -> None:
        while executor.state != State.FLYING:
            if executor.state in TERMINAL:
                return
            await asyncio.sleep(0.01)
        await asyncio.sleep(after)
        if executor.state not in TERMINAL:
            await self.manager.abort(mission_id)

    @property
    def run_folder(self) -> Path:
        """runs/<mission id>/ of the last flight: flight.tlog, result.json, flight.png."""
        return self.work / "runs" / self.mission_id


def fly_over_mavlink(scenario: Scenario, wind: Path | None = None, progress: bool = True, *, loss: float = 0.0,
                     abort_at: float | None = None, land: bool = False, seed: int = 7, work: Path | None = None,
                     charge: Callable[[float], float] | None = float) -> MissionExecutor:
    """The ``mavlink`` flight path: ``scenario`` through the whole station on virtual time (see the module).

    ``work`` keeps the store and runs/<mission id>/ with each flight's plot (a temporary folder, without
    plots, when None). With 10 % loss and more a vehicle counts as lost after 5 s without a heartbeat instead of 3
    (at 1 Hz and 10 % loss each way, 3 s would call a healthy vehicle lost every few minutes of flight)."""
    settings = MissionSettings(lost_timeout=5.0 if loss >= 0.1 else 3.0)

    async def main() -> MissionExecutor:
        with tempfile.TemporaryDirectory(prefix="gcs-virtual-") as scratch:
            async with VirtualRig(scenario, work or Path(scratch), loss=loss, seed=seed, wind=wind, settings=settings,
                                  charge=charge, plots=work is not None) as rig:
                return await rig.fly(land=land, abort_at=abort_at, progress=progress)

    return clock.run_virtual(main)
