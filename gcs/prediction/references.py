"""Random leader references of the kind the receding-horizon planner produces.

The APF planner moves its point along a smoothly turning direction at a speed that MOPSO
may change every 100 ms cycle (step sizes 0.001-0.01 m per ms: 1-10 m/s), climbs and
descends towards targets, and stops at them. The generator draws, per trajectory and per
cycle, whether speed, turn rate, climb angle and heading change, so the data covers long
steady legs, stops, hovering and cycle-by-cycle speed jumps alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CYCLE = 0.1  # s, the planner's cycle (paper Algorithm 2)
V_MAX = 10.0  # m/s, the fastest the planner asks for (paper section 3.5: Delta_r <= 0.01 m per 1 ms)
CENTRIPETAL_MAX = 6.0  # m/s^2: turns a little beyond the controller's 5 m/s^2, as APF swerves can be
TURN_RATE_MAX = 1.5  # rad/s
CLIMB_MAX = 0.6  # rad, flight-path angle
YAW_MAX = np.pi / 3  # rad: the planner flies yaw 0; headings within +-60 deg are covered


@dataclass
class References:
    """Per 1 ms step and trajectory: target point, its velocity (feed-forward) and yaw."""

    position: np.ndarray  # (N, T, 3) m, world ENU, starting at the origin
    velocity: np.ndarray  # (N, T, 3) m/s
    yaw: np.ndarray  # (N, T) rad


def _held(rng: np.random.Generator, change_prob: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """Per-cycle values that keep the last draw until a change happens (N, C)."""
    n, c = draws.shape
    change = rng.random((n, c)) < change_prob[:, None]
    change[:, 0] = True
    last = np.maximum.accumulate(np.where(change, np.arange(c), 0), axis=1)
    return np.take_along_axis(draws, last, axis=1)


def planner_like(n: int, duration: float, dt: float, seed: int) -> References:
    """``n`` reference trajectories of ``duration`` s sampled every ``dt`` s."""
    rng = np.random.default_rng(seed)
    cycles = int(np.ceil(duration / CYCLE))
    per_cycle = round(CYCLE / dt)
    steps = round(duration / dt)

    # how often each trajectory changes its mind: from a few long legs to jumps every cycle
    def rates(lo, hi):
        return np.exp(rng.uniform(np.log(lo), np.log(hi), n))

    speed_draw = np.where(rng.random((n, cycles)) < 0.12, 0.0, rng.uniform(0.3, V_MAX, (n, cycles)))
    speed = _held(rng, rates(0.02, 0.6), speed_draw)
    turn = _held(rng, rates(0.02, 0.5), rng.uniform(-1.0, 1.0, (n, cycles)))
    turn *= np.minimum(TURN_RATE_MAX, CENTRIPETAL_MAX / np.maximum(speed, 0.5))
    climb_draw = np.where(rng.random((n, cycles)) < 0.4, 0.0, rng.uniform(-CLIMB_MAX, CLIMB_MAX, (n, cycles)))
    climb = _held(rng, rates(0.01, 0.2), climb_draw)
    yaw = _held(rng, rates(0.002, 0.05), rng.uniform(-YAW_MAX, YAW_MAX, (n, cycles)))

    def per_step(x):
        return np.repeat(x, per_cycle, axis=1)[:, :steps]

    speed, climb = per_step(speed), per_step(climb)
    heading = rng.uniform(-np.pi, np.pi, (n, 1)) + np.cumsum(per_step(turn), axis=1) * dt
    velocity = speed[..., None] * np.stack(
        [np.cos(climb) * np.cos(heading), np.cos(climb) * np.sin(heading), np.sin(climb)], axis=-1)
    position = np.cumsum(velocity, axis=1) * dt - velocity[:, :1] * dt  # first point at the origin
    return References(position=position, velocity=velocity, yaw=per_step(yaw))
