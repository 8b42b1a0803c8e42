"""The predictors compared on logged flights (.ulg, .tlog): what ``gcs evaluate-predictors --data LOGS`` and the
held-out test of ``gcs learn`` print.

From seeded starts in the logs' offboard segments every predictor flies the setpoints the vehicle was sent, from
the state it was logged in; its error is the distance from where the vehicle was logged. The paper's Table 4 in
metres: the error after 0.1, 0.5, 1, 5 and 10 s (1 to 100 steps of 0.1 s); its Table 5: the mean error along a
10 s rollout, and the largest. A log holds no throttle, so the paper's normalised one-step tables (3, and 4 fed the
recorded throttle) have no counterpart here: every predictor is closed through its own controller model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.core.methods import NETWORKS
from gcs.core.progress import progress_bar
from gcs.core.vehicle_types import VehicleType
from gcs.logs.flight import Segment
from gcs.prediction.predictors import load_predictor, model_path
from gcs.prediction.response import ResponseModelError, Windows
from gcs.prediction.response_network import LearnedResponse
from gcs.vehicle.dynamics import DT

HORIZONS_S = (0.1, 0.5, 1.0, 5.0, 10.0)
ROLLOUT_S = 10.0  # Table 5
EVERY_S = 0.1  # between the candidate starts of rollouts


@dataclass(frozen=True)
class Contender:
    """One row of the tables: a predictor flying one vehicle type."""

    name: str  # "response (px4_sih_quadx)"
    history: int  # logged states it starts from
    paths: Callable[[Windows], np.ndarray]  # positions (B, S, 3) along each rollout


def response_contenders(learned: LearnedResponse) -> list[Contender]:
    """A learned response flying the logged setpoints as they were sent (they are shaped already); where it has a
    network on top, the response model without it too."""
    flown = [learned] if learned.network is None else [learned, LearnedResponse(learned.model)]
    return [Contender(f"{r.name} ({r.vehicle_type})", 1, lambda windows, r=r: windows.paths(r)) for r in flown]


def contenders(names: list[str], vehicle_type: VehicleType, baseline: VehicleType | None, step: float,
               models_dir: Path | None = None) -> tuple[list[Contender], list[str]]:
    """The named predictors for logs of ``vehicle_type``: its response model and point mass; the physics model of
    ``baseline`` (the station's own vehicle: the logged one has no such model); the networks of the type where it
    has them, else the baseline's. Also what could not be compared, and why."""
    found, missing = [], []
    for name in names:
        if name == "response":
            try:
                found += response_contenders(LearnedResponse.load(model_path(models_dir, vehicle_type.name, name)))
            except (FileNotFoundError, ResponseModelError) as exc:
                missing.append(f"response: {exc} (gcs learn writes one)")
            continue
        flying = vehicle_type if name == "mass_point" else baseline
        if name in NETWORKS:
            flying = next((t for t in (vehicle_type, baseline) if t is not None and _has_model(models_dir, t, name)),
                          None)
        if flying is None:
            missing.append(f"{name}: no model for {vehicle_type.name}" + (f" or {baseline.name}" if baseline else ""))
            continue
        predictor = load_predictor(name, [flying], models_dir, step)
        if predictor.stride != round(step / DT):
            missing.append(f"{name} ({flying.name}): predicts every {predictor.stride} ms, the logs are cut every "
                           f"{step * 1e3:g} ms")
            continue
        found.append(Contender(f"{name} ({flying.name})", predictor.history_length,
                               _predictor_paths(predictor, flying, step)))
    return found, missing


def _has_model(models_dir: Path | None, vehicle_type: VehicleType, name: str) -> bool:
    try:
        return model_path(models_dir, vehicle_type.name, name).exists()
    except FileNotFoundError:
        return False


def _predictor_paths(predictor, vehicle_type: VehicleType, step: float) -> Callable[[Windows], np.ndarray]:
    return lambda windows: windows.predictor_paths(predictor, vehicle_type, step)


def evaluate_on_logs(segments: list[Segment], rows: list[Contender], rollouts: int = 200, seed: int = 0,
                     horizons: tuple[float, ...] = HORIZONS_S, progress: bool = True) -> dict:
    """Each contender's mean error (m) after each horizon the segments are long enough for, on the same seeded
    starts for all; with a 10 s horizon, Table 5 (``closed_loop``: mean and largest error along the rollout, and
    one example rollout to plot)."""
    if not segments:
        raise ResponseModelError("no offboard segment to evaluate on")
    step = segments[0].dt
    history = max(c.history for c in rows)
    cuts = {}
    for h in horizons:
        try:
            cuts[h] = Windows.cut(segments, round(h / step), max(1, round(EVERY_S / step)), history, rollouts, seed)
        except ResponseModelError:
            break  # the segments are shorter than this horizon (and every longer one)
    if not cuts:
        raise ResponseModelError(f"no offboard segment is longer than {horizons[0]:g} s to evaluate on")
    results = {c.name: {"horizons": {}} for c in rows}
    work = [(h, c) for h in cuts for c in rows]
    for h, c in progress_bar(iterable=work, desc="rollouts", unit=" predictor-horizon", disable=not progress):
        windows = cuts[h]
        paths = c.paths(windows)
        error = np.linalg.norm(paths - windows.true_pos, axis=-1)  # (B, S)
        finite = np.isfinite(error).all(axis=1)
        row = results[c.name]
        row["horizons"][f"{h:g}"] = {"mae_m": _mean(error[finite, -1]), "rollouts": len(error),
                                     "diverged": int((~finite).sum())}
        if h == ROLLOUT_S:
            row["closed_loop"] = {"mae_m": _mean(error[finite]), "max_error_m": float(error[finite].max(initial=0)),
                                  "final_error_mean_m": _mean(error[finite, -1]), "rollouts": len(error),
                                  "diverged": int((~finite).sum()),
                                  "example": {"predicted": paths[0].tolist(), "truth": windows.true_pos[0].tolist(),
                                              "seconds": ROLLOUT_S}}
    return results


def _mean(x: np.ndarray) -> float:
    return float(x.mean()) if x.size else float("nan")


def print_log_tables(results: dict[str, dict], heading: str) -> None:
    """Table 4 (error after each horizon, m) and Table 5 (10 s rollout: mean and largest error, m)."""
    first = next(iter(results.values()))["horizons"]  # every row has the same horizons and starts
    print(heading)
    width = max(26, *(len(name) for name in results))
    print(f"{'predictor':<{width}} " + " ".join(f"{f'{h} s':>8}" for h in first)
          + f" {'T5 MAE':>8} {'T5 max':>8}")
    print(f"{'(rollouts)':<{width}} " + " ".join(f"{first[h]['rollouts']:>8}" for h in first))
    for name, r in results.items():
        cl = r.get("closed_loop")
        print(f"{name:<{width}} " + " ".join(f"{r['horizons'][h]['mae_m']:>8.3f}" for h in first)
              + (f" {cl['mae_m']:>8.3f} {cl['max_error_m']:>8.2f}" if cl else f" {'-':>8} {'-':>8}"))
