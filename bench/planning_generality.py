"""The planner on seeded random obstacle fields: how often the proposed method reaches the target safely.

    .venv/bin/python bench/planning_generality.py [--fields 10] [--first 0] [--workers 2]
                                                  [--out out/bench/planning_generality]

The bar is at least 9 of 10 (tests/test_planning_mission.py holds it too). Each field is
`gcs.planning.random_fields.random_field(seed)`: 120 x 120 m, ten cylinders, the paper's
four-vehicle formation, calm air. Flown as a campaign (gcs campaign) on a local Ray instance;
its folder holds the results table and the report.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

from gcs.campaign.results import Results
from gcs.campaign.runner import run_campaign

COLUMNS = ("reached_target", "collision", "min_obstacle_clearance_m", "flight_time_s", "mean_speed_mps",
           "tracking_error_m", "formation_stability", "realtime_ratio")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fields", type=int, default=10)
    parser.add_argument("--first", type=int, default=0, help="seed of the first field (the test flies 0-9)")
    parser.add_argument("--workers", type=int, help="missions at once (default: every core)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/planning_generality"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.first, args.first + args.fields))
    document = args.out / "campaign.yaml"
    document.write_text(yaml.safe_dump({"name": "planning_generality", "record": "none",
                                        "scenarios": [{"random_field": {"seeds": seeds}}]}))
    run_campaign(document, args.out, workers=args.workers)
    results = Results(args.out / "results.sqlite")
    rows = sorted((r for r in results.rows() if r["map_seed"] in seeds), key=lambda r: r["map_seed"])
    results.close()
    print(f"{'seed':>4} " + " ".join(f"{c[:14]:>14}" for c in COLUMNS))
    for r in rows:
        print(f"{r['map_seed']:>4} " + " ".join(f"{r[c]:>14.2f}" if isinstance(r[c], float) else f"{r[c]!s:>14}"
                                               for c in COLUMNS))
    safe = sum(bool(r["reached_target"]) for r in rows)  # never with a collision (gcs.core.metrics.table6)
    print(f"reached the target without collision in {safe} of {len(rows)} fields")
    out = args.out / "planning_generality.json"
    out.write_text(json.dumps({"safe_arrivals": safe, "fields": [{c: r[c] for c in ("map_seed", *COLUMNS)}
                                                                 for r in rows]}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
