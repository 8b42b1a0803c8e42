"""A bounded excitation: the references a calibration flight sends, drawn from a seed.

A vehicle is learned from how it answers what the planner asks of it: legs at stepped
speeds, turns flown at speed, climbs, descents and stops with hovers. The leader flies
straight legs between waypoints drawn in the operator's box, each with an acceleration-limited
speed profile (speeds at the corners chosen so that the turn, once smoothed, stays within the
acceleration budget), and the path is then smoothed twice by a moving average one
``smoothing`` wide. A moving average is a convex combination, so the smoothed path stays in
the box its waypoints were drawn in, and its speed, climb and descent rates stay under the
legs' limits; its acceleration is the legs' plus what smoothing a corner's change of velocity
adds (at most that change over ``smoothing``).

At every stop on the way the reference also steps: it jumps ``step`` m (horizontally; half
that vertically) towards the inside of the box, is held, and jumps back, with no feed-forward.
A vehicle that tracks smooth references well shows its feedback only slowly; the step is how
a response fit tells the position and velocity loops apart from the feed-forward (without steps
a fit to a calibration of PX4 SIH can put its velocity loop far too soft, and its 10 s rollouts on
missions then drift by metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.core.vehicle_types import VehicleType

DT = 1e-3  # s: the planner's plan is one point per ms
LEG_BLOCK = ("level", "level", "turn", "turn", "free", "climb", "descent")  # constant height, off the last heading,
# anywhere, up, down
SPEED_BLOCK = (0.25, 0.5, 0.75, 0.9)  # shares of a leg's speed limit, shuffled, each +-0.1 (climbs: 0.8 at least)
STOP_EVERY = 3  # the leader stops (and hovers a while) at one corner in this many


class ExcitationError(ValueError):
    """A box or limits no excitation fits in."""


@dataclass(frozen=True)
class Limits:
    """What the excitation may ask of every vehicle: m/s horizontally, up and down; m/s^2 in all."""

    speed: float
    climb: float
    descent: float
    acceleration: float

    @classmethod
    def of(cls, types: list[VehicleType], share: float = 0.8, speed: float | None = None) -> Limits:
        """``share`` of the slowest type's limits (its per-axis velocity limit taken as the speed), the speed at most
        ``speed``."""
        p = [t.position for t in types]
        top = min(x.max_velocity for x in p) * share
        return cls(min(top, speed or top), min(x.climb_rate for x in p) * share,
                   min(x.descent_rate for x in p) * share, min(x.max_acceleration for x in p) * share)


@dataclass(frozen=True)
class Excitation:
    """The leader's reference every ms: position, velocity, acceleration (T, 3), world ENU."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @property
    def duration(self) -> float:
        return len(self.position) * DT


@dataclass(frozen=True)
class Settings:
    duration: float = 120.0  # s of legs before the last one, to the end point
    seed: int = 0
    hover: tuple[float, float] = (0.5, 2.0)  # s of hover at a stop, drawn uniformly
    smoothing: float = 1.0  # s
    step: float = 2.0  # m of the reference's step at a stop on the way (half that vertically); 0: none
    step_hold: float = 2.0  # s the stepped reference is held, and then the stop's point again


def draw(start, end, low, high, limits: Limits, settings: Settings = Settings(), keep_off: float = 0.0,
         entry: float = 0.0) -> Excitation:
    """From ``start`` to ``end`` (both in the box ``low``..``high``, m, world ENU), stopping at ``end``; the path stays
    ``keep_off`` m from ``end`` until its last leg (the mission's arrival is judged there). The start may lie up to
    ``entry`` m outside the box on each axis (a take-off lower than planned): the path then flies into it first."""
    start, end, low, high = (np.asarray(x, dtype=np.float64) for x in (start, end, low, high))
    for name, point, slack in (("start", start, entry), ("end", end, 0.0)):
        if np.any(point < low - slack - 1e-9) or np.any(point > high + slack + 1e-9):
            raise ExcitationError(f"the excitation's {name} {np.round(point, 2).tolist()} lies outside its box "
                                  f"{low.tolist()}..{high.tolist()}")
    if np.any(high - low < 0) or np.prod(np.maximum(high - low, 0)[:2]) < 4.0:
        raise ExcitationError(f"the box {low.tolist()}..{high.tolist()} leaves the formation less than 2 x 2 m to "
                              "fly in")
    rng = np.random.default_rng(settings.seed)
    for _ in range(100):  # a path whose leg happens to pass the end point is drawn again
        points, speeds, stops = _legs(rng, start, end, low, high, limits, settings)
        raw, last_leg, rests = _sample(points, speeds, stops, limits, settings, rng)
        path = _smooth(raw, settings.smoothing)
        steps = [_step(path[k], low, high, settings.step, rng) for k in rests] if settings.step > 0 else []
        before = np.concatenate([path[:max(1, last_leg - round(settings.smoothing / DT))],  # smoothing blends legs
                                 np.reshape(steps, (-1, 3))])  # that far
        if keep_off <= 0 or np.linalg.norm(before - end, axis=1).min() > keep_off:
            break
    else:
        raise ExcitationError(f"no path in the box keeps {keep_off:g} m from the end point until its last leg: give a "
                              "larger box")
    velocity = np.gradient(path, DT, axis=0)
    acceleration = np.gradient(velocity, DT, axis=0)
    hold = round(settings.step_hold / DT)
    for k, stepped in reversed(list(zip(rests, steps, strict=True))):  # from the end: the indices stay valid
        block = np.concatenate([np.repeat(stepped[None], hold, axis=0), np.repeat(path[k][None], hold, axis=0)])
        still = np.zeros_like(block)  # no feed-forward while stepped
        path, velocity, acceleration = (np.concatenate([x[:k], values, x[k:]]) for x, values in
                                        ((path, block), (velocity, still), (acceleration, still)))
    return Excitation(path, velocity, acceleration)


