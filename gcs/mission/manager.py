"""Every mission of the ground station: upload, start, abort, and their records in the store.

One executor per started mission; a vehicle belongs to at most one live mission. Each
mission writes its .tlog, result JSON, plot (paper Figures 8-9) and log (gcs.oplog) under ``runs/<id>/``; the
plot is drawn in a worker thread, one at a time (pyplot is not thread-safe), so that the
second it takes does not stall the event loop that streams every other mission's setpoints.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from pathlib import Path

from gcs.core.scenario import parse_scenario
from gcs.link.station import GroundStation
from gcs.mission.executor import TERMINAL, MissionExecutor, State
from gcs.mission.planners import PlannerFactory, PlannerProcess
from gcs.mission.settings import MissionSettings
from gcs.oplog import MissionLog, mission_context
from gcs.plots import plot_mission
from gcs.recording import TlogRecorder
from gcs.store import Store

log = logging.getLogger(__name__)
_plotting = threading.Lock()
LOG_LEVELS = {"failed": logging.ERROR, "aborted": logging.WARNING, "interrupted": logging.WARNING}  # else info


class MissionConflictError(RuntimeError):
    """The request contradicts what runs now (409)."""


class MissionNotFoundError(KeyError):
    pass


class MissionManager:
    def __init__(self, station: GroundStation, store: Store, settings: MissionSettings, runs: Path,
                 planner: PlannerFactory = PlannerProcess, plots: bool = True):
        """``plots=False``: no flight.png per mission (a flight whose run folder nobody keeps)."""
        self.station, self.store, self.settings, self.runs = station, store, settings, Path(runs)
        self.planner, self.plots = planner, plots
        self.live: dict[str, MissionExecutor] = {}
        self._closing: set[asyncio.Task] = set()  # finished missions whose plot and record are being written
        for mission_id in store.recover():
            self._log_transition(mission_id, "interrupted", store.get(mission_id)["reason"])

    def upload(self, document: dict, land: bool = False) -> str:
        """Validate (raises ScenarioError with field paths) and store a queued mission."""
        scenario = parse_scenario(document)
        mission_id = self.store.add(scenario.name, document, {"land": land})
        log.info("mission uploaded: %s, %d vehicles", scenario.name, len(scenario.formation.vehicles),
                 extra={"mission": mission_id})
        return mission_id

    def _transition(self, mission_id: str, state: str, reason: str | None = None) -> None:
        self.store.transition(mission_id, state, reason)
        self._log_transition(mission_id, state, reason)

    @staticmethod
    def _log_transition(mission_id: str, state: str, reason: str | None) -> None:
        log.log(LOG_LEVELS.get(state, logging.INFO), "mission %s%s", state, f": {reason}" if reason else "",
                extra={"mission": mission_id})

    def get(self, mission_id: str) -> dict:
        row = self.store.get(mission_id)
        if row is None:
            raise MissionNotFoundError(mission_id)
        ex = self.live.get(mission_id)
        row["progress"] = ex.progress.as_dict() if ex is not None else None
        return row

    def busy_vehicles(self) -> dict[int, str]:
        return {sysid: mid for mid, ex in self.live.items() if ex.state not in TERMINAL for sysid in ex.sysids}

    def start(self, mission_id: str) -> None:
        row = self.get(mission_id)
        if row["state"] != State.QUEUED or mission_id in self.live:
            raise MissionConflictError(f"mission {mission_id} is {row['state']}: only a queued mission can start")
        scenario = parse_scenario(row["document"])
        busy = self.busy_vehicles()
        taken = sorted({busy[v.sysid] for v in scenario.formation.vehicles if v.sysid in busy})
        if taken:
            raise MissionConflictError(f"vehicles of this mission fly mission {', '.join(taken)}")
        ex = MissionExecutor(scenario, self.station, self.settings,
                             lambda state, reason: self._on_state(mission_id, state, reason),
                             land=row["options"].get("land", False), planner=self.planner)
        problems = ex.check()
        if problems:
            raise MissionConflictError("; ".join(problems))
        recorder = TlogRecorder(self.runs / mission_id)
        self.station.taps.append(recorder.write)
        self.live[mission_id] = ex
        mission_log = MissionLog(recorder.folder / "mission.log", mission_id, ex.sysids)
        with mission_context(mission_id):  # the mission's tasks, and every task they start, log with its id
            ex.start().add_done_callback(lambda _: self._done(mission_id, ex, recorder, mission_log))

    def _on_state(self, mission_id: str, state: State, reason: str | None) -> None:
        """A live mission's transition; the last is stored with the result (:meth:`_close`), so that a mission
        never reads completed (or failed) without it."""
        if state not in TERMINAL:
            self._transition(mission_id, state.value, reason)

    def _done(self, mission_id: str, ex: MissionExecutor, recorder: TlogRecorder, mission_log: MissionLog) -> None:
        self.station.taps.remove(recorder.write)
        result = None if ex.result is None else ex.result | {"state": ex.state.value, "reason": ex.reason}
        recorder.close(result)
        task = asyncio.get_running_loop().create_task(self._close(mission_id, ex, recorder, mission_log))
        self._closing.add(task)
        task.add_done_callback(self._closing.discard)

    async def _close(self, mission_id: str, ex: MissionExecutor, recorder: TlogRecorder,
                     mission_log: MissionLog) -> None:
        if ex.mission is not None and self.plots:
            try:
                await asyncio.to_thread(self._plot, ex, recorder.folder / "flight.png")
            except Exception:  # a plot is a convenience: the record must be stored whatever happens to it
                log.exception("the plot failed")
        self.store.finish(mission_id, ex.result, str(recorder.path), ex.state.value, ex.reason)
        self._log_transition(mission_id, ex.state.value, ex.reason)
        mission_log.close()

    @staticmethod
    def _plot(ex: MissionExecutor, path: Path) -> None:
        with _plotting:
            plot_mission(ex.scenario, ex.mission, path)

    async def abort(self, mission_id: str) -> None:
        row = self.get(mission_id)
        ex = self.live.get(mission_id)
        if row["state"] in {s.value for s in TERMINAL} or (ex is not None and ex.state in TERMINAL):
            raise MissionConflictError(f"mission {mission_id} is already {ex.state if ex else row['state']}")
        if ex is None:  # queued, never started
            self._transition(mission_id, State.ABORTED.value, "aborted before it started")
            return
        await ex.abort()

    async def shutdown(self) -> None:
        """Stopping the ground station: live missions end as interrupted, their vehicles told to hold."""
        await asyncio.gather(*(ex.abort(interrupted=True) for ex in self.live.values()), return_exceptions=True)
        await asyncio.gather(*self._closing, return_exceptions=True)
