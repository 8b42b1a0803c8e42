"""Flight metrics over recorded trajectories: tracking error and formation keeping.

Arrays carry time first and vehicles second: positions (T, N, 3).
"""

from __future__ import annotations

import numpy as np

FORMATION_TOLERANCE = 0.5  # m, the paper's formation-stability band (paper section 4.2)


def tracking_error(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(T, N) distance from each vehicle to its target point."""
    return np.linalg.norm(pos - target, axis=-1)


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """All vehicle pairs i < j."""
    return np.triu_indices(n, k=1)


def pairwise_distance_error(pos: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(T, n_pairs) |d_ij(t) - d_ij nominal| for every pair i < j (pair_indices order)."""
    i, j = pair_indices(pos.shape[1])
    actual = np.linalg.norm(pos[:, i] - pos[:, j], axis=-1)
    nominal = np.linalg.norm(offsets[i] - offsets[j], axis=-1)
    return np.abs(actual - nominal)


def formation_summary(pos: np.ndarray, offsets: np.ndarray, tolerance: float = FORMATION_TOLERANCE) -> dict:
    """Formation keeping: worst and RMS pair error, share of steps with every pair in the band.

    ``paper_stability`` is the paper's Table 6 measure: the share of steps in which the pair
    (vehicle 0, vehicle 1) is within the band.
    """
    if pos.shape[1] < 2:
        return {}
    err = pairwise_distance_error(pos, offsets)
    return {
        "max_pair_error_m": float(err.max()),
        "rms_pair_error_m": float(np.sqrt(np.mean(err**2))),
        "all_pairs_within_tolerance": float(np.mean(err.max(axis=1) <= tolerance)),
        "paper_stability": float(np.mean(err[:, 0] <= tolerance)),
        "tolerance_m": tolerance,
    }
