"""Every mission of the ground station: upload, start, abort, and their records in the store.

One executor per started mission; a vehicle belongs to at most one live mission. Each
mission writes its .tlog, result JSON, plot (paper Figures 8-9) and log (gcs.station.oplog) under ``runs/<id>/``; the
plot is drawn in a worker thread, one at a time (pyplot is not thread-safe), so that
drawing it does not stall the event loop that streams every other mission's setpoints.

Nothing here blocks that loop: an upload is parsed, validated (pydantic and numpy, which hold the
GIL, for as long as a large document takes) and stored in the request worker (gcs.station.request_worker),
a process below the streams' priority, in one step, so that neither the document nor the ORM's work
for it comes back to hold this process's GIL (concurrent uploads would stall the setpoint streams); every
other call to the store runs on one thread of its own, in the order made, so that a read sees
every write made before it. A mission's end is stored with its result, after the
.tlog and result.json are written: what reads completed has its record. Then each vehicle's battery use is learned
from the .tlog (gcs.logs.battery, in the request worker: decoding a whole log holds the GIL throughout, and its
messages, all in memory at once, would raise this process's high-water mark) and stored, and a mission's preflight
and flight judge its vehicles' charge by the median of their latest flights (their type's default for a vehicle
without).

A mission the station's stop interrupted (found so at start: gcs.station.store) shows where each of its vehicles is,
and resumes as a new run of the same mission (same id, MissionExecutor's ``resuming``): its transitions go on from
``interrupted``, and its recording goes to ``runs/<id>/resumed-<n>/``, the interrupted run's .tlog left as the crash
left it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import logging
import threading
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from gcs.core import clock, px4
from gcs.core.energy import Energy
from gcs.core.plots import plot_mission
from gcs.core.scenario import Scenario, parse_scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.link.station import GroundStation
from gcs.logs.battery import battery_use
from gcs.logs.flight import LogError
from gcs.logs.tlog import TlogRecorder
from gcs.mission.executor import MissionExecutor
from gcs.mission.planners import PlannerFactory, PlannerProcess
from gcs.mission.preflight import aloft
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import TERMINAL, MissionSnapshot, State
from gcs.mission.watch import MissionError, lost
from gcs.station import fleet_commands
from gcs.station.fleet_commands import flying
from gcs.station.live import LiveMission
from gcs.station.oplog import MissionLog, mission_context
from gcs.station.request_worker import start_request_worker, validate_and_store
from gcs.station.store import Store

log = logging.getLogger(__name__)
_plotting = threading.Lock()
FINISHED_KEPT = 4  # finished missions whose live view stays after their record is stored (the console shows the
# newest): a station that flies mission after mission holds no more of them
LOG_LEVELS = {"failed": logging.ERROR, "aborted": logging.WARNING, "interrupted": logging.WARNING}  # else info


class _Inline(Executor):
    """Runs what it is given at once, in the caller's thread."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:
            future.set_exception(exc)
        return future


class MissionConflictError(RuntimeError):
    """The request contradicts what runs now (409)."""


class MissionNotFoundError(KeyError):
    pass


class VehicleNotFoundError(KeyError):
    """A vehicle that is not one of the mission's."""


