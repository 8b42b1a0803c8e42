"""Simulated vehicle-steps per second (1 kHz physics + control) and formation real-time factor.

    .venv/bin/python bench/bench_vehicle.py [--json bench/results/vehicle.json]

Each row is the best of several repeats (the minimum is the least noisy estimate of what
the code costs); all rows run side by side in one process after a warm-up compile.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np
from timing import best_of

from gcs.core.formation import load_formation
from gcs.core.settings import GUSTY_WIND, PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.fly import fly_formation
from gcs.vehicle.simulation import Fleet
from gcs.vehicle.trajectories import FigureEight, curve_size_for

WINDY = Disturbances.load(GUSTY_WIND)
NOISY = WINDY.model_copy(update={"sensor_noise": WINDY.sensor_noise.model_copy(
    update={"position": 0.01, "velocity": 0.02, "attitude": 0.002, "rate": 0.01})})


def vehicle_steps_per_second(batch: int, disturbances: Disturbances | None, steps: int, repeats: int) -> float:
    types = load_vehicle_types()
    mix = [types["quad_a"], types["quad_b"]] * (batch // 2) + [types["quad_a"]] * (batch % 2)
    start = np.stack([np.arange(batch) * 3.0, np.zeros(batch), np.zeros(batch)], axis=1)
    ref = np.repeat((start + np.array([5.0, 2.0, 1.0]))[None], steps, axis=0)

    def run():
        Fleet(mix, Fleet.hovering_at(start), disturbances).run(ref)

    return batch * steps / best_of(run, repeats)


def formation_real_time_factor(repeats: int, duration: float = 30.0) -> float:
    formation = load_formation(PAPER_SCENARIO)
    types = formation.vehicle_types()
    leader = FigureEight(start=np.zeros(3), speed=10.0, size=curve_size_for(10.0))
    wall = best_of(lambda: fly_formation(formation, types, leader, duration, WINDY), repeats)
    return duration / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("bench/results/vehicle.json"))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    vehicle_steps_per_second(4, NOISY, 10, 1)  # compile (or load the cache) outside the timings
    rows = []
    for batch in (1, 4, 64, 1024):
        steps = max(1000, 200_000 // batch)  # at least 1 s of flight, ~0.2 M vehicle-steps per repeat
        row = {"batch": batch, "steps": steps}
        for label, dist in (("calm", None), ("wind", WINDY), ("wind+noise", NOISY)):
            row[label] = vehicle_steps_per_second(batch, dist, steps, args.repeats)
        rows.append(row)
    rtf = formation_real_time_factor(args.repeats)

    print(f"one thread, cpu: {platform.processor() or platform.machine()}")
    print(f"{'batch':>6} {'calm (veh-steps/s)':>19} {'wind':>12} {'wind+noise':>12}")
    for r in rows:
        print(f"{r['batch']:>6} {r['calm']:>19,.0f} {r['wind']:>12,.0f} {r['wind+noise']:>12,.0f}")
    print(f"4-vehicle paper formation, 10 m/s figure-eight in gusty wind, incl. references and "
          f"recording: {rtf:,.0f}x real time")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"threads": 1, "vehicle_steps_per_second": rows,
                                     "formation_real_time_factor": rtf}, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
