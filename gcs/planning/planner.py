"""The receding-horizon planner (paper Algorithm 2): one pure function per 100 ms cycle.

Each cycle MOPSO chooses (Delta_r, k_rep) by rolling every candidate's APF leader path,
the formation targets it implies and each vehicle's predicted response out over the
horizon, and scoring the four costs; the chosen parameters then give the 100 target points
the formation flies. No sockets, no clock: the offline runner and the live ground station
call the same function with the latest states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.planning.apf import leader_paths
from gcs.planning.costs import costs
from gcs.planning.gridmap import GridMap
from gcs.planning.mopso import Archive, final_pick, mopso
from gcs.planning.scenario import Scenario
from gcs.prediction.predictors import Predictor
from gcs.vehicle.dynamics import DT
from gcs.vehicle.params import VehicleType

HORIZON = 100  # 1 ms steps per cycle: 100 ms (SPEC.md section 1)
VELOCITY_WINDOW = 20  # ms over which the feed-forward velocity is averaged


@dataclass
class Problem:
    """What stays fixed over a mission: map, formation, vehicle types, predictor, settings."""

    scenario: Scenario
    gridmap: GridMap
    types: list[VehicleType]
    predictor: Predictor

    @property
    def offsets(self) -> np.ndarray:
        return self.scenario.formation.offsets

    @property
    def target(self) -> np.ndarray:
        return np.asarray(self.scenario.target, dtype=np.float64)

    def paths(self, leader_start, params: np.ndarray, escaping: bool) -> tuple[np.ndarray, np.ndarray]:
        """APF leader paths (C, HORIZON, 3) for (Delta_r, k_rep) pairs (C, 2), and whether each ends escaping."""
        s = self.scenario
        margin = float(np.linalg.norm(self.offsets, axis=1).max()) + s.safety_distance
        path, _, end = leader_paths(self.gridmap, leader_start, self.target, params[:, 0], params[:, 1],
                                    s.planner.apf, HORIZON, escaping=escaping, stop_margin=margin,
                                    brake=s.planner.max_acceleration)
        return path, end


@dataclass
class Memory:
    """What one cycle hands to the next: the MOPSO archive (warm start), the Delta_r flown, the escape mode."""

    archive: Archive | None = None
    step: float = 0.0  # 0 at rest
    escaping: bool = False
    velocity: np.ndarray | None = None  # (3,) the leader's feed-forward velocity at the end of the cycle


@dataclass
class Cycle:
    """One cycle's plan: what to fly and why."""

    leader: np.ndarray  # (HORIZON, 3) virtual-leader points, one per ms
    targets: np.ndarray  # (HORIZON, N, 3) each vehicle's target points
    velocity: np.ndarray  # (HORIZON, N, 3) their feed-forward velocities
    acceleration: np.ndarray  # (HORIZON, N, 3) and accelerations
    step: float  # chosen Delta_r
    rp: float  # chosen k_rep
    costs: np.ndarray  # (4,) J1..J4 of the chosen candidate, as predicted
    memory: Memory  # for the next cycle


