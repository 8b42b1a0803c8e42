"""Rollout throughput of every predictor, and the cost of one planning horizon.

    .venv/bin/python bench/bench_prediction.py [--models-dir models] [--json bench/results/prediction.json]

For batch sizes 4, 80, 320 and 1280 (mixed quad_a/quad_b), each predictor rolls a 100 ms
horizon (one planning cycle) out from hovering vehicles towards targets 3 m away. The
table gives vehicle-steps per second at each predictor's step (10 ms: 10 steps per
horizon) and the wall time of one horizon; networks are measured in eager torch and as
frozen TorchScript on the same inputs, with the largest difference between the two. The
last column is one planning cycle's rollout: 20 candidate parameter sets x 4 vehicles
(batch 80) from the 4 vehicles' shared histories.
Each number is the best of several repeats, all in one process, side by side.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np
import torch
from timing import best_of

from gcs.core.methods import NETWORKS
from gcs.core.vehicle_types import load_vehicle_types
from gcs.prediction.modelfile import ModelFileError
from gcs.prediction.predictors import ENGINES, load_predictor
from gcs.vehicle.simulation import Fleet

BATCHES = (4, 80, 320, 1280)
HORIZON_MS = 100
PLANNER_BATCH = 80  # 20 candidate parameter sets x 4 vehicles


def case(batch: int, history_length: int, vehicles: int | None = None, seed: int = 0):
    """``batch`` rollouts of ``vehicles`` distinct vehicles (default: all distinct), each towards its own goal.

    A planning cycle rolls every candidate parameter set out from the same vehicle
    histories: ``vehicles=4`` with batch 80 is 20 candidates x 4 vehicles.
    """
    vehicles = vehicles or batch
    types = load_vehicle_types()
    mix = [types["quad_a"], types["quad_b"]] * (vehicles // 2) + [types["quad_a"]] * (vehicles % 2)
    rng = np.random.default_rng(seed)
    history = Fleet.hovering_at(rng.normal(0, 10, (vehicles, 3)))
    history[:, 3:6] = rng.normal(0, 2, (vehicles, 3))  # flying, so that every history differs
    history = np.repeat(history[:, None], history_length, axis=1)
    history[:, :, :3] += history[:, :, 3:6] * np.arange(1 - history_length, 1)[None, :, None] * 0.01
    copies = batch // vehicles
    goal = np.repeat(history[:, -1, :3], copies, axis=0) + rng.normal(0, 3 / np.sqrt(3), (batch, 3))
    return mix * copies, np.repeat(history, copies, axis=0), np.repeat(goal[:, None], HORIZON_MS, axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models-dir", type=Path, help="default: the settings' model folders")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--json", type=Path, default=Path("bench/results/prediction.json"))
    args = parser.parse_args()
    types = list(load_vehicle_types().values())
    rows = []
    for name in ("physics", "mass_point", *NETWORKS):
        for engine in (ENGINES if name in NETWORKS else ("numba",)):
            try:
                predictor = load_predictor(name, types, args.models_dir, engine=engine if name in NETWORKS else
                                           "torchscript")
            except ModelFileError as exc:
                print(f"skip {name}: {exc}")
                break
            for batch in BATCHES:
                mix, history, ref = case(batch, predictor.history_length)
                seconds = best_of(lambda p=predictor, m=mix, h=history, r=ref: p.rollout(h, m, r),
                                  max(2, args.repeats * 80 // batch))
                row = {"predictor": name, "engine": engine, "batch": batch, "horizon_ms": seconds * 1e3,
                       "vehicle_steps_per_s": batch * (HORIZON_MS // predictor.stride) / seconds}
                if engine == "torchscript":
                    eager = load_predictor(name, types, args.models_dir, engine="eager")
                    row["max_diff_vs_eager"] = float(np.abs(predictor.rollout(history, mix, ref)
                                                            - eager.rollout(history, mix, ref)).max())
                if batch == PLANNER_BATCH:
                    mix, history, ref = case(batch, predictor.history_length, vehicles=4)
                    row["planning_horizon_ms"] = 1e3 * best_of(
                        lambda p=predictor, m=mix, h=history, r=ref: p.rollout(h, m, r), args.repeats)
                rows.append(row)
                print(f"{name:<16} {engine:<12} batch {batch:>5}: {row['horizon_ms']:8.2f} ms per horizon, "
                      f"{row['vehicle_steps_per_s']:>12,.0f} vehicle-steps/s"
                      + (f", max |ts - eager| {row['max_diff_vs_eager']:.1e}" if "max_diff_vs_eager" in row else ""))
    print(f"\n{'predictor':<16} {'engine':<12} " + " ".join(f"{f'B={b} steps/s':>16}" for b in BATCHES)
          + f" {'planning horizon ms':>20}")
    for name, engine in dict.fromkeys((r["predictor"], r["engine"]) for r in rows):
        mine = {r["batch"]: r for r in rows if (r["predictor"], r["engine"]) == (name, engine)}
        print(f"{name:<16} {engine:<12} " + " ".join(f"{mine[b]['vehicle_steps_per_s']:>16,.0f}" for b in BATCHES)
              + f" {mine[PLANNER_BATCH]['planning_horizon_ms']:>20.2f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "machine": {"cpu": platform.processor() or platform.machine(), "torch": str(torch.__version__),
                    "torch_threads": torch.get_num_threads()},
        "horizon_ms": HORIZON_MS, "rows": rows}, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
