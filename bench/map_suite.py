"""Every method on the seeded map suite (gcs.planning.map_suite), calm, light and gusty: pass rates by class.

    .venv/bin/python bench/map_suite.py [--seeds 4] [--classes door forest] [--winds calm gusty]
                                        [--methods proposed mass-point] [--workers 2] [--address HOST:PORT]
                                        [--out out/bench/map_suite]

A campaign (gcs campaign) of every class x seed x method x wind, on a local Ray instance (or the
cluster at --address): its folder holds the results table, the report (index.html) and the
worst missions' recordings, and the same command again resumes it. A pass is reached (which a
collision never is), no collision and no vehicle nearer an obstacle than the safety distance.
Prints the pass rates per class, method and wind, the planning cycle's worst p95 per class and
the Table 6 means of each method over its passed missions; writes them to OUT/map_suite.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from gcs.campaign.results import Results
from gcs.campaign.runner import run_campaign
from gcs.core.methods import METHOD_NAMES
from gcs.planning.map_suite import CLASSES

WINDS = ("calm", "light", "gusty")
MEANS = ("flight_time_s", "mean_speed_mps", "tracking_error_m", "formation_stability", "min_obstacle_clearance_m")


def rate(rows: list[dict], kind: str, method: str, wind: str) -> float:
    chosen = [r["passed"] for r in rows if (r["class"], r["method"], r["wind"]) == (kind, method, wind)]
    return float(np.mean(chosen)) if chosen else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=4, help="maps per class")
    parser.add_argument("--classes", nargs="+", choices=CLASSES, default=list(CLASSES))
    parser.add_argument("--winds", nargs="+", choices=WINDS, default=list(WINDS))
    parser.add_argument("--methods", nargs="+", choices=METHOD_NAMES, default=list(METHOD_NAMES))
    parser.add_argument("--workers", type=int, help="missions at once (default: every core)")
    parser.add_argument("--address", help="a Ray cluster to run on (default: a local instance)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/map_suite"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    document = args.out / "campaign.yaml"
    document.write_text(yaml.safe_dump({
        "name": "map_suite", "scenarios": [{"map_class": args.classes, "seeds": args.seeds}], "winds": args.winds,
        "methods": args.methods}, sort_keys=False))
    summary = run_campaign(document, args.out, args.address, args.workers)
    results = Results(args.out / "results.sqlite")
    rows = [r for r in results.rows() if r["class"] in args.classes and r["method"] in args.methods
            and r["wind"] in args.winds and r["map_seed"] < args.seeds]
    results.close()
    print(f"\n{'class':>10} {'method':>10} " + " ".join(f"{w:>8}" for w in args.winds))
    for kind in args.classes:
        for method in args.methods:
            print(f"{kind:>10} {method:>10} " + " ".join(f"{rate(rows, kind, method, w):>8.0%}" for w in args.winds))
    print("\nPlanning cycle p95, the worst of each class (wall clock / the planner thread's processor time, ms):")
    for kind in args.classes:
        for method in args.methods:
            done = [r for r in rows if r["class"] == kind and r["method"] == method
                    and r.get("planning_cycle_ms_p95") is not None]
            print(f"{kind:>10} {method:>10} " + (f"{max(r['planning_cycle_ms_p95'] for r in done):6.1f} / "
                                               f"{max(r['planning_cycle_cpu_ms_p95'] for r in done):6.1f}"
                                               if done else "none flown"))
    print("\nTable 6 means over the passed missions:")
    means = {}
    for method in args.methods:
        done = [r for r in rows if r["method"] == method and r["passed"]]
        means[method] = {k: float(np.mean([r[k] for r in done])) for k in MEANS} if done else {}
        print(f"{method:>10} " + ("  ".join(f"{k} {v:.3f}" for k, v in means[method].items()) or "none passed"))
    out = args.out / "map_suite.json"
    out.write_text(json.dumps({"pass_rates": summary["pass_rates_split"], "means": means}, indent=1))
    print(f"wrote {out}; the report: {args.out / 'index.html'}")


if __name__ == "__main__":
    main()
