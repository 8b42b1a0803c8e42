"""The formation after vehicles leave it or join it in flight: the slots the vehicles then fly, the blend that takes
each of them from where its stream is to its new slot without a jump in its setpoints, and a newcomer's run-up from
a standstill into its moving slot.

A formation given as a shape is made again for the vehicles it has now (same kind, spacing and heading, one slot
each) and its slots go to them by the least total distance from where they stand
(:func:`gcs.core.formation.assign_slots`, so that no two ways cross); vehicles given by offset keep theirs (a
newcomer's given with it), as no shape says where else they would go.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.core.formation import Formation, FormationVehicle, Shape, assign_slots

CLOSING_SPEED = 1.0  # m/s: the fastest a vehicle moves between its slots, on top of the formation's own flight
LEAST_CLOSING = 1.0  # s: the shortest blend, so that even a few centimetres of closing is no step
# a newcomer's run-up: the most acceleration it asks (PX4's MPC_ACC_HOR is 3 m/s^2), its longest, and the fastest it
# moves across into its slot once it flies as fast as the formation
RUN_UP_ACCEL = 2.5
LONGEST_RUN_UP = 20.0
JOINING_SPEED = 2.0


def reformed(formation: Formation, vehicles: list[FormationVehicle], here: np.ndarray) -> Formation:
    """``formation`` flown by ``vehicles`` (those it keeps and those that join, in that order); ``here`` (M, 3):
    where each of them stands, from the leader."""
    old = formation.shape
    if old is None:
        return formation.model_copy(update={"vehicles": vehicles})
    shape = Shape(kind=old.kind, spacing=old.spacing, heading_deg=old.heading_deg, types=[v.type for v in vehicles])
    slots = shape.offsets()
    offsets = slots[assign_slots(here, slots)]
    return formation.model_copy(update={"shape": shape, "vehicles": [
        v.model_copy(update={"offset": o.tolist()}) for v, o in zip(vehicles, offsets, strict=True)]})


@dataclass(frozen=True)
class Blend:
    """M vehicles' ways onto their slots: from ``start`` (s, the loop's clock) over ``duration`` s, from ``delta``
    (M, 3) off the slot and ``delta_v`` (M, 3) faster than it to on it and as fast, along a cubic Hermite (no step in
    position or velocity; with no ``delta_v``, a smoothstep)."""

    start: float
    duration: float
    delta: np.ndarray
    delta_v: np.ndarray

    @classmethod
    def closing(cls, start: float, delta: np.ndarray) -> Blend:
        """Each vehicle ``delta`` (M, 3) off its new slot closing in at most CLOSING_SPEED, all in the same time."""
        delta = np.asarray(delta, dtype=np.float64)
        # a smoothstep's fastest point is 1.5 times its mean speed
        longest = float(np.linalg.norm(delta, axis=1).max(initial=0.0))
        return cls(start, max(LEAST_CLOSING, 1.5 * longest / CLOSING_SPEED), delta, np.zeros_like(delta))

    @property
    def end(self) -> float:
        return self.start + self.duration

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What to add (T, M, 3) to each vehicle's slot point, velocity and acceleration at ``times`` (T,)."""
        d = self.duration
        u = np.clip((np.asarray(times) - self.start) / d, 0.0, 1.0)[:, None, None]
        moving = u < 1.0
        step = self.delta_v * d  # the velocity part in the Hermite's unit time
        left = self.delta * (2 * u ** 3 - 3 * u ** 2 + 1) + step * (u ** 3 - 2 * u ** 2 + u)
        rate = np.where(moving, (self.delta * (6 * u ** 2 - 6 * u) + step * (3 * u ** 2 - 4 * u + 1)) / d, 0.0)
        turn = np.where(moving, (self.delta * (12 * u - 6) + step * (6 * u - 4)) / d ** 2, 0.0)
        return left, rate, turn


@dataclass(frozen=True)
class RunUp:
    """A hovering newcomer's way into a moving formation: first along the formation's way (it speeds up as the
    formation comes by, never flying against it), then across into its slot at JOINING_SPEED. Offsets from its slot,
    which moves with the formation."""

    along: Blend
    across: Blend

    @property
    def end(self) -> float:
        return self.across.end

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b = self.along.at(times), self.across.at(times)
        return a[0] + b[0], a[1] + b[1], a[2] + b[2]

    def path(self, samples: int = 200) -> np.ndarray:
        """(samples, 3): where it is from its slot over the whole run-up (the formation's frame)."""
        return self.at(np.linspace(self.along.start, self.end, samples))[0][:, 0]


def run_up(start: float, delta: np.ndarray, velocity: np.ndarray, max_velocity: float) -> RunUp | None:
    """The shortest run-up from ``delta`` (3,) off a slot moving at ``velocity`` (3,), standing still, within
    RUN_UP_ACCEL and ``max_velocity`` on every axis and never flying against the formation's way; None if none of at
    most LONGEST_RUN_UP s would do (the formation is too far away, or already past)."""
    delta, velocity = np.asarray(delta, dtype=np.float64), np.asarray(velocity, dtype=np.float64)
    speed = float(np.linalg.norm(velocity))
    way = velocity / speed if speed > 1e-6 else np.zeros(3)
    ahead = float(delta @ way)
    side = delta - ahead * way
    across = float(np.linalg.norm(side))
    side_time = max(LEAST_CLOSING, 1.5 * across / JOINING_SPEED)
    durations = np.arange(LEAST_CLOSING, LONGEST_RUN_UP + 1e-9, 0.1)
    if speed > 1e-6 and LEAST_CLOSING <= 3 * ahead / speed <= LONGEST_RUN_UP:
        # the one run-up never faster than the formation: it speeds up as s(2u - u^2), meeting its slot at s
        durations = np.sort(np.append(durations, 3 * ahead / speed))
    u = np.linspace(0.0, 1.0, 101)[None, :]
    t = durations[:, None]
    # along the way: its own speed s(4u - 3u^2) - 6 ahead u(1 - u)/T, from standing to the formation's at T
    own = speed * (4 * u - 3 * u ** 2) - 6 * ahead * u * (1 - u) / t
    accel = (speed * (4 - 6 * u) - 6 * ahead * (1 - 2 * u) / t) / t
    axis = np.abs(way).max(initial=0.0)  # the along part's share of the most loaded axis
    fits = ((own >= -1e-9) & (own * axis <= max_velocity + 1e-9) & (np.abs(accel) <= RUN_UP_ACCEL)).all(axis=1)
    if not fits.any():
        return None
    along_time = float(durations[np.argmax(fits)])
    return RunUp(Blend(start, along_time, (ahead * way)[None], -velocity[None]),
                 Blend(start + along_time, side_time, side[None], np.zeros((1, 3))))
