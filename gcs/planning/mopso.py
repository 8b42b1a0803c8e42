"""Multi-objective particle swarm optimisation (paper section 3.5, Algorithm 1).

Minimises M objectives over a box. Pareto dominance; a personal best is replaced when the
new position dominates it and chosen at random when neither dominates; an external archive
keeps the non-dominated positions found, trimmed by crowding distance (objectives
normalised by their ranges); each particle's global guide is the archive member with the
largest crowding distance (ties, such as the two ends of the front, broken at random).
The whole swarm is evaluated in one call per iteration. ``warm_start`` seeds the swarm
with the previous cycle's archive, so consecutive planning cycles continue the search.
Positions move in the unit cube and are mapped onto the box for evaluation. A ``deadline``
makes the search anytime: it stops before an iteration that would end past it (judged by
the last evaluation's time), with the archive found so far.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs.core.scenario import MopsoSettings


def dominates(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a (..., M) Pareto-dominates b (..., M): no worse in every objective and better in one."""
    return np.all(a <= b, axis=-1) & np.any(a < b, axis=-1)


def non_dominated(f: np.ndarray) -> np.ndarray:
    """Mask of the rows of f (K, M) that no other row dominates (duplicates all kept)."""
    return ~dominates(f[None, :, :], f[:, None, :]).any(axis=1)


def crowding_distance(f: np.ndarray) -> np.ndarray:
    """Crowding distance of each row of f (K, M), objectives normalised by their ranges; ends get inf."""
    k, m = f.shape
    if k <= 2:
        return np.full(k, np.inf)
    distance = np.zeros(k)
    for j in range(m):
        order = np.argsort(f[:, j], kind="stable")
        span = f[order[-1], j] - f[order[0], j]
        distance[order[[0, -1]]] = np.inf
        if span > 0:
            distance[order[1:-1]] += (f[order[2:], j] - f[order[:-2], j]) / span
    return distance


@dataclass
class Archive:
    """Non-dominated positions (K, D), in the problem's units, and their objectives (K, M)."""

    x: np.ndarray
    f: np.ndarray
    iterations: int = 0  # swarm updates run: fewer than asked where a deadline stopped the search


def _trim(x: np.ndarray, f: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    keep = non_dominated(f)
    x, f = x[keep], f[keep]
    _, unique = np.unique(np.round(x, 12), axis=0, return_index=True)
    x, f = x[np.sort(unique)], f[np.sort(unique)]
    while len(x) > size:  # drop the most crowded one at a time, re-measuring after each
        worst = int(np.argmin(crowding_distance(f)))
        x, f = np.delete(x, worst, axis=0), np.delete(f, worst, axis=0)
    return x, f


def mopso(evaluate: Callable[[np.ndarray], np.ndarray], low, high, settings: MopsoSettings,
          rng: np.random.Generator, warm_start: Archive | None = None, deadline: float | None = None) -> Archive:
    """Run the swarm; ``evaluate`` maps positions (P, D) to objectives (P, M); ``deadline`` on
    :func:`time.perf_counter`'s clock, None for the full search."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    span = high - low
    p, d = settings.particles, len(low)

    def to_box(u):
        return low + u * span

    u = rng.random((p, d))
    if warm_start is not None and len(warm_start.x):
        seeds = (np.asarray(warm_start.x) - low) / span
        take = min(len(seeds), p // 2)
        u[:take] = np.clip(seeds[rng.permutation(len(seeds))[:take]], 0.0, 1.0)
    velocity = np.zeros((p, d))
    began = time.perf_counter()
    f = evaluate(to_box(u))
    spent = time.perf_counter() - began
    best_u, best_f = u.copy(), f.copy()
    arch_u, arch_f = _trim(u, f, settings.archive)
    done = 0
    for _ in range(settings.iterations):
        if deadline is not None and time.perf_counter() + spent > deadline:
            break
        crowd = crowding_distance(arch_f)
        top = np.flatnonzero(crowd == crowd.max())
        guide = arch_u[rng.choice(top, size=p)]
        r1, r2 = rng.random((p, d)), rng.random((p, d))
        velocity = (settings.inertia * velocity + settings.cognitive * r1 * (best_u - u)
                    + settings.social * r2 * (guide - u))
        u = u + velocity
        outside = (u < 0) | (u > 1)
        velocity[outside] *= -0.5  # bounce off the walls of the box
        u = np.clip(u, 0.0, 1.0)
        began = time.perf_counter()
        f = evaluate(to_box(u))
        spent = time.perf_counter() - began
        new_wins = dominates(f, best_f)
        old_wins = dominates(best_f, f)
        coin = rng.random(p) < 0.5
        replace = new_wins | (~old_wins & coin)
        best_u[replace], best_f[replace] = u[replace], f[replace]
        arch_u, arch_f = _trim(np.concatenate([arch_u, u]), np.concatenate([arch_f, f]), settings.archive)
        done += 1
    return Archive(to_box(arch_u), arch_f, done)


def final_pick(archive: Archive, speed: float, deviation: float) -> int:
    """Index of the archive member to fly (paper eq. 28), on the raw sums as the paper adds them.

    J = J1 + J3 + J4 when the formation is slow (v < 5 m/s) or tracks well (deviation < 1 m),
    otherwise J1 + J2 + J3. (Scaling each objective by its range over the archive instead
    would make tiny differences in J1 outweigh progress, and the formation would crawl.)
    """
    weights = np.array([1, 0, 1, 1] if speed < 5.0 or deviation < 1.0 else [1, 1, 1, 0], dtype=np.float64)
    return int(np.argmin(archive.f @ weights))
