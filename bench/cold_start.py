"""What the numba kernels cost to compile on a first run, and the speed each compile option buys.

    .venv/bin/python bench/cold_start.py [--json bench/results/cold_start.json]

Each variant runs in a child process with an empty cache folder of its own:

- ``shipped``: the options in the code (``@kernel``; ``inline=True`` on the vehicle model's per-step helpers);
- ``no inline``: every kernel compiled on its own, ``inline=True`` ignored;
- ``inline all``: every helper inlined into its callers, the planner's as well.

The child compiles with the jobs of ``gcs warmup`` (the vehicle's, then the planner's), recording numba's
compile events: a kernel's seconds include the helpers compiled or inlined into it. It then times the work the
kernels exist for, compiled: a 10 ms chunk of 16 simulated vehicles in gusty wind (best of 200), and one planning
cycle of the paper's mission per predictor (median of 7), in children interleaved round by round, each figure the
median of its rounds. One more child loads the shipped variant's cache, as every run after the first does.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VARIANTS = ("shipped", "no inline", "inline all")
PREDICTORS = ("mass_point", "physics", "cnn_lstm_stream")


def _patch(variant: str) -> None:
    """Make every later ``@kernel`` compile with ``variant``'s options (before any kernel module is imported)."""
    import gcs.core.jit as jit

    shipped = jit.kernel
    if variant == "no inline":
        jit.kernel = lambda function=None, *, inline=False: shipped(function)
    elif variant == "inline all":
        jit.kernel = lambda function=None, *, inline=False: shipped(function, inline=True)


def _compile_seconds(records) -> dict[str, float]:
    """Inclusive seconds of each outermost compile, by kernel name."""
    from numba.core.event import EventStatus

    seconds: dict[str, float] = {}
    stack: list[float] = []
    for stamp, event in records:
        if event.status == EventStatus.START:
            stack.append(stamp)
        else:
            started = stack.pop()
            if not stack:
                dispatcher = event.data["dispatcher"]
                name = f"{dispatcher.py_func.__module__.removeprefix('gcs.')}.{dispatcher.py_func.__name__}"
                seconds[name] = seconds.get(name, 0.0) + stamp - started
    return seconds


def _fleet_chunk_ms(repeats: int = 200) -> float:
    import numpy as np

    from gcs.core.vehicle_types import load_vehicle_types
    from gcs.vehicle.simulation import Fleet
    from gcs.vehicle.warmup import WIND

    types = list(load_vehicle_types().values())
    fleet_types = [types[i % len(types)] for i in range(16)]
    starts = np.array([[2.0 * i, 0.0, 5.0] for i in range(16)])
    fleet = Fleet(fleet_types, Fleet.hovering_at(starts), WIND)
    refs = np.repeat(starts[None], 10, axis=0)
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        fleet.run(refs)
        best = min(best, time.perf_counter() - started)
    return 1e3 * best


def _cycle_ms(predictor: str, cycles: int = 7) -> float:
    import numpy as np

    from gcs.planning.planner import plan_cycle, single_threaded, warm_up
    from gcs.planning.warmup import paper_problem

    single_threaded()
    problem, leader, history = paper_problem(predictor)
    warm_up(problem, leader, history)
    rng, memory, times = np.random.default_rng(0), None, []
    for _ in range(cycles):
        started = time.perf_counter()
        memory = plan_cycle(problem, leader, history, rng, memory).memory
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times))


def compile_child(variant: str) -> dict:
    _patch(variant)
    from numba.core.event import install_recorder

    from gcs.planning import warmup as planner
    from gcs.vehicle import warmup as vehicle

    jobs: dict[str, float] = {}
    with install_recorder("numba:compile") as recorder:
        for job in (*vehicle.JOBS, *planner.JOBS):
            started = time.perf_counter()
            job.run()
            jobs[job.name] = time.perf_counter() - started
    return {"jobs_s": jobs, "compile_s": _compile_seconds(recorder.buffer)}


def work_child(variant: str) -> dict:
    _patch(variant)
    return {"fleet chunk, 16 vehicles (ms)": _fleet_chunk_ms()} | {f"cycle, {p} (ms)": _cycle_ms(p) for p in PREDICTORS}


def run_child(mode: str, variant: str, cache: Path) -> dict:
    env = os.environ | {"NUMBA_CACHE_DIR": str(cache)}
    done = subprocess.run([sys.executable, __file__, "--child", mode, variant], env=env, check=True,
                          capture_output=True, text=True)
    return json.loads(done.stdout.splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("bench/results/cold_start.json"))
    parser.add_argument("--rounds", type=int, default=3, help="timing children per variant, interleaved")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        mode, variant = args.child
        print(json.dumps((compile_child if mode == "compile" else work_child)(variant)))
        return
    results = {}
    with tempfile.TemporaryDirectory(prefix="cold-start-") as tmp:
        for variant in VARIANTS:
            print(f"{variant}: a child process compiles into an empty cache ...", file=sys.stderr, flush=True)
            results[variant] = run_child("compile", variant, Path(tmp) / variant)
        print("shipped again: a child process loads that cache ...", file=sys.stderr, flush=True)
        results["warm cache"] = run_child("compile", "shipped", Path(tmp) / "shipped")
        rounds = {v: [] for v in VARIANTS}
        for r in range(args.rounds):  # interleaved, so that the machine's other load falls on every variant alike
            print(f"timing round {r + 1}/{args.rounds} ...", file=sys.stderr, flush=True)
            for variant in VARIANTS:
                rounds[variant].append(run_child("work", variant, Path(tmp) / variant))
    for variant in VARIANTS:
        results[variant]["work_ms"] = {k: statistics.median(r[k] for r in rounds[variant]) for k in rounds[variant][0]}
    kernels = sorted({k for v in VARIANTS for k in results[v]["compile_s"]},
                     key=lambda k: -results["shipped"]["compile_s"].get(k, 0.0))
    width = max(len(k) for k in kernels)
    print("compile seconds of each kernel called from Python (its helpers included), cold")
    print(f"{'kernel':<{width}} " + " ".join(f"{v:>10}" for v in VARIANTS))
    for k in kernels:
        print(f"{k:<{width}} " + " ".join(f"{results[v]['compile_s'].get(k, 0.0):>10.1f}" for v in VARIANTS))
    print(f"{'all kernels':<{width}} " + " ".join(f"{sum(results[v]['compile_s'].values()):>10.1f}" for v in VARIANTS))
    print(f"{'gcs warmup jobs, wall':<{width}} "
          + " ".join(f"{sum(results[v]['jobs_s'].values()):>10.1f}" for v in VARIANTS)
          + f"   (warm cache: {sum(results['warm cache']['jobs_s'].values()):.1f} s)")
    print("\nwhat the compiled kernels do, and each variant's time relative to shipped")
    work = list(results["shipped"]["work_ms"])
    w = max(len(k) for k in work)
    print(f"{'work':<{w}} " + " ".join(f"{v:>18}" for v in VARIANTS))
    for k in work:
        base = results["shipped"]["work_ms"][k]
        print(f"{k:<{w}} " + " ".join(f"{results[v]['work_ms'][k]:>9.2f} ({results[v]['work_ms'][k] / base:4.2f}x)"
                                      for v in VARIANTS))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
