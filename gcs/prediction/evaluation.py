"""The paper's predictor comparison (Tables 3-5, Figures 5-6) on held-out flights.

- Table 3: one-step MSE of the pose [x, y, z, roll, pitch, yaw], each normalised by its
  training-data range as the paper's eq. 29 does.
- Table 4: MAE of the same normalised pose after k steps, feeding predictions back with the
  recorded throttle (paper Remark 5); also in metres.
- Table 5: 10 s open-loop trajectory MAE in metres: the rollout the planner runs, closed
  through the SMC controller towards the recorded references, against the recorded flight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.core.progress import progress_bar
from gcs.core.vehicle_types import VehicleType
from gcs.prediction.datagen import FlightData
from gcs.prediction.predictors import NetworkPredictor, Predictor
from gcs.prediction.training import POSE_COLUMNS, interval_throttle

HORIZONS = (1, 5, 10, 50, 100)  # prediction steps of Table 4
ROLLOUT_SECONDS = 10.0  # Table 5


@dataclass
class Starts:
    """Rollout start points in a test set: trajectory and the 1 ms index of the current state."""

    trajectory: np.ndarray
    index: np.ndarray


def draw_starts(data: FlightData, count: int, history_ms: int, span_ms: int, seed: int) -> Starts:
    """``count`` starts with ``history_ms`` of recording before and ``span_ms`` after them."""
    last = data.steps - span_ms
    if last <= history_ms:
        raise ValueError(f"test flights of {data.steps * data.dt:.1f} s are too short for "
                         f"{span_ms * data.dt:.1f} s rollouts with history")
    rng = np.random.default_rng(seed)
    return Starts(rng.integers(0, data.trajectories, count), rng.integers(history_ms, last, count))


def _history(data: FlightData, starts: Starts, length: int, stride: int) -> np.ndarray:
    t = starts.index[:, None] - stride * np.arange(length - 1, -1, -1)
    return data.state[starts.trajectory[:, None], t].astype(np.float64)


def _truth(data: FlightData, starts: Starts, steps: int, stride: int) -> np.ndarray:
    t = starts.index[:, None] + stride * np.arange(1, steps + 1)
    return data.state[starts.trajectory[:, None], t].astype(np.float64)


def multi_step(predictor: NetworkPredictor, vehicle_type: VehicleType, data: FlightData, starts: Starts,
               horizons=HORIZONS) -> dict:
    """Tables 3 and 4: recorded throttle fed to the network, predictions fed back."""
    stride, longest = predictor.stride, max(horizons)
    lo, hi = (np.array(r) for r in predictor.models[vehicle_type.name].training["pose_range"])
    span = np.where(hi - lo > 1e-9, hi - lo, 1.0)
    run = predictor.start(_history(data, starts, predictor.history_length, stride),
                          [vehicle_type] * len(starts.index))
    truth = _truth(data, starts, longest, stride)
    result = {}
    for k in range(1, longest + 1):
        sigma = interval_throttle(data, starts.trajectory, starts.index + (k - 1) * stride, stride)
        predicted = run.advance(sigma)
        if k in horizons:
            err = predicted[:, POSE_COLUMNS] - truth[:, k - 1, POSE_COLUMNS]
            err[:, 3:] = (err[:, 3:] + np.pi) % (2 * np.pi) - np.pi
            normalised = err / span
            result[k] = {"mae_normalised": float(np.abs(normalised).mean()),
                         "mse_normalised": float((normalised ** 2).mean()),
                         "position_mae_m": float(np.linalg.norm(err[:, :3], axis=1).mean())}
    return result


def closed_loop(predictor: Predictor, vehicle_type: VehicleType, data: FlightData, starts: Starts,
                seconds: float = ROLLOUT_SECONDS, batch: int = 64) -> dict:
    """Table 5: closed-loop rollouts against the recorded flights; position errors in metres."""
    stride = predictor.stride
    steps_ms = round(seconds / data.dt)
    errors, paths = [], []
    for b in range(0, len(starts.index), batch):
        part = Starts(starts.trajectory[b:b + batch], starts.index[b:b + batch])
        t = part.index[:, None] + np.arange(steps_ms)
        refs = [a[part.trajectory[:, None], t] for a in (data.ref_position, data.ref_velocity, data.ref_yaw)]
        history = _history(data, part, max(predictor.history_length, 1), stride)
        predicted = predictor.rollout(history, [vehicle_type] * len(part.index), *refs)
        truth = _truth(data, part, predicted.shape[1], stride)
        errors.append(np.linalg.norm(predicted[..., :3] - truth[..., :3], axis=-1))
        paths.append((predicted, truth))
    err = np.concatenate(errors)
    finite = np.isfinite(err).all(axis=1)

    def mae(rows):
        rows = rows & finite
        return float(err[rows].mean()) if rows.any() else float("nan")

    levels = np.asarray(data.meta.get("wind_level", [0.0] * data.trajectories))[starts.trajectory]
    return {"mae_m": mae(finite),
            "mae_by_wind_level_m": {f"{lv:.2f}": mae(levels == lv) for lv in np.unique(levels)},
            "final_error_mean_m": float(err[finite, -1].mean()) if finite.any() else float("nan"),
            "max_error_m": float(err[finite].max()) if finite.any() else float("nan"),
            "diverged": int((~finite).sum()), "rollouts": len(err),
            "example": {"predicted": paths[0][0][0, :, :3].tolist(), "truth": paths[0][1][0, :, :3].tolist()}}


def evaluate(predictors: dict[str, Predictor], vehicle_type: VehicleType, data: FlightData, seed: int = 0,
             one_step_count: int = 2000, rollout_count: int = 60, progress: bool = True) -> dict:
    """All tables for every predictor on one type's test data."""
    if data.vehicle_type != vehicle_type.name:
        raise ValueError(f"test data are flights of {data.vehicle_type!r}, not {vehicle_type.name!r}")
    results = {}
    history_ms = max(getattr(p, "window", 0) + 1 for p in predictors.values()) * 20  # room for any step up to 20 ms
    span_ms = round(ROLLOUT_SECONDS / data.dt)
    long_starts = draw_starts(data, rollout_count, history_ms, span_ms, seed)
    for name, predictor in progress_bar(iterable=predictors.items(), desc=f"evaluate {vehicle_type.name}",
                                        disable=not progress):
        row: dict = {}
        if isinstance(predictor, NetworkPredictor):
            starts = draw_starts(data, one_step_count, history_ms, max(HORIZONS) * predictor.stride + 1, seed)
            row["steps"] = multi_step(predictor, vehicle_type, data, starts)
        row["closed_loop"] = closed_loop(predictor, vehicle_type, data, long_starts)
        results[name] = row
    return results