def _step(point: np.ndarray, low: np.ndarray, high: np.ndarray, length: float, rng) -> np.ndarray:
    """Where the reference steps to from ``point``: ``length`` m at a random heading and half that up or down, each
    axis turned towards the inside of the box where it would leave it, and kept in it."""
    heading = rng.uniform(0, 2 * np.pi)
    d = np.array([length * np.cos(heading), length * np.sin(heading), rng.choice([-0.5, 0.5]) * length])
    d = np.where((point + d < low) | (point + d > high), -d, d)
    return np.clip(point + d, low, high)


def _legs(rng, start, end, low, high, limits: Limits, s: Settings):
    """Waypoints (K, 3), the cruise speed of each leg (K-1,), and where the leader stops (K,): legs are drawn until
    their estimated time passes ``s.duration``, then one more to ``end``. Kinds of leg and stops come in shuffled
    blocks, as do their speeds, so that even a short excitation has each of them."""
    points, speeds, elapsed, flown = [start], [], 0.0, []
    inside = np.clip(start, low, high)
    if np.any(inside != start):  # into the box first, at half the speed that leg allows
        points.append(inside)
        flown.append("entry")
        speeds.append(0.5 * _leg_speed(limits.speed, inside - start, limits))
    kinds, fractions = iter(()), iter(())
    stop = (np.mean(s.hover) + (2 * s.step_hold if s.step > 0 else 0.0)) / STOP_EVERY
    while elapsed < s.duration:
        kind = next(kinds, None)
        if kind is None:
            kinds = iter(rng.permutation(LEG_BLOCK))
            continue
        here = points[-1]
        there = rng.uniform(low, high)
        if kind == "level":
            there[2] = here[2]
        elif kind == "turn" and len(points) > 1:  # 20-60 degrees off the last leg's heading, flown through at speed
            last = here[:2] - points[-2][:2]
            heading = np.arctan2(last[1], last[0]) + rng.choice([-1, 1]) * np.radians(rng.uniform(20, 60))
            reach = rng.uniform(10.0, 30.0)
            there = np.clip(here + reach * np.array([np.cos(heading), np.sin(heading), 0.0]), low, high)
        elif kind in ("climb", "descent"):  # on the spot, into the quarter of the box's height furthest away
            there[:2] = here[:2]
            quarter = (high[2] - low[2]) / 4
            kind = "climb" if here[2] < (low[2] + high[2]) / 2 else "descent"
            there[2] = rng.uniform(high[2] - quarter, high[2]) if kind == "climb" else \
                rng.uniform(low[2], low[2] + quarter)
        length = float(np.linalg.norm(there - here))
        if length < 1.0:
            continue
        fraction = next(fractions, None)
        if fraction is None:
            fractions = iter(rng.permutation(SPEED_BLOCK) + rng.uniform(-0.1, 0.1, len(SPEED_BLOCK)))
            fraction = next(fractions)
        points.append(there)
        flown.append(kind)
        speeds.append((max(fraction, 0.8) if kind in ("climb", "descent") else fraction) *
                      _leg_speed(limits.speed, there - here, limits))
        elapsed += length / speeds[-1] + speeds[-1] / (0.5 * limits.acceleration) + stop  # cruise, some ramps, and
        # a share of a stop
    points.append(end)
    speeds.append(0.5 * _leg_speed(limits.speed, end - points[-2], limits))
    blocks = -(-len(points) // STOP_EVERY)
    stops = np.concatenate([rng.permutation(STOP_EVERY) == 0 for _ in range(blocks)])[:len(points)]
    stops[1:-1] &= np.array([*flown[1:], "end"]) != "turn"  # a turn is flown through
    stops[0] = stops[-1] = True
    return np.array(points), np.array(speeds), stops


def _leg_speed(speed: float, leg: np.ndarray, limits: Limits) -> float:
    """``speed`` along ``leg``, lowered so that it climbs or descends within the limits: the leg's own limit."""
    share = abs(leg[2]) / max(float(np.linalg.norm(leg)), 1e-9)
    rate = limits.climb if leg[2] > 0 else limits.descent
    return min(speed, rate / share) if share > 1e-9 else speed


def _sample(points, speeds, stops, limits: Limits, s: Settings, rng) -> tuple[np.ndarray, int, list[int]]:
    """The unsmoothed path every ms: each leg's speed profile (half the acceleration budget; the corners' smoothing
    may add the other half), a hover at each stop; where in it the last leg begins; and the middle of each stop on
    the way, a hover long enough that the smoothed path rests there (where its reference steps)."""
    legs = np.diff(points, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    directions = legs / lengths[:, None]
    accel = 0.5 * limits.acceleration
    corner = np.zeros(len(points))  # the speed through each waypoint
    for k in range(1, len(points) - 1):
        if not stops[k]:
            turn = np.linalg.norm(directions[k] - directions[k - 1])  # |change of velocity| per m/s of speed
            corner[k] = min(speeds[k - 1], speeds[k], accel * s.smoothing / max(turn, 1e-9))
    for k in range(1, len(points)):  # reachable from the corner before, and able to slow for the one after
        corner[k] = min(corner[k], np.sqrt(corner[k - 1] ** 2 + 2 * accel * lengths[k - 1]))
    for k in range(len(points) - 2, -1, -1):
        corner[k] = min(corner[k], np.sqrt(corner[k + 1] ** 2 + 2 * accel * lengths[k]))
    pieces = [np.repeat(points[:1], round(s.smoothing / DT), axis=0)]  # at rest at the start once smoothed
    rests = []
    for k, (d, length) in enumerate(zip(directions, lengths, strict=True)):
        last_leg = sum(map(len, pieces))
        along = _profile(corner[k], speeds[k], corner[k + 1], length, accel)
        pieces.append(points[k] + along[1:, None] * d)
        if stops[k + 1]:
            hover = rng.uniform(*s.hover)
            if s.step > 0 and k + 1 < len(points) - 1:  # two smoothing widths blend into the hover: rest beyond
                hover = max(hover, 2 * s.smoothing + 0.2)
                rests.append(sum(map(len, pieces)) + round(hover / DT) // 2)
            pieces.append(np.repeat(points[k + 1][None], round(hover / DT), axis=0))
    pieces.append(np.repeat(points[-1][None], round(s.smoothing / DT), axis=0))  # at rest once smoothed
    return np.concatenate(pieces), last_leg, rests


def _profile(v0: float, cruise: float, v1: float, length: float, accel: float) -> np.ndarray:
    """Distance along a leg every ms: from ``v0`` up to (at most) ``cruise``, then down to ``v1`` at ``length``."""
    top = min(max(cruise, v0, v1), np.sqrt((2 * accel * length + v0 ** 2 + v1 ** 2) / 2))
    up, down = (top ** 2 - v0 ** 2) / (2 * accel), (top ** 2 - v1 ** 2) / (2 * accel)
    cruise_time = max(0.0, (length - up - down) / max(top, 1e-9))
    t1, t2 = (top - v0) / accel, (top - v0) / accel + cruise_time
    total = t2 + (top - v1) / accel
    t = np.arange(0.0, total + DT, DT)
    t[-1] = total
    distance = np.where(t < t1, v0 * t + 0.5 * accel * t ** 2,
                        np.where(t < t2, up + top * (t - t1),
                                 up + top * cruise_time + top * (t - t2) - 0.5 * accel * (t - t2) ** 2))
    return np.clip(distance, 0.0, length)


def _smooth(path: np.ndarray, width: float) -> np.ndarray:
    """Two moving averages ``width`` s wide, the ends held: a convex combination of the path's own points."""
    n = max(1, round(width / DT))
    for _ in range(2):
        padded = np.concatenate([np.repeat(path[:1], n, axis=0), path, np.repeat(path[-1:], n, axis=0)])
        sums = np.cumsum(np.concatenate([np.zeros((1, 3)), padded]), axis=0)
        path = (sums[n:] - sums[:-n])[n // 2: n // 2 + len(path)] / n
    return path

