"""Virtual-leader reference trajectories with analytic velocity and acceleration.

Every trajectory starts at rest at its first point and is feasible for the controller's
limits when built with the defaults: speed ramps at a bounded acceleration, curves are
sized so that their per-axis acceleration stays below the limit. ``sample(t)`` is
vectorised over time and returns positions, velocities and accelerations (T, 3), ENU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

CURVE_ACCELERATION = 4.0  # m/s^2 peak per-axis acceleration of default-sized curves (< 5, the limit)
RAMP_ACCELERATION = 2.0  # m/s^2 speed ramp at the start of a trajectory


class Trajectory:
    """A leader reference: ``sample(t) -> (pos, vel, acc)``, each (len(t), 3)."""

    duration: float  # s until the trajectory comes to rest (inf if it never does)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError


@dataclass(frozen=True)
class Waypoints(Trajectory):
    """Straight segments through ``points``, rest to rest on each, trapezoidal speed profile."""

    points: np.ndarray  # (K, 3), K >= 2
    speed: float = 5.0
    acceleration: float = RAMP_ACCELERATION

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2 or not np.isfinite(pts).all():
            raise ValueError(f"waypoints must be at least two finite (x, y, z) points, got shape {pts.shape}")
        if self.speed <= 0 or self.acceleration <= 0:
            raise ValueError("waypoint speed and acceleration must be positive")
        object.__setattr__(self, "points", pts)
        legs = np.diff(pts, axis=0)
        lengths = np.linalg.norm(legs, axis=1)
        if (lengths == 0).any():
            raise ValueError(f"consecutive waypoints coincide at index {int(np.argmin(lengths))}")
        peak = np.minimum(self.speed, np.sqrt(lengths * self.acceleration))
        ramp = peak / self.acceleration
        cruise = (lengths - peak * ramp) / peak
        starts = np.concatenate([[0.0], np.cumsum(2 * ramp + cruise)])
        derived = {"_lengths": lengths, "_units": legs / lengths[:, None], "_peak": peak, "_ramp": ramp,
                   "_cruise": cruise, "_starts": starts, "duration": float(starts[-1])}
        for name, value in derived.items():
            object.__setattr__(self, name, value)

    def sample(self, t):
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        seg = np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, len(self._lengths) - 1)
        tau = t - self._starts[seg]
        a, v, ramp, cruise = self.acceleration, self._peak[seg], self._ramp[seg], self._cruise[seg]
        accel_phase, decel_start = tau < ramp, ramp + cruise
        decel_phase = tau >= decel_start
        td = tau - decel_start
        s = np.where(accel_phase, 0.5 * a * tau**2,
                     np.where(decel_phase, v * ramp / 2 + v * cruise + v * td - 0.5 * a * td**2,
                              v * ramp / 2 + v * (tau - ramp)))
        ds = np.where(accel_phase, a * tau, np.where(decel_phase, v - a * td, v))
        dds = np.where(accel_phase, a, np.where(decel_phase, -a, 0.0))
        at_end = t >= self.duration
        ds, dds = np.where(at_end, 0.0, ds), np.where(at_end, 0.0, dds)
        unit = self._units[seg]
        pos = self.points[seg] + np.minimum(s, self._lengths[seg])[:, None] * unit
        return pos, ds[:, None] * unit, dds[:, None] * unit


def line(start, end, speed: float = 8.0, acceleration: float = RAMP_ACCELERATION) -> Waypoints:
    return Waypoints(np.array([start, end], dtype=np.float64), speed, acceleration)


@dataclass(frozen=True)
class _Curve(Trajectory):
    """A closed curve f(theta) flown with a phase rate that ramps up from rest."""

    start: np.ndarray
    speed: float
    size: float
    ramp_acceleration: float = RAMP_ACCELERATION
    duration: float = float("inf")
    peak_tangent: ClassVar[float] = 1.0  # max |f'(theta)|: speed = size * peak_tangent * phase rate

    def __post_init__(self):
        if self.speed <= 0 or self.size <= 0 or self.ramp_acceleration <= 0:
            raise ValueError("curve speed, size and ramp acceleration must be positive")
        object.__setattr__(self, "start", np.asarray(self.start, dtype=np.float64))

    def _phase(self, t):
        rate = self.speed / (self.peak_tangent * self.size)
        ramp = self.speed / self.ramp_acceleration
        t = np.maximum(np.asarray(t, dtype=np.float64), 0.0)
        early = t < ramp
        theta = np.where(early, 0.5 * rate / ramp * t**2, rate * (t - 0.5 * ramp))
        return theta, np.where(early, rate * t / ramp, rate), np.where(early, rate / ramp, 0.0)

    def sample(self, t):
        th, dth, ddth = self._phase(t)
        f, df, ddf = self._shape(th)
        r = self.size
        return (self.start + r * f, r * df * dth[:, None],
                r * (ddf * dth[:, None] ** 2 + df * ddth[:, None]))


class Circle(_Curve):
    """Circle of radius ``size`` in the horizontal plane, left turn, starting along +x."""

    peak_tangent = 1.0

    @staticmethod
    def _shape(th):
        s, c, z = np.sin(th), np.cos(th), np.zeros_like(th)
        return (np.stack([s, 1 - c, z], 1), np.stack([c, s, z], 1), np.stack([-s, c, z], 1))


class FigureEight(_Curve):
    """Lemniscate of Gerono (size sin t, size sin 2t / 2), peak speed at the crossing."""

    peak_tangent = float(np.sqrt(2.0))

    @staticmethod
    def _shape(th):
        z = np.zeros_like(th)
        return (np.stack([np.sin(th), 0.5 * np.sin(2 * th), z], 1),
                np.stack([np.cos(th), np.cos(2 * th), z], 1),
                np.stack([-np.sin(th), -2 * np.sin(2 * th), z], 1))


def curve_size_for(speed: float, acceleration: float = CURVE_ACCELERATION) -> float:
    """Radius (circle) or half-width (figure-eight) whose peak per-axis acceleration is ``acceleration``.

    Both curves peak at speed^2 / size once the speed ramp is over.
    """
    return speed**2 / acceleration
