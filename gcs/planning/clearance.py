"""The last check of a cycle's plan: no vehicle's target point nearer an obstacle than the safety distance and a
margin (:mod:`gcs.planning.separation` keeps the vehicles apart from each other).

The leader keeps its margin and a column flies the leader's own way, but where a formation turns into a column or
back, each point blends the two shapes, and the blend can cut a corner the leader passed round: on a door in gusty
wind a vehicle's planned point can come within the safety distance of the jamb, and the vehicle flies it. Such a point
is moved out along the clearance's gradient, smoothly: from ``SOFT`` farther out on, a clearance c becomes

    keep + SOFT exp((c - keep - SOFT) / SOFT),    keep = safety distance + MARGIN

(the same value and slope at keep + SOFT, never below keep), so that a point slides along the obstacle instead of
being stopped at it, which no vehicle follows. The vehicle's feed-forward follows the move (see the planner). A
point inside an obstacle has no gradient and stays where it is: the checks before this one keep the plan from
getting there.
"""

from __future__ import annotations

import numpy as np

from gcs.core.scenario import Scenario

MARGIN = 0.3  # m beyond the safety distance: about what a vehicle tracks its point within in the gusty wind (p95)
PROBE = 0.05  # m: the step of the central differences that give the clearance's gradient
SOFT = 0.5  # m: how far out the move starts
ROUNDS = 2  # moves: a point near two obstacles (a door's jamb and lintel) needs a second


def keep_clear(scenario: Scenario, points: np.ndarray) -> np.ndarray:
    """``points`` (..., 3), with those nearer an obstacle than the safety distance, ``MARGIN`` and ``SOFT`` moved
    out (module docstring)."""
    keep = scenario.safety_distance + MARGIN
    out = np.array(points, dtype=np.float64)
    for _ in range(ROUNDS):
        gap = scenario.clearance(out)
        near = (gap < keep + SOFT) & (gap > 0.0)
        if not near.any():
            break
        p = out[near]
        steps = PROBE * np.eye(3)
        gradient = np.stack([scenario.clearance(p + e) - scenario.clearance(p - e) for e in steps], axis=-1)
        gradient /= np.maximum(np.linalg.norm(gradient, axis=-1, keepdims=True), 1e-12)
        c = gap[near]
        out[near] = p + (soft_floor(c, keep, SOFT) - c)[:, None] * gradient
    return out


def soft_floor(gap: np.ndarray, keep: float, soft: float) -> np.ndarray:
    """What a distance ``gap`` below ``keep + soft`` becomes (module docstring): never below ``keep``, the same value
    and slope at ``keep + soft``."""
    return keep + soft * np.exp((gap - keep - soft) / soft)
