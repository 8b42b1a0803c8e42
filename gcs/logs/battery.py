"""A vehicle's battery use learned from a .tlog: how its reported charge fell over the metres it flew on and the
seconds it spent aloft without flying on (the model of :mod:`gcs.core.energy`).

Per vehicle, from its LOCAL_POSITION_NED: between two reports it is aloft if both are more than ``ALOFT`` m above
its home, and it flies on if its horizontal speed is more than ``MOVING`` m/s; the metres flown on and the seconds
aloft otherwise add up over the log. The charge is SYS_STATUS ``battery_remaining`` (whole %). The fit is
``charge = c - per_metre * metres - per_second * seconds``, by least squares reweighted with Huber's weights
(a report that a link garbled, or a charge that jumps when a pack's voltage sags and recovers, does not drag it),
both figures kept at zero or more. A flight whose charge fell by less than ``MIN_FALL`` % teaches nothing: whole-%
steps are too coarse for it.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.logs.flight import LogError
from gcs.logs.tlog import read_tlog

ALOFT = 0.3  # m above home (local NED z) between two reports: in the air
MOVING = 0.5  # m/s horizontal: flying on, not hovering, climbing or descending
MIN_FALL = 3.0  # % the charge must fall while aloft
MIN_METRES, MIN_SECONDS = 20.0, 5.0  # of each, at least, for the fit to tell the two apart
HUBER = 1.345  # Huber's constant, in robust standard deviations (95 % efficiency on Gaussian noise)
QUANTUM = 1.0 / np.sqrt(12.0)  # % : the standard deviation that rounding to whole % alone leaves, the scale's floor


@dataclass(frozen=True)
class BatteryFit:
    """One vehicle's battery use in one log."""

    sysid: int
    per_metre: float  # %/m
    per_second: float  # %/s
    metres: float  # flown on while aloft
    seconds: float  # aloft without flying on
    fall: float  # % the charge fell while aloft
    residual: float  # %: the root mean square of the fit's residuals


def battery_use(path: str | Path) -> dict[int, BatteryFit]:
    """Each vehicle's battery use in the log at ``path``, by sysid; one whose flight teaches nothing (see the module)
    is left out. A log that cannot be read is a LogError; a damaged one is read up to its damage."""
    path = Path(path)
    try:
        log = read_tlog(path)
    except OSError as exc:
        raise LogError(f"{path}: {exc.strerror or exc}") from exc
    positions, charges = defaultdict(list), defaultdict(list)
    for t, msg in log.records:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            positions[msg.get_srcSystem()].append((t, msg.x, msg.y, msg.z, msg.vx, msg.vy))
        elif kind == "SYS_STATUS" and msg.battery_remaining >= 0:
            charges[msg.get_srcSystem()].append((t, msg.battery_remaining))
    fits = {}
    for sysid in sorted(positions.keys() & charges.keys()):
        found = fit(sysid, np.array(positions[sysid]), np.array(charges[sysid], dtype=np.float64))
        if found is not None:
            fits[sysid] = found
    return fits


def fit(sysid: int, positions: np.ndarray, charges: np.ndarray) -> BatteryFit | None:
    """The fit of one vehicle: ``positions`` (P, 6) rows of time, local NED x, y, z and vx, vy; ``charges`` (C, 2)
    rows of time and % remaining."""
    positions = positions[np.argsort(positions[:, 0], kind="stable")]
    t = positions[:, 0]
    aloft = (positions[1:, 3] < -ALOFT) & (positions[:-1, 3] < -ALOFT)
    if not aloft.any():
        return None
    speed = 0.5 * (np.hypot(positions[1:, 4], positions[1:, 5]) + np.hypot(positions[:-1, 4], positions[:-1, 5]))
    on = aloft & (speed > MOVING)
    step = np.hypot(np.diff(positions[:, 1]), np.diff(positions[:, 2]))
    metres = np.concatenate([[0.0], np.cumsum(np.where(on, step, 0.0))])
    seconds = np.concatenate([[0.0], np.cumsum(np.where(aloft & ~on, np.diff(t), 0.0))])
    first, last = t[:-1][aloft][0], t[1:][aloft][-1]
    charges = charges[(charges[:, 0] >= first) & (charges[:, 0] <= last)]
    if len(charges) < 3:
        return None
    x = np.column_stack([np.ones(len(charges)), -np.interp(charges[:, 0], t, metres),
                         -np.interp(charges[:, 0], t, seconds)])
    pct = charges[:, 1]
    fall = float(pct.max() - pct.min())
    if fall < MIN_FALL or -x[-1, 1] < MIN_METRES or -x[-1, 2] < MIN_SECONDS:
        return None
    coef = _huber(x, pct)
    residual = float(np.sqrt(np.mean((pct - x @ coef) ** 2)))
    return BatteryFit(sysid, float(coef[1]), float(coef[2]), float(-x[-1, 1]), float(-x[-1, 2]), fall, residual)


def _huber(x: np.ndarray, y: np.ndarray, rounds: int = 20) -> np.ndarray:
    """Least squares of ``y`` on ``x`` reweighted by Huber's weights, the use columns (1, 2) kept at zero or more
    (one that comes out negative is left out and the fit made again without it)."""
    columns = [0, 1, 2]
    coef = np.zeros(3)
    weights = np.ones(len(y))
    for _ in range(rounds):
        sub = np.linalg.lstsq(x[:, columns] * weights[:, None], y * weights, rcond=None)[0]
        negative = [c for c, v in zip(columns, sub, strict=True) if c > 0 and v < 0]
        if negative:
            columns = [c for c in columns if c not in negative]
            continue
        coef = np.zeros(3)
        coef[columns] = sub
        r = y - x @ coef
        scale = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), QUANTUM)
        u = np.abs(r) / (HUBER * scale)
        weights = np.sqrt(np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-12)))
    return coef
