"""Planning-cycle time against formation size, per predictor.

    .venv/bin/python bench/bench_planning_cycle.py [--json bench/results/planning_cycle.json]
    .venv/bin/python bench/bench_planning_cycle.py --types px4_sih_quadx px4_sih_heavy --predictors response \
        mass_point --models-dir gcs/core/data/models --models-dir MY_MODELS

One receding-horizon cycle (MOPSO with the scenario's budget) on the paper map, for
formations of 4, 8 and 16 vehicles (types alternating, 2 m grid of offsets), flying 8 m/s;
best of several repeats, every configuration in the same process. A learned type's
``response`` is timed once per ``--models-dir`` (a response with a network on top, beside one
without).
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
TYPES = ("quad_a", "quad_b")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--types", nargs=2, default=TYPES, help="the two vehicle types, alternating")
    parser.add_argument("--predictors", nargs="+", default=PREDICTORS)
    parser.add_argument("--models-dir", type=Path, action="append", default=[],
                        help="where the response models are (repeat to time each; default: the settings' folders)")
    parser.add_argument("--json", type=Path, default=Path("bench/results/planning_cycle.json"))
    args = parser.parse_args()
    single_threaded()  # as the planner runs (gcs.planning.planner.single_threaded)
    paper = load_scenario(PAPER_SCENARIO)
    gridmap = build_map(paper)
    known = load_vehicle_types()
    rows = []
    for n in SIZES:
        doc = paper.model_dump()
        doc["planner"]["predictor"] = args.predictors[0]  # one the types have (each is loaded below)
        doc["formation"]["vehicles"] = [
            {"sysid": k + 1, "type": args.types[k % 2],
             "offset": [2.0 * (k % 4) - 3.0, -2.0 * (k // 4), 0.0]} for k in range(n)]
        scenario = parse_scenario(doc, known)
        types = scenario.formation.vehicle_types(known)
        guide = build_guide(gridmap, scenario.target, Problem.margin_of(scenario))
        runs = [(name, folder) for name in args.predictors
                for folder in (args.models_dir or [None] if name == "response" else [None])]
        for name, folder in runs:
            predictor = load_predictor(name, types, folder)
            if name == "response":  # which learned response flew: with a network on top, or alone
                name = "/".join(sorted({m.name for m in predictor.models.values()})) + f" ({folder or 'settings'})"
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
