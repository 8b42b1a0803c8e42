"""What a vehicle's flight costs its battery, in % of a full one: the unit PX4 reports the charge in (SYS_STATUS and
BATTERY_STATUS ``battery_remaining``).

A multirotor spends its charge by the second it holds itself up, so the model has two terms: % per metre flown on
(at the speed a mission flies, which the seconds of that flight are folded into) and % per second in the air
without flying on (hovering, climbing, descending). A vehicle type carries a default
(:class:`gcs.core.vehicle_types.BatteryUse`); a vehicle's own figures are learned from its logs
(:mod:`gcs.logs.battery`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Energy:
    """One vehicle's battery use and where the figures come from (its type's default, or its logs)."""

    per_metre: float  # % of a full battery per metre flown horizontally
    per_second: float  # % per second aloft without flying on
    source: str  # e.g. "the quad_a default", "learned from 3 flights"

    def __post_init__(self):
        if not (math.isfinite(self.per_metre) and math.isfinite(self.per_second)
                and self.per_metre >= 0 and self.per_second >= 0):
            raise ValueError(f"battery use must be finite and not negative, got {self.per_metre} %/m and "
                             f"{self.per_second} %/s")

    def need(self, metres: float, seconds: float) -> float:
        """% of a full battery that ``metres`` flown on and ``seconds`` aloft without flying on take."""
        return self.per_metre * metres + self.per_second * seconds


@dataclass(frozen=True)
class Return:
    """How PX4's RTL flies a vehicle home: up to ``altitude`` m above home (if lower), straight home at that
    height, down to land; ``climb`` and ``descent`` its vertical speeds (m/s)."""

    altitude: float  # RTL_RETURN_ALT
    climb: float
    descent: float

    def way(self, here: np.ndarray, home: np.ndarray) -> tuple[float, float]:
        """(metres flown on, seconds climbing and descending) from ``here`` to land at ``home`` (world ENU, m)."""
        height = float(here[2] - home[2])
        top = max(height, self.altitude)
        return float(np.linalg.norm(here[:2] - home[:2])), (top - height) / self.climb + top / self.descent
