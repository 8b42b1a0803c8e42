"""Every method on the seeded map suite (gcs.planning.map_suite), calm, light and gusty: pass rates by class.

    .venv/bin/python bench/map_suite.py [--seeds 4] [--classes door forest] [--winds calm gusty]
                                        [--methods proposed mass-point] [--json out/bench/map_suite.json]

A pass is reached (which a collision never is), no collision and no vehicle nearer an obstacle
than the safety distance. Prints one row per mission as it lands, then pass rates per class,
method and wind and the Table 6 means of each method; writes every row to JSON.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from gcs.core.settings import GUSTY_WIND
from gcs.mission.flight_paths import fly_offline
from gcs.planning.map_suite import CLASSES, suite_map

WINDS = {"calm": None, "light": GUSTY_WIND.with_name("light.yaml"), "gusty": GUSTY_WIND}
METHODS = ("proposed", "apf-fixed", "mass-point")
MEANS = ("flight_time_s", "mean_speed_mps", "tracking_error_m", "formation_stability", "min_obstacle_clearance_m")


def passed(m: dict) -> bool:
    return bool(m["reached_target"] and not m["collision"] and not m["under_safety_distance"])


def _p95(m: dict, key: str) -> float:
    return m[key]["p95"] if key in m else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=4, help="maps per class")
    parser.add_argument("--classes", nargs="+", choices=CLASSES, default=list(CLASSES))
    parser.add_argument("--winds", nargs="+", choices=tuple(WINDS), default=list(WINDS))
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--json", type=Path, default=Path("out/bench/map_suite.json"))
    args = parser.parse_args()
    rows = []
    for kind in args.classes:
        for seed in range(args.seeds):
            base = suite_map(kind, seed)
            for method in args.methods:
                scenario = base.model_copy(update={"planner": base.planner.model_copy(update={"method": method})})
                for wind in args.winds:
                    flown = fly_offline(scenario, wind=WINDS[wind], progress=False)
                    m = dict(flown.result or {})
                    row = {"class": kind, "seed": seed, "method": method, "wind": wind, "state": flown.state.value,
                           "reason": flown.reason, "passed": passed(m) if m else False} | m
                    rows.append(row)
                    print(f"{kind:>10} {seed:>3} {method:>10} {wind:>6}  {'pass' if row['passed'] else 'FAIL'}  "
                          f"{flown.state.value:<9} clearance {m.get('min_obstacle_clearance_m', float('nan')):6.2f} m"
                          f"  vehicles {m.get('min_vehicle_distance_m', float('nan')):5.2f} m  cycle p95 "
                          f"{_p95(m, 'planning_cycle_ms'):5.1f} ms, processor {_p95(m, 'planning_cycle_cpu_ms'):5.1f}"
                          + (f"  ({flown.reason})" if flown.reason else ""), flush=True)
    rates = defaultdict(list)
    for r in rows:
        rates[(r["class"], r["method"], r["wind"])].append(r["passed"])
    print(f"\n{'class':>10} {'method':>10} " + " ".join(f"{w:>8}" for w in args.winds))
    for kind in args.classes:
        for method in args.methods:
            print(f"{kind:>10} {method:>10} " + " ".join(
                f"{np.mean(rates[(kind, method, w)]):>8.0%}" for w in args.winds))
    print("\nPlanning cycle p95, the worst of each class (wall clock / the planner thread's processor time, ms):")
    for kind in args.classes:
        for method in args.methods:
            done = [r for r in rows if r["class"] == kind and r["method"] == method and "planning_cycle_ms" in r]
            print(f"{kind:>10} {method:>10} " + (f"{max(_p95(r, 'planning_cycle_ms') for r in done):6.1f} / "
                                               f"{max(_p95(r, 'planning_cycle_cpu_ms') for r in done):6.1f}"
                                               if done else "none flown"))
    print("\nTable 6 means over the passed missions:")
    for method in args.methods:
        done = [r for r in rows if r["method"] == method and r["passed"]]
        print(f"{method:>10} " + "  ".join(f"{k} {np.mean([r[k] for r in done]):.3f}" for k in MEANS) if done else
              f"{method:>10} none passed")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=1, default=str))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
