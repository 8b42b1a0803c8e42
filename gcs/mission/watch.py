"""Whether every vehicle is still the mission's, checked in every phase after preflight: heard, not failing safe,
in OFFBOARD, clear of the obstacles and in the formation. Each failure is a :class:`MissionError` that names the
vehicle and its evidence.

"Lost" is decided here for the whole station (:func:`lost`): the mission fails on it, the console shows it and
the operational log reports it, all from one timeout, ``MissionSettings.lost_timeout``.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from pymavlink.dialects.v20.common import MAV_SEVERITY_INFO, MAV_STATE_CRITICAL

from gcs.core import clock, px4
from gcs.core.scenario import Scenario
from gcs.mission.fleet import Vehicle, VehicleView
from gcs.mission.settings import MissionSettings

log = logging.getLogger(__name__)
# s: a position report this old is no evidence of where a vehicle is now (PX4 reports 30-50 a second: 15 or more
# lost in a row), so no obstacle or formation check judges it; a fleet gone silent is a lost link, not a breach
FRESH = 0.5
EVIDENCE = 2  # heartbeats in a row that must report a failsafe or a mode change before the mission believes it


class MissionError(RuntimeError):
    """A reason to stop flying; the message is the reason recorded."""


def lost(state: VehicleView, now: float, timeout: float) -> str | None:
    """Why a vehicle counts as lost now (no heartbeat, or no position report once it has sent one, for more than
    ``timeout`` s), or None."""
    age = state.heartbeat_age(now)
    if not age <= timeout:  # never heard: inf
        return "never heard" if age == math.inf else f"no heartbeat for {age:.1f} s"
    age = state.position_age(now)
    if timeout < age < math.inf:
        return f"no position report for {age:.1f} s"
    return None


def vehicle_failure(sysid: int, reason: str) -> MissionError:
    """The reason one vehicle fails the mission, logged with its sysid (the mission's failure is logged too)."""
    log.warning("%s", reason, extra={"sysid": sysid})
    return MissionError(reason)


class Watch:
    """The checks of one mission's vehicles; ``started_wall``: the mission's start, before which nothing a
    vehicle said is this mission's evidence."""

    def __init__(self, scenario: Scenario, settings: MissionSettings, vehicles: list[Vehicle], started_wall: float):
        self.scenario, self.settings, self.vehicles, self.started_wall = scenario, settings, vehicles, started_wall
        self.above_floor: set[int] = set()  # the sysids that have climbed above the geofence's floor

    def vehicles_ok(self) -> None:
        """Lost vehicles and failsafes fail the mission.

        A failsafe shows in the heartbeat: PX4 reports CRITICAL while one acts (armed) and switches to its
        action's mode; Return is never the mission's, so it is one even where the state does not say so. Either
        must come in EVIDENCE heartbeats in a row (or one and the vehicle's track, see :meth:`flight_ok`): one
        forged or corrupt heartbeat is no failsafe."""
        now = clock.now()
        for v in self.vehicles:
            why = lost(v.state, now, self.settings.lost_timeout)
            if why is not None:
                raise vehicle_failure(v.sysid, f"vehicle {v.sysid} lost: {why}")
            failsafe = self.failsafe(v, f", {v.state.alike} heartbeats in a row")
            if failsafe is not None and v.state.alike >= EVIDENCE:
                raise vehicle_failure(v.sysid, failsafe)

    def failsafe(self, v: Vehicle, evidence: str) -> str | None:
        """The reason, with ``evidence``, if the vehicle's latest heartbeat reports a failsafe; else None."""
        st = v.state
        if st.system_status < MAV_STATE_CRITICAL and st.mode != px4.RETURN:
            return None
        did = (f"it reports {px4.STATE_NAMES[st.system_status]} in {st.mode_name}"
               if st.mode == px4.OFFBOARD_MODE else f"it switched to {st.mode_name}")
        texts = [t for at, severity, t in st.statustexts  # what it said since, in this mission
                 if at > st.changed_after and at >= self.started_wall and severity <= MAV_SEVERITY_INFO][-3:]
        return f"vehicle {v.sysid} is failing safe: {did}{evidence}" + (f" ({'; '.join(texts)})" if texts else "")

    def flight_ok(self, here: np.ndarray, planned: np.ndarray | None) -> None:
        """Out of OFFBOARD (EVIDENCE heartbeats in a row), in an obstacle or off the formation fails it. ``here``:
        every vehicle's position now, judged where its report is FRESH (a believed one, see gcs.link.state);
        ``planned``: where the plan has each vehicle now (None: no plan yet)."""
        now = clock.now()
        for v in self.vehicles:
            if v.state.mode != px4.OFFBOARD_MODE and v.state.alike >= EVIDENCE:
                raise vehicle_failure(v.sysid, f"vehicle {v.sysid} left OFFBOARD for {v.state.mode_name} "
                                      f"({v.state.alike} heartbeats in a row)")
        ages = np.array([v.state.position_age(now) for v in self.vehicles])
        fresh = ages <= FRESH
        evidence = "by a position report {:.2f} s old, consistent with its track"
        clearance = np.where(fresh, self.scenario.obstacle_clearance(here), np.inf)
        worst = int(np.argmin(clearance))
        if clearance[worst] <= self.settings.obstacle_margin:
            self.breach(worst, f"breached an obstacle (clearance {clearance[worst]:.2f} m, "
                               f"{evidence.format(ages[worst])})")
        if self.scenario.fence is not None:
            self.fence_ok(here, fresh, ages, evidence)
        if planned is not None:
            off = np.where(fresh, np.linalg.norm(here - planned, axis=1), 0.0)
            worst = int(np.argmax(off))
            if off[worst] > self.settings.formation_limit:
                self.breach(worst, f"left the formation: {off[worst]:.1f} m from its planned point (limit "
                                   f"{self.settings.formation_limit} m, {evidence.format(ages[worst])})")

    def fence_ok(self, here: np.ndarray, fresh: np.ndarray, ages: np.ndarray, evidence: str) -> None:
        """A vehicle beyond the geofence's walls or ceiling, or below its floor once it has been above, fails the
        mission, named by the part it crossed."""
        fence = self.scenario.fence
        floor = fence.fence.min_altitude
        self.above_floor |= {v.sysid for v, ok, z in zip(self.vehicles, fresh, here[:, 2], strict=True)
                             if ok and z > floor}
        for where, what, margins in fence.parts(here):
            margins = np.where(fresh, margins, np.inf)
            worst = int(np.argmin(margins))
            if margins[worst] < 0.0:
                self.breach(worst, f"left the geofence: {-margins[worst]:.2f} m beyond {what} ({where}, "
                                   f"{evidence.format(ages[worst])})")
        below = [k for k, v in enumerate(self.vehicles) if v.sysid in self.above_floor and fresh[k]
                 and here[k, 2] < floor]
        if below:
            k = below[0]
            self.breach(k, f"left the geofence: {floor - here[k, 2]:.2f} m below its floor (geofence.min_altitude, "
                           f"{evidence.format(ages[k])})")

    def breach(self, index: int, what: str) -> None:
        """Fail for vehicle ``index``'s breach, named by what its one heartbeat said, if it agrees (a failsafe's
        flight home, or a mode other than OFFBOARD, leaves the formation); else by the breach itself."""
        v = self.vehicles[index]
        failsafe = self.failsafe(v, f", as its heartbeat says and its track agrees: it {what}")
        if failsafe is not None:
            raise vehicle_failure(v.sysid, failsafe)
        if v.state.mode != px4.OFFBOARD_MODE:
            raise vehicle_failure(v.sysid, f"vehicle {v.sysid} left OFFBOARD for {v.state.mode_name}, as its "
                                  f"heartbeat says and its track agrees: it {what}")
        raise vehicle_failure(v.sysid, f"vehicle {v.sysid} {what}")
