"""One vehicle's offboard flying, as a log holds it and as a predictor learns it.

A log gives each quantity at its own rate and clock (PX4's ULog logs attitude at 250 Hz and
the offboard setpoint at 5 Hz; a .tlog has what the link carried): :class:`Streams`. Learning
wants them on one grid: :meth:`Streams.segments` cuts the flying in OFFBOARD into pieces where
every quantity was heard, and resamples each piece to the predictor's step. Positions,
velocities and attitude are interpolated; a setpoint is held until the next one, as PX4
holds it, where the log has every setpoint (a .tlog); where it keeps only some (ULog's 5 Hz of
a 50 Hz stream) the setpoints in between are interpolated. Not carried along each one's own
feed-forward: a station that shapes its setpoints (ours adds the airframe's drag to the
acceleration and its own loop to the velocity) sends a feed-forward that is no derivative of the
rest, and carried, it would put the velocity well off what was sent (docs/flight-logs.md). A piece ends where a
quantity falls silent for longer than ``max_gap``.

Everything is in the project's world convention: ENU metres from the vehicle's own local
origin, Euler angles as the paper's state has them (roll, pitch, yaw in ENU, yaw from east).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np

from gcs.core import px4
from gcs.core.frames import euler_ned_to_enu, vector_ned_to_enu

MAX_GAP = 0.5  # s: longer silence of any quantity ends a segment (the 5 Hz ULog setpoint is 0.2 s apart)
MIN_SEGMENT = 2.0  # s: shorter offboard pieces carry too little response to learn from


class LogError(ValueError):
    """A log that cannot be read, or lacks what learning needs; the message names the file and what is missing."""


@dataclass
class Series:
    """One quantity as logged: times (s, increasing) and values (T, k)."""

    t: np.ndarray
    values: np.ndarray

    @classmethod
    def of(cls, t, values) -> Series:
        t, values = np.asarray(t, dtype=np.float64), np.asarray(values, dtype=np.float64)
        values = values.reshape(len(t), -1)
        order = np.argsort(t, kind="stable")
        t, values = t[order], values[order]
        keep = np.concatenate([[True], np.diff(t) > 0])  # a repeated stamp: the first one counts
        return cls(t[keep], values[keep])


def gains_of(params: dict) -> dict[str, float]:
    """PX4's position-controller gains (gcs.core.px4.GAIN_PARAMS) among a log's parameters."""
    return {name: float(params[name]) for name in px4.GAIN_PARAMS if name in params}


def ned_vector(t, x, y, z) -> Series:
    """NED positions, velocities or accelerations as world ENU."""
    return Series.of(t, vector_ned_to_enu(np.stack([x, y, z], axis=-1)))


def ned_attitude(t, roll, pitch, yaw) -> Series:
    return Series.of(t, np.stack(euler_ned_to_enu(roll, pitch, yaw), axis=-1))


@dataclass
class Segment:
    """A stretch of offboard flight on a uniform grid of ``dt`` (arrays (T, ...), float64)."""

    source: str
    sysid: int | None
    airframe: int | None  # SYS_AUTOSTART, where the log says
    dt: float
    t: np.ndarray  # (T,) s on the log's clock
    position: np.ndarray  # (T, 3) m, ENU
    velocity: np.ndarray  # (T, 3) m/s
    attitude: np.ndarray  # (T, 3) roll, pitch, yaw (rad, ENU; yaw unwrapped)
    ref_position: np.ndarray  # (T, 3) the setpoint in force
    ref_velocity: np.ndarray  # (T, 3) its velocity feed-forward, NaN where it had none
    ref_acceleration: np.ndarray  # (T, 3) its acceleration feed-forward, NaN where it had none
    gains: dict[str, float] = field(default_factory=dict)  # PX4's position-controller gains, where the log says

    @property
    def duration(self) -> float:
        return self.dt * (len(self.t) - 1)


@dataclass
class Streams:
    """What one vehicle's log holds, each quantity at its own times."""

    source: str
    sysid: int | None = None
    airframe: int | None = None
    position: Series | None = None
    velocity: Series | None = None
    attitude: Series | None = None
    ref_position: Series | None = None
    ref_velocity: Series | None = None
    ref_acceleration: Series | None = None
    offboard: list[tuple[float, float]] = field(default_factory=list)  # (start, end) s in OFFBOARD
    every_setpoint: bool = True  # False: the log kept some of the setpoints the vehicle was sent
    damage: str | None = None  # where a damaged or cut-short log stopped being read
    names: dict[str, str] = field(default_factory=dict)  # each quantity's name in the log's own terms
    gains: dict[str, float] = field(default_factory=dict)  # gcs.core.px4.GAIN_PARAMS the log holds

    REQUIRED = ("position", "attitude", "ref_position")

    def warn_if_damaged(self) -> None:
        """Say on stderr where a damaged log stopped being read (what came before it is still used)."""
        if self.damage:
            print(f"warning: {self.source} (vehicle {self.sysid}) read up to its damage: {self.damage}",
                  file=sys.stderr)

    def check(self) -> None:
        """Raises LogError naming every quantity this log lacks, in its own terms."""
        missing = [self.names.get(q, q) for q in self.REQUIRED if getattr(self, q) is None]
        if not self.offboard:
            missing.append(self.names.get("offboard", "any time in OFFBOARD"))
        if missing:
            who = "" if self.sysid is None else f" (vehicle {self.sysid})"
            raise LogError(f"{self.source}{who}: no {', no '.join(missing)}; learning a vehicle needs its position, "
                           "attitude and the offboard setpoints it was given")

    def segments(self, dt: float, max_gap: float = MAX_GAP, min_duration: float = MIN_SEGMENT) -> list[Segment]:
        """The offboard flying resampled to ``dt``, cut where any quantity is silent longer than ``max_gap``."""
        self.check()
        needed = [s for s in (self.position, self.attitude, self.ref_position, self.velocity) if s is not None]
        pieces = []
        for start, end in self.offboard:
            for a, b in _heard(needed, start, end, max_gap):
                n = int(np.floor((b - a) / dt + 1e-9)) + 1
                if (n - 1) * dt >= min_duration:
                    pieces.append(self._resampled(a + dt * np.arange(n), dt))
        return pieces

    def _resampled(self, t: np.ndarray, dt: float) -> Segment:
        position = _interpolate(self.position, t)
        velocity = (_interpolate(self.velocity, t) if self.velocity is not None
                    else np.gradient(position, dt, axis=0))
        attitude = _interpolate(Series(self.attitude.t, np.unwrap(self.attitude.values, axis=0)), t)
        setpoint = _held if self.every_setpoint else _interpolate
        nan = np.full((len(t), 3), np.nan)
        return Segment(self.source, self.sysid, self.airframe, dt, t, position, velocity, attitude,
                       setpoint(self.ref_position, t),
                       nan if self.ref_velocity is None else setpoint(self.ref_velocity, t),
                       nan if self.ref_acceleration is None else setpoint(self.ref_acceleration, t), self.gains)


