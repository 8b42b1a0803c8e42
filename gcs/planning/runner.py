"""Offline mission: the planner plans cycle by cycle while the simulator flies the formation.

Only the planner's work counts as compute time (what a ground station computes); the
simulator stands in for the vehicles. The one-off start-up (JIT compilation, network
tracing) is reported apart, as ``warm_up_s``. Metrics follow the paper's Table 6.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from gcs.core.scenario import Scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.planner import HORIZON, Memory, Problem, plan_cycle, single_threaded
from gcs.prediction.predictors import load_predictor
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.dynamics import DT
from gcs.vehicle.simulation import Fleet

SETTLE_TIME = 5.0  # s the formation may take to reach its final targets after the leader has
WARM_UP_CYCLES = 3
STABILITY_TOLERANCE = 0.5  # m, the paper's formation-stability band on d(UAV1, UAV2)


@dataclass
class Mission:
    """A flown mission: per-ms states and targets, per-cycle plans and the Table 6 metrics."""

    time: np.ndarray  # (T,)
    state: np.ndarray  # (T, N, 12)
    targets: np.ndarray  # (T, N, 3)
    leader: np.ndarray  # (T, 3)
    cycle_costs: np.ndarray  # (cycles, 4)
    cycle_params: np.ndarray  # (cycles, 2) chosen Delta_r, k_rep
    cycle_seconds: np.ndarray  # (cycles,) planner wall time
    metrics: dict


def fly_mission(scenario: Scenario, disturbances: Disturbances | None = None, progress: bool = True) -> Mission:
    s = scenario.planner
    single_threaded()
    known = load_vehicle_types()
    types = scenario.formation.vehicle_types(known)
    predictor_name = "mass_point" if s.method == "mass-point" else s.predictor
    problem = Problem.build(scenario, types, load_predictor(predictor_name, types))
    fleet = Fleet(types, Fleet.hovering_at(scenario.starts()), disturbances)
    stride = problem.predictor.stride
    history = np.repeat(fleet.state[:, None], problem.predictor.history_length, axis=1)
    rng = np.random.default_rng(s.mopso.seed)
    leader = np.asarray(scenario.formation.leader_start, dtype=np.float64)
    final = problem.target + problem.offsets
    # a few untimed cycles first compile the kernels and let TorchScript specialise the networks to the batch
    # sizes of a cycle (it optimises a graph after its second run), as a ground station does before takeoff
    started = time.perf_counter()
    memory = None
    for _ in range(WARM_UP_CYCLES):
        memory = plan_cycle(problem, leader, history, np.random.default_rng(s.mopso.seed), memory).memory
    warm_up = time.perf_counter() - started
    memory: Memory | None = None
    states, targets, leaders, cycle_costs, cycle_params, cycle_seconds = [], [], [], [], [], []
    arrived_at = None
    cycles = int(np.ceil(s.time_limit / (HORIZON * DT)))
    with tqdm(total=cycles, desc=f"plan {scenario.name} ({s.method})", unit="cycle", disable=not progress) as bar:
        for k in range(cycles):
            started = time.perf_counter()
            plan = plan_cycle(problem, leader, history, rng, memory)
            cycle_seconds.append(time.perf_counter() - started)
            memory = plan.memory
            chunk = fleet.run(plan.targets, plan.velocity, plan.acceleration)
            states.append(chunk.state)
            targets.append(plan.targets)
            leaders.append(plan.leader)
            cycle_costs.append(plan.costs)
            cycle_params.append([plan.step, plan.rp])
            leader = plan.leader[-1]
            samples = np.concatenate([chunk.state[stride - 1::stride], fleet.state[None]])[-history.shape[1]:]
            history = np.concatenate([history, samples.swapaxes(0, 1)], axis=1)[:, -history.shape[1]:]
            bar.update()
            bar.set_postfix(to_go=f"{np.linalg.norm(problem.target - leader):.0f} m",
                            cycle=f"{1e3 * cycle_seconds[-1]:.0f} ms")
            if arrived_at is None and np.linalg.norm(problem.target - leader) <= s.arrival_tolerance:
                arrived_at = k
            if arrived_at is not None:
                settled = np.linalg.norm(fleet.state[:, :3] - final, axis=1).max() <= s.arrival_tolerance
                if settled or (k - arrived_at) * HORIZON * DT >= SETTLE_TIME:
                    break
    state = np.concatenate(states)
    mission = Mission(np.arange(len(state)) * DT, state, np.concatenate(targets), np.concatenate(leaders),
                      np.array(cycle_costs), np.array(cycle_params), np.array(cycle_seconds), {})
    mission.metrics = table6(scenario, mission, arrived_at is not None) | {"warm_up_s": warm_up}
    return mission


def table6(scenario: Scenario, m: Mission, leader_arrived: bool) -> dict:
    """The paper's Table 6 row, and the planner's timing."""
    positions = m.state[:, :, :3]
    final = np.asarray(scenario.target) + scenario.formation.offsets
    settled = np.linalg.norm(positions[-1] - final, axis=1).max() <= scenario.planner.arrival_tolerance
    step_lengths = np.linalg.norm(np.diff(positions, axis=0), axis=-1)
    flight_time = float(m.time[-1] + DT)
    distance = float(step_lengths.sum(axis=0).mean())
    clearance = scenario.clearance(positions[::10])
    offsets = scenario.formation.offsets
    if len(offsets) > 1:
        nominal = np.linalg.norm(offsets[0] - offsets[1])
        pair = np.linalg.norm(positions[:, 0] - positions[:, 1], axis=-1)
        stability = float(np.mean(np.abs(pair - nominal) <= STABILITY_TOLERANCE))
    else:
        stability = 1.0
    cycle_ms = 1e3 * m.cycle_seconds
    compute = float(m.cycle_seconds.sum())
    return {
        "reached_target": bool(leader_arrived and settled),
        "collision": bool((clearance <= 0).any()),
        "min_obstacle_clearance_m": float(clearance.min()),
        "total_distance_m": distance,
        "flight_time_s": flight_time,
        "mean_speed_mps": distance / flight_time,
        "tracking_error_m": float(np.linalg.norm(positions - m.targets, axis=-1).mean()),
        "formation_stability": stability,
        "compute_time_s": compute,
        "realtime_ratio": compute / flight_time,
        "planning_cycle_ms": {"p50": float(np.percentile(cycle_ms, 50)), "p95": float(np.percentile(cycle_ms, 95)),
                              "max": float(cycle_ms.max())},
        "cycles": len(cycle_ms),
    }
