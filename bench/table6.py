"""Our Table 6 beside the paper's: the four methods on the paper scenario and on a trap of our own.

    .venv/bin/python bench/table6.py [--scenarios paper pocket] [--json bench/results/table6.json]

Methods (paper Table 6): proposed (APF + MOPSO on the CNN-LSTM predictor), method 1 and 2
(fixed APF, Delta_r 0.01 and 0.005, k_rep 20), method 3 (MOPSO on mass points). Every method
flies the same leader model (acceleration limit, braking, guide) and the same simulator in
calm air; they differ only in how (Delta_r, k_rep) is chosen, as in the paper. The paper
published its numbers for its own scenario only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs.core.scenario import load_scenario
from gcs.core.settings import find_scenario
from gcs.mission.flight_paths import fly_offline

METHODS = {  # column: planner settings
    "proposed": {"method": "proposed"},
    "method 1 (apf 0.01/20)": {"method": "apf-fixed", "fixed_step": 0.01, "fixed_rp": 20.0},
    "method 2 (apf 0.005/20)": {"method": "apf-fixed", "fixed_step": 0.005, "fixed_rp": 20.0},
    "method 3 (mass point)": {"method": "mass-point"},
}
PAPER = {  # paper Table 6, in METHODS order
    "total_distance_m": (281.58, 282.04, 274.92, 295.35),
    "flight_time_s": (33.4, 27.25, 54.49, 29.4),
    "mean_speed_mps": (8.43, 10.35, 5.04, 10.05),
    "tracking_error_m": (0.72, 6.71, 0.29, 5.42),
    "formation_stability": (0.8939, 0.4988, 1.0, 0.4493),
    "compute_time_s": (175.0, 31.0, 45.0, 120.0),
    "reached_target": (True, False, True, True),
    "collision": (False, False, False, True),
}
ROWS = (  # metric, label, format
    ("total_distance_m", "total distance (m)", "{:.1f}"),
    ("flight_time_s", "flight time (s)", "{:.1f}"),
    ("mean_speed_mps", "speed (m/s)", "{:.2f}"),
    ("tracking_error_m", "tracking error (m)", "{:.2f}"),
    ("formation_stability", "formation stability", "{:.1%}"),
    ("min_obstacle_clearance_m", "min clearance (m)", "{:.2f}"),
    ("compute_time_s", "calculation time (s)", "{:.1f}"),
    ("realtime_ratio", "compute / flight time", "{:.2f}"),
    ("reached_target", "reach target", "{}"),
    ("collision", "collision", "{}"),
)


def cell(metric: str, fmt: str, ours: dict, paper_value=None) -> str:
    text = fmt.format(ours[metric])
    if paper_value is not None:
        text += " / " + fmt.format(paper_value)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", nargs="+", default=["paper", "pocket"],
                        help="names under configs/scenarios/ (default: %(default)s)")
    parser.add_argument("--json", type=Path, default=Path("bench/results/table6.json"))
    args = parser.parse_args()
    results = {}
    for name in args.scenarios:
        scenario = load_scenario(find_scenario(name))
        results[name] = {}
        for column, settings in METHODS.items():
            planner = scenario.planner.model_copy(update=settings)
            flown = fly_offline(scenario.model_copy(update={"planner": planner}), progress=True).mission
            results[name][column] = flown.metrics
        paper = name == "paper"
        print(f"\n{name}: ours" + (" / paper" if paper else ""))
        print(f"{'':<24}" + "".join(f"{c:>28}" for c in METHODS))
        for metric, label, fmt in ROWS:
            values = [cell(metric, fmt, results[name][c], PAPER[metric][k] if paper and metric in PAPER else None)
                      for k, c in enumerate(METHODS)]
            print(f"{label:<24}" + "".join(f"{v:>28}" for v in values))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1))
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