def _heard(series: list[Series], start: float, end: float, max_gap: float) -> list[tuple[float, float]]:
    """Intervals in [start, end] where every series has a sample at most ``max_gap`` away on both sides."""
    lo, hi = max([start, *(s.t[0] for s in series)]), min([end, *(s.t[-1] for s in series)])
    if hi <= lo:
        return []
    cuts = []  # gaps in any series, inside [lo, hi]
    for s in series:
        inside = (s.t >= lo) & (s.t <= hi)
        t = s.t[inside]
        edges = np.concatenate([s.t[:1] if s.t[0] < lo else [], t, s.t[-1:] if s.t[-1] > hi else []])
        wide = np.flatnonzero(np.diff(edges) > max_gap)
        cuts += [(edges[k], edges[k + 1]) for k in wide]
    pieces, at = [], lo
    for a, b in sorted(cuts):
        if a > at:
            pieces.append((at, min(a, hi)))
        at = max(at, b)
    if at < hi:
        pieces.append((at, hi))
    return pieces


def _interpolate(s: Series, t: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, s.t, s.values[:, k]) for k in range(s.values.shape[1])], axis=-1)


def _held(s: Series, t: np.ndarray) -> np.ndarray:
    """The last value at or before each time (a setpoint holds until the next); the first one before it."""
    return s.values[np.clip(np.searchsorted(s.t, t, side="right") - 1, 0, len(s.t) - 1)]
