"""Seeded maps by class, for telling where the planner stops being safe.

Each class is one kind of trouble, drawn from a seed: where, how big, which way round. The
formation is the paper's four vehicles (types A and B alternating), flying along +x from a
start at x = 10 to a target near the far end; the map is the ground the obstacles stand on.

- ``door``: a wall across the way with one door exactly as wide as the formation plus twice the
  safety distance, and as high above 2 m;
- ``window``: the same opening, square, with wall below and above it, off the straight line (an
  opening as high as the flat formation plus twice the safety distance, 4 m, no vehicle could pass
  without touching the safety distance: it is as high as it is wide);
- ``forest``: 25-35 cylinders (radius 1-3 m) between start and target;
- ``trap``: a U of walls facing the start, as deep as it is wide, the target behind it;
- ``start_near``: a cylinder whose side is 0.1-1.5 m beyond the safety distance from the formation's
  nearest vehicle at the start (nearer, a mission is refused);
- ``climb``: a box across the whole way, lower than the map's top: over it or nowhere;
- ``overhang``: a box across the whole way from the top down to 8-10 m above the floor: under it;
- ``corridor``: two long walls with a gap of the door's width plus 2-6 m, and a second pair after a
  12 m open stretch, offset sideways: the corridor bends once.
"""

from __future__ import annotations

import numpy as np

from gcs.core.scenario import Scenario
from gcs.planning.random_fields import PAPER_OFFSETS, generated, paper_vehicles

CLASSES = ("door", "window", "forest", "trap", "start_near", "climb", "overhang", "corridor")
SAFETY = 2.0  # m: the paper's safety distance
LENGTH, WIDTH, HEIGHT = 140.0, 60.0, 40.0  # m: the map


def _box(lo, hi) -> dict:
    return {"kind": "box", "min": [float(x) for x in lo], "max": [float(x) for x in hi]}


def _cylinder(x, y, radius, top=HEIGHT, bottom=0.0) -> dict:
    return {"kind": "cylinder", "center": [float(x), float(y)], "radius": float(radius), "bottom": float(bottom),
            "top": float(top)}


def opening() -> float:
    """The door's and the window's width (across the way, y): the formation's width plus twice the safety distance."""
    offsets = np.asarray(PAPER_OFFSETS)
    return float(offsets[:, 1].max() - offsets[:, 1].min() + 2 * SAFETY)


def _wall_with_hole(x: float, y0: float, y1: float, z0: float, z1: float, thickness: float = 2.0) -> list[dict]:
    """A wall across the map at ``x`` with a rectangular hole between y0..y1 and z0..z1."""
    end = x + thickness
    parts = [_box((x, 0.0, 0.0), (end, y0, HEIGHT)), _box((x, y1, 0.0), (end, WIDTH, HEIGHT))]
    if z0 > 0.0:
        parts.append(_box((x, y0, 0.0), (end, y1, z0)))
    if z1 < HEIGHT:
        parts.append(_box((x, y0, z1), (end, y1, HEIGHT)))
    return parts


def obstacles_of(kind: str, rng: np.random.Generator, start: np.ndarray) -> tuple[list[dict], list[float]]:
    """The obstacles of one map of class ``kind`` and its target."""
    door_width = door_height = opening()
    target = [LENGTH - rng.uniform(10, 20), rng.uniform(15, WIDTH - 15), rng.uniform(5, 20)]
    if kind == "door":
        y = rng.uniform(10, WIDTH - 10 - door_width)
        return _wall_with_hole(rng.uniform(50, 80), y, y + door_width, 0.0, 2.0 + door_height), target
    if kind == "window":
        y, z = rng.uniform(10, WIDTH - 10 - door_width), rng.uniform(6, 20)
        return _wall_with_hole(rng.uniform(50, 80), y, y + door_width, z, z + door_height), target
    if kind == "forest":
        trees = []
        count = int(rng.integers(25, 36))
        while len(trees) < count:
            x, y, r = rng.uniform(25, LENGTH - 25), rng.uniform(3, WIDTH - 3), rng.uniform(1, 3)
            if all(np.hypot(x - t["center"][0], y - t["center"][1]) > r + t["radius"] + 4.0 for t in trees):
                trees.append(_cylinder(x, y, r))
        return trees, target
    if kind == "trap":
        width = rng.uniform(16, 24)
        x, y = rng.uniform(50, 70), rng.uniform(15, WIDTH - 15 - width)
        back = _box((x + width, y, 0.0), (x + width + 2.0, y + width, HEIGHT))
        arms = [_box((x, y - 2.0, 0.0), (x + width + 2.0, y, HEIGHT)),
                _box((x, y + width, 0.0), (x + width + 2.0, y + width + 2.0, HEIGHT))]
        return [back, *arms], [target[0], y + width / 2, target[2]]
    if kind == "start_near":
        radius = rng.uniform(2, 5)
        side = rng.choice([-1.0, 1.0])
        nearest = start[1] + (max if side > 0 else min)(o[1] for o in PAPER_OFFSETS)
        gap = rng.uniform(SAFETY + 0.1, SAFETY + 1.5)  # from the nearest vehicle to the cylinder's side (a start
        # within the safety distance is refused as a mission)
        return [_cylinder(start[0] + rng.uniform(-2, 2), nearest + side * (gap + radius), radius)], target
    if kind == "climb":
        x, top = rng.uniform(50, 80), rng.uniform(15, 25)
        return [_box((x, 0.0, 0.0), (x + rng.uniform(4, 15), WIDTH, top))], [target[0], target[1],
                                                                              rng.uniform(3, 10)]
    if kind == "overhang":
        x, bottom = rng.uniform(50, 80), rng.uniform(4, 6) + 2 * SAFETY
        return [_box((x, 0.0, bottom), (x + rng.uniform(4, 15), WIDTH, HEIGHT))], [target[0], target[1],
                                                                                    rng.uniform(3, 6)]
    if kind == "corridor":
        gap, bend = door_width + rng.uniform(2, 6), rng.uniform(60, 90)
        y0, y1 = start[1] - gap / 2, rng.uniform(10, WIDTH - 10 - gap)
        turn = bend + 12.0  # an open stretch between the two legs, where the corridor bends
        walls = [_box((20.0, 0.0, 0.0), (bend, y0, HEIGHT)), _box((20.0, y0 + gap, 0.0), (bend, WIDTH, HEIGHT)),
                 _box((turn, 0.0, 0.0), (LENGTH - 20.0, y1, HEIGHT)),
                 _box((turn, y1 + gap, 0.0), (LENGTH - 20.0, WIDTH, HEIGHT))]
        return walls, [target[0], y1 + gap / 2, target[2]]
    raise ValueError(f"unknown map class {kind!r}: one of {', '.join(CLASSES)}")


def suite_map(kind: str, seed: int) -> Scenario:
    """Map ``seed`` of class ``kind``, validated."""
    rng = np.random.default_rng([CLASSES.index(kind), seed])
    start = np.array([10.0, rng.uniform(15, WIDTH - 15), rng.uniform(3, 10)])
    obstacles, target = obstacles_of(kind, rng, start)
    doc = {
        "name": f"{kind}-{seed}", "map": {"min": [0, 0, 0], "max": [LENGTH, WIDTH, HEIGHT]},
        "safety_distance": SAFETY, "obstacles": obstacles,
        "formation": {"leader_start": start.tolist(), "vehicles": paper_vehicles()},
        "target": [float(x) for x in target], "planner": {"time_limit": 120.0},
    }
    return generated(doc)
