"""Planning-cycle time against formation size, per predictor.

    .venv/bin/python bench/bench_planning_cycle.py [--json bench/results/planning_cycle.json]

One receding-horizon cycle (MOPSO with the scenario's budget) on the paper map, for
formations of 4, 8 and 16 vehicles (types alternating, 2 m grid of offsets), flying 8 m/s;
best of several repeats, every configuration in the same process.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from timing import best_of

from gcs.core.scenario import load_scenario, parse_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.gridmap import build_map
from gcs.planning.guide import build_guide
from gcs.planning.planner import Memory, Problem, plan_cycle, single_threaded
from gcs.prediction.predictors import load_predictor

SIZES = (4, 8, 16)
PREDICTORS = ("cnn_lstm_stream", "physics", "mass_point")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--json", type=Path, default=Path("bench/results/planning_cycle.json"))
    args = parser.parse_args()
    single_threaded()  # as the planner runs (gcs.planning.planner.single_threaded)
    paper = load_scenario(PAPER_SCENARIO)
    gridmap = build_map(paper)
    known = load_vehicle_types()
    rows = []
    for n in SIZES:
        doc = paper.model_dump()
        doc["formation"]["vehicles"] = [
            {"sysid": k + 1, "type": "quad_a" if k % 2 == 0 else "quad_b",
             "offset": [2.0 * (k % 4) - 3.0, -2.0 * (k // 4), 0.0]} for k in range(n)]
        scenario = parse_scenario(doc, known)
        types = scenario.formation.vehicle_types(known)
        guide = build_guide(gridmap, scenario.target, Problem.margin_of(scenario))
        for name in PREDICTORS:
            predictor = load_predictor(name, types)
            problem = Problem(scenario, gridmap, guide, types, predictor)
            history = np.zeros((n, predictor.history_length, 12))
            history[:, :, :3] = scenario.starts()[:, None]
            history[:, :, 3] = 8.0
            memory = Memory(velocity=np.array([8.0, 0.0, 0.0]))
            seconds = best_of(lambda p=problem, h=history, m=memory, s=scenario: plan_cycle(
                p, s.formation.leader_start, h, np.random.default_rng(0), m), args.repeats)
            rows.append({"vehicles": n, "predictor": name, "cycle_ms": 1e3 * seconds})
            print(f"{n:>3} vehicles  {name:<16} {1e3 * seconds:8.1f} ms per cycle", flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"mopso": paper.planner.mopso.model_dump(), "rows": rows}, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
