"""One mission flown live: an asyncio state machine from preflight checks to hold (or landing).

queued -> preflight (live vehicles checked, planner built and warmed up, streams of the
current positions, arm, take off to the start height, OFFBOARD) -> flying (plan cycle by
cycle in a planner process, each cycle started ``plan_lead`` before the current segment
ends, or as long before as recent cycles took, from the latest telemetry extrapolated to
that boundary, its swarm search stopped in time for it on a machine too slow for all of
it; a cycle that cannot be ready in time is planned for a later start, the
streams and the planner's leader carrying the last segment on at its velocity till then)
-> completed, or failed / aborted with every vehicle left in hold (or landing). Every
failure has a reason.

A mission interrupted by the station's stop is taken up again (``resuming``) from where its vehicles are: landed at
their starts, its preflight as ever; in the air, no arming or take-off: the streams send each vehicle's position
until PX4 has setpoints, OFFBOARD is taken back from its failsafe's hold, the leader starts from the formation's
centre now with the slots assigned from there, and the first plan is blended in from where the vehicles hold, as
after a departure (gcs.mission.reform).

Every schedule reads the running loop's clock (:mod:`gcs.core.clock`), and the vehicles and
the planner are handed in: the same state machine flies real vehicles over MAVLink on the
wall clock with the planner in a process of its own, simulated PX4 vehicles over in-memory
MAVLink on virtual time, and the vehicle model directly (``gcs plan``, the offline path).
"""

from __future__ import annotations

import asyncio
import copy
import itertools
import logging
import math
import time
from collections.abc import Callable

import numpy as np

from gcs.core import clock, px4
from gcs.core.energy import Energy
from gcs.core.formation import FormationVehicle
from gcs.core.metrics import Mission, json_safe, present_mean, table6
from gcs.core.scenario import Scenario
from gcs.core.setpoints import FormationErrors, Shaping
from gcs.mission import battery
from gcs.mission.fleet import Station, Vehicle
from gcs.mission.joining import WAY_CLEARANCE, Newcomer, NewcomerError, beside_the_way, way_blocked
from gcs.mission.planners import PlannerFactory, PlannerProcess, expected_wait
from gcs.mission.preflight import Preflight
from gcs.mission.record import Recorder, planner_history
from gcs.mission.reform import Blend, reformed, run_up
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import MissionSnapshot, Progress, Segment, State, frozen
from gcs.mission.track import Track
from gcs.mission.watch import FRESH, MissionError, Watch, lost
from gcs.planning.planner import HORIZON, WARM_UP_CYCLES
from gcs.planning.separation import minimum, sizes
from gcs.vehicle.dynamics import DT

log = logging.getLogger(__name__)
# the share of the arrival tolerance every vehicle must be within before the flight ends: the result judges the last
# recorded sample against the whole tolerance, and a vehicle that only just crossed it may be back outside it by then
SETTLED = 0.8
# m/s: ... and every vehicle this slow, so that one passing through its point is not taken for one that stays there
# (the last segment flown out after the check lasts at most 0.1 s: 0.1 m at this speed, inside the other 0.2)
SETTLE_SPEED = 1.0
ARRIVED = 0.3  # m: a vehicle this close to its takeoff height has arrived (PX4's own takeoff ends within 0.3 m)
# m: every vehicle this close to its formation start point (and slower than ASSEMBLED_SPEED m/s) before the plan
# begins, so that no pair starts more than 0.4 m out of shape, inside the formation stability's 0.5 m band
ASSEMBLED = 0.2
ASSEMBLED_SPEED = 0.5
POLL = 0.05  # s between checks while waiting on the vehicles
LATE = 0.005  # s: a plan this late is not worth a later start (the streams carry it on for a setpoint or so)
# s of a cycle's budget kept for what follows the search: the chosen plan's paths and the round trip to the planner's
# process (a few ms), with room for a machine under load
AFTER_SEARCH = 0.015


# what preflight does before it arms: the obstacle map and the guide to the target, the predictor's networks
# loaded, and untimed cycles that let TorchScript specialise them to a cycle's batches
PREPARING = f"preparing the planner (map, guide, predictor, {WARM_UP_CYCLES} untimed cycles)"
RESUMED = "resumed after the station restarted"  # the reason of a resumed mission's preflight
# s of setpoints every vehicle is sent before OFFBOARD is taken back in the air: PX4 switches only with a live
# stream, proven by setpoints within COM_OF_LOSS_T of the switch
STREAM_FIRST = 0.5


