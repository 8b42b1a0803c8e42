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

Every schedule reads the running loop's clock (:mod:`gcs.core.clock`), and the vehicles and
the planner are handed in: the same state machine flies real vehicles over MAVLink on the
wall clock with the planner in a process of its own, simulated PX4 vehicles over in-memory
MAVLink on virtual time, and the vehicle model directly (``gcs plan``, the offline path).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from pymavlink.dialects.v20.common import (
    MAV_AUTOPILOT_PX4,
    MAV_SEVERITY_INFO,
    MAV_STATE_BOOT,
    MAV_STATE_CRITICAL,
    MAV_STATE_UNINIT,
    MAV_TYPE_QUADROTOR,
)

from gcs.core import clock, px4
from gcs.core.methods import model_file, predictor_of
from gcs.core.metrics import Mission, table6
from gcs.core.scenario import Scenario
from gcs.core.setpoints import FormationErrors, Shaping
from gcs.core.settings import settings
from gcs.link.state import STATE_NAMES
from gcs.link.station import read_params
from gcs.mission.planners import PlannerFactory, PlannerProcess
from gcs.mission.settings import MissionSettings
from gcs.mission.track import Track
from gcs.planning.planner import HORIZON, WARM_UP_CYCLES
from gcs.prediction.response import ResponseModel, ResponseModelError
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
# s: a position report this old is no evidence of where a vehicle is now (PX4 reports 30-50 a second: 15 or more
# lost in a row), so no obstacle or formation check judges it; a fleet gone silent is a lost link, not a breach
FRESH = 0.5
GAIN_TOLERANCE = 1e-3  # relative: PX4 keeps its gains as float32 (0.95 reads 0.949999988)
EVIDENCE = 2  # heartbeats in a row that must report a failsafe or a mode change before the mission believes it


class State(StrEnum):
    QUEUED = "queued"
    PREFLIGHT = "preflight"
    FLYING = "flying"
    COMPLETED = "completed"
    FAILED = "failed"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"  # the ground station stopped while it flew


TERMINAL = {State.COMPLETED, State.FAILED, State.ABORTED, State.INTERRUPTED}


# what preflight does before it arms: the obstacle map and the guide to the target, the predictor's networks
# loaded, and untimed cycles that let TorchScript specialise them to a cycle's batches
PREPARING = f"preparing the planner (map, guide, predictor, {WARM_UP_CYCLES} untimed cycles)"


class MissionError(RuntimeError):
    """A reason to stop flying; the message is the reason recorded."""


@dataclass
class Progress:
    phase: str = "queued"
    cycles: int = 0
    to_go_m: float | None = None
    fraction: float = 0.0
    elapsed_s: float = 0.0
    late_cycles: int = 0  # cycles planned for a later start because the planner could not keep up
    short_searches: int = 0  # cycles whose swarm search stopped at the budget (a machine too slow for all of it)
    planner_ready_s: float | None = None  # wall seconds from preflight's checks to a planner ready for the first cycle

    def as_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass
class Recorder:
    """What the metrics need: telemetry states and the streamed targets, every predictor step."""

    time: list = field(default_factory=list)
    state: list = field(default_factory=list)
    targets: list = field(default_factory=list)
    leader: list = field(default_factory=list)
    costs: list = field(default_factory=list)  # per cycle: J1..J4 as predicted
    params: list = field(default_factory=list)  # per cycle: chosen (Delta_r, k_rep)
    cycle_seconds: list = field(default_factory=list)  # per cycle: the planner's compute time, as its process measured
    cycle_cpu_seconds: list = field(default_factory=list)  # and the processor time it took
    step: float = 0.01  # s between samples: the predictor's stride


