"""What the wind leaves the plan: each vehicle's disturbance, read from its own telemetry, and the acceleration budget
it holds against it with.

A vehicle's controller spends part of its acceleration budget holding against the wind; a plan that asks for the
whole of the rest leaves it none, and it falls behind wherever the two add up: braking with the wind behind it or
turning against it (in the gusty wind file a heavy vehicle of the paper mission would fall behind its point braking
at the first cylinder, and the formation lose stability; planned within the budget it keeps its point: docs/planning.md
and tests/test_wind.py). The disturbance
is what the vehicle's tilt does not explain of how it accelerates, over the last half second:

    d = dv/dt - T z_b + drag v,    T = (g + dv_z/dt) / z_b,z

(z_b the body's up axis in the world from roll, pitch and yaw; the drag the plan's envelope already counts is added
back, so that only the wind is left), horizontal only: a vertical gust changes the thrust, not the tilt. It needs
nothing but the position, velocity and attitude every vehicle reports, PX4 or simulated. The leader then plans in
each vehicle's budget beside its wind (:class:`~gcs.planning.apf.Envelope`): the tilt limit in any direction, and
where this project's sliding-mode controller flies it its per-axis limit. A change the wind leaves no room for is
cut, braking kept before turning, and every stop is planned with the deceleration the wind leaves along the way in
the strongest of the gusts each vehicle met over the last ``GUST_WINDOW`` cycles: a stop takes seconds, and one
planned with the wind of the moment is one the next gust may leave no room for. With the wind behind it a vehicle
brakes with its budget less the wind, against it with more. A disturbance is
never taken as larger than leaves ``MIN_SHARE`` of the scenario's acceleration limit, so that a wind stronger than
the budget slows the plan without freezing it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gcs.core.frames import up_axis
from gcs.core.vehicle_types import GRAVITY, VehicleType
from gcs.planning.apf import THRUST_SHARE

WINDOW = 5  # cycles (0.5 s) over which the acceleration is measured: a gust of the wind file lasts about 0.8 s
GUST_WINDOW = 30  # cycles (3 s) of disturbances the stops are planned against: about as long as a stop from 8 m/s
MIN_SHARE = 0.3  # of the scenario's acceleration limit, the least a plan keeps whatever the wind


@dataclass(frozen=True)
class WindEstimate:
    """The vehicles' last ``WINDOW`` + 1 reported states, one per cycle, and when they were taken (s); their drag per
    m/s (N, 3), which the plan's envelope already counts; and the disturbances estimated over the last
    ``GUST_WINDOW`` cycles (M, N, 3), newest last."""

    times: np.ndarray  # (K,)
    states: np.ndarray  # (K, N, 12)
    drag: np.ndarray  # (N, 3)
    seen: np.ndarray  # (M, N, 3)

    @classmethod
    def start(cls, states: np.ndarray, drag: np.ndarray) -> WindEstimate:
        return cls(np.zeros(1), states[None].copy(), drag, np.zeros((1,) + states.shape[:1] + (3,)))

    def updated(self, states: np.ndarray, elapsed: float) -> WindEstimate:
        """With the states ``elapsed`` s after the last ones."""
        times = np.append(self.times, self.times[-1] + elapsed)[-(WINDOW + 1):]
        estimate = replace(self, times=times, states=np.concatenate([self.states, states[None]])[-(WINDOW + 1):])
        return replace(estimate, seen=np.concatenate([self.seen, estimate._measured()[None]])[-GUST_WINDOW:])

    @property
    def disturbance(self) -> np.ndarray:
        """Each vehicle's horizontal disturbance (N, 3) in m/s^2 (z is 0) now; zero until two states are known."""
        return self.seen[-1]

    def _measured(self) -> np.ndarray:
        """The disturbance (N, 3) over the states held (module docstring)."""
        span = self.times[-1] - self.times[0]
        velocity = self.states[..., 3:6]
        accel = (velocity[-1] - velocity[0]) / span
        up = up_axis(self.states[..., 6:9])
        thrust = (GRAVITY + accel[:, 2]) / np.maximum(up[..., 2], 0.1) * up[..., :2].transpose(2, 0, 1)  # (2, K, N)
        d = accel[:, :2] - thrust.mean(axis=1).T + self.drag[:, :2] * velocity[..., :2].mean(axis=0)
        return np.concatenate([d, np.zeros((len(d), 1))], axis=1)


def budget(vehicle_type: VehicleType) -> tuple[float, float]:
    """The horizontal acceleration (m/s^2) a vehicle's controller can command: what its tilt limit gives in any
    direction, and where this project's controller flies it (no PX4) its per-axis limit (else inf)."""
    axis = math.inf if vehicle_type.px4 is not None else vehicle_type.position.max_acceleration
    return THRUST_SHARE * vehicle_type.horizontal_thrust, THRUST_SHARE * axis


def headroom(budgets: np.ndarray, wind: WindEstimate, limit: float) -> dict[str, np.ndarray]:
    """Each vehicle's horizontal disturbance (N, 2), its ``budgets`` (N, 2, from :func:`budget`) and recent gusts
    (4, N, 2), m/s^2, as :class:`~gcs.planning.apf.Envelope` takes them. The gusts are the corners of the box that
    holds each vehicle's disturbances of the last ``GUST_WINDOW`` cycles: what any of them leaves within the
    per-axis limit, the corners leave too (and on the safe side within the tilt's disc), for 4 of the plan's checks
    instead of 30. A disturbance is cut to leave at least ``MIN_SHARE`` of ``limit`` in every direction."""
    floor = MIN_SHARE * limit
    seen = wind.seen[..., :2]
    lo, hi = seen.min(axis=0), seen.max(axis=0)
    corners = np.stack([lo, np.stack([lo[:, 0], hi[:, 1]], axis=1), np.stack([hi[:, 0], lo[:, 1]], axis=1), hi])
    return {"wind": _cut(seen[-1], budgets, floor), "budget": budgets, "gusts": _cut(corners, budgets, floor)}


def _cut(disturbance: np.ndarray, budgets: np.ndarray, floor: float) -> np.ndarray:
    """Disturbances (..., N, 2) cut to leave each vehicle ``floor`` m/s^2 of its budgets (N, 2) in every direction."""
    strength = np.linalg.norm(disturbance, axis=-1, keepdims=True)
    d = disturbance * np.minimum(1.0, np.maximum(budgets[:, :1] - floor, 0.0) / np.maximum(strength, 1e-12))
    return np.clip(d, -np.maximum(budgets[:, 1:] - floor, 0.0), np.maximum(budgets[:, 1:] - floor, 0.0))
