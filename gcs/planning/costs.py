"""The four planning costs (paper section 3.4) over a batch of predicted formation flights.

P (C, H, N, 3) are the positions predicted for C candidates at H samples of the horizon,
P° (C, H, N, 3) the target points the vehicles were given at those samples. Sums over
samples are scaled by ``ms_per_sample`` so that they stay the paper's per-millisecond sums
whatever the predictor's step.

    J1 = sum_i sum_j | rho(P_ij, P_i,j+1) - d_j |      formation keeping (cyclic pairs)
    J2 = sum_i sum_j rho(P_ij, P°_ij)                  tracking
    J3 = sum_i sum_j risk(P_ij)                        obstacle risk: sum over obstacle cells within d_0 of (d_0 - d)
    J4 = sum_j w_j                                     progress: the way from the last target point P°_Hj on

J4 departs from the paper, which measures rho(P_Hj, P_T,j) from the last *predicted*
position: over a 100 ms horizon the vehicles' inertia lets the slowest and the fastest
candidate end within centimetres of each other, so that J4 cannot reward progress and the
formation crawls (docs/planning.md gives the speeds). The target points the
candidate would fly show its progress directly. The planner passes the way w_j still to go
from there along the guide, which unlike the straight distance does not reward flying into
a pocket that faces the target.
"""

from __future__ import annotations

import numpy as np

from gcs.planning.gridmap import GridMap


def nominal_distances(offsets: np.ndarray) -> np.ndarray:
    """d_j: nominal distance between vehicle j and j + 1 (cyclic) (N,)."""
    return np.linalg.norm(offsets - np.roll(offsets, -1, axis=0), axis=-1)


def costs(predicted: np.ndarray, targets: np.ndarray, remaining: np.ndarray, offsets: np.ndarray,
          gridmap: GridMap, ms_per_sample: float, shaped: bool = False,
          weights: np.ndarray | None = None) -> np.ndarray:
    """[J1, J2, J3, J4] per candidate, (C, 4); ``remaining`` (C, N) is each vehicle's way to go from its last target.

    A ``shaped`` formation (reshaping where the way is narrow) keeps the distances d_j its target points have. Where
    the N vehicles are a sample of a fleet (gcs.planning.scoring), ``weights`` (N,) says how many vehicles each
    stands for in the sums J1 (by a pair's first vehicle) to J3."""
    w = np.ones(len(offsets)) if weights is None else np.asarray(weights, dtype=np.float64)
    d = np.linalg.norm(targets - np.roll(targets, -1, axis=2), axis=-1) if shaped else nominal_distances(offsets)
    pair = np.linalg.norm(predicted - np.roll(predicted, -1, axis=2), axis=-1)  # (C, H, N)
    j1 = (np.abs(pair - d) * w).sum(axis=(1, 2)) if len(offsets) > 1 else np.zeros(len(predicted))
    j2 = (np.linalg.norm(predicted - targets, axis=-1) * w).sum(axis=(1, 2))
    j3 = (gridmap.risk_at(predicted) * w).sum(axis=(1, 2))
    j4 = remaining.sum(axis=1)
    return np.stack([j1 * ms_per_sample, j2 * ms_per_sample, j3 * ms_per_sample, j4], axis=1)
