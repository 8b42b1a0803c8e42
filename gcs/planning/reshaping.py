"""Reshaping where a passage is narrower than the formation: a column on the leader's own path, then back.

Each cycle the planner asks whether the nominal formation fits its way: every vehicle's point
(the leader's plus its offset) must keep the safety distance plus ``BUFFER`` from every obstacle
at each point of the guide's shortest path ``LOOKAHEAD`` metres ahead (somewhere within
``SHIFTS`` across it: the shortest path hugs what the leader keeps off), where the leader is now
and ``NEAR_TERM`` on (there as it is), and, once reshaping, along the path the leader flew
behind it, as long as the column. Where it does not, the formation turns into a column:
the vehicles, front-most first, follow the leader's own path one ``spacing`` apart, so each
passes where the leader passed and keeps the clearance the leader kept, through a door, a
window or a bending corridor alike; once the nominal formation fits again along all of that it
restores itself. Between the two a share in [0, 1] blends each vehicle's nominal point with its
column point. The share moves like a vehicle that stops exactly at its goal: the vehicle that moves
most between the two shapes moves at most at ``RESHAPE_SPEED`` relative to the leader and changes
that speed by at most ``RESHAPE_ACCELERATION``, also where the way turns wide again half way into a
column and the share turns back (a share at a constant rate would turn round at once there, and a heavy
vehicle whose point slows by 4 m/s in a cycle would overshoot it into its neighbour). A vehicle's place
in the column is the order of its offset along the way (front first), so none overtakes
another on the way into the column or out of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gcs.core.scenario import Scenario
from gcs.planning.guide import Guide
from gcs.vehicle.dynamics import DT

BUFFER = 0.5  # m beyond the safety distance: a vehicle flies within about this of its planned point in gusty wind
LOOKAHEAD = 24.0  # m of the way ahead checked: a column forms in 2-3 s, while the leader flies 16-24 m
RESHAPE_SPEED = 2.0  # m/s: how fast the vehicle that moves most moves relative to the leader while reshaping
# m/s^2: how fast it changes that speed: what the leader's 3.5 m/s^2 leaves of the 4.75 m/s^2 per axis a plan may ask
# of this project's vehicles. The leader plans within every vehicle's budget less this, in any wind, so that a reshaping
# always has it on top (with none left in a gust, a light vehicle at the back of a column forming as the leader brakes
# would overshoot its point into the one ahead). A 6 m move takes 4.6 s.
RESHAPE_ACCELERATION = 1.25
CHECK_EVERY = 1.0  # m between the points of the way that are checked
BEND_STEP = 0.5  # m between the trail's points its bends are measured from
BEND_MIN = 1.0  # m/s: the column's least speed where the leader turned on the spot
# m across the guide's way (sideways, up) where the formation may pass a point of it
SHIFTS = np.array([(a, b) for a in np.arange(-3.0, 3.5, 1.0) for b in (-2.0, 0.0, 2.0)])
# s: the leader's points (at its velocity) checked as they are, not across the way: the shifts are where the
# leader could pass, these where it does
NEAR_TERM = (0.0, 0.5)


@dataclass
class Shape:
    """How the formation stands: how far it is into the column, the leader's path behind, the vehicles' places."""

    share: float  # 0 nominal .. 1 column
    trail: np.ndarray  # (K, 3) the leader's path, oldest first, ending at its current point
    flown: float  # m of the trail the leader really flew (the rest extends its start backwards)
    places: np.ndarray  # (N,) each vehicle's place in the column, 0 at the front
    length: float  # m of trail kept at least: the column's length and a check step
    pace: float = 0.0  # share per second, signed
    displacement: float = 1.0  # m the vehicle that moves most moves between the shapes, fixed as a column forms

    @property
    def nominal(self) -> bool:
        """Standing nominal, not on its way into a column or out of it."""
        return self.share == 0.0 and self.pace == 0.0

    def moved_to(self, point: np.ndarray) -> Shape:
        """This shape with the leader at ``point`` (where a late cycle carried it on without a plan)."""
        if np.linalg.norm(point - self.trail[-1]) < 1e-9:
            return replace(self)
        return self.advanced(point[None], self.share, self.pace)

    def advanced(self, path: np.ndarray, share: float, pace: float) -> Shape:
        """The shape after the leader flew ``path`` (P, 3), at ``share`` and ``pace`` then; the trail as long as
        the column's."""
        steps = np.linalg.norm(np.diff(np.concatenate([self.trail[-1:], path]), axis=0), axis=1)
        shape = replace(self, share=share, pace=pace, trail=np.concatenate([self.trail, path]),
                        flown=self.flown + float(steps.sum()))
        first = max(int(np.searchsorted(-shape.arc(), -self.length, side="right")) - 1, 0)
        shape.trail = shape.trail[first:]
        return shape

    def at(self, arcs: np.ndarray) -> np.ndarray:
        """Trail points (..., 3) at arc positions ``arcs`` (...) from its end (negative: behind the leader)."""
        return np.stack([np.interp(arcs, -self.arc(), self.trail[:, k]) for k in range(3)], axis=-1)

    def arc(self) -> np.ndarray:
        """Distance (K,) of each trail point behind the current one."""
        steps = np.linalg.norm(np.diff(self.trail, axis=0), axis=1)
        return np.concatenate([np.cumsum(steps[::-1])[::-1], [0.0]])


