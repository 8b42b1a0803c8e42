"""The last checks of a cycle's plan: no vehicle's target point nearer an obstacle than the safety distance and a
margin, and no two nearer each other than ``APART`` of the formation's spacing.

The leader keeps its margin and a column flies the leader's own way, but where a formation turns into a column or
back, each point blends the two shapes, and the blend can cut a corner the leader passed round: on a door in gusty
wind a vehicle's planned point can come within the safety distance of the jamb, and the vehicle flies it. Such a point
is moved out along the clearance's gradient, smoothly: from ``SOFT`` farther out on, a clearance c becomes

    keep + SOFT exp((c - keep - SOFT) / SOFT),    keep = safety distance + MARGIN

(the same value and slope at keep + SOFT, never below keep), so that a point slides along the obstacle instead of
being stopped at it, which no vehicle follows. The vehicle's feed-forward follows the move (see the planner). A
point inside an obstacle has no gradient and stays where it is: the checks before this one keep the plan from
getting there.

Two vehicles' points come near each other where the column's trail folds back on itself (the leader stopped and
turned round: points 4 m apart along the trail lie side by side) or where the blend of the two shapes crosses two
vehicles' ways: 0.26 m apart in a forest, 0.9 m at a door. A pair nearer than the spacing is pushed apart along the
line between them, each by half, with the same smooth mapping (``keep`` = ``APART`` x spacing, ``SOFT`` the rest of
the spacing), so that the nominal formation is never moved.
"""

from __future__ import annotations

import numpy as np

from gcs.core.scenario import Scenario

MARGIN = 0.3  # m beyond the safety distance: about what a vehicle tracks its point within in the gusty wind (p95)
PROBE = 0.05  # m: the step of the central differences that give the clearance's gradient
SOFT = 0.5  # m: how far out the move starts
ROUNDS = 2  # moves: a point near two obstacles (a door's jamb and lintel) or two other vehicles needs a second
APART = 0.75  # of the formation's spacing: the least distance between two vehicles' points (1.5 m at a spacing of 2 m)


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
        out[near] = p + (_soft_floor(c, keep, SOFT) - c)[:, None] * gradient
    return out


def _soft_floor(gap: np.ndarray, keep: float, soft: float) -> np.ndarray:
    """What a distance ``gap`` below ``keep + soft`` becomes (module docstring): never below ``keep``, the same value
    and slope at ``keep + soft``."""
    return keep + soft * np.exp((gap - keep - soft) / soft)


def keep_apart(points: np.ndarray, spacing: float, offsets: np.ndarray) -> np.ndarray:
    """``points`` (..., N, 3), every pair nearer than ``spacing`` (m) pushed apart (module docstring); a pair on the
    same point parts along their nominal ``offsets`` (N, 3)."""
    out = np.array(points, dtype=np.float64)
    if out.shape[-2] < 2 or spacing <= 0.0:
        return out
    keep, soft = APART * spacing, (1.0 - APART) * spacing
    i, j = np.triu_indices(out.shape[-2], 1)
    fallback = offsets[j] - offsets[i]
    fallback = fallback / np.maximum(np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-12)
    for _ in range(ROUNDS):  # a point near two others moves by both pushes, and the second round sees what they did
        between = out[..., j, :] - out[..., i, :]
        gap = np.linalg.norm(between, axis=-1)
        near = gap < spacing
        if not near.any():
            break
        direction = np.where((gap > 1e-9)[..., None], between / np.maximum(gap, 1e-12)[..., None], fallback)
        push = np.where(near, _soft_floor(gap, keep, soft) - gap, 0.0)[..., None] * direction / 2
        moves = np.zeros_like(out)
        for k in range(len(i)):
            moves[..., i[k], :] -= push[..., k, :]
            moves[..., j[k], :] += push[..., k, :]
        out += moves
    return out