def plot_comparison(results: dict[str, dict], path) -> None:
    """Figure 5/6 style: per vehicle type, one 10 s rollout in 3-D and per axis, truth vs every predictor; for logged
    flights also each predictor's mean error against the horizon."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    types = list(results)
    columns = 5 if any("horizons" in r for rows in results.values() for r in rows.values()) else 4
    fig = plt.figure(figsize=(4 * columns, 4.2 * len(types)))
    for row, vtype in enumerate(types):
        predictors = results[vtype]
        rolled = {name: r["closed_loop"] for name, r in predictors.items() if "closed_loop" in r}
        if rolled:
            example = next(iter(rolled.values()))["example"]
            truth = np.array(example["truth"])
            time = np.arange(1, len(truth) + 1) * example.get("seconds", ROLLOUT_SECONDS) / len(truth)
            ax3 = fig.add_subplot(len(types), columns, columns * row + 1, projection="3d")
            ax3.plot(*truth.T, "k", lw=2.5, label="flown")
            axes = [fig.add_subplot(len(types), columns, columns * row + k) for k in (2, 3, 4)]
            for k, ax in enumerate(axes):
                ax.plot(time, truth[:, k], "k", lw=2.5, label="flown")
            for name, cl in rolled.items():
                pred = np.array(cl["example"]["predicted"])
                label = f"{name} (MAE {cl['mae_m']:.2f} m)"
                ax3.plot(*pred.T, lw=1, label=label)
                for k, ax in enumerate(axes):
                    ax.plot(time, pred[:, k], lw=1, label=label)
            ax3.set_title(f"{vtype}: 10 s closed-loop rollout")
            ax3.set_xlabel("x (m)")
            ax3.set_ylabel("y (m)")
            ax3.set_zlabel("z (m)")
            for k, ax in enumerate(axes):
                ax.set_xlabel("time (s)")
                ax.set_ylabel(f"{'xyz'[k]} (m)")
                ax.grid(alpha=0.3)
            axes[-1].legend(fontsize=7, loc="best")
        if columns == 5:
            ax = fig.add_subplot(len(types), columns, columns * row + 5)
            for name, r in predictors.items():
                horizons = r["horizons"]
                ax.plot([float(h) for h in horizons], [v["mae_m"] for v in horizons.values()], "o-", label=name)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("horizon (s)")
            ax.set_ylabel("mean position error (m)")
            ax.set_title(f"{vtype}: error against horizon")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