def spacing(offsets: np.ndarray) -> float:
    """The column's spacing: the nominal formation's least distance between two vehicles."""
    if len(offsets) < 2:
        return 0.0
    gaps = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    return float(gaps[np.triu_indices(len(offsets), 1)].min())


def places(offsets: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Column places (N,): by offset along ``direction`` (front first), ties by index."""
    along = np.round(offsets @ direction, 6)
    order = np.lexsort((np.arange(len(offsets)), -along))
    out = np.empty(len(offsets), dtype=np.int64)
    out[order] = np.arange(len(offsets))
    return out


def start_shape(start: np.ndarray, direction: np.ndarray, offsets: np.ndarray) -> Shape:
    """The nominal formation at the start: a trail extending the start backwards as long as the column."""
    length = spacing(offsets) * (len(offsets) - 1) + CHECK_EVERY
    return Shape(0.0, np.stack([start - length * direction, start]), 0.0, places(offsets, direction), length)


def fits(scenario: Scenario, points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Whether the nominal formation keeps the safety distance plus the buffer at points (..., 3)."""
    if not scenario.obstacles and scenario.fence is None:
        return np.ones(points.shape[:-1], dtype=bool)
    return scenario.clearance(points[..., None, :] + offsets).min(axis=-1) >= scenario.safety_distance + BUFFER


def fits_ahead(scenario: Scenario, guide: Guide, leader: np.ndarray, offsets: np.ndarray) -> bool:
    """Whether the nominal formation fits the guide's way ``LOOKAHEAD`` m ahead, at each point somewhere across it
    within ``SHIFTS``: the shortest path hugs obstacles that the leader's repulsion keeps it off."""
    way = guide.path_from(leader, LOOKAHEAD, CHECK_EVERY)
    if len(way) < 2:
        return bool(fits(scenario, way, offsets).all())
    tangent = np.gradient(way, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    side = np.cross([0.0, 0.0, 1.0], tangent)
    flat = np.linalg.norm(side, axis=1) < 1e-6  # a vertical way: any horizontal side will do
    side[flat] = [1.0, 0.0, 0.0]
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    up = np.cross(tangent, side)
    shifted = way[:, None] + SHIFTS[:, :1] * side[:, None] + SHIFTS[:, 1:] * up[:, None]  # (P, S, 3)
    return bool(fits(scenario, shifted, offsets).any(axis=1).all())


def fits_behind(scenario: Scenario, shape: Shape, offsets: np.ndarray) -> bool:
    """Whether the nominal formation fits the trail the leader flew, as long as the column (where it restores)."""
    behind = min(shape.flown, spacing(offsets) * (len(offsets) - 1))
    return bool(fits(scenario, shape.at(-np.arange(0.0, behind + 1e-9, CHECK_EVERY)), offsets).all())


def shares_over(shape: Shape, narrow: bool, horizon: int, hold: bool = False) -> tuple[np.ndarray, float]:
    """The share at each step (H,) of the next horizon, towards the column where the way is narrow, else back, and
    its pace at the end: the fastest pace that still stops at the goal with the change allowed, in steps of ``DT``
    (module docstring). ``hold``: the formation is paused, and its shape brakes to a stop where it stands: no
    vehicle moves across to another shape while the leader holds."""
    top = RESHAPE_SPEED / shape.displacement  # share per second
    change = RESHAPE_ACCELERATION / shape.displacement * DT  # of the pace per step
    goal = shape.share if hold else 1.0 if narrow else 0.0
    share, pace = shape.share, shape.pace
    out = np.empty(horizon)
    for k in range(horizon):
        gap = goal - share
        stopping = change * (math.sqrt(0.25 + 2.0 * abs(gap) / (change * DT)) - 0.5)  # stops on the goal, per step
        pace += min(max(math.copysign(min(top, stopping), gap) - pace, -change), change)
        share += pace * DT
        if not 0.0 < share < 1.0:  # at a goal: at rest there
            share, pace = min(max(share, 0.0), 1.0), 0.0
        out[k] = share
    return out, pace


def bend_speed(shape: Shape, length: float, accel: float) -> float:
    """The fastest (m/s) the column may fly the trail's last ``length`` m: its sharpest bend turned at ``accel``
    (curvature between points ``BEND_STEP`` apart), at least ``BEND_MIN``. At the leader's speed of now the vehicles
    behind it take a bend that it took slowly: faster than they can turn, and they cut it."""
    at = np.arange(max(-shape.arc()[0], -length), 1e-9, BEND_STEP)
    if len(at) < 3:
        return np.inf
    tangent = np.diff(shape.at(at), axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    curvature = np.arccos(np.clip((tangent[:-1] * tangent[1:]).sum(axis=1), -1.0, 1.0)).max() / BEND_STEP
    return max(float(np.sqrt(accel / max(curvature, 1e-9))), BEND_MIN)


def column_points(shape: Shape, leader: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Points (C, H, N, 3) ``distances`` (N,) behind each leader point (C, H, 3) along trail and leader path.

    A point behind the trail's start continues the trail's first segment backwards."""
    c, h = leader.shape[:2]
    steps = np.linalg.norm(np.diff(leader, axis=1), axis=-1)
    own = np.concatenate([np.zeros((c, 1)), np.cumsum(steps, axis=1)], axis=1) + np.linalg.norm(
        leader[:, 0] - shape.trail[-1], axis=-1)[:, None]  # (C, H): arc along each path from the trail's end
    query = own[..., None] - distances  # (C, H, N): arc from the trail's end (negative: on the trail)
    out = np.empty((c, h, len(distances), 3))
    arc = -shape.arc()  # increasing, ending at 0
    on_trail = query <= 0.0
    q = np.maximum(query[on_trail], arc[0] - 1e3)
    first = shape.trail[1] - shape.trail[0]
    first = first / max(np.linalg.norm(first), 1e-9)
    before = np.minimum(q - arc[0], 0.0)[:, None] * first
    out[on_trail] = shape.at(q) + before
    rows, cols, slots = np.nonzero(~on_trail)
    if len(rows):  # on the candidate's own path: search each row's arc lengths, the rows kept apart by an offset
        span = own.max() + 1.0
        flat = (own + np.arange(c)[:, None] * span).ravel()
        target = query[rows, cols, slots] + rows * span
        hi = np.clip(np.searchsorted(flat, target), rows * h + 1, rows * h + h - 1)
        lo = hi - 1
        w = np.clip((target - flat[lo]) / np.maximum(flat[hi] - flat[lo], 1e-12), 0.0, 1.0)[:, None]
        path = leader.reshape(-1, 3)
        out[rows, cols, slots] = (1 - w) * path[lo] + w * path[hi]
    return out
