"""The planned track all of a mission's streams read: a hold point, or 100 ms segments on the wall clock.

Each planning cycle appends a segment of 100 points (1 ms apart) starting where the
previous one ends, on time even when it was planned late. Until a late segment arrives the
streams go on from the last planned point at its velocity, for at most ``stale_after``;
past that, or after :meth:`stop`, there is nothing current and the streams go quiet.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from gcs.vehicle.dynamics import DT

KEPT_SEGMENTS = 4


class Track:
    def __init__(self, vehicles: int, stale_after: float = 0.5):
        self.n = vehicles
        self.stale_after = stale_after
        self._hold: np.ndarray | None = None
        self._segments: deque = deque(maxlen=KEPT_SEGMENTS)  # (start time, targets, velocity, acceleration)
        self._stopped = False

    def hold(self, points: np.ndarray) -> None:
        """Stream these fixed world points (N, 3) until the first segment."""
        self._hold = np.asarray(points, dtype=np.float64).copy()
        self._segments.clear()

    def append(self, start: float, targets: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> None:
        self._segments.append((start, targets, velocity, acceleration))
        self._hold = None

    def stop(self) -> None:
        self._stopped = True

    @property
    def end(self) -> float | None:
        """When the last planned point is due (None before the first segment)."""
        if not self._segments:
            return None
        start, targets, _, _ = self._segments[-1]
        return start + len(targets) * DT

    @property
    def latest(self) -> np.ndarray | None:
        """Every vehicle's points (100, N, 3) of the last planned segment (None before the first)."""
        return self._segments[-1][1] if self._segments else None

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Every vehicle's (target, velocity, acceleration) (N, 3) each at time ``t``, or None."""
        if self._stopped:
            return None
        if self._hold is not None:
            z = np.zeros_like(self._hold)
            return self._hold, z, z
        if not self._segments:
            return None
        for start, targets, vel, acc in reversed(self._segments):
            if t >= start:
                k = int((t - start) / DT)
                if k < len(targets):
                    return targets[k], vel[k], acc[k]
                over = t - start - len(targets) * DT
                if over > self.stale_after:
                    return None
                return targets[-1] + vel[-1] * over, vel[-1], np.zeros_like(acc[-1])
        start, targets, vel, acc = self._segments[0]
        return targets[0], vel[0], acc[0]

    def source(self, i: int):
        """Vehicle ``i``'s stream source."""
        def one(t: float):
            point = self.sample(t)
            return None if point is None else (point[0][i], point[1][i], point[2][i])
        return one
