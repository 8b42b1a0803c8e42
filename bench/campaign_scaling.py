"""One campaign on 1 worker and on 2, side by side: wall time, speed-up, and whether every mission came out the same.

    .venv/bin/python bench/campaign_scaling.py [--document clutter] [--workers 1 2] [--engine ray]
                                               [--json out/bench/campaign_scaling.json]

Each run starts from an empty folder (out/bench/campaign_scaling/W-workers) and its own engine (a
local Ray instance of W CPUs, with its start-up inside the time). "The same" is every column of the
results table but the machine's measurements (the planner's compute and cycle times, the task's
seconds, where and when it ran): the flights are on virtual time and must repeat bit for bit.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from pathlib import Path

from gcs.campaign.results import Results, flight_columns
from gcs.campaign.runner import run_campaign


def same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def differences(first: list[dict], second: list[dict]) -> list[str]:
    """Every (key, column) whose value differs between two runs' rows."""
    other = {r["key"]: flight_columns(r) for r in second}
    found = [f"{r['key']}: only in the first run" for r in first if r["key"] not in other]
    for r in first:
        mine, theirs = flight_columns(r), other.get(r["key"], {})
        found += [f"{r['key']}.{k}: {mine.get(k)!r} against {theirs.get(k)!r}"
                  for k in sorted(mine.keys() | theirs.keys()) if r["key"] in other and not same(mine.get(k),
                                                                                                theirs.get(k))]
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--document", default="clutter", help="a campaign document or a packaged name")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--engine", choices=("ray", "processes"), default="ray")
    parser.add_argument("--json", type=Path, default=Path("out/bench/campaign_scaling.json"))
    args = parser.parse_args()
    runs = []
    for workers in args.workers:
        out = Path("out/bench/campaign_scaling") / f"{workers}-workers"
        shutil.rmtree(out, ignore_errors=True)
        began = time.perf_counter()
        summary = run_campaign(args.document, out, workers=workers, engine=args.engine)
        wall = time.perf_counter() - began
        results = Results(out / "results.sqlite")
        rows = results.rows()
        results.close()
        runs.append({"workers": workers, "wall_s": wall, "tasks": summary["tasks"], "passed": summary["passed"],
                     "task_cpu_s": sum(r["seconds"] for r in rows), "rows": rows})
    base = runs[0]
    print(f"\n{'workers':>7} {'wall (s)':>9} {'tasks':>6} {'passed':>6} {'tasks/min':>9} {'speed-up':>8}  "
          "same flights as the first")
    report = []
    for run in runs:
        diff = differences(base["rows"], run["rows"])
        speedup = base["wall_s"] / run["wall_s"]
        print(f"{run['workers']:>7} {run['wall_s']:>9.1f} {run['tasks']:>6} {run['passed']:>6} "
              f"{60 * run['tasks'] / run['wall_s']:>9.1f} {speedup:>8.2f}  "
              + ("yes, every column" if not diff else f"NO: {len(diff)} differences, e.g. {diff[:3]}"))
        report.append({k: v for k, v in run.items() if k != "rows"} | {"speedup": speedup, "differences": diff})
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"document": args.document, "engine": args.engine, "runs": report}, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
