"""A calibration flight: the excitation flown as a mission, by the mission's own executor.

Calibrating is flying: the same preflight (the airframe, PX4's limits, pre-arm), take-off,
assembly, OFFBOARD streams, failsafe and breach checks, hold or landing at the end and on an
abort, and the same .tlog, as any mission. Only the planner differs: an
:class:`ExcitationPlanner` hands the executor the drawn excitation 100 ms a call, every vehicle
at its formation offset from the leader. The mission's scenario is the operator's box, empty,
its target the excitation's end point, where the executor judges arrival and settling.
"""

from __future__ import annotations

import asyncio
import itertools

import numpy as np

from gcs.core.formation import Formation
from gcs.core.scenario import GeodeticOrigin, Scenario, parse_scenario
from gcs.mission.planners import Plan
from gcs.planning.planner import HORIZON

from .excitation import DT, Excitation, ExcitationError, Limits, Settings, draw

STRIDE = 10  # ms: the step of the histories the executor samples (unused here)
# m (x, y, z): every vehicle's planned point keeps this far inside the box, its tracking's and its frame's room (PX4
# SIH overshoots a stop by up to 0.5 m; its local frame sits up to 0.4 m off its home horizontally, 0.7 m vertically)
BOX_MARGIN = np.array([2.0, 2.0, 1.0])
TIME_MARGIN = 120.0  # s beyond the excitation's legs that the mission may take (the last leg, settling)
MAP_CELLS = 2_000_000  # grid cells of the scenario's map: its resolution is chosen to stay under them


def paper_layout(types: list[str]) -> Formation:
    """Vehicles in rows of two 4 m apart, 2 m between rows, sysids 1..N: the paper formation and PX4 SITL fleets'
    default homes."""
    return Formation(vehicles=[{"sysid": k + 1, "type": t, "offset": [(k % 2) * 4.0 - 2.0, -2.0 * (k // 2), 0.0]}
                               for k, t in enumerate(types)])


def free_box(low, high, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the leader may go so that every vehicle's point stays BOX_MARGIN inside ``low``..``high``."""
    return (np.asarray(low) + BOX_MARGIN - offsets.min(axis=0),
            np.asarray(high) - BOX_MARGIN - offsets.max(axis=0))


def takeoff_point(formation: Formation, takeoff_altitude: float) -> np.ndarray:
    """The leader's point once the formation has taken off as planned."""
    return np.asarray(formation.leader_start) + [0.0, 0.0, takeoff_altitude]


def check_fits(formation: Formation, low, high, takeoff_altitude: float) -> None:
    """Refuse a box that does not hold every vehicle, BOX_MARGIN to spare, at its take-off point."""
    start = takeoff_point(formation, takeoff_altitude)
    free_low, free_high = free_box(low, high, formation.offsets)
    if np.any(start < free_low - 1e-9) or np.any(start > free_high + 1e-9):
        points = (start + formation.offsets).round(2).tolist()
        raise ExcitationError(f"the box {list(map(float, low))}..{list(map(float, high))} does not hold the formation "
                              f"at its take-off points {points} with {BOX_MARGIN.tolist()} m to spare: give a box that "
                              "does "
                              f"(the take-off height is {takeoff_altitude:g} m above the start)")


def excitation_end(formation: Formation, low, high, takeoff_altitude: float) -> list[float]:
    """Where a calibration's excitation ends: the free box's corner farthest from the start, at the start's height."""
    start = takeoff_point(formation, takeoff_altitude)
    free_low, free_high = free_box(low, high, formation.offsets)
    corners = np.array(list(itertools.product(*zip(free_low[:2], free_high[:2], strict=True))))
    far = corners[np.argmax(np.linalg.norm(corners - start[:2], axis=1))]
    return [*map(float, far), float(np.clip(start[2], free_low[2], free_high[2]))]


def calibration_scenario(formation: Formation, origin: GeodeticOrigin, low, high, takeoff_altitude: float,
                         duration: float, name: str = "calibration") -> Scenario:
    """The mission a calibration flies: no obstacles, the target where the excitation ends, the map the box (down to
    the ground the vehicles start on, and wide enough for the leader's point, which is off any vehicle's)."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    free_low, free_high = free_box(low, high, formation.offsets)
    ground = min(low[2], float(formation.offsets[:, 2].min() + formation.leader_start[2])) - 1.0
    bottom = np.minimum([low[0], low[1], ground], np.minimum(free_low, formation.leader_start))
    top = np.maximum(high, free_high)
    resolution = max(1.0, float(np.cbrt(np.prod(top - bottom) / MAP_CELLS)))
    return parse_scenario({
        "name": name, "description": f"calibration flight in the box {low.tolist()}..{high.tolist()}",
        "origin": origin.model_dump(), "formation": formation.model_dump(),
        "target": excitation_end(formation, low, high, takeoff_altitude),
        "map": {"min": bottom.tolist(), "max": top.tolist(), "resolution": resolution},
        # the planner settings are checked but unused (an ExcitationPlanner flies it): none that needs a model file.
        # The arrival tolerance is the planner's default 1 m: PX4 holds an airframe it has not been tuned for within
        # 0.5-0.66 m (SIH at 1.5 kg with 7 N rotors wanders so, at PX4's speed factor 2, for 5 s after the end),
        # and how near the end point it stops is not what a calibration measures
        "planner": {"predictor": "mass_point", "time_limit": duration + TIME_MARGIN}})


class ExcitationPlanner:
    """The executor's planner for a calibration: the excitation from the leader's start (after take-off) to the
    scenario's target, drawn when the flight starts (only then is the take-off height known)."""

    def __init__(self, scenario: Scenario, leader, low, high, limits: Limits, settings: Settings):
        self.scenario, self.leader = scenario, np.asarray(leader, dtype=np.float64)
        self.low, self.high, self.limits, self.settings = low, high, limits, settings
        self.offsets = scenario.formation.offsets
        self.excitation: Excitation | None = None
        self.cursor = 0  # ms of the excitation handed out

    async def start(self) -> tuple[int, int]:
        free_low, free_high = free_box(self.low, self.high, self.offsets)
        keep_off = 2.0 * self.scenario.planner.arrival_tolerance
        self.excitation = draw(self.leader, self.scenario.target, free_low, free_high, self.limits, self.settings,
                               keep_off, entry=BOX_MARGIN[2])  # a take-off lower than planned (PX4's height is off)
        return STRIDE, 1

    async def plan(self, history: np.ndarray, skip: float = 0.0, budget: float | None = None,
                   max_speed: float = np.inf) -> Plan:
        """The next 100 ms (after ``skip`` s the streams carried the last on); past its end, the end point. The
        excitation is flown whatever ``max_speed``: a calibration flies from `gcs calibrate`, which has no pause."""
        e = self.excitation
        self.cursor += round(skip / DT)
        index = np.minimum(np.arange(self.cursor, self.cursor + HORIZON), len(e.position) - 1)
        self.cursor += HORIZON
        moving = (index < len(e.position) - 1)[:, None]
        leader = e.position[index]
        velocity, acceleration = e.velocity[index] * moving, e.acceleration[index] * moving
        n = len(self.offsets)
        await asyncio.sleep(0)
        return Plan(leader, leader[:, None] + self.offsets[None], np.repeat(velocity[:, None], n, axis=1),
                    np.repeat(acceleration[:, None], n, axis=1), np.zeros(4), (0.0, 0.0), 0.0, 0.0, False)

    def close(self) -> None:
        self.excitation = None

