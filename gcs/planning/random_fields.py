"""Seeded random obstacle fields, for testing that the planner is not tuned to one map."""

from __future__ import annotations

import numpy as np

from gcs.core.scenario import Scenario, ScenarioError, parse_scenario

PAPER_OFFSETS = [[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [-2.0, -2.0, 0.0], [2.0, -2.0, 0.0]]


def random_field(seed: int, size: float = 120.0, cylinders: int = 10) -> Scenario:
    """A ``size`` x ``size`` m field of vertical cylinders between a start and a target near opposite corners.

    Cylinders (radius 3-7 m) are drawn until ``cylinders`` of them stand clear of the start
    and the target; the target's corner and height are random too. The map's floor is the
    ground the cylinders stand on, so that no way leads under them.
    """
    rng = np.random.default_rng(seed)
    start = [10.0, 10.0, 5.0]
    target = [float(size - rng.uniform(5, 20)), float(size - rng.uniform(5, 20)), float(rng.uniform(5, 25))]
    if rng.random() < 0.5:
        target[0], target[1] = target[1], target[0]
    obstacles = []
    while len(obstacles) < cylinders:
        centre, radius = rng.uniform(20, size - 20, 2), rng.uniform(3, 7)
        candidate = {"kind": "cylinder", "center": centre.tolist(), "radius": float(radius), "top": 40.0}
        for point in (start, target):
            if np.hypot(*(np.asarray(point[:2]) - centre)) < radius + 8:
                break
        else:
            obstacles.append(candidate)
    doc = {
        "name": f"random-{seed}", "map": {"min": [-10, -10, 0], "max": [size + 10, size + 10, 45]},
        "obstacles": obstacles,
        "formation": {"leader_start": start, "vehicles": paper_vehicles()},
        "target": target, "planner": {"time_limit": 90.0},
    }
    return generated(doc)


def paper_vehicles() -> list[dict]:
    """The paper's four-vehicle formation, types A and B alternating, as a scenario document lists it."""
    return [{"sysid": k + 1, "type": "quad_a" if k % 2 == 0 else "quad_b", "offset": o}
            for k, o in enumerate(PAPER_OFFSETS)]


def generated(doc: dict) -> Scenario:
    """A drawn scenario document, validated: one that violates a rule is a bug of the generator that drew it."""
    try:
        return parse_scenario(doc)
    except ScenarioError as exc:
        raise AssertionError(f"{doc['name']} is invalid: {exc}") from exc
