"""Keeping vehicles apart where they will be, not where they are told to be.

Two vehicles' planned points can stay apart while the vehicles close on each other: each lags or drifts off its
point (in a forest in light wind two vehicles came 0.38 m apart with their points 1.5 m apart). So the last check of
a cycle's plan measures each pair at the positions the predictor expects over the horizon, and where a pair comes
nearer than its separation minimum (the larger of the two vehicles' sizes plus the scenario's
``separation_margin``), both planned points move apart, each by half of what the pair lacks, along the line between
the predicted positions. The move is smooth, as :mod:`gcs.planning.clearance`'s is: from ``soft`` farther out on, a
predicted gap g becomes ``keep + soft exp((g - keep - soft) / soft)``, never below ``keep``, with ``soft`` no more
than the pair's nominal distance beyond its minimum, so that a formation flown as planned is never moved. The
points of the whole horizon move together, by what the pair lacks where it comes nearest.

Only pairs that can come that near within the horizon are measured: a k-d tree over the predicted positions gives
them (neighbour lists, O(N k) rather than all N^2 / 2 pairs).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from gcs.planning.clearance import soft_floor

SOFT = 0.5  # m: how far beyond its minimum a pair starts to be pushed, at most
ROUNDS = 2  # a vehicle between two others needs the second push to see what the first did


def sizes(types) -> np.ndarray:
    """(N,) each vehicle's size, m: its propellers' span tip to tip (twice :attr:`VehicleType.reach`)."""
    return np.array([2.0 * t.reach for t in types])


def minimum(size: np.ndarray, margin: float, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The separation minimum of pairs (i, j): the larger of the two sizes plus ``margin``."""
    return np.maximum(size[i], size[j]) + margin


def near_pairs(points: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs i < j of vehicles (points (S, N, 3): their positions over the horizon) that come within ``reach`` (m)
    of each other at some sample: the pairs within reach plus the farthest either moves, at the horizon's middle."""
    middle = points[len(points) // 2]
    moves = float(np.linalg.norm(points - middle, axis=-1).max()) if points.size else 0.0
    pairs = cKDTree(middle).query_pairs(reach + 2.0 * moves, output_type="ndarray")
    if not len(pairs):
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    return pairs[:, 0], pairs[:, 1]


def keep_separated(targets: np.ndarray, predicted: np.ndarray, size: np.ndarray, margin: float,
                   offsets: np.ndarray) -> np.ndarray:
    """``targets`` (H, N, 3), moved where ``predicted`` (S, N, 3) positions come nearer than the pairs' separation
    minimum (module docstring); ``size`` (N,) from :func:`sizes`, ``offsets`` (N, 3) the nominal formation."""
    out = np.array(targets, dtype=np.float64)
    n = out.shape[1]
    if n < 2:
        return out
    predicted = np.array(predicted, dtype=np.float64)
    i, j = near_pairs(predicted, float(size.max()) + margin + SOFT)
    if not len(i):
        return out
    keep = minimum(size, margin, i, j)
    nominal = np.linalg.norm(offsets[j] - offsets[i], axis=-1)
    soft = np.clip(nominal - keep, 1e-3, SOFT)
    fallback = (offsets[j] - offsets[i]) / np.maximum(nominal, 1e-12)[:, None]
    for _ in range(ROUNDS):
        between = predicted[:, j] - predicted[:, i]  # (S, P, 3)
        gap = np.linalg.norm(between, axis=-1)
        closest = gap.argmin(axis=0)  # each pair is judged where it comes nearest
        pick = np.arange(len(i))
        gap, between = gap[closest, pick], between[closest, pick]
        near = gap < keep + soft
        if not near.any():
            break
        direction = np.where((gap > 1e-9)[:, None], between / np.maximum(gap, 1e-12)[:, None], fallback)
        push = np.where(near, soft_floor(gap, keep, soft) - gap, 0.0)[:, None] * direction / 2
        move = np.zeros((n, 3))
        np.add.at(move, i, -push)
        np.add.at(move, j, push)
        out += move
        predicted += move  # to first order the vehicle follows its moved point
    return out
