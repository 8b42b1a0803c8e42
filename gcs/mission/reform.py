"""The formation after vehicles leave it in flight: the slots the others close up into, and the blend that takes
each of them from its old slot to its new one without a jump in its setpoints.

A formation given as a shape is made again for the vehicles left (same kind, spacing and heading) and its slots go
to them by the least total distance from where they stand (:func:`gcs.core.formation.assign_slots`, so that no two
ways cross); vehicles given by offset keep theirs, as no shape says where else they would go.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.core.formation import Formation, Shape, assign_slots

CLOSING_SPEED = 1.0  # m/s: the fastest a vehicle moves between its slots, on top of the formation's own flight
LEAST_CLOSING = 1.0  # s: the shortest blend, so that even a few centimetres of closing is no step


def closed(formation: Formation, keep: list[int], here: np.ndarray) -> Formation:
    """``formation`` with only its vehicles ``keep`` (indices, in that order); ``here`` (M, 3): where each of them
    stands, from the leader."""
    vehicles = [formation.vehicles[k] for k in keep]
    old = formation.shape
    if old is None:
        return formation.model_copy(update={"vehicles": vehicles})
    shape = Shape(kind=old.kind, spacing=old.spacing, heading_deg=old.heading_deg, types=[v.type for v in vehicles])
    slots = shape.offsets()
    offsets = slots[assign_slots(here, slots)]
    return formation.model_copy(update={"shape": shape, "vehicles": [
        v.model_copy(update={"offset": o.tolist()}) for v, o in zip(vehicles, offsets, strict=True)]})


@dataclass(frozen=True)
class Closing:
    """Each vehicle's way from its old slot to its new one, from ``start`` (s, the loop's clock) over ``duration``:
    ``delta`` (M, 3) the old slot less the new, eased out along a smoothstep (no step in position or velocity)."""

    start: float
    duration: float
    delta: np.ndarray

    @classmethod
    def of(cls, start: float, delta: np.ndarray) -> Closing:
        # a smoothstep's fastest point is 1.5 times its mean speed
        longest = float(np.linalg.norm(delta, axis=1).max(initial=0.0))
        return cls(start, max(LEAST_CLOSING, 1.5 * longest / CLOSING_SPEED), np.asarray(delta, dtype=np.float64))

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What to add (T, M, 3) to each vehicle's planned points, velocities and accelerations at ``times`` (T,)."""
        u = np.clip((np.asarray(times) - self.start) / self.duration, 0.0, 1.0)[:, None, None]
        inside = (u > 0.0) & (u < 1.0)
        left = 1.0 - u * u * (3.0 - 2.0 * u)
        rate = np.where(inside, -6.0 * u * (1.0 - u) / self.duration, 0.0)
        turn = np.where(inside, -(6.0 - 12.0 * u) / self.duration ** 2, 0.0)
        return left * self.delta, rate * self.delta, turn * self.delta
