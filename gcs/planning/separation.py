"""Keeping vehicles apart where they will be, not only where they are told to be.

Two vehicles' planned points can stay apart while the vehicles close on each other: each lags or drifts off its
point (in a forest in light wind two vehicles came 0.38 m apart with their points 1.5 m apart). So the last check of
a cycle's plan holds every pair apart by two rules, sample by sample over the horizon, and moves both planned points
apart, each by half of what the pair lacks by the stricter of the two, along the line between them:

- its predicted positions never nearer than its separation minimum (the larger of the two vehicles' sizes plus the
  scenario's ``separation_margin``), pushed from ``SOFT`` beyond it on;
- its planned points never nearer than that minimum or ``APART`` of the formation's spacing (its least nominal
  distance), whichever is more, pushed from the spacing on: a formation turning into a column crosses two vehicles'
  ways, and the points must part before the vehicles, which follow a few tenths of a metre off, come near.

Each push is smooth, as :mod:`gcs.planning.clearance`'s is (:class:`Rule`), so that a formation flown as planned is
never moved, and the moves run linearly between the samples, so that the vehicles' feed-forward parts them as they
close. Only pairs that can come that near within the horizon are measured: a k-d tree gives them (neighbour lists,
O(N k) rather than all N^2 / 2 pairs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from gcs.planning.clearance import soft_floor

ROUNDS = 2  # a vehicle between two others needs the second push to see what the first did
# of the formation's spacing, what a pair is held apart at the least where that is more than its minimum: a vehicle
# tracks its point to a few tenths of a metre where a formation turns into a column, and a door's column held at
# the minimum alone brought two vehicles to 1.09 m, below it (at 0.75 of the spacing: 1.71 m)
APART = 0.75
SOFT = 0.5  # m beyond its minimum where a pair's predicted positions start to push, at most


@dataclass(frozen=True)
class Rule:
    """How a pair is held apart: a gap g below ``start`` becomes keep + soft exp((g - start) / soft), soft the
    band between ``keep`` and ``start``: never below keep, the same value and slope at start."""

    keep: np.ndarray
    start: np.ndarray

    def push(self, gap: np.ndarray) -> np.ndarray:
        """How much farther apart (m) a pair at ``gap`` must be."""
        soft = np.maximum(self.start - self.keep, 1e-3)
        return np.where(gap < self.start, soft_floor(gap, self.keep, soft) - gap, 0.0)


def sizes(types) -> np.ndarray:
    """(N,) each vehicle's size, m: its propellers' span tip to tip (twice :attr:`VehicleType.reach`)."""
    return np.array([2.0 * t.reach for t in types])


def minimum(size: np.ndarray, margin: float, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The separation minimum of pairs (i, j): the larger of the two sizes plus ``margin``."""
    return np.maximum(size[i], size[j]) + margin


def along(move: np.ndarray, at: np.ndarray, steps: int) -> np.ndarray:
    """Moves (S, N, 3) at the planned steps ``at`` (S,), as moves of every one of ``steps`` steps: linear between
    them, held before the first and after the last, so that the points' feed-forward follows them smoothly."""
    h = np.arange(steps)
    k = np.clip(np.searchsorted(at, h) - 1, 0, len(at) - 1)
    nxt = np.minimum(k + 1, len(at) - 1)
    span = np.maximum(at[nxt] - at[k], 1)
    u = np.clip((h - at[k]) / span, 0.0, 1.0)[:, None, None]
    return (1.0 - u) * move[k] + u * move[nxt]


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
                   offsets: np.ndarray, spacing: float) -> np.ndarray:
    """``targets`` (H, N, 3), moved where they or the ``predicted`` (S, N, 3) positions come nearer than the pairs'
    separation minimum (module docstring); ``size`` (N,) from :func:`sizes`, ``offsets`` (N, 3) the nominal
    formation, ``spacing`` (m) its least distance between two vehicles."""
    out = np.array(targets, dtype=np.float64)
    n = out.shape[1]
    if n < 2:
        return out
    predicted = np.array(predicted, dtype=np.float64)
    samples = len(predicted)
    stride = max(1, len(out) // max(samples, 1))
    at = np.arange(samples) * stride + stride - 1  # the planned step of each predicted sample
    i, j = near_pairs(np.concatenate([predicted, out[at]]), max(spacing, float(size.max()) + margin))
    if not len(i):
        return out
    least = minimum(size, margin, i, j)
    planned = Rule(np.maximum(least, APART * spacing), spacing)  # the planned points: apart from the spacing on
    expected = Rule(least, np.minimum(least + SOFT, spacing))  # the predicted positions: near their minimum
    nominal = np.linalg.norm(offsets[j] - offsets[i], axis=-1)
    fallback = (offsets[j] - offsets[i]) / np.maximum(nominal, 1e-12)[:, None]
    for _ in range(ROUNDS):
        push = np.zeros((samples, len(i), 3))
        for points, rule in ((predicted, expected), (out[at], planned)):
            between = points[:, j] - points[:, i]  # (S, P, 3)
            gap = np.linalg.norm(between, axis=-1)
            direction = np.where((gap > 1e-9)[..., None], between / np.maximum(gap, 1e-12)[..., None], fallback)
            wanted = rule.push(gap)[..., None] * direction / 2
            larger = np.linalg.norm(wanted, axis=-1) > np.linalg.norm(push, axis=-1)
            push = np.where(larger[..., None], wanted, push)
        if not push.any():
            break
        move = np.zeros((samples, n, 3))
        np.add.at(move, (slice(None), i), -push)
        np.add.at(move, (slice(None), j), push)
        out += along(move, at, len(out))
        predicted += move  # to first order the vehicle follows its moved point
    return out