class MissionManager:
    def __init__(self, station: GroundStation, store: Store, settings: MissionSettings, runs: Path,
                 planner: PlannerFactory = PlannerProcess, plots: bool = True, inline: bool = False,
                 station_loop: bool = True):
        """``plots=False``: no flight.png per mission (a flight whose run folder nobody keeps). ``station_loop``: see
        MissionExecutor. ``inline``: the store
        and the request work on the loop itself, for virtual time (gcs.core.clock), where waiting for another
        thread's wall time would jump the virtual clock by a different amount each run."""
        self.station, self.store, self.settings, self.runs = station, store, settings, Path(runs)
        self.planner, self.plots, self.station_loop = planner, plots, station_loop
        self.live: dict[str, MissionExecutor] = {}  # what it flies, to start and abort
        self.views: dict[str, LiveMission] = {}  # what it tells: each mission as its snapshots say
        self._records: dict[str, asyncio.Task] = {}  # finished missions' records being written
        self._recorders: dict[str, TlogRecorder] = {}  # live missions' .tlogs, each with its error if it stopped
        self._closing: set[asyncio.Task] = set()  # finished missions whose plot is being drawn
        self._asking: set[asyncio.Task] = set()  # started missions' vehicles asked for their airframes
        self._db = _Inline() if inline else ThreadPoolExecutor(1, thread_name_prefix="gcs-store")
        self._worker = _Inline() if inline else start_request_worker(store.path)
        for mission_id in store.recover():
            self._log_transition(mission_id, "interrupted", store.get(mission_id)["reason"])

    async def stored(self, method, *args):
        """``method`` of the store called on the store's thread, after every call made before it."""
        return await asyncio.get_running_loop().run_in_executor(self._db, functools.partial(method, *args))

    async def work(self, fn, *args):
        """``fn(*args)`` (a request's CPU work: parsing, validating; a module's function) in the worker process."""
        return await asyncio.wrap_future(self._worker.submit(fn, *args))

    async def scenario(self, document: dict) -> Scenario:
        """The validated scenario of a document (raises ScenarioError with field paths)."""
        return await self.work(parse_scenario, document)

    async def upload(self, document: dict | bytes, land: bool = False, content_type: str | None = None) -> str:
        """Validate and store a queued mission: a document, or a request body of ``content_type`` (raises
        DocumentError or ScenarioError with field paths)."""
        mission_id, name, vehicles = await self.work(validate_and_store, self.store.path, document, content_type,
                                                     {"land": land})
        log.info("mission uploaded: %s, %d vehicles", name, vehicles, extra={"mission": mission_id})
        return mission_id

    @staticmethod
    def _log_transition(mission_id: str, state: str, reason: str | None) -> None:
        log.log(LOG_LEVELS.get(state, logging.INFO), "mission %s%s", state, f": {reason}" if reason else "",
                extra={"mission": mission_id})

    async def get(self, mission_id: str) -> dict:
        row = await self.stored(self.store.get, mission_id)
        if row is None:
            raise MissionNotFoundError(mission_id)
        view = self.views.get(mission_id)
        row["progress"] = view.snapshot.progress.as_dict() if view is not None else None
        if row["state"] == State.INTERRUPTED and mission_id not in self.live:
            row["vehicles"] = self.whereabouts(await self.scenario(row["document"]))
        recorder = self._recorders.get(mission_id)
        if recorder is not None and row["recording_error"] is None:
            row["recording_error"] = recorder.error
        return row

    def whereabouts(self, scenario: Scenario) -> list[dict]:
        """Where each of the mission's vehicles is, as last heard: heard or lost, armed, in the air, PX4's mode and
        landed state, world ENU position (m, the scenario's frame) and height over its home."""
        now, out = clock.now(), []
        for sysid in (v.sysid for v in scenario.formation.vehicles):
            v = self.station.vehicles.get(sysid)
            if v is None:
                out.append({"sysid": sysid, "heard": False, "lost": "never heard"})
                continue
            st = v.state
            frame = st.frame(scenario.origin)
            pos = None if frame is None else st.world_state(frame, now)
            out.append({"sysid": sysid, "heard": True, "lost": lost(st, now, self.settings.lost_timeout),
                        "armed": st.armed, "in_air": aloft(st, frame, now), "mode": st.mode_name,
                        "landed": px4.LANDED_NAMES.get(st.landed_state, "?"),
                        "pos": None if pos is None else np.round(pos[:3], 2).tolist(),
                        "height_m": None if pos is None else round(float(pos[2] - frame.origin_enu[2]), 2)})
        return out

    async def summaries(self, limit: int, offset: int) -> tuple[int, list[dict]]:
        return await self.stored(self.store.summaries, limit, offset)

    def busy_vehicles(self) -> dict[int, str]:
        return {v.sysid: mid for mid, view in self.views.items() if view.snapshot.state not in TERMINAL
                for v in view.snapshot.scenario.formation.vehicles}

    async def start(self, mission_id: str) -> None:
        await self._launch(mission_id, State.QUEUED)

    async def _launch(self, mission_id: str, state: State) -> None:
        """A run of the mission: the first (``state`` queued), or one resumed after the station restarted
        (``interrupted``)."""
        row = await self.get(mission_id)
        self._startable(mission_id, row, state)
        scenario = await self.scenario(row["document"])
        row = await self.get(mission_id)
        self._startable(mission_id, row, state)  # again: another start may have come while it was validated
        busy = self.busy_vehicles()
        taken = sorted({busy[v.sysid] for v in scenario.formation.vehicles if v.sysid in busy})
        if taken:
            raise MissionConflictError(f"vehicles of this mission fly mission {', '.join(taken)}")
        view = LiveMission(MissionSnapshot.first(scenario))
        learned = await self.stored(self.store.battery_use, [v.sysid for v in scenario.formation.vehicles])
        energy = {sysid: Energy(per_metre, per_second, f"learned from its {n} logged flight{'s' * (n > 1)}")
                  for sysid, (per_metre, per_second, n) in learned.items()}
        ex = MissionExecutor(scenario, self.station, self.settings, functools.partial(self._transition, mission_id),
                             land=row["options"].get("land", False), planner=self.planner,
                             station_loop=self.station_loop, on_snapshot=view.add, energy=energy,
                             resuming=state == State.INTERRUPTED)
        problems = ex.check()
        if problems:
            raise MissionConflictError("; ".join(problems))
        recorder = TlogRecorder(self._run_folder(mission_id, ex.resuming),
                                functools.partial(self._recording_stopped, mission_id))
        self.station.taps.append(recorder.write)
        self.live[mission_id], self.views[mission_id], self._recorders[mission_id] = ex, view, recorder
        mission_log = MissionLog(recorder.folder / "mission.log", mission_id, ex.sysids)
        with mission_context(mission_id):  # the mission's tasks, and every task they start, log with its id
            ex.start().add_done_callback(lambda _: self._done(mission_id, ex, recorder, mission_log))
            asking = asyncio.get_running_loop().create_task(self._airframes_into_the_log(ex))
        self._asking.add(asking)
        asking.add_done_callback(self._asking.discard)

    def _run_folder(self, mission_id: str, resumed: bool) -> Path:
        """``runs/<id>/``, or for a resumed run the next ``runs/<id>/resumed-<n>/``: no run writes over another's."""
        folder = self.runs / mission_id
        if not resumed:
            return folder
        n = 1
        while (folder / f"resumed-{n}").exists():
            n += 1
        return folder / f"resumed-{n}"

    @staticmethod
    def _recording_stopped(mission_id: str, why: str) -> None:
        log.error("mission %s: %s; the mission flies on unrecorded", mission_id, why, extra={"mission": mission_id})

    @staticmethod
    async def _airframes_into_the_log(ex: MissionExecutor) -> None:
        """Ask every vehicle for its airframe, PX4's limits and its position-controller gains again, now that its .tlog
        records: the log then says what flew (gcs learn reads SYS_AUTOSTART and the gains from it), as a QGroundControl
        log does with its parameter download."""
        for v in ex.vehicles:
            await px4.read_params(v, ("SYS_AUTOSTART", *px4.LIMIT_PARAMS, *px4.GAIN_PARAMS))

    def _startable(self, mission_id: str, row: dict, state: State = State.QUEUED) -> None:
        if row["state"] != state or mission_id in self.live:
            now = self.live[mission_id].state.value if mission_id in self.live else row["state"]
            raise MissionConflictError(f"mission {mission_id} is {now}: only a {state.value} mission can "
                                       f"{'start' if state == State.QUEUED else 'resume'}")

    def _transition(self, mission_id: str, state: State, reason: str | None) -> None:
        """The executor's transitions, stored in order; its end waits for its result (``_record``)."""
        if state not in TERMINAL:
            self._db.submit(self.store.transition, mission_id, state.value, reason)
            self._log_transition(mission_id, state.value, reason)

    def _done(self, mission_id: str, ex: MissionExecutor, recorder: TlogRecorder, mission_log: MissionLog) -> None:
        self.station.taps.remove(recorder.write)
        record = asyncio.get_running_loop().create_task(self._record(mission_id, ex, recorder, mission_log))
        self._records[mission_id] = record
        record.add_done_callback(lambda _: self._plot_later(mission_id, ex, recorder))
        record.add_done_callback(lambda _: self._records.pop(mission_id, None))

    async def _record(self, mission_id: str, ex: MissionExecutor, recorder: TlogRecorder,
                      mission_log: MissionLog) -> None:
        result = None if ex.result is None else ex.result | {"state": ex.state.value, "reason": ex.reason}
        await asyncio.to_thread(recorder.close, result)
        error = "; ".join(e for e in (recorder.error, mission_log.error) if e) or None
        await self.stored(self.store.finish, mission_id, ex.state.value, ex.reason, ex.result,
                          str(recorder.path) if recorder.path.is_file() else None, error)
        self._log_transition(mission_id, ex.state.value, ex.reason)
        mission_log.close()
        self._forget(mission_id)
        await self._learn_battery_use(mission_id, recorder.path)

    def _forget(self, mission_id: str) -> None:
        """The finished mission's executor (its record of every sample: megabytes a minute of flight) and recorder
        let go (its plot, if drawn, holds the executor until drawn), and the views of finished missions but for the
        newest FINISHED_KEPT."""
        self._recorders.pop(mission_id, None)
        self.live.pop(mission_id, None)
        finished = [m for m, view in self.views.items() if view.snapshot.state in TERMINAL and m not in self.live]
        for old in finished[:-FINISHED_KEPT]:
            del self.views[old]

    async def _learn_battery_use(self, mission_id: str, path: Path) -> None:
        """Each vehicle's battery use in the mission's log, kept for its next preflight (gcs.logs.battery)."""
        try:
            fits = await self.work(battery_use, path)  # the whole .tlog decoded: not in the streams' process
        except LogError as exc:
            log.warning("mission %s: no battery use learned from its log: %s", mission_id, exc,
                        extra={"mission": mission_id})
            return
        if fits:
            await self.stored(self.store.add_battery_use, mission_id,
                              [{k: v for k, v in dataclasses.asdict(f).items() if k != "residual"}
                               for f in fits.values()])

    def _plot_later(self, mission_id: str, ex: MissionExecutor, recorder: TlogRecorder) -> None:
        if ex.mission is None or not self.plots:
            return
        task = asyncio.get_running_loop().create_task(self._close(mission_id, ex, recorder))
        self._closing.add(task)
        task.add_done_callback(self._closing.discard)

    async def _close(self, mission_id: str, ex: MissionExecutor, recorder: TlogRecorder) -> None:
        try:
            await asyncio.to_thread(self._plot, ex, recorder.folder / "flight.png")
        except Exception:  # a plot is a convenience: the record is stored whatever happens to it
            log.exception("mission %s: the plot failed", mission_id)

    @staticmethod
    def _plot(ex: MissionExecutor, path: Path) -> None:
        with _plotting:
            plot_mission(ex.scenario, ex.mission, path)

    async def abort(self, mission_id: str) -> None:
        """Returns once the mission's end is stored."""
        row = await self.get(mission_id)
        ex = self.live.get(mission_id)
        state = ex.state.value if ex is not None else row["state"]
        if state in {s.value for s in TERMINAL}:
            raise MissionConflictError(f"mission {mission_id} is already {state}")
        if ex is None:  # queued, never started
            await self.stored(self.store.transition, mission_id, State.ABORTED.value, "aborted before it started")
            self._log_transition(mission_id, State.ABORTED.value, "aborted before it started")
            return
        await ex.abort()
        await asyncio.sleep(0)  # the task's done callback, which starts the record, has run
        await asyncio.gather(*[r for m, r in self._records.items() if m == mission_id])

    async def release(self, mission_id: str, sysid: int) -> None:
        """Take vehicle ``sysid`` out of the flying mission's formation (MissionExecutor.release): it holds, the others
        close up. VehicleNotFoundError for a vehicle not in the live mission."""
        await self._act(mission_id, "vehicles leave only while it flies", lambda ex: ex.release(sysid),
                        f"vehicle {sysid} released from the formation by the operator", sysid)

    async def pause(self, mission_id: str) -> None:
        """Every vehicle of the flying mission holds its place in the formation (MissionExecutor.pause)."""
        await self._act(mission_id, "only a live mission can pause", lambda ex: ex.pause(),
                        "mission asked to pause by the operator")

    async def resume(self, mission_id: str) -> None:
        """The paused mission flies on (MissionExecutor.resume); an interrupted one is taken up again from where its
        vehicles are (``_launch``): MissionConflictError why they cannot."""
        row = await self.get(mission_id)
        if row["state"] == State.INTERRUPTED and mission_id not in self.live:
            await self._launch(mission_id, State.INTERRUPTED)
            log.warning("mission resumed after the station restarted", extra={"mission": mission_id})
            return
        await self._act(mission_id, "only a live mission can resume", lambda ex: ex.resume(),
                        "mission asked to resume by the operator")

    async def join(self, mission_id: str, sysid: int, type_name: str, offset: list[float] | None) -> None:
        """Take vehicle ``sysid`` into the flying mission's formation (MissionExecutor.join): it takes off, waits for
        the formation and runs up into a free slot. VehicleNotFoundError for a vehicle the station never heard,
        NewcomerError (a ValueError) for a type or offset the formation cannot take."""
        await self._act(mission_id, "vehicles join only while it flies", lambda ex: ex.join(sysid, type_name, offset),
                        f"vehicle {sysid} asked to join the formation by the operator", sysid)

    async def _act(self, mission_id: str, not_live: str, action, done: str, sysid: int | None = None) -> None:
        """``action(executor)`` on the live mission, then ``done`` logged: MissionNotFoundError for no such mission,
        MissionConflictError (``not_live``, or the executor's MissionError) why it cannot act now, and
        VehicleNotFoundError for the executor's LookupError."""
        row = await self.get(mission_id)
        ex = self.live.get(mission_id)
        if ex is None:
            raise MissionConflictError(f"mission {mission_id} is {row['state']}: {not_live}")
        try:
            action(ex)
        except LookupError:
            raise VehicleNotFoundError(sysid) from None
        except MissionError as exc:
            raise MissionConflictError(str(exc)) from None
        log.info(done, extra={"mission": mission_id} | ({} if sysid is None else {"sysid": sysid}))

    async def command_fleet(self, action: str, sysid: int | None = None) -> dict:
        """``action`` ("land" or "return") for every armed vehicle heard (or vehicle ``sysid`` alone), all at once
        (gcs.station.fleet_commands): a live mission flying any of them ends first, its streams stopped for the
        command. VehicleNotFoundError for a vehicle never heard, MissionConflictError for one vehicle flying in a
        live mission (it leaves the formation first: release)."""
        vehicles = self.station.vehicles
        if sysid is not None and sysid not in vehicles:
            raise VehicleNotFoundError(sysid)
        chosen = vehicles if sysid is None else {sysid: vehicles[sysid]}
        now = clock.now()
        gone = {s: f"lost: {why}" for s, v in chosen.items()
                if (why := lost(v.state, now, self.settings.lost_timeout)) is not None}
        targets, skipped = flying(chosen, gone)
        live = {mid: ex for mid, ex in self.live.items() if set(ex.sysids) & set(targets)}
        if sysid is not None and live:
            mid = next(iter(live))
            raise MissionConflictError(f"vehicle {sysid} flies in mission {mid}: release it from the formation "
                                       f"first (POST /missions/{mid}/vehicles/{sysid}/release), or {action} the "
                                       "whole fleet")
        for ex in live.values():
            await ex.abort(handed_to=f"the fleet told to {action}")
        await asyncio.gather(*[r for m, r in self._records.items() if m in live])
        if action == "land":
            outcome = await fleet_commands.land(targets)
        else:
            # the largest pair of any type known, with a scenario's default margin: the fleet's types are not known
            margin = Scenario.model_fields["separation_margin"].default
            outcome = await fleet_commands.go_home(targets, 2.0 * max(t.reach for t in load_vehicle_types().values())
                                                   + margin)
        outcome.skipped += skipped
        log.warning("%s: %d acknowledged, %d failed, %d skipped, in %.3f s", action, len(outcome.acknowledged),
                    len(outcome.failed), len(outcome.skipped), outcome.seconds)
        return outcome.as_dict()

    async def shutdown(self) -> None:
        """Stopping the ground station: live missions end as interrupted, their vehicles told to hold."""
        for task in self._asking:
            task.cancel()
        await asyncio.gather(*(ex.abort(interrupted=True) for ex in self.live.values()), return_exceptions=True)
        await asyncio.sleep(0)
        await asyncio.gather(*self._records.values(), return_exceptions=True)
        await asyncio.gather(*self._closing, return_exceptions=True)
        await self.stored(lambda: None)  # every write made
        self._worker.shutdown(wait=False, cancel_futures=True)

