"""The planner on seeded random obstacle fields: how often the proposed method reaches the target safely.

    .venv/bin/python bench/planning_generality.py [--fields 10] [--first 0] [--json out.json]

Issue 4 asks for at least 9 of 10. Each field is `gcs.planning.random_fields.random_field(seed)`:
120 x 120 m, ten cylinders, the paper's four-vehicle formation, calm air.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs.mission.flight_paths import fly_offline
from gcs.planning.random_fields import random_field

COLUMNS = ("reached_target", "collision", "min_obstacle_clearance_m", "flight_time_s", "mean_speed_mps",
           "tracking_error_m", "formation_stability", "realtime_ratio")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fields", type=int, default=10)
    parser.add_argument("--first", type=int, default=0, help="seed of the first field (the test flies 0-9)")
    parser.add_argument("--json", type=Path, default=Path("bench/results/planning_generality.json"))
    args = parser.parse_args()
    rows = []
    print(f"{'seed':>4} " + " ".join(f"{c[:14]:>14}" for c in COLUMNS))
    for seed in range(args.first, args.first + args.fields):
        m = fly_offline(random_field(seed), progress=False).mission.metrics
        rows.append({"seed": seed, **{c: m[c] for c in COLUMNS}})
        print(f"{seed:>4} " + " ".join(f"{m[c]:>14.2f}" if isinstance(m[c], float) else f"{m[c]!s:>14}"
                                       for c in COLUMNS), flush=True)
    safe = sum(r["reached_target"] for r in rows)  # never with a collision (gcs.metrics.table6)
    print(f"reached the target without collision in {safe} of {len(rows)} fields")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"safe_arrivals": safe, "fields": rows}, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