class MissionExecutor:
    """Fly ``scenario`` with the station's vehicles; ``on_state(state, reason)`` hears every transition.

    ``station`` is anything with ``vehicles`` by sysid (a :class:`~gcs.link.station.GroundStation`,
    or :class:`~gcs.mission.direct.DirectFleet` offline); ``planner`` builds the mission's planner.
    """

    def __init__(self, scenario: Scenario, station, settings: MissionSettings,
                 on_state: Callable[[State, str | None], None], land: bool = False,
                 planner: PlannerFactory = PlannerProcess, station_loop: bool = True):
        self.scenario, self.station, self.settings, self.land = scenario, station, settings, land
        self.station_loop = station_loop  # False: the setpoints carry no loop of the station's own (gcs.link.streamer)
        self.on_state, self.make_planner = on_state, planner
        self.sysids = [v.sysid for v in scenario.formation.vehicles]
        self.types = scenario.formation.vehicle_types()  # read once: the files may change while it flies
        self.learned_gains = _learned_gains(scenario, self.types)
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
        self.settle_note: str | None = None  # why a completed flight may not count as reached
        self._task: asyncio.Task | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> asyncio.Task:
        """The mission's task, started on the first call."""
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._run())
        return self._task

    async def abort(self, interrupted: bool = False) -> None:
        """Stop now, every vehicle to hold (or land); ``interrupted``: the ground station is shutting down."""
        self._abort_state = State.INTERRUPTED if interrupted else State.ABORTED
        if self._task is not None and not self._task.done():
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    def _enter(self, state: State, reason: str | None = None) -> None:
        self.state, self.reason, self.progress.phase = state, reason, state.value
        self.on_state(state, reason)

    @property
    def vehicles(self) -> list:
        return [self.station.vehicles[s] for s in self.sysids]

    async def _run(self) -> None:
        self._started_wall = clock.wall()
        try:
            self._enter(State.PREFLIGHT)
            await self._preflight()
            self._enter(State.FLYING)
            await self._fly()
            await self._finish(landing=self.land)
            self._enter(State.COMPLETED, self.settle_note)
        except asyncio.CancelledError:
            await self._safe(landing=self.land)
            self._enter(self._abort_state, "aborted by the operator" if self._abort_state == State.ABORTED
                        else "the ground station shut down; the vehicles were told to hold")
        except Exception as exc:  # any failure ends in hold with its reason, never in a running stream
            if not isinstance(exc, MissionError):  # not one of the reasons to stop flying: where it came from
                log.error("unexpected error", exc_info=exc)
            await self._safe(landing=False)
            self._enter(State.FAILED, str(exc) or type(exc).__name__)
        finally:
            if self.planner is not None:
                self.planner.close()
            self._finalise_result()

    # ------------------------------------------------------------------ preflight
    def check(self) -> list[str]:
        """Why these vehicles cannot fly this mission now (empty: they can)."""
        problems = []
        s, now = self.settings, clock.now()
        for sysid, start, vtype in zip(self.sysids, self.scenario.starts(), self.types, strict=True):
            v = self.station.vehicles.get(sysid)
            heard = v is not None and v.state.heartbeat_age(now) <= s.lost_timeout
            signing = self.station.signing_problem(sysid, heard)
            if signing is not None or not heard:
                problems.append(signing or f"vehicle {sysid} is not connected")
                continue
            st = v.state
            if st.system_status in (MAV_STATE_UNINIT, MAV_STATE_BOOT):  # PX4 before its estimator and checks are up
                state = STATE_NAMES[st.system_status].upper()
                problems.append(f"vehicle {sysid} is not ready: it reports {state} while disarmed, as PX4 does "
                                "while its pre-flight checks fail" if st.booted
                                else f"vehicle {sysid} is still starting up ({state})")
                continue  # what else it lacks (home, pre-arm, airframe) is the start-up's doing
            if st.autopilot != MAV_AUTOPILOT_PX4 or st.vehicle_type != MAV_TYPE_QUADROTOR:
                problems.append(f"vehicle {sysid} is not a PX4 quadrotor (autopilot {st.autopilot}, "
                                f"type {st.vehicle_type})")
            if vtype.autostart is not None:
                airframe = st.params.get("SYS_AUTOSTART", (None,))[0]
                if airframe != vtype.autostart:
                    problems.append(f"vehicle {sysid} is not a {vtype.name}: its SYS_AUTOSTART is "
                                    f"{'unknown' if airframe is None else airframe}, {vtype.name}'s is "
                                    f"{vtype.autostart} (if it is one, set the type's autostart to its airframe in "
                                    "a type folder of your own (FORMATION_GCS_VEHICLE_TYPES), or leave autostart out "
                                    "to fly without this check)")
            if vtype.px4 is not None:
                problems += self._beyond_limits(sysid, st, vtype)
            problems += self._stale_response(sysid, st, vtype)
            if not st.prearm_ok:
                problems.append(f"vehicle {sysid} is not armable (pre-arm checks failing)")
            if st.armed:
                problems.append(f"vehicle {sysid} is already armed")
            frame = st.frame(self.scenario.origin)
            pos = None if frame is None else st.world_state(frame, now)
            if pos is None:
                problems.append(f"vehicle {sysid} has no home position or local position yet")
                continue
            gap = float(np.linalg.norm(pos[:2] - start[:2]))
            if gap > s.start_tolerance:
                problems.append(f"vehicle {sysid} is {gap:.1f} m from its formation start "
                                f"({start[0]:.1f}, {start[1]:.1f}), more than {s.start_tolerance} m")
        return problems

    def _beyond_limits(self, sysid: int, st, vtype) -> list[str]:
        """Where this mission's plan for a type PX4 flies goes past the limits the vehicle reported (MPC_*)."""
        p = vtype.position
        plans = {  # PX4's limit: (what the plan asks, its verb and unit, the setting that asks it)
            "MPC_XY_VEL_MAX": (self.scenario.planner.step_range.high * 1e3, "flies", "m/s",
                               "planner.step_range.high (m per ms)"),
            "MPC_Z_VEL_MAX_UP": (p.climb_rate, "climbs", "m/s", "the type's position.max_climb_rate"),
            "MPC_Z_VEL_MAX_DN": (p.descent_rate, "descends", "m/s", "the type's position.max_descent_rate"),
            "MPC_TILTMAX_AIR": (p.max_tilt_deg, "tilts", "deg", "the type's position.max_tilt_deg")}
        problems = []
        for name in px4.LIMIT_PARAMS:
            planned, verb, unit, setting = plans[name]
            limit = st.params.get(name, (None,))[0]
            if limit is not None and planned > limit + 1e-6:
                problems.append(f"vehicle {sysid} {verb} at most {limit:g} {unit} ({name}), but this mission plans "
                                f"its {vtype.name} for {planned:g} {unit}: lower {setting} or raise {name}")
        return problems

    def _stale_response(self, sysid: int, st, vtype) -> list[str]:
        """Where the vehicle flies other position-controller gains than its type's response model was learned with:
        that model predicts another vehicle."""
        learned = self.learned_gains.get(vtype.name, {})
        flown = {name: st.params[name][0] for name in learned if name in st.params}
        off = [f"{name} {flown[name]:g} (learned with {learned[name]:g})" for name in flown
               if not math.isclose(flown[name], learned[name], rel_tol=GAIN_TOLERANCE)]
        if not off:
            return []
        return [f"vehicle {sysid} flies {', '.join(off)}: the {vtype.name} response model was learned from logs "
                "flown with other position-controller gains; learn it again from logs flown with these (gcs learn)"]

    async def _read_gains(self) -> None:
        """PX4's position-controller gains of each vehicle whose type's response model was learned with the gains its
        logs gave (checked by :meth:`check`); a vehicle that does not answer goes unchecked."""
        for sysid, vtype in zip(self.sysids, self.types, strict=True):
            v = self.station.vehicles.get(sysid)  # one not heard is check's to report
            if v is not None:
                await read_params(v, self.learned_gains.get(vtype.name, {}))

    async def _preflight(self) -> None:
        await self._read_gains()
        problems = self.check()
        if problems:
            raise MissionError("; ".join(problems))
        self.frames = [v.state.frame(self.scenario.origin) for v in self.vehicles]
        for v, t in zip(self.vehicles, self.types, strict=True):  # no position report faster than the type flies
            v.state.speed_limit = math.sqrt(3) * t.position.max_velocity  # its limit is per axis
        self.progress.phase = PREPARING
        preparing = time.perf_counter()
        starts = self.scenario.starts()
        homes = np.array([f.origin_enu for f in self.frames])
        self.lift = float(max(0.0, np.max(homes[:, 2] + self.settings.takeoff_altitude - starts[:, 2])))
        self.leader_start = np.asarray(self.scenario.formation.leader_start, dtype=np.float64) + [0, 0, self.lift]
        self.planner = self.make_planner(self.scenario, self.leader_start)
        self.stride, self.history_length = await self.planner.start()
        self.progress.planner_ready_s = time.perf_counter() - preparing
        log.info("planner ready in %.1f s: obstacle map, guide and predictor built, %d untimed cycles run",
                 self.progress.planner_ready_s, WARM_UP_CYCLES)
        now_states = self._states(clock.now())
        self.track.hold(now_states[:, :3])
        headings, formation = now_states[:, 8], FormationErrors()
        self.streamers = [v.stream(f, self.track.source(i), self.settings.setpoint_rate, yaw,
                                   self.settings.acceleration_feed_forward, Shaping.of(t, self.station_loop),
                                   formation).start()
                          for i, (v, f, yaw, t) in enumerate(zip(self.vehicles, self.frames, headings, self.types,
                                                                 strict=True))]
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

    async def _wait(self, ready: Callable[[], bool], timeout: float, failure: str | None) -> bool:
        """Wait for ``ready``; past ``timeout`` the mission fails with ``failure``, or without one, False."""
        deadline = clock.now() + timeout
        while not ready():
            self._check_vehicles()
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
        final = target + self.scenario.formation.offsets
        start_distance = float(np.linalg.norm(target - self.leader_start))
        samples: list[np.ndarray] = []
        waits: list[float] = []  # per cycle: how long the plan took to come, on the loop's clock
        sampler = loop.create_task(self._sample(samples, step, length))
        t0 = clock.now()
        boundary = t0
        arrived_at = None
        cycles = int(np.ceil(s.time_limit / (HORIZON * DT)))
        try:
            for k in range(cycles):
                # a segment that would arrive after it is due starts later instead: the streams carry the last one
                # on at its velocity meanwhile, and the planner's leader does the same, so nothing jumps
                skip = 0.0
                if k > 0:
                    due = clock.now() + self._expected_wait(waits)
                    if due - boundary > LATE:
                        skip = min(due - boundary, self.settings.stale_after)
                        boundary += skip
                        self.progress.late_cycles += 1
                history = self._history(samples, length, boundary, step)
                asked = clock.now()
                # the search must be done by the boundary (the first segment starts whenever it is ready)
                budget = None if k == 0 else max(0.0, min(self.settings.plan_lead, boundary - asked) - AFTER_SEARCH)
                plan = await self.planner.plan(history, skip, budget)
                leader, targets, velocity, acceleration, costs, params = plan[:6]
                waits.append(clock.now() - asked)
                self.progress.short_searches += plan.cut_short
                self.record.cycle_seconds.append(plan.seconds)
                self.record.cycle_cpu_seconds.append(plan.cpu_seconds)
                self.record.costs.append(costs)
                self.record.params.append(params)
                if k == 0:  # the first segment starts when it is ready; the streams held the start point till then
                    boundary = max(boundary, clock.now())
                late = clock.now() - boundary - HORIZON * DT
                if late > self.settings.stale_after:  # the streams have gone quiet: PX4 is failing safe by now
                    raise MissionError(f"the planner fell behind: cycle {k + 1} came {late:.2f} s after its "
                                       f"segment ended (stale_after {self.settings.stale_after:g} s)")
                self.track.append(boundary, targets, velocity, acceleration)
                self.record.leader.append(leader)
                boundary += HORIZON * DT
                to_go = float(np.linalg.norm(target - leader[-1]))
                p = self.progress
                p.cycles, p.to_go_m, p.elapsed_s = k + 1, to_go, clock.now() - t0
                p.fraction = float(np.clip(1.0 - to_go / max(start_distance, 1e-9), 0.0, 1.0))
                self._check_vehicles()
                states = self._states(clock.now())
                self._check_flight(states[:, :3])
                if arrived_at is None and to_go <= s.arrival_tolerance:
                    arrived_at = k
                if arrived_at is not None:
                    off = np.linalg.norm(states[:, :3] - final, axis=1)
                    if off.max() <= SETTLED * s.arrival_tolerance and \
                            np.linalg.norm(states[:, 3:6], axis=1).max() <= SETTLE_SPEED:
                        break
                    if (k - arrived_at) * HORIZON * DT >= self.settings.settle_time:
                        worst = int(np.argmax(off))
                        self.settle_note = (f"the leader arrived, but after the {self.settings.settle_time:g} s settle "
                                            f"time vehicle {self.sysids[worst]} was still {off[worst]:.2f} m from its "
                                            f"final point (arrival tolerance {s.arrival_tolerance:g} m)")
                        break
                lead = max(self.settings.plan_lead, self._expected_wait(waits))
                await clock.sleep_until(boundary - lead)
            else:
                raise MissionError(f"the formation did not arrive within the time limit of {s.time_limit:g} s")
            await clock.sleep_until(boundary)  # fly the last segment out
        finally:
            sampler.cancel()
            self._arrived = arrived_at is not None

    @staticmethod
    def _expected_wait(waits: list[float]) -> float:
        """How long the next plan will take to come: the slowest of the last ten, plus 10 ms.

        Measured on the loop's clock, round trip included, not the planner's own compute time:
        on virtual time a planner charged nothing is never late, whatever the machine's load."""
        return max(waits[-10:], default=0.0) + 0.01

    async def _sample(self, samples: list, step: float, length: int) -> None:
        """Every predictor step: the states for the planner's history, and the record for the metrics."""
        start = clock.now()
        k = 0
        while True:
            now = clock.now()
            states = self._states(now)
            samples.append((now, states))
            del samples[:-length * 4]
            point = self.track.sample(now)
            if point is not None:
                r = self.record
                r.time.append(now)
                r.state.append(states)
                r.targets.append(point[0])
            k += 1
            await clock.sleep_until(start + k * step)

    def _history(self, samples: list, length: int, boundary: float, step: float) -> np.ndarray:
        """(N, length, 12): the latest samples, extrapolated at constant velocity to the segment boundary."""
        now = clock.now()
        rows = [s for _, s in samples[-length:]]
        if not rows:
            rows = [self._states(now)]
        last = rows[-1]
        ahead = round(max(0.0, boundary - now) / step)
        for j in range(1, ahead + 1):
            future = last.copy()
            future[:, :3] += last[:, 3:6] * j * step
            rows.append(future)
        rows = rows[-length:]
        rows = [rows[0]] * (length - len(rows)) + rows
        return np.stack(rows, axis=1)

    def _states(self, now: float) -> np.ndarray:
        """(N, 12): every vehicle's latest world state, extrapolated to ``now``."""
        return np.array([v.state.world_state(f, now) for v, f in zip(self.vehicles, self.frames, strict=True)])

    def _check_vehicles(self) -> None:
        """Lost vehicles and failsafes fail the mission (checked in every phase after preflight).

        A failsafe shows in the heartbeat: PX4 reports CRITICAL while one acts (armed) and switches to its
        action's mode; Return is never the executor's, so it is one even where the state does not say so. Either
        must come in EVIDENCE heartbeats in a row (or one and the vehicle's track, see _check_flight): one forged
        or corrupt heartbeat is no failsafe."""
        now = clock.now()
        for v in self.vehicles:
            st = v.state
            if st.heartbeat_age(now) > self.settings.lost_timeout:
                raise self._vehicle_failure(v.sysid, f"vehicle {v.sysid} lost: no heartbeat for "
                                            f"{st.heartbeat_age(now):.1f} s")
            if st.position_age(now) > self.settings.lost_timeout:
                raise self._vehicle_failure(v.sysid, f"vehicle {v.sysid} lost: no position report for "
                                            f"{st.position_age(now):.1f} s")
            failsafe = self._failsafe(v, f", {st.alike} heartbeats in a row")
            if failsafe is not None and st.alike >= EVIDENCE:
                raise self._vehicle_failure(v.sysid, failsafe)

    def _failsafe(self, v, evidence: str) -> str | None:
        """The reason, with ``evidence``, if the vehicle's latest heartbeat reports a failsafe; else None."""
        st = v.state
        if st.system_status < MAV_STATE_CRITICAL and st.mode != px4.RETURN:
            return None
        did = (f"it reports {STATE_NAMES[st.system_status]} in {st.mode_name}"
               if st.mode == px4.OFFBOARD_MODE else f"it switched to {st.mode_name}")
        texts = [t for at, severity, t in st.statustexts  # what it said since, in this mission
                 if at > st.changed_after and at >= self._started_wall and severity <= MAV_SEVERITY_INFO][-3:]
        return f"vehicle {v.sysid} is failing safe: {did}{evidence}" + (f" ({'; '.join(texts)})" if texts else "")

    @staticmethod
    def _vehicle_failure(sysid: int, reason: str) -> MissionError:
        """The reason one vehicle fails the mission, logged with its sysid (the mission's failure is logged too)."""
        log.warning("%s", reason, extra={"sysid": sysid})
        return MissionError(reason)

    def _check_flight(self, here: np.ndarray) -> None:
        """Out of OFFBOARD (EVIDENCE heartbeats in a row), in an obstacle or off the formation (``here``: every
        vehicle's position now, judged where its report is FRESH: a believed one, see gcs.link.state) fails it."""
        now = clock.now()
        for v in self.vehicles:
            if v.state.mode != px4.OFFBOARD_MODE and v.state.alike >= EVIDENCE:
                raise self._vehicle_failure(v.sysid, f"vehicle {v.sysid} left OFFBOARD for {v.state.mode_name} "
                                            f"({v.state.alike} heartbeats in a row)")
        ages = np.array([v.state.position_age(now) for v in self.vehicles])
        fresh = ages <= FRESH
        evidence = "by a position report {:.2f} s old, consistent with its track"
        clearance = np.where(fresh, self.scenario.clearance(here), np.inf)
        worst = int(np.argmin(clearance))
        if clearance[worst] <= self.settings.obstacle_margin:
            self._breach(worst, f"breached an obstacle (clearance {clearance[worst]:.2f} m, "
                                f"{evidence.format(ages[worst])})")
        point = self.track.sample(now)
        if point is not None:
            off = np.where(fresh, np.linalg.norm(here - point[0], axis=1), 0.0)
            worst = int(np.argmax(off))
            if off[worst] > self.settings.formation_limit:
                self._breach(worst, f"left the formation: {off[worst]:.1f} m from its planned point (limit "
                                    f"{self.settings.formation_limit} m, {evidence.format(ages[worst])})")

    def _breach(self, index: int, what: str) -> None:
        """Fail for vehicle ``index``'s breach, named by what its one heartbeat said, if it agrees (a failsafe's
        flight home, or a mode other than OFFBOARD, leaves the formation); else by the breach itself."""
        v = self.vehicles[index]
        failsafe = self._failsafe(v, f", as its heartbeat says and its track agrees: it {what}")
        if failsafe is not None:
            raise self._vehicle_failure(v.sysid, failsafe)
        if v.state.mode != px4.OFFBOARD_MODE:
            raise self._vehicle_failure(v.sysid, f"vehicle {v.sysid} left OFFBOARD for {v.state.mode_name}, as its "
                                        f"heartbeat says and its track agrees: it {what}")
        raise self._vehicle_failure(v.sysid, f"vehicle {v.sysid} {what}")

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
        """Every vehicle that answers to hold (or land); a lost one is left to its own failsafe."""
        now = clock.now()
        connected = [v for v in self.vehicles if v.state.heartbeat_age(now) <= self.settings.lost_timeout]
        if self.state == State.FLYING or any(v.state.armed for v in connected):
            action = (lambda v: v.land()) if landing else (lambda v: v.set_mode(px4.HOLD))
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
        await asyncio.gather(*(s.stop() for s in self.streamers))

    def _finalise_result(self) -> None:
        r = self.record
        if not r.state or not r.cycle_seconds:
            return
        t = np.array(r.time)
        self.mission = Mission(t - t[0], np.array(r.state), np.array(r.targets), np.concatenate(r.leader),
                               np.array(r.costs), np.array(r.params), np.array(r.cycle_seconds), {}, r.step,
                               np.array(r.cycle_cpu_seconds))
        self.result = json_safe(table6(self.mission, self.scenario, self._arrived, self.types) | {
            "late_cycles": self.progress.late_cycles,
            "short_searches": self.progress.short_searches,
            "planner_ready_s": self.progress.planner_ready_s,
            "tracking_error_per_vehicle_m": dict(zip(map(str, self.sysids), np.linalg.norm(
                self.mission.state[:, :, :3] - self.mission.targets, axis=-1).mean(axis=0).round(3).tolist(),
                strict=True)),
            "setpoints_sent": {str(s.vehicle.sysid): s.sent for s in self.streamers},
        })
        self.mission.metrics = self.result


def json_safe(value):
    """``value`` with every non-finite float (a metric of no samples, say) as None: JSON has no NaN, and Python's
    json writes one bare, which no other reader takes (result.json, the API's answers)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float | np.floating) and not math.isfinite(value):
        return None
    return value


def _learned_gains(scenario: Scenario, types) -> dict[str, dict[str, float]]:
    """Per vehicle type the mission predicts with a learned response, the PX4 gains that response was learned with
    (where it was: gcs.prediction.response.fit); a model that cannot be read is the planner's to refuse."""
    if predictor_of(scenario.planner.method, scenario.planner.predictor) != "response":
        return {}
    found = {}
    for vtype in types:
        with contextlib.suppress(OSError, ResponseModelError):
            gains = ResponseModel.load(settings().find_model(model_file("response", vtype.name))).record.get(
                "gains_from_logs")
            if gains:
                found[vtype.name] = gains
    return found