def _trailing_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean over the last ``window`` samples along axis -2; the first samples average what there is."""
    c = np.cumsum(x, axis=-2)
    out = c.copy()
    out[..., window:, :] -= c[..., :-window, :]
    count = np.minimum(np.arange(1, x.shape[-2] + 1), window)[:, None]
    return out / count


def formation_targets(leader: np.ndarray, offsets: np.ndarray, previous_velocity=None):
    """Target points (..., H, N, 3) and feed-forward velocities and accelerations from leader paths (..., H, 3).

    The velocity is the leader's mean over the last ``VELOCITY_WINDOW`` ms, not its 1 ms
    difference: where the APF point chatters at an obstacle, a 1 ms difference would feed
    the controllers +-10 m/s every step. The acceleration is that velocity's change over
    the same window, from ``previous_velocity`` (3,) (the last cycle's final one) on.
    """
    targets = leader[..., :, None, :] + offsets
    moved = np.diff(leader, axis=-2, prepend=leader[..., :1, :])
    moved[..., 0, :] = moved[..., 1, :]
    velocity = _trailing_mean(moved, VELOCITY_WINDOW) / DT
    start = velocity[..., :1, :] if previous_velocity is None else np.broadcast_to(
        previous_velocity, velocity[..., :1, :].shape)
    change = np.diff(velocity, axis=-2, prepend=start)
    acceleration = _trailing_mean(change, VELOCITY_WINDOW) / DT
    shape = targets.shape
    return (targets, np.broadcast_to(velocity[..., :, None, :], shape).copy(),
            np.broadcast_to(acceleration[..., :, None, :], shape).copy())


def evaluate(problem: Problem, leader_start, history: np.ndarray, params: np.ndarray, memory: Memory) -> np.ndarray:
    """Costs (C, 4) of C candidate (Delta_r, k_rep) pairs from the vehicles' histories (N, L, 12)."""
    c, n = len(params), len(problem.types)
    leader, _ = problem.paths(leader_start, params, memory.escaping)
    targets, velocity, acceleration = formation_targets(leader, problem.offsets, memory.velocity)  # (C, H, N, 3)

    def per_vehicle(a):
        return a.transpose(0, 2, 1, 3).reshape(c * n, HORIZON, 3)

    predicted = problem.predictor.rollout(np.tile(history, (c, 1, 1)), problem.types * c, per_vehicle(targets),
                                          per_vehicle(velocity), ref_acc=per_vehicle(acceleration))
    samples = predicted.shape[1]
    positions = predicted[..., :3].reshape(c, n, samples, 3).transpose(0, 2, 1, 3)
    stride = HORIZON // samples
    sampled_targets = targets[:, stride - 1::stride]
    final = problem.target + problem.offsets
    return costs(positions, sampled_targets, final, problem.offsets, problem.gridmap, stride * DT * 1e3)


def step_range(problem: Problem, previous_step: float) -> tuple[float, float]:
    """Delta_r bounds this cycle: the configured range, within a speed change the formation can fly."""
    s = problem.scenario.planner
    change = s.max_acceleration * HORIZON * DT * DT  # m/s^2 x cycle -> m per ms
    low = min(max(s.step_range.low, previous_step - change), s.step_range.high)
    return low, max(low, min(s.step_range.high, previous_step + change))


def plan_cycle(problem: Problem, leader_start, history: np.ndarray, rng: np.random.Generator,
               memory: Memory | None = None) -> Cycle:
    """Plan one cycle from the leader's current point and the vehicles' state histories (N, L, 12).

    ``memory`` comes from the previous cycle (None at the start): its Delta_r bounds the new
    one by the planner's acceleration limit, its archive seeds the swarm.
    """
    memory = memory or Memory()
    s = problem.scenario.planner

    def objectives(params):
        return evaluate(problem, leader_start, history, params, memory)

    archive = None
    low, high = step_range(problem, memory.step)
    if s.method == "apf-fixed":
        chosen = np.array([min(s.fixed_step, high), s.fixed_rp])
        chosen_costs = objectives(chosen[None])[0]
    else:
        archive = mopso(objectives, [low, s.rp_range.low], [high, s.rp_range.high], s.mopso, rng, memory.archive)
        current = history[:, -1]
        speed = float(np.linalg.norm(current[:, 3:6], axis=1).mean())
        deviation = float(np.linalg.norm(current[:, :3] - (np.asarray(leader_start) + problem.offsets),
                                         axis=1).mean())
        k = final_pick(archive, speed, deviation)
        chosen, chosen_costs = archive.x[k], archive.f[k]
    leader, escaping = problem.paths(leader_start, chosen[None], memory.escaping)
    targets, velocity, acceleration = formation_targets(leader[0], problem.offsets, memory.velocity)
    return Cycle(leader[0], targets, velocity, acceleration, float(chosen[0]), float(chosen[1]),
                 np.asarray(chosen_costs), Memory(archive, float(chosen[0]), bool(escaping[0]), velocity[-1, 0]))
