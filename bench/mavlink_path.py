"""What the MAVLink path costs: the paper mission by every flight path, side by side, in one run.

    .venv/bin/python bench/mavlink_path.py [--repeats 1] [--json bench/results/mavlink_path.json]

- offline (`gcs plan --path offline`): the executor and planner against the vehicle model, on
  virtual time, the planner charged nothing;
- virtual MAVLink (`gcs plan --path mavlink`): the whole station over in-memory MAVLink against
  simulated PX4 vehicles on virtual time, the planner charged its measured compute time;
- live, as `gcs demo` flies it: a `sim-bridge run` fleet over UDP, the ground station planning
  in real time, setpoints at 50 Hz, with the setpoint streams as the vehicles received them
  (kernel arrival stamps).

Each column says its wall time. Run it on a quiet machine: the live flight is real time, and
another busy process slows its planner and stretches its cycles.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.demo import fly
from gcs.mission.flight_paths import flight_paths

ROWS = (  # metric, label, format
    ("mean_speed_mps", "speed (m/s)", "{:.2f}"),
    ("tracking_error_m", "tracking error (m)", "{:.3f}"),
    ("formation_stability", "formation stability", "{:.1%}"),
    ("min_obstacle_clearance_m", "min clearance (m)", "{:.2f}"),
    ("flight_time_s", "flight time (s)", "{:.1f}"),
    ("reached_target", "reach target", "{}"),
    ("collision", "collision", "{}"),
)


def live_row(repeat: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        started = time.monotonic()
        mission, stats = fly(Path(tmp), base_port=25540 + 10 * repeat, api_port=8610 + repeat)
    streams = stats.get("setpoint_streams", {})
    res = mission["result"] or {}
    gaps = [s for s in streams.values() if s["setpoints"] > 1]
    return res | {"state": mission["state"], "reason": mission["reason"], "wall_s": time.monotonic() - started,
                  "setpoint_gap_p50_ms": max(s["gap_p50_ms"] for s in gaps),
                  "setpoint_gap_p99_ms": max(s["gap_p99_ms"] for s in gaps),
                  "setpoint_gap_max_ms": max(s["gap_max_ms"] for s in gaps)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=1, help="live flights (default: %(default)s)")
    parser.add_argument("--json", type=Path, default=Path("bench/results/mavlink_path.json"))
    args = parser.parse_args()
    paths = {}
    for name in ("offline", "mavlink"):
        print(f"{name}: gcs plan {PAPER_SCENARIO.name} --path {name}", flush=True)
        started = time.monotonic()
        flown = flight_paths()[name]()(load_scenario(PAPER_SCENARIO), progress=False)
        paths[name] = flown.result | {"state": flown.state.value, "reason": flown.reason,
                                      "wall_s": time.monotonic() - started}
    offline = paths["offline"]
    live = [paths["mavlink"]]
    for k in range(args.repeats):
        print(f"live flight {k + 1}/{args.repeats}: sim-bridge run + ground station over UDP", flush=True)
        live.append(live_row(k))
    columns = ["offline", "virtual MAVLink"] + [f"live {k + 1}" for k in range(len(live) - 1)]
    print(f"\n{'':<30}" + "".join(f"{c:>14}" for c in columns))
    for metric, label, fmt in ROWS:
        print(f"{label:<30}" + "".join(f"{fmt.format(r[metric]) if metric in r else '-':>14}"
                                       for r in [offline, *live]))
    none = {"p50": float("nan"), "p95": float("nan")}
    cycles = [offline["planning_cycle_ms"]] + [r.get("planning_cycle_ms", none) for r in live]
    print(f"{'planning cycle p50/p95 (ms)':<30}" + "".join(f"{c['p50']:>7.1f}/{c['p95']:<6.1f}" for c in cycles))
    for key, label in (("setpoint_gap_p50_ms", "setpoint gap p50, worst (ms)"),
                       ("setpoint_gap_p99_ms", "setpoint gap p99, worst (ms)"),
                       ("setpoint_gap_max_ms", "setpoint gap max, worst (ms)"),
                       ("late_cycles", "late cycles"), ("wall_s", "wall time, start to end (s)")):
        print(f"{label:<30}" + "".join(f"{r.get(key, float('nan')):>14.1f}" for r in [offline, *live]))
    if len(live) > 1:
        speed = np.array([r["mean_speed_mps"] for r in live[1:]])
        print(f"\nlive - offline speed: {np.mean(speed) - offline['mean_speed_mps']:+.2f} m/s (mean of {len(speed)})")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"offline": offline, "virtual_mavlink": live[0], "live": live[1:]}, indent=1,
                                    default=str))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
