"""Whether a fleet can fly a mission now, vehicle by vehicle: heard and trusted, up, a PX4 quadrotor of its
type's airframe whose limits allow the plan, flying the gains its type's response model was learned with,
armable, disarmed, standing at its formation start, and charged to fly the mission home with its reserve
(gcs.mission.battery). A mission resumed after the station restarted takes its vehicles as they are: all in the air
(armed, above their homes), or all landed at their formation starts, where the first flight's checks apply.

Every problem of every vehicle is found in one look, so that an operator mends them all before the next try.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping

import numpy as np
from pymavlink.dialects.v20.common import MAV_AUTOPILOT_PX4, MAV_STATE_BOOT, MAV_STATE_UNINIT, MAV_TYPE_QUADROTOR

from gcs.core import clock, px4
from gcs.core.energy import Energy
from gcs.core.formation import Formation, FormationVehicle, assign_slots
from gcs.core.methods import model_file, predictor_of
from gcs.core.scenario import Scenario, too_close
from gcs.core.settings import settings
from gcs.core.vehicle_types import VehicleType
from gcs.link.state import LOSS_WINDOW
from gcs.mission import battery
from gcs.mission.fleet import Station, VehicleView
from gcs.mission.settings import MissionSettings
from gcs.mission.watch import lost
from gcs.prediction.response import ResponseModel, ResponseModelError

GAIN_TOLERANCE = 1e-3  # relative: PX4 keeps its gains as float32 (0.95 reads 0.949999988)
# m above its home: a vehicle this high is in the air (PX4's landed detector and the station's position agree well
# inside it; a vehicle on the ground reads a few centimetres)
ALOFT = 1.0


def aloft(v: VehicleView, frame, now: float) -> bool:
    """Whether the vehicle is in the air: armed and ALOFT above its home."""
    state = None if frame is None else v.world_state(frame, now)
    return bool(v.armed and state is not None and state[2] - frame.origin_enu[2] > ALOFT)


class Preflight:
    """The checks of one mission's vehicles against its scenario and settings."""

    def __init__(self, scenario: Scenario, station: Station, settings: MissionSettings, types: list[VehicleType],
                 energy: Mapping[int, Energy] | None = None):
        """``energy``: the battery use learned from each vehicle's logs, by sysid (one without: its type's)."""
        self.scenario, self.station, self.settings, self.types = scenario, station, settings, types
        self.energy = dict(energy or {})
        self.sysids = [v.sysid for v in scenario.formation.vehicles]
        self.learned_gains = learned_gains(scenario, types)

    async def read_gains(self) -> None:
        """PX4's position-controller gains of each vehicle whose type's response model was learned with the gains its
        logs gave; a vehicle that does not answer goes unchecked."""
        for sysid, vtype in zip(self.sysids, self.types, strict=True):
            v = self.station.vehicles.get(sysid)  # one not heard is the checks' to report
            if v is not None:
                await px4.read_params(v, [*self.learned_gains.get(vtype.name, {}), "RTL_RETURN_ALT"])

    def assigned(self) -> Scenario:
        """The scenario with a shape's slots given to the vehicles by the least total distance from where they stand
        (:func:`gcs.core.formation.assign_slots`); a formation given vehicle by vehicle, or one whose vehicles do not
        all report a position yet, as it is."""
        if self.scenario.formation.shape is None:
            return self.scenario
        now, here = clock.now(), []
        for sysid in self.sysids:
            v = self.station.vehicles.get(sysid)
            frame = None if v is None else v.state.frame(self.scenario.origin)
            state = None if frame is None else v.state.world_state(frame, now)
            if state is None:
                return self.scenario
            here.append(state[:3])
        slots = assign_slots(np.array(here), self.scenario.starts())
        return self.scenario.model_copy(update={"formation": self.scenario.formation.with_slots(slots)})

    def assign_slots(self) -> Scenario:
        """Give the vehicles their slots now (see :meth:`assigned`), for the checks and the flight that follow."""
        self.scenario = self.assigned()
        return self.scenario

    def results(self) -> dict[int, list[str]]:
        """Every vehicle's problems, by sysid (an empty list: it can fly), each judged at the slot it would take."""
        now = clock.now()
        return {sysid: self._vehicle(sysid, start, vtype, now)
                for sysid, start, vtype in zip(self.sysids, self.assigned().starts(), self.types, strict=True)}

    def problems(self) -> list[str]:
        """Why these vehicles cannot fly this mission now (empty: they can)."""
        return [p for found in self.results().values() for p in found]

    def in_the_air(self) -> list[int]:
        """The sysids of the mission's vehicles that are in the air now (:func:`aloft`)."""
        now = clock.now()
        return [sysid for sysid in self.sysids if (v := self.station.vehicles.get(sysid)) is not None
                and aloft(v.state, v.state.frame(self.scenario.origin), now)]

    def resume_problems(self) -> list[str]:
        """Why the vehicles cannot take this mission up again where they are: every one must be heard and in the air
        (flown on from there), or every one landed at its formation start (the mission flown again from it)."""
        up = self.in_the_air()
        if not up:
            return self.problems()
        now = clock.now()
        found = []
        for sysid, vtype in zip(self.sysids, self.types, strict=True):
            problems = self._vehicle(sysid, None, vtype, now, aloft=True)
            v = self.station.vehicles.get(sysid)
            if not problems and sysid not in up:
                st = v.state
                where = "armed on the ground" if st.armed else "disarmed, on the ground"
                problems = [f"vehicle {sysid} is {where} while vehicles {', '.join(map(str, up))} are in the air: "
                            "the mission resumes with all of them in the air or all landed at their starts (return "
                            "the fleet, or fly it back to its starts)"]
            found += problems
        return found

    def vehicle(self, sysid: int, vtype: VehicleType) -> list[str]:
        """Vehicle ``sysid``'s problems flying a ``vtype`` from where it stands (one joining in flight)."""
        return self._vehicle(sysid, None, vtype, clock.now())

    def energy_of(self, sysid: int, vtype: VehicleType) -> Energy:
        """Vehicle ``sysid``'s battery use: learned from its logs, else its type's default."""
        return self.energy.get(sysid) or vtype.energy

    def too_close(self, formation: Formation, vehicle: FormationVehicle, types: dict[str, VehicleType]) -> list[str]:
        """Where ``vehicle`` at its offset would be nearer one of ``formation``'s (of ``types``, by name) than their
        separation minimum."""
        joined = self.scenario.model_copy(update={"formation": formation.model_copy(update={
            "shape": None, "vehicles": [*formation.vehicles, vehicle]})})
        last = f"formation.vehicles.{len(formation.vehicles)}.offset"
        return [f"offset {vehicle.offset}: {why}" for where, why in too_close(joined, types)
                if where == last]

    def _vehicle(self, sysid: int, start: np.ndarray | None, vtype: VehicleType, now: float,
                 aloft: bool = False) -> list[str]:
        """``aloft``: one in the air, taken on from where it flies (neither armable nor disarmed, at no start)."""
        v = self.station.vehicles.get(sysid)
        why = "never heard" if v is None else lost(v.state, now, self.settings.lost_timeout)
        signing = self.station.signing_problem(sysid, why is None)
        if signing is not None or why is not None:
            return [signing or f"vehicle {sysid} is not connected: {why}"]
        st = v.state
        if st.system_status in (MAV_STATE_UNINIT, MAV_STATE_BOOT):  # PX4 before its estimator and checks are up
            state = px4.STATE_NAMES[st.system_status].upper()
            return [f"vehicle {sysid} is not ready: it reports {state} while disarmed, as PX4 does while its "
                    "pre-flight checks fail" if st.booted else f"vehicle {sysid} is still starting up ({state})"]
        problems = []  # what else it lacks (home, pre-arm, airframe) above is the start-up's doing
        loss = st.link_loss(now)
        if loss is not None and loss > self.settings.max_link_loss:
            problems.append(f"vehicle {sysid}'s link loses {loss:.0%} of its messages (sequence gaps over the last "
                            f"{LOSS_WINDOW} s), more than max_link_loss {self.settings.max_link_loss:.0%}: commands "
                            "and the lost rule misfire on such a link; mend it (range, antenna, interference)")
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
        if not st.prearm_ok and not aloft:
            problems.append(f"vehicle {sysid} is not armable (pre-arm checks failing)")
        if st.armed and not aloft:
            problems.append(f"vehicle {sysid} is already armed")
        frame = st.frame(self.scenario.origin)
        pos = None if frame is None else st.world_state(frame, now)
        if pos is None:
            return [*problems, f"vehicle {sysid} has no home position or local position yet"]
        gap = 0.0 if start is None else float(np.linalg.norm(pos[:2] - start[:2]))
        if gap > self.settings.start_tolerance:
            problems.append(f"vehicle {sysid} is {gap:.1f} m from its formation start "
                            f"({start[0]:.1f}, {start[1]:.1f}), more than {self.settings.start_tolerance} m")
        short = self._short_of_charge(sysid, st, vtype, pos[:3] if start is None else start, frame.origin_enu)
        return problems + ([short] if short else [])

    def _short_of_charge(self, sysid: int, st: VehicleView, vtype: VehicleType, start: np.ndarray,
                         home: np.ndarray) -> str | None:
        """Why the vehicle's charge cannot fly the mission from ``start`` and home with the reserve (a vehicle that
        reports no charge goes unchecked)."""
        if st.battery_remaining is None:
            return None
        energy = self.energy_of(sysid, vtype)
        s = self.scenario
        end = np.asarray(s.target) + (start - np.asarray(s.formation.leader_start))
        height = max(float(start[2]), float(home[2]) + self.settings.takeoff_altitude)
        need = battery.mission_need(energy, vtype, st.params, self.settings, start, height, end, home)
        return battery.refusal(sysid, st.battery_remaining, *need, energy, self.settings)

    def _beyond_limits(self, sysid: int, st: VehicleView, vtype: VehicleType) -> list[str]:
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

    def _stale_response(self, sysid: int, st: VehicleView, vtype: VehicleType) -> list[str]:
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


def learned_gains(scenario: Scenario, types: list[VehicleType]) -> dict[str, dict[str, float]]:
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