class MissionExecutor:
    """Fly ``scenario`` with the station's vehicles; ``on_state(state, reason)`` hears every transition and
    ``on_snapshot`` every :class:`~gcs.mission.snapshot.MissionSnapshot` (also kept as ``snapshot``).

    ``station``: a :class:`~gcs.mission.fleet.Station` (over MAVLink, or the vehicle model offline); ``planner``
    builds the mission's planner; ``energy``: each vehicle's battery use learned from its logs, by sysid.
    """

    def __init__(self, scenario: Scenario, station: Station, settings: MissionSettings,
                 on_state: Callable[[State, str | None], None], land: bool = False,
                 planner: PlannerFactory = PlannerProcess, station_loop: bool = True,
                 on_snapshot: Callable[[MissionSnapshot], None] | None = None, energy: dict[int, Energy] | None = None,
                 resuming: bool = False):
        """``resuming``: the mission was interrupted by the station's stop and is taken up from where its vehicles
        are (the module's docstring)."""
        self.resuming = resuming
        self.scenario, self.station, self.settings, self.land = scenario, station, settings, land
        self.station_loop = station_loop  # False: the setpoints carry no loop of the station's own (gcs.link.streamer)
        self.on_state, self.on_snapshot, self.make_planner = on_state, on_snapshot, planner
        self.sysids = [v.sysid for v in scenario.formation.vehicles]  # the mission's, those that left included
        self.present = list(range(len(self.sysids)))  # which of them fly in the formation now (indices, in order)
        self.flying = scenario.formation  # the formation they fly now, in the planner's order (``present``)
        self.closing: Blend | None = None  # the latest blend of vehicles into their new slots, after a departure
        self._closing_up = False  # vehicles left: the next plan is blended in from where the streams are
        # the fewest vehicles the formation flies on with (MissionSettings.min_vehicles; unset: every one)
        self.least = min(settings.min_vehicles or len(self.sysids), len(self.sysids))
        self._released: dict[int, str] = {}  # vehicles to leave at the next cycle (indices): why
        self.newcomers: list[Newcomer] = []  # every vehicle asked to join, in order (joining.Newcomer)
        self._pausing: bool | None = None  # asked since the last cycle: to pause (True) or to resume (False)
        self._leaving: set[asyncio.Task] = set()  # each told to hold and its stream stopped
        self._homeward: set[int] = set()  # sysids short of charge when the mission failed: they return at its end
        self.types = scenario.formation.vehicle_types()  # read once: the files may change while it flies
        self.preflight = Preflight(scenario, station, settings, self.types, energy)
        self.snapshot = MissionSnapshot.first(scenario)
        self.lift, self.frames = 0.0, None
        self.state = State.QUEUED
        self.reason: str | None = None
        self.progress = Progress()
        self.result: dict | None = None
        self.mission: Mission | None = None  # the flown mission, sampled every predictor step, once it has flown
        self.streamers: list = []
        self.track = Track(len(self.sysids), settings.stale_after)
        self.record = Recorder()
        self.planner = None
        self._abort_state = State.ABORTED
        self._silent_since: dict[int, float] = {}  # sysid -> the loop's time of its last position report
        self._handed_to: str | None = None  # aborted for the operator's command to every vehicle (abort)
        self.settle_note: str | None = None  # why a completed flight may not count as reached
        self._task: asyncio.Task | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> asyncio.Task:
        """The mission's task, started on the first call."""
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._run())
        return self._task

    async def abort(self, interrupted: bool = False, handed_to: str | None = None) -> None:
        """Stop now, every vehicle to hold (or land); ``interrupted``: the ground station is shutting down;
        ``handed_to``: the streams stop without a command to the vehicles, which the operator's command (named)
        follows."""
        self._abort_state = State.INTERRUPTED if interrupted else State.ABORTED
        self._handed_to = handed_to
        if self._task is not None and not self._task.done():
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    def _enter(self, state: State, reason: str | None = None) -> None:
        self.state, self.reason, self.progress.phase = state, reason, state.value
        self.on_state(state, reason)
        self._publish()

    def _publish(self, segment: Segment | None = None) -> None:
        """The next snapshot: the state, the progress, ``segment`` if a cycle gave one, what was flown since."""
        s = self.snapshot
        samples, cycles = self.record.since(s, len(self.sysids))
        self.snapshot = s.next(scenario=self.scenario, state=self.state, reason=self.reason,
                               progress=copy.copy(self.progress), lift=self.lift,
                               frames=None if self.frames is None else tuple(self.frames),
                               segment=segment or s.segment, samples=samples, cycles=cycles)
        if self.on_snapshot is not None:
            self.on_snapshot(self.snapshot)

    @property
    def vehicles(self) -> list[Vehicle]:
        """The vehicles flying in the formation now."""
        return [self.station.vehicles[self.sysids[k]] for k in self.present]

    def release(self, sysid: int) -> None:
        """Take vehicle ``sysid`` out of the formation at the next cycle: it is told to hold, its stream stops and
        the others close up. A LookupError if it is not this mission's, a MissionError why it cannot leave now."""
        if sysid not in self.sysids:
            raise LookupError(f"vehicle {sysid} is not in this mission")
        k = self.sysids.index(sysid)
        if self.state != State.FLYING:
            raise MissionError(f"the mission is {self.state.value}: vehicles leave only while it flies")
        if k not in self.present or k in self._released:
            raise MissionError(f"vehicle {sysid} has already left the formation")
        if len(self.present) - len(self._released) - 1 < self.least:
            raise MissionError(f"{len(self.present) - len(self._released) - 1} vehicles would be left, fewer than "
                               f"the {self.least} the mission flies with (min_vehicles)")
        self._released[k] = "released by the operator"

    def check(self) -> list[str]:
        """Why these vehicles cannot fly this mission now (empty: they can)."""
        return self.preflight.resume_problems() if self.resuming else self.preflight.problems()

    async def _run(self) -> None:
        self.watch = Watch(self.scenario, self.settings, self.vehicles, clock.wall())
        try:
            self._enter(State.PREFLIGHT, RESUMED if self.resuming else None)
            if self.resuming and self.preflight.in_the_air():
                await self._take_back()
            else:
                await self._preflight()
            self._enter(State.FLYING)
            await self._fly()
            await self._finish(landing=self.land)
            self._enter(State.COMPLETED, self.settle_note)
        except asyncio.CancelledError:
            if self._handed_to is None:
                await self._safe(landing=self.land)
                why = ("aborted by the operator" if self._abort_state == State.ABORTED
                       else "the ground station shut down; the vehicles were told to hold")
            else:
                self._hand_over()
                await self._stop_streams()
                why = f"aborted by the operator: {self._handed_to}"
            self._enter(self._abort_state, why)
        except Exception as exc:  # any failure ends in hold with its reason, never in a running stream
            if not isinstance(exc, MissionError):  # not one of the reasons to stop flying: where it came from
                log.error("unexpected error", exc_info=exc)
            await self._safe(landing=False)
            self._enter(State.FAILED, str(exc) or type(exc).__name__)
        finally:
            if self.planner is not None:
                self.planner.close()
            self._finalise_result()
            self._publish()

    # ------------------------------------------------------------------ preflight
    async def _preflight(self) -> None:
        await self.preflight.read_gains()
        self.scenario = self.preflight.assign_slots()
        self.flying = self.scenario.formation
        problems = self.check()
        if problems:
            raise MissionError("; ".join(problems))
        self.frames = [v.state.frame(self.scenario.origin) for v in self.vehicles]
        if self.scenario.geofence is not None:
            self.progress.phase = "loading the geofence"
        await self._fences(self.vehicles, self.frames)
        for v, t in zip(self.vehicles, self.types, strict=True):  # no position report faster than the type flies
            v.state.speed_limit = math.sqrt(3) * t.position.max_velocity  # its limit is per axis
        self.lift = self._lift()
        await self._prepare_planner()
        self._stream_positions()
        starts = self.scenario.starts()
        self.progress.phase = "arming"
        await asyncio.gather(*(v.arm() for v in self.vehicles))
        self.progress.phase = "taking off"
        heights = starts[:, 2] + self.lift
        await asyncio.gather(*(v.takeoff(self._amsl(h)) for v, h in zip(self.vehicles, heights, strict=True)))
        await self._wait(lambda: np.all(np.abs(self._states(clock.now())[:, 2] - heights) < ARRIVED),
                         self.settings.takeoff_timeout, "the formation did not reach its start height")
        here = self._states(clock.now())
        self.track.hold(np.column_stack([here[:, :2], heights]))
        await asyncio.gather(*(v.set_mode(px4.OFFBOARD_MODE) for v in self.vehicles))
        await self._wait(lambda: all(v.state.mode == px4.OFFBOARD_MODE for v in self.vehicles), 5.0,
                         "a vehicle did not enter OFFBOARD")
        await self._assemble(np.column_stack([starts[:, :2], heights]))

    def _lift(self) -> float:
        """m the plan is raised by: every vehicle at least ``takeoff_altitude`` above its home."""
        homes = np.array([f.origin_enu for f in self.frames])
        return float(max(0.0, np.max(homes[:, 2] + self.settings.takeoff_altitude - self.scenario.starts()[:, 2])))

    async def _prepare_planner(self) -> None:
        """The planner built for the leader's start, raised by the lift, and warmed up."""
        self.progress.phase = PREPARING
        preparing = time.perf_counter()
        self.leader_start = np.asarray(self.scenario.formation.leader_start, dtype=np.float64) + [0, 0, self.lift]
        self.planner = self.make_planner(self.scenario, self.leader_start)
        self.stride, self.history_length = await self.planner.start()
        self.progress.planner_ready_s = time.perf_counter() - preparing
        log.info("planner ready in %.1f s: obstacle map, guide and predictor built, %d untimed cycles run",
                 self.progress.planner_ready_s, WARM_UP_CYCLES)

    def _stream_positions(self) -> None:
        """Every vehicle's stream started, sending where it is now."""
        now_states = self._states(clock.now())
        self.track.hold(now_states[:, :3])
        headings, self.errors = now_states[:, 8], FormationErrors()
        self.sources = [self.track.source(i) for i in range(len(self.sysids))]
        self.streamers = [v.stream(f, self.sources[i], self.settings.setpoint_rate, yaw,
                                   self.settings.acceleration_feed_forward, Shaping.of(t, self.station_loop),
                                   self.errors).start()
                          for i, (v, f, yaw, t) in enumerate(zip(self.vehicles, self.frames, headings, self.types,
                                                                 strict=True))]

    async def _take_back(self) -> None:
        """The resumed mission's preflight with its vehicles in the air: checked where they fly, the leader started
        from the formation's centre now (its slots assigned from there as preflight assigns them), each vehicle
        streamed its position for STREAM_FIRST s and taken back into OFFBOARD from its failsafe's hold; the first
        plan is blended in from there (``_closing_up``)."""
        await self.preflight.read_gains()
        problems = self.check()
        if problems:
            raise MissionError("; ".join(problems))
        self.frames = [v.state.frame(self.scenario.origin) for v in self.vehicles]
        for v, t in zip(self.vehicles, self.types, strict=True):
            v.state.speed_limit = math.sqrt(3) * t.position.max_velocity
        self.lift = self._lift()
        here = self._states(clock.now())[:, :3]
        formation = self.scenario.formation
        centre = here.mean(axis=0) - formation.offsets.mean(axis=0) - [0.0, 0.0, self.lift]
        self.preflight.scenario = self.scenario.model_copy(update={"formation": formation.model_copy(update={
            "leader_start": centre.tolist()})})
        self.scenario = self.preflight.assign_slots()
        self.flying = self.scenario.formation
        log.warning("resuming in the air: the leader starts from the formation's centre (%.1f, %.1f, %.1f)",
                    *(centre + [0.0, 0.0, self.lift]))
        if self.scenario.geofence is not None:
            self.progress.phase = "loading the geofence"
        await self._fences(self.vehicles, self.frames)
        await self._prepare_planner()
        self._stream_positions()
        self.progress.phase = "taking back OFFBOARD"
        least = math.ceil(STREAM_FIRST * self.settings.setpoint_rate)
        await self._wait(lambda: all(s.sent >= least for s in self.streamers), 5.0,
                         "the setpoint streams did not start", watching=False)
        await asyncio.gather(*(v.set_mode(px4.OFFBOARD_MODE) for v in self.vehicles))
        # unwatched till then: each vehicle reports its failsafe's hold until the switch
        await self._wait(lambda: all(v.state.mode == px4.OFFBOARD_MODE for v in self.vehicles), 5.0,
                         "a vehicle did not enter OFFBOARD", watching=False)
        self._closing_up = True

    async def _fences(self, vehicles: list[Vehicle], frames: list) -> None:
        """Every vehicle given the mission's geofence and its ``GF_*`` parameters, read back equal, before it arms;
        any that differs or fails refuses the mission, naming the vehicle. Without a geofence a vehicle's own fence
        is left as it is, and said: its autopilot enforces it whatever this mission plans."""
        fence = self.scenario.geofence
        if fence is None:
            held = await asyncio.gather(*(v.held_fence() for v in vehicles), return_exceptions=True)
            for v, items in zip(vehicles, held, strict=True):
                if isinstance(items, list) and items:
                    log.warning("vehicle %d holds a fence of %d items that this mission does not know: its autopilot "
                                "enforces it", v.sysid, len(items), extra={"sysid": v.sysid})
            return
        items = fence.items(self.scenario.origin)
        loaded = await asyncio.gather(*(v.load_fence(items, fence.parameters(float(f.origin_enu[2])))
                                        for v, f in zip(vehicles, frames, strict=True)), return_exceptions=True)
        failed = [str(r) for r in loaded if isinstance(r, Exception)]
        if failed:
            raise MissionError("the geofence was not loaded: " + "; ".join(failed))
        log.info("geofence of %d items loaded on %d vehicles, read back equal (%s on a breach)", len(items),
                 len(vehicles), fence.action)

    async def _assemble(self, points: np.ndarray) -> None:
        """Hold every vehicle at its formation start point until it is there. PX4's take-off drifts sideways and its
        GPS origin puts a vehicle 0.1-0.4 m off where it stood: two vehicles that begin 0.5 m out of shape close it at
        speed over the first seconds, which costs the paper mission a tenth of its formation stability (docs/px4.md).
        Horizontally: the take-off has judged the heights. A formation that does not settle within
        ``assembly_timeout`` flies as it is, and the log says so."""
        def off(states: np.ndarray) -> np.ndarray:
            return np.linalg.norm(states[:, :2] - points[:, :2], axis=1)

        def assembled() -> bool:
            states = self._states(clock.now())  # once a poll: both checks judge the same reports
            return bool(off(states).max() <= ASSEMBLED and
                        np.linalg.norm(states[:, 3:6], axis=1).max() <= ASSEMBLED_SPEED)

        if off(self._states(clock.now())).max() <= ASSEMBLED:
            return  # already in shape (sim_bridge takes off straight up): nothing to wait for
        self.progress.phase = "assembling the formation"
        self.track.hold(points)
        if not await self._wait(assembled, self.settings.assembly_timeout, None):
            distances = off(self._states(clock.now()))
            worst = int(np.argmax(distances))
            log.warning("the formation did not assemble within %g s (vehicle %d %.2f m from its start point): flying "
                        "from where it is", self.settings.assembly_timeout, self.sysids[worst], distances[worst])

    def _amsl(self, height_world: float) -> float:
        return self.scenario.origin.altitude + height_world

    async def _wait(self, ready: Callable[[], bool], timeout: float, failure: str | None,
                    watching: bool = True) -> bool:
        """Wait for ``ready``, the vehicles watched (``watching``); past ``timeout`` the mission fails with
        ``failure``, or without one, False."""
        deadline = clock.now() + timeout
        while not ready():
            if watching:
                self.watch.vehicles_ok()
            if clock.now() > deadline:
                if failure is None:
                    return False
                raise MissionError(f"{failure} within {timeout:g} s")
            await asyncio.sleep(POLL)
        return True

    # ------------------------------------------------------------------ flight
    async def _fly(self) -> None:
        s, loop = self.scenario.planner, asyncio.get_running_loop()
        self.record.step = self.stride * DT
        length, step = self.history_length, self.stride * DT
        target = np.asarray(self.scenario.target, dtype=np.float64)
        start_distance = float(np.linalg.norm(target - self.leader_start))
        samples = self.samples = []  # (time, states (N, 12)): the planner's history
        waits: list[float] = []  # per cycle: how long the plan took to come, on the loop's clock
        sampler = loop.create_task(self._sample(samples, step, length))
        t0 = self._flight_start = clock.now()
        boundary = t0
        arrived_at = None
        cycles = int(np.ceil(s.time_limit / (HORIZON * DT)))
        try:
            first = True  # the first cycle: it starts whenever it is ready
            flown = 0  # cycles flown unpaused: the time limit's
            for k in itertools.count():
                if flown >= cycles:
                    raise MissionError(f"the formation did not arrive within the time limit of {s.time_limit:g} s")
                self._pause_or_resume()
                flown += self.state != State.PAUSED
                # a segment that would arrive after it is due starts later instead: the streams carry the last one
                # on at its velocity meanwhile, and the planner's leader does the same, so nothing jumps
                skip = 0.0
                if not first:
                    due = clock.now() + expected_wait(waits)
                    if due - boundary > LATE:
                        skip = min(due - boundary, self.settings.stale_after)
                        boundary += skip
                        self.progress.late_cycles += 1
                history = planner_history(samples or [(clock.now(), self._states(clock.now()))], length,
                                          boundary - clock.now(), step)[self.present]
                asked = clock.now()
                # the search must be done by the boundary (the first segment starts whenever it is ready)
                budget = None if first else max(0.0, min(self.settings.plan_lead, boundary - asked) - AFTER_SEARCH)
                plan = await self.planner.plan(history, skip, budget, 0.0 if self.state == State.PAUSED else np.inf)
                leader, targets, velocity, acceleration, costs, params = plan[:6]
                waits.append(clock.now() - asked)
                self.progress.short_searches += plan.cut_short
                self.record.cycle_seconds.append(plan.seconds)
                self.record.cycle_cpu_seconds.append(plan.cpu_seconds)
                self.record.costs.append(costs)
                self.record.params.append(params)
                if first:  # the first segment starts when it is ready; the streams held their points till then
                    boundary, first = max(boundary, clock.now()), False
                late = clock.now() - boundary - HORIZON * DT
                if late > self.settings.stale_after:  # the streams have gone quiet: PX4 is failing safe by now
                    raise MissionError(f"the planner fell behind: cycle {k + 1} came {late:.2f} s after its "
                                       f"segment ended (stale_after {self.settings.stale_after:g} s)")
                if self._closing_up:  # the first plan after vehicles left or joined: from where the streams are
                    streamed = self._streamed(boundary)
                    if streamed is not None:
                        self.closing = Blend.closing(boundary, streamed - targets[0])
                    self._closing_up = False
                targets, velocity, acceleration = self._everyone(boundary, targets, velocity, acceleration)
                self.track.append(boundary, targets, velocity, acceleration)
                self.record.leader.append(leader)
                self._publish(Segment(boundary, DT, frozen(leader), frozen(targets)))
                boundary += HORIZON * DT
                to_go = float(np.linalg.norm(target - leader[-1]))
                p = self.progress
                p.cycles, p.to_go_m, p.elapsed_s = k + 1, to_go, clock.now() - t0
                p.fraction = float(np.clip(1.0 - to_go / max(start_distance, 1e-9), 0.0, 1.0))
                await self._departures(leader[-1])
                await self._arrivals(boundary, leader[-1], velocity[-1, self.present].mean(axis=0))
                self.watch.vehicles_ok()
                states = self._states(clock.now())[self.present]
                self.watch.flight_ok(states[:, :3], self._streamed(clock.now()))
                if arrived_at is None and to_go <= s.arrival_tolerance:
                    arrived_at = k
                if arrived_at is not None:
                    off = np.linalg.norm(states[:, :3] - (target + self.flying.offsets), axis=1)
                    if off.max() <= SETTLED * s.arrival_tolerance and \
                            np.linalg.norm(states[:, 3:6], axis=1).max() <= SETTLE_SPEED:
                        break
                    if (k - arrived_at) * HORIZON * DT >= self.settings.settle_time:
                        worst = int(np.argmax(off))
                        self.settle_note = (f"the leader arrived, but after the {self.settings.settle_time:g} s settle "
                                            f"time vehicle {self.sysids[self.present[worst]]} was still "
                                            f"{off[worst]:.2f} m from its final point (arrival tolerance "
                                            f"{s.arrival_tolerance:g} m)")
                        break
                lead = max(self.settings.plan_lead, expected_wait(waits))
                await clock.sleep_until(boundary - lead)
            await clock.sleep_until(boundary)  # fly the last segment out
        finally:
            sampler.cancel()
            self._arrived = arrived_at is not None

    async def _sample(self, samples: list, step: float, length: int) -> None:
        """Every predictor step: the states for the planner's history, and the record for the metrics."""
        start = clock.now()
        k = 0
        while True:
            now = clock.now()
            states = self._states(now)
            samples.append((now, states))
            del samples[:-length * 4]
            self._mark_silent(now)
            point = self.track.sample(now)
            if point is not None:
                r = self.record
                r.time.append(now)
                r.state.append(self._evidence(states, now))
                r.targets.append(np.vstack([point[0], np.full((len(self.sysids) - len(point[0]), 3), np.nan)]))
            k += 1
            await clock.sleep_until(start + k * step)

    def _mark_silent(self, now: float) -> None:
        """Which vehicles of the formation have sent no position for longer than FRESH (progress.silent), and each
        silence that ended with the vehicle still in the formation (progress.recovered): a link that dropped and
        came back within the lost timeout."""
        silent = {}
        for k in self.present:
            sysid, state = self.sysids[k], self.station.vehicles[self.sysids[k]].state
            if state.position_age(now) > FRESH:
                silent[sysid] = self._silent_since.get(sysid, state.position_at)
        present = {self.sysids[k] for k in self.present}
        for sysid, since in self._silent_since.items():
            if sysid not in silent and sysid in present:
                silent_s = self.station.vehicles[sysid].state.position_at - since
                log.warning("vehicle %d heard again after %.1f s silent", sysid, silent_s, extra={"sysid": sysid})
                self.progress.recovered = (*self.progress.recovered, {
                    "sysid": sysid, "at_s": round(now - self._flight_start, 3), "silent_s": round(silent_s, 3)})
        if silent.keys() != self._silent_since.keys():
            for sysid in silent.keys() - self._silent_since.keys():
                log.warning("vehicle %d silent: no position for %.1f s", sysid, now - silent[sysid],
                            extra={"sysid": sysid})
            self.progress.silent = tuple({"sysid": s, "since_s": round(t - self._flight_start, 3)}
                                         for s, t in sorted(silent.items()))
        self._silent_since = silent

    def _states(self, now: float) -> np.ndarray:
        """(N, 12): every vehicle's latest world state, extrapolated to ``now``; NaN for one that left (or never
        joined)."""
        present = set(self.present) | {n.column for n in self.newcomers if n.phase == "running up"}
        return np.array([self.station.vehicles[s].state.world_state(f, now) if k in present else np.full(12, np.nan)
                         for k, (s, f) in enumerate(zip(self.sysids, self.frames, strict=True))])

    def _evidence(self, states: np.ndarray, now: float) -> np.ndarray:
        """``states`` with NaN for every vehicle whose position report is older than FRESH: what the record and its
        metrics judge is what the vehicles reported, not where a silent one's last report extrapolates to."""
        ages = np.array([self.station.vehicles[s].state.position_age(now) for s in self.sysids])
        return np.where((ages <= FRESH)[:, None], states, np.nan)

    def _streamed(self, now: float) -> np.ndarray | None:
        """(M, 3): the point each vehicle flying in the formation is streamed at ``now`` (None: the streams are
        quiet)."""
        points = [self.sources[k](now) for k in self.present]
        return None if any(p is None for p in points) else np.array([p[0] for p in points])

    def _everyone(self, start: float, *planned: np.ndarray) -> tuple[np.ndarray, ...]:
        """The planned points, velocities and accelerations (H, M, 3) of the vehicles flying as (H, N, 3) for all
        the mission's, NaN for those that left, with the blend of a closing formation added from ``start``, and a
        newcomer's slot (the formation's planned translation and its offset) with its run-up."""
        times = start + DT * np.arange(len(planned[0]))
        blend = (0, 0, 0) if self.closing is None else self.closing.at(times)
        running = next((n for n in self.newcomers if n.phase == "running up"), None)
        run = None if running is None else running.run_up.at(times)
        out = []
        for i, (a, extra) in enumerate(zip(planned, blend, strict=True)):
            full = np.full((len(a), len(self.sysids), 3), np.nan)
            full[:, self.present] = a + extra
            if running is not None:  # the formation's translation: each vehicle's planned point less its offset
                full[:, running.column] = (a - (self.flying.offsets if i == 0 else 0.0)).mean(axis=1) \
                    + (running.slot if i == 0 else 0.0) + run[i][:, 0]
            out.append(full)
        return tuple(out)

    # ------------------------------------------------------------------ leaving
    async def _departures(self, leader: np.ndarray) -> None:
        """Vehicles lost in flight, those released and those down to the charge that takes them home with the
        reserve leave the formation and the others close up from the next segment on (the leader at ``leader`` when
        it starts); with fewer than ``least`` left the mission fails, naming the vehicles lost."""
        now = clock.now()
        leaving, self._released = self._released, {}
        gone = set()  # lost: no longer told anything
        for k in self.present:
            why = lost(self.station.vehicles[self.sysids[k]].state, now, self.settings.lost_timeout)
            if why is not None:
                leaving[k] = f"lost: {why}"
                gone.add(k)
        home = self._short_of_charge(now, set(leaving))
        leaving |= home
        if not leaving:
            return
        keep = [k for k in self.present if k not in leaving]
        if len(keep) < self.least:
            self._homeward = {self.sysids[k] for k in home}  # the mission ends, and those still go home
            for k, why in leaving.items():
                log.warning("vehicle %d %s", self.sysids[k], why, extra={"sysid": self.sysids[k]})
            raise MissionError("; ".join(f"vehicle {self.sysids[k]} {why}" for k, why in leaving.items())
                               + (f": {len(keep)} vehicles left, fewer than the {self.least} the mission flies with"
                                  " (min_vehicles)" if self.least < len(self.sysids) else ""))
        for k, why in leaving.items():
            sysid = self.sysids[k]
            log.warning("vehicle %d left the formation: %s", sysid, why, extra={"sysid": sysid})
            self.progress.departed = (*self.progress.departed,
                                      {"sysid": sysid, "at_s": round(now - self._flight_start, 3), "why": why})
            task = asyncio.get_running_loop().create_task(self._leave(k, k not in gone, k in home))
            self._leaving.add(task)
            task.add_done_callback(self._leaving.discard)
        running = next((n for n in self.newcomers if n.phase == "running up"), None)
        if running is not None:  # its slot and way were the formation's before these left
            await self._give_up(running, "vehicles left the formation while it ran up")
            self.flying = self.flying.model_copy(update={"shape": running.formation.shape})
        await self._close_up(keep, leader)

    def _short_of_charge(self, now: float, leaving: set[int]) -> dict[int, str]:
        """The vehicles flying (and not in ``leaving``) whose charge is down to their way home and the reserve
        (gcs.mission.battery.going_home): why each goes home."""
        home = {}
        for k in self.present:
            v = self.station.vehicles[self.sysids[k]]
            charge = v.state.battery_remaining
            here = v.state.world_state(self.frames[k], now)
            if k in leaving or charge is None or here is None:
                continue
            vtype = self.types[k]
            why = battery.going_home(charge, self.preflight.energy_of(v.sysid, vtype), vtype, v.state.params,
                                     self.settings, here[:3], self.frames[k].origin_enu)
            if why is not None:
                home[k] = why
        return home

    async def _leave(self, k: int, answers: bool, home: bool = False) -> None:
        """Vehicle ``k`` out of the formation: told to hold where it is if it ``answers`` (a lost one is left to its
        own failsafe), or to return to its launch point and land (PX4's RTL) if it goes ``home``, then its stream
        stopped."""
        stream = self.streamers[k]
        stream.hand_over()
        if answers:
            await self.station.vehicles[self.sysids[k]].set_mode(px4.RETURN if home else px4.HOLD)
        await stream.stop()

    async def _close_up(self, keep: list[int], leader: np.ndarray) -> None:
        """The formation of the vehicles ``keep``, made again from where they stand (reform.reformed, the leader at
        ``leader``)."""
        rows = [self.present.index(k) for k in keep]
        here = self._states(clock.now())[keep, :3] - leader
        formation = reformed(self.flying, [self.flying.vehicles[r] for r in rows], here)
        await self._replan(formation, rows, formation.offsets - self.flying.offsets[rows], keep)

    async def _replan(self, formation, rows: list[int | None], moved: np.ndarray, present: list[int]) -> None:
        """The planner told of ``formation``, flown by the mission's vehicles ``present``: ``rows`` into the planner's
        formation until now (None: a newcomer), each last target ``moved`` (gcs.mission.planners.Planner.reform);
        the next plan is blended in from where the streams are, which takes in whatever the planner had moved the
        vehicles by to keep them apart from those that left (gcs.planning.separation)."""
        self._closing_up = True
        await self.planner.reform(self.scenario.model_copy(update={"formation": formation}), rows, moved)
        offsets = dict(zip(present, formation.vehicles, strict=True))
        self.scenario = self.scenario.model_copy(update={"formation": self.scenario.formation.model_copy(update={
            "vehicles": [offsets.get(k, v) for k, v in enumerate(self.scenario.formation.vehicles)]})})
        self.flying, self.present = formation, present
        self.watch.vehicles = self.vehicles

    # ------------------------------------------------------------------ pausing
    def pause(self) -> None:
        """Every vehicle to hold its place in the formation: from the next cycle (within 0.1 s) the leader brakes
        along its path at the acceleration limit, with the stop margins its flight keeps, and stays; the formation
        and its separation are planned as ever. A MissionError if it is not flying."""
        self._ask(pause=True)

    def resume(self) -> None:
        """The paused mission flies on from where the formation holds. A MissionError if it is not paused."""
        self._ask(pause=False)

    def _ask(self, pause: bool) -> None:
        """Pause (or resume) at the next cycle, if the mission flies (or is paused) and nothing is asked yet."""
        if self._pausing is not None:
            raise MissionError(f"the mission is {'pausing' if self._pausing else 'resuming'} already")
        if self.state != (State.FLYING if pause else State.PAUSED):
            raise MissionError(f"the mission is {self.state.value}: only a "
                               f"{'flying mission pauses' if pause else 'paused mission resumes'}")
        self._pausing = pause

    def _pause_or_resume(self) -> None:
        """At a cycle's start: what the operator asked since the last."""
        asked, self._pausing = self._pausing, None
        if asked is True:
            running = next((n for n in self.newcomers if n.phase == "running up"), None)
            if running is not None:  # its slot would stop under it: told to hold, it stays out
                task = asyncio.get_running_loop().create_task(self._give_up(running, "the mission paused while it "
                                                                                      "ran up"))
                self._leaving.add(task)
                task.add_done_callback(self._leaving.discard)
            self._enter(State.PAUSED)
            log.warning("mission paused: the formation brakes along its path and holds")
        elif asked is False:
            self._enter(State.FLYING)
            log.warning("mission resumed")

    # ------------------------------------------------------------------ joining
    def join(self, sysid: int, type_name: str, offset: list[float] | None = None) -> None:
        """Take vehicle ``sysid`` (a ``type_name``) into the flying formation (gcs.mission.joining): checked as
        preflight checks a vehicle, it takes off to the formation's height where it stands, waits for the formation
        to come by and runs up into a free slot (``offset``: its slot in a formation given by offsets; a shape is made
        again with one more). A LookupError if the station never heard it, a MissionError why it cannot join now, a
        NewcomerError for a type or offset this formation cannot take."""
        if self.state != State.FLYING:
            raise MissionError(f"the mission is {self.state.value}: vehicles join only while it flies")
        if sysid in self.sysids or any(n.sysid == sysid and n.phase != "failed" for n in self.newcomers):
            raise MissionError(f"vehicle {sysid} is already in this mission")
        vehicle = self.station.vehicles.get(sysid)
        if vehicle is None:
            raise LookupError(f"vehicle {sysid} has never been heard")
        named = {t.name: t for t in self.types}
        if type_name not in named:
            raise NewcomerError("type", f"type {type_name!r} is not one this mission flies (its planner predicts "
                             f"{', '.join(sorted(named))})")
        if (offset is None) != (self.flying.shape is not None):
            raise NewcomerError("offset", "a formation given as a shape takes no offset: its slots are made again"
                                if offset else "a formation given by offsets needs the newcomer's offset")
        if offset is not None:
            close = self.preflight.too_close(self.flying, FormationVehicle(sysid=sysid, type=type_name,
                                                                           offset=offset), named)
            if close:
                raise NewcomerError("offset", "; ".join(close))
        vtype = named[type_name]
        problems = self.preflight.vehicle(sysid, vtype)
        if problems:
            raise MissionError("; ".join(problems))
        now = clock.now()
        in_the_way = self._in_the_way(vehicle, vtype, now)
        if in_the_way is not None:
            raise MissionError(f"vehicle {sysid}: {in_the_way}")
        newcomer = Newcomer(vehicle, vtype, offset, now - self._flight_start)
        self.newcomers.append(newcomer)
        self._show_joins()
        newcomer.task = asyncio.get_running_loop().create_task(self._take_off_to_join(newcomer))

    def _in_the_way(self, vehicle: Vehicle, vtype, now: float) -> str | None:
        """Why the vehicle would stand where the formation flies into it (joining.beside_the_way)."""
        states = self._states(now)[self.present]
        leader = np.nanmean(states[:, :3] - self.flying.offsets, axis=0)
        velocity = np.nanmean(states[:, 3:6], axis=0)
        toward = np.asarray(self.scenario.target) - leader
        way = velocity if np.linalg.norm(velocity) > 1.0 else toward
        way = way / max(float(np.linalg.norm(way)), 1e-9)
        point = vehicle.state.world_state(vehicle.state.frame(self.scenario.origin), now)[:3]
        fence = self.scenario.fence
        if fence is not None and (inside := float(fence.horizontal(point))) < self.scenario.safety_distance:
            return (f"it stands {inside:.1f} m inside the geofence's walls, nearer than the safety distance "
                    f"{self.scenario.safety_distance:g} m" if inside >= 0 else
                    f"it stands {-inside:.1f} m outside the geofence")
        size = sizes([*self._flying_types(), vtype])
        widest = float(minimum(size, self.scenario.separation_margin, np.arange(len(size) - 1),
                               np.full(len(size) - 1, len(size) - 1)).max(initial=0.0))
        return beside_the_way(point, leader, way, self.flying.offsets, widest + WAY_CLEARANCE)

    def _flying_types(self) -> list:
        return [self.types[k] for k in self.present]

    async def _take_off_to_join(self, newcomer: Newcomer) -> None:
        """Up to the formation's height where it stands, then waiting for the formation (:meth:`_arrivals`); one that
        cannot is told to hold and stays out, the others flying on."""
        height = float(np.nanmean(self._states(clock.now())[self.present, 2]))
        try:
            vehicle = newcomer.vehicle
            await self._fences([vehicle], [vehicle.state.frame(self.scenario.origin)])
            await newcomer.take_off(self.scenario.origin, height, self._amsl(height), self.settings.setpoint_rate,
                                    self.settings.acceleration_feed_forward,
                                    Shaping.of(newcomer.vtype, self.station_loop), self.errors, self.track,
                                    self.settings.takeoff_timeout)
        except MissionError as exc:
            await newcomer.stand_down(str(exc))
        else:
            newcomer.phase = "waiting for the formation"
            log.info("vehicle %d up at %.1f m, waiting for the formation to come by", newcomer.sysid, height,
                     extra={"sysid": newcomer.sysid})
        self._show_joins()

    def _show_joins(self) -> None:
        """The newcomers' phases in the progress, published now."""
        self.progress.joins = tuple(n.view() for n in self.newcomers)
        self._publish()

    async def _arrivals(self, boundary: float, leader: np.ndarray, velocity: np.ndarray) -> None:
        """At the end of a cycle (the next segment starts at ``boundary``, the leader at ``leader`` flying at
        ``velocity``): a newcomer in its slot joins the planner's formation; else the first one waiting starts its
        run-up if the formation is near enough, or gives up once the formation has passed it."""
        if self.state == State.PAUSED:  # a newcomer waits for the formation to fly on
            return
        running = next((n for n in self.newcomers if n.phase == "running up"), None)
        if running is not None:
            if boundary >= running.run_up.end:
                await self._take_in(running, leader)
            return
        waiting = next((n for n in self.newcomers if n.phase == "waiting for the formation"), None)
        if waiting is None:
            return
        vehicles = [*self.flying.vehicles, FormationVehicle(sysid=waiting.sysid, type=waiting.vtype.name,
                                                             offset=waiting.offset or [0.0, 0.0, 0.0])]
        point = waiting.hold.point
        speed = float(np.linalg.norm(velocity))
        way = velocity / speed if speed > 1e-6 else np.zeros(3)
        here = self._states(clock.now())[self.present, :3] - leader
        beside = point - leader
        beside -= (beside @ way) * way  # across the way only: it takes the slot nearest the side it waits on
        formation = reformed(self.flying, vehicles, np.vstack([here, beside]))
        slot = formation.offsets[-1]
        delta, step, fastest = point - (leader + slot), HORIZON * DT, waiting.vtype.position.max_velocity
        run = run_up(boundary, delta, velocity, fastest)
        if run is None:
            if delta @ way < 0.0 and speed > 1.0:
                await self._give_up(waiting, f"the formation passed it at {speed:.1f} m/s, faster than it could "
                                             "catch up: a vehicle joins from ahead of the formation")
            return
        later = run_up(boundary + step, delta - velocity * step, velocity, fastest)
        if later is not None and later.along.duration < run.along.duration:
            return  # a cycle nearer, its run-up is shorter
        size = sizes([*self._flying_types(), waiting.vtype])
        others = np.arange(len(size) - 1)
        blocked = way_blocked(run.path() + slot, formation.offsets[:-1],
                              minimum(size, self.scenario.separation_margin, others, np.full(len(others), len(others))))
        if blocked is not None:
            await self._give_up(waiting, f"its way into its slot {np.round(slot, 1).tolist()} passes vehicle "
                                         f"{self.sysids[self.present[blocked]]}'s")
            return
        await self._start_run_up(waiting, formation, run, leader)

    async def _start_run_up(self, newcomer: Newcomer, formation, run, leader: np.ndarray) -> None:
        """The newcomer one of the mission's vehicles (not yet the planner's), streamed its slot with ``run`` added;
        the others moved to their slots of ``formation`` and the planner told of them."""
        newcomer.column, newcomer.slot, newcomer.formation, newcomer.run_up = \
            len(self.sysids), formation.offsets[-1], formation, run
        newcomer.phase = "running up"
        newcomer.hold.column = newcomer.column
        self.sysids.append(newcomer.sysid)
        self.frames.append(newcomer.frame)
        self.types.append(newcomer.vtype)
        self.sources.append(newcomer.hold)
        self.streamers.append(newcomer.stream)
        self.record.widen(len(self.sysids))
        self.samples[:] = [(t, np.vstack([states, np.full(12, np.nan)])) for t, states in self.samples]
        self.scenario = self.scenario.model_copy(update={"formation": self.scenario.formation.model_copy(update={
            "vehicles": [*self.scenario.formation.vehicles, formation.vehicles[-1]]})})
        kept = self.flying.model_copy(update={"shape": None, "vehicles": formation.vehicles[:-1]})
        await self._replan(kept, list(range(len(self.present))), kept.offsets - self.flying.offsets, self.present)
        log.info("vehicle %d running up into its slot %s (%.1f s along the way, %.1f s across)", newcomer.sysid,
                 np.round(newcomer.slot, 2).tolist(), run.along.duration, run.across.duration,
                 extra={"sysid": newcomer.sysid})
        self._show_joins()

    async def _take_in(self, newcomer: Newcomer, leader: np.ndarray) -> None:
        """The newcomer in its slot: the planner's from the next cycle on."""
        keep = list(range(len(self.present)))
        moved = np.vstack([np.zeros((len(keep), 3)), leader + newcomer.slot])  # its last target: its slot
        await self._replan(newcomer.formation, [*keep, None], moved, [*self.present, newcomer.column])
        newcomer.phase, newcomer.at_s = "joined", round(clock.now() - self._flight_start, 3)
        log.warning("vehicle %d joined the formation %.1f s into the flight", newcomer.sysid, newcomer.at_s,
                    extra={"sysid": newcomer.sysid})
        self._show_joins()

    async def _give_up(self, newcomer: Newcomer, why: str) -> None:
        await newcomer.stand_down(why)
        self._show_joins()

    # ------------------------------------------------------------------ the end
    async def _finish(self, landing: bool) -> None:
        """Hold where the mission ended (or land and wait for PX4's auto-disarm), then stop the streams."""
        self._hand_over()
        await asyncio.gather(*(v.set_mode(px4.HOLD) for v in self.vehicles))
        await self._stop_streams()
        if landing:
            await asyncio.gather(*(v.land() for v in self.vehicles))
            await self._wait(lambda: not any(v.state.armed for v in self.vehicles), 120.0,
                             "the formation did not land and disarm")

    async def _safe(self, landing: bool) -> None:
        """Every vehicle that answers to hold (or land), one short of charge home; a lost one is left to its own
        failsafe."""
        now = clock.now()
        connected = [v for v in self.vehicles if lost(v.state, now, self.settings.lost_timeout) is None]
        if self.state == State.FLYING or any(v.state.armed for v in connected):
            stay = (lambda v: v.land()) if landing else (lambda v: v.set_mode(px4.HOLD))

            def action(v):
                return v.set_mode(px4.RETURN) if v.sysid in self._homeward else stay(v)
            self._hand_over()
            await asyncio.gather(*(action(v) for v in connected), return_exceptions=True)
        self.track.stop()
        await self._stop_streams()

    def _hand_over(self) -> None:
        """Every stream sends its vehicle's own state: PX4's Hold and Land start from the last setpoint."""
        for s in self.streamers:
            s.hand_over()

    async def _stop_streams(self) -> None:
        self.track.stop()
        await self._stand_down_newcomers()
        await asyncio.gather(*self._leaving, return_exceptions=True)  # the vehicles that left told to hold first
        await asyncio.gather(*(s.stop() for s in self.streamers))

    async def _stand_down_newcomers(self) -> None:
        """Every vehicle on its way to join told to hold where it is: the mission ends before it did."""
        for n in self.newcomers:
            if n.task is not None:
                n.task.cancel()
        await asyncio.gather(*(n.task for n in self.newcomers if n.task is not None), return_exceptions=True)
        await asyncio.gather(*(n.stand_down("the mission ended before it joined")
                               for n in self.newcomers if n.phase in ("taking off", "waiting for the formation",
                                                                      "running up")))
        if self.newcomers:
            self._show_joins()

    def _finalise_result(self) -> None:
        self.mission = self.record.mission()
        if self.mission is None:
            return
        self.result = json_safe(table6(self.mission, self.scenario, self._arrived, self.types) | {
            "late_cycles": self.progress.late_cycles,
            "short_searches": self.progress.short_searches,
            "planner_ready_s": self.progress.planner_ready_s,
            "tracking_error_per_vehicle_m": dict(zip(map(str, self.sysids), present_mean(np.linalg.norm(
                self.mission.state[:, :, :3] - self.mission.targets, axis=-1), axis=0).round(3).tolist(),
                strict=True)),
            "setpoints_sent": {str(sysid): s.sent for sysid, s in zip(self.sysids, self.streamers, strict=False)},
        })
        self.mission.metrics = self.result

