"""Flight metrics, one definition for every path: the paper's Table 6, tracking error, formation keeping.

The offline path, a mission over MAVLink (simulated or real) and ``gcs replay`` of a log all
turn what was flown into a :class:`Mission` and read its row from :func:`table6`. Arrays carry
time first and vehicles second: positions (T, N, 3); a vehicle that left the formation in flight is NaN from then
on, and every metric judges the vehicles present at each sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from gcs.core.scenario import Scenario
    from gcs.core.vehicle_types import VehicleType

FORMATION_TOLERANCE = 0.5  # m, the paper's formation-stability band on d(UAV1, UAV2) (paper section 4, Table 6)
RESHAPED = 0.01  # m: a pair's intended distance this far from the nominal is a reshaped formation (MAVLink's float32
# positions are good to a micrometre here)


@dataclass
class Mission:
    """A flown mission: states and targets sampled every ``step`` s, per-cycle plans and the metrics."""

    time: np.ndarray  # (T,) s from the first sample
    state: np.ndarray  # (T, N, 12)
    targets: np.ndarray  # (T, N, 3)
    leader: np.ndarray  # (cycles * 100, 3) the planned leader points, one per ms
    cycle_costs: np.ndarray  # (cycles, 4)
    cycle_params: np.ndarray  # (cycles, 2) chosen Delta_r, k_rep
    cycle_seconds: np.ndarray  # (cycles,) planner compute time
    metrics: dict
    step: float = 0.01  # s between samples
    cycle_cpu_seconds: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (cycles,) and its processor time


def table6(mission: Mission, scenario: Scenario | None, leader_arrived: bool,
           types: list[VehicleType] | None = None) -> dict:
    """The paper's Table 6 row and the planner's timing; ``types``: the vehicle types flown (None: the scenario's
    as the vehicle-type files say now).

    Distance, flight time and speed run to the first sample with every vehicle within the
    arrival tolerance of its final point (the executor then flies on until the formation has
    settled there, which only confirms the arrival); tracking error and formation stability
    count every sample, formation stability against the shape the formation was meant to hold
    (reshaped where the way was narrow: the targets' own distances, :func:`intended`), and
    ``reshaped_share`` says how much of the flight that shape differed from the nominal one.
    ``min_vehicle_distance_m`` is the least distance between two vehicles over the whole flight (where
    a formation reshapes the blend of its two shapes brings vehicles nearer each other than either
    shape does); ``min_separation_excess_m`` how far the nearest pair, against its separation minimum (the larger
    vehicle's size plus the scenario's ``separation_margin``), kept beyond it (below 0: nearer). A collision is a
    vehicle inside an obstacle or two vehicles nearer each other than their reaches (``vehicle_contact``: their
    propeller tips touch, :attr:`VehicleType.reach`). Reached means settled at the last sample without a collision
    on the way: a flight that hit an obstacle or another vehicle reached nothing, whatever it did after. Passing
    nearer an obstacle than the safety distance is flagged on its own (``under_safety_distance``). The executor
    (offline and live) and ``gcs replay`` take their outcome from here alike. Without a
    scenario (a log of unknown origin) what needs one is left out: whether the target was
    reached, collisions, the clearance, and the nominal formation (the one the flight started in).
    """
    positions = mission.state[:, :, :3]
    offsets = None if scenario is None else scenario.formation.offsets
    end = len(positions)
    if scenario is not None:  # the flight is over once every vehicle has arrived; what follows only settles it
        off = np.fmax.reduce(np.linalg.norm(positions - (np.asarray(scenario.target) + offsets), axis=-1), axis=1)
        arrived = np.flatnonzero(off <= scenario.planner.arrival_tolerance)
        end = int(arrived[0]) + 1 if len(arrived) else end
    step_lengths = np.linalg.norm(np.diff(positions[:end], axis=0), axis=-1)
    flight_time = float(mission.time[end - 1] - mission.time[0] + mission.step)  # every sample stands for a step
    distance = float(np.nansum(step_lengths, axis=0).mean())
    row = {
        "total_distance_m": distance,
        "flight_time_s": flight_time,
        "mean_speed_mps": distance / flight_time,
        "tracking_error_m": float(present_mean(tracking_error(positions, mission.targets))),
    }
    nominal = positions[0] if offsets is None else offsets
    reference = intended(mission.targets, nominal)
    row |= {"formation_stability": paper_stability(positions, reference),
            "reshaped_share": float(np.mean(pairwise_distance_error(reference, nominal).max(axis=1, initial=0.0)
                                            > RESHAPED))}
    sampled = positions[:: max(1, round(0.01 / mission.step))]  # 10 ms apart sees every hit
    i, j = pair_indices(positions.shape[1])
    apart = least_distances(sampled, i, j)  # (pairs,) each pair's least distance
    if len(apart):
        row["min_vehicle_distance_m"] = float(apart.min())
    if scenario is not None:
        final = np.asarray(scenario.target) + offsets
        gaps = scenario.obstacle_clearance(sampled)
        least_gap = float(np.fmin.reduce(gaps, axis=None))  # NaN: a vehicle no longer there
        fenced = {}
        if scenario.fence is not None:  # how far inside its walls and ceiling the fleet kept
            least_margin = float(np.fmin.reduce(scenario.fence.margin(sampled), axis=None))
            fenced = {"left_geofence": least_margin < 0.0, "min_geofence_margin_m": least_margin}
        settled = np.fmax.reduce(np.linalg.norm(positions[-1] - final, axis=1)) <= scenario.planner.arrival_tolerance
        reach = np.array([t.reach for t in types or scenario.formation.vehicle_types()])
        contact = bool((apart < reach[i] + reach[j]).any())
        collision = bool((gaps <= 0).any()) or contact
        under = min(least_gap, fenced.get("min_geofence_margin_m", np.inf)) < scenario.safety_distance
        row = {"reached_target": bool(leader_arrived and settled and not collision
                                      and not fenced.get("left_geofence", False)),
               "collision": collision, "vehicle_contact": contact, "under_safety_distance": bool(under),
               "min_obstacle_clearance_m": least_gap} | fenced | row
        if len(apart):  # the separation minimum: the larger of two vehicles' sizes (twice the reach) and the margin
            minimum = 2.0 * np.maximum(reach[i], reach[j]) + scenario.separation_margin
            row["min_separation_excess_m"] = float((apart - minimum).min())
    if len(mission.cycle_seconds):
        cycle_ms = 1e3 * mission.cycle_seconds
        compute = float(mission.cycle_seconds.sum())
        row |= {
            "compute_time_s": compute,
            "realtime_ratio": compute / flight_time,
            "planning_cycle_ms": _spread(cycle_ms),
            "cycles": len(cycle_ms),
        }
    if len(mission.cycle_cpu_seconds):  # what the planner costs, whatever else the machine runs
        row["planning_cycle_cpu_ms"] = _spread(1e3 * mission.cycle_cpu_seconds)
    return row


def _spread(ms: np.ndarray) -> dict:
    return {"p50": float(np.percentile(ms, 50)), "p95": float(np.percentile(ms, 95)), "max": float(ms.max())}


def intended(targets: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The shape (T, N, 3) the formation was meant to hold: its target points where it had them (NaN where a log
    has none, or a vehicle left), else the nominal offsets (N, 3)."""
    planned = np.isfinite(targets).all(axis=2)[:, :, None]
    return np.where(planned, targets, offsets)


def paper_stability(pos: np.ndarray, reference: np.ndarray, tolerance: float = FORMATION_TOLERANCE) -> float:
    """The paper's formation stability: the share of samples with d(vehicle 0, vehicle 1) within the band of its
    distance in ``reference``: offsets (N, 3) or the intended shape at each sample (T, N, 3)."""
    if pos.shape[1] < 2:
        return 1.0
    error = pairwise_distance_error(pos[:, :2], reference[..., :2, :])[:, 0]
    present = np.isfinite(error)  # both vehicles still in the formation
    return float(np.mean(error[present] <= tolerance)) if present.any() else 1.0


def present_mean(a: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """The mean of ``a``'s finite values (NaN: a vehicle no longer there), along ``axis``; NaN where there are none."""
    finite = np.isfinite(a)
    count = finite.sum(axis=axis)
    return np.where(finite, a, 0.0).sum(axis=axis) / np.where(count == 0, np.nan, count)


def tracking_error(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(T, N) distance from each vehicle to its target point."""
    return np.linalg.norm(pos - target, axis=-1)


def least_distances(positions: np.ndarray, i: np.ndarray, j: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """(pairs,) each pair (i, j)'s least distance over positions (T, N, 3), ``chunk`` pair-samples at a time: a
    long flight of a large fleet has millions of them."""
    out = np.full(len(i), np.inf)
    rows = max(1, chunk // max(len(i), 1))
    for t in range(0, len(positions), rows):
        block = positions[t:t + rows]
        apart = np.linalg.norm(block[:, i] - block[:, j], axis=-1)
        out = np.minimum(out, np.where(np.isnan(apart), np.inf, apart).min(axis=0, initial=np.inf))
    return out


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """All vehicle pairs i < j."""
    return np.triu_indices(n, k=1)


def pairwise_distance_error(pos: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(T, n_pairs) |d_ij(t) - d_ij of the reference| for every pair i < j (pair_indices order); the reference is
    offsets (N, 3) or a shape per sample (T, N, 3)."""
    i, j = pair_indices(pos.shape[1])
    actual = np.linalg.norm(pos[:, i] - pos[:, j], axis=-1)
    nominal = np.linalg.norm(reference[..., i, :] - reference[..., j, :], axis=-1)
    return np.abs(actual - nominal)


def formation_summary(pos: np.ndarray, offsets: np.ndarray, tolerance: float = FORMATION_TOLERANCE) -> dict:
    """Formation keeping: worst and RMS pair error, share of steps with every pair in the band.

    ``paper_stability`` is the paper's Table 6 measure: the share of steps in which the pair
    (vehicle 0, vehicle 1) is within the band.
    """
    if pos.shape[1] < 2:
        return {}
    err = pairwise_distance_error(pos, offsets)
    return {
        "max_pair_error_m": float(err.max()),
        "rms_pair_error_m": float(np.sqrt(np.mean(err**2))),
        "all_pairs_within_tolerance": float(np.mean(err.max(axis=1) <= tolerance)),
        "paper_stability": paper_stability(pos, offsets, tolerance),
        "tolerance_m": tolerance,
    }


def json_safe(value):
    """``value`` with every non-finite float (a metric of no samples, say) as None: JSON has no NaN, and Python's
    json writes one bare, which no other reader takes (result.json, the API's answers)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float | np.floating) and not math.isfinite(value):
        return None
    return value
