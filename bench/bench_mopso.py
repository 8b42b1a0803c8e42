"""Our MOPSO against pymoo's MOPSO-CD and NSGA-II on one planning cycle's problem.

    .venv/bin/python bench/bench_mopso.py [--seeds 5] [--json bench/results/mopso.json]

The problem is the planner's own: minimise [J1..J4] over (Delta_r, k_rep) for the paper
formation at the start of the paper scenario, moving at 8 m/s, with the CNN-LSTM predictor.
Every optimiser gets the same number of evaluations as one planning cycle (particles x
(iterations + 1)). Hypervolume is computed on objectives normalised over the union of all
fronts found, with reference point 1.1 in every objective; time is the optimiser's wall time.
Needs pymoo (`pip install pymoo`); the project does not depend on it otherwise.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from pymoo.algorithms.moo.mopso_cd import MOPSO_CD
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.problem import Problem as PymooProblem
from pymoo.indicators.hv import HV
from pymoo.optimize import minimize

from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.mopso import mopso, non_dominated
from gcs.planning.planner import Memory, Problem, evaluate, single_threaded
from gcs.prediction.predictors import load_predictor


def planning_problem():
    scenario = load_scenario(PAPER_SCENARIO)
    types = scenario.formation.vehicle_types(load_vehicle_types())
    predictor = load_predictor(scenario.planner.predictor, types)
    problem = Problem.build(scenario, types, predictor)
    history = np.zeros((len(types), predictor.history_length, 12))
    history[:, :, :3] = scenario.starts()[:, None]
    history[:, :, 3:5] = 8.0 / np.sqrt(2)
    memory = Memory(velocity=np.array([8.0, 8.0, 0.0]) / np.sqrt(2))
    s = scenario.planner
    bounds = (np.array([s.step_range.low, s.rp_range.low]), np.array([s.step_range.high, s.rp_range.high]))
    return scenario, (lambda x: evaluate(problem, scenario.formation.leader_start, history, x, memory)), bounds


class _Wrapped(PymooProblem):
    def __init__(self, f, low, high):
        super().__init__(n_var=2, n_obj=4, xl=low, xu=high)
        self.f = f

    def _evaluate(self, x, out, *args, **kwargs):
        out["F"] = self.f(np.atleast_2d(x))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--json", type=Path, default=Path("bench/results/mopso.json"))
    args = parser.parse_args()
    single_threaded()  # as the planner runs (gcs.planning.planner.single_threaded)
    scenario, f, (low, high) = planning_problem()
    settings = scenario.planner.mopso
    generations = settings.iterations + 1
    f(np.array([[low[0], low[1]]]))  # compile and trace before timing
    fronts: dict[str, list] = {"ours": [], "pymoo MOPSO-CD": [], "pymoo NSGA-II": []}
    times: dict[str, list] = {k: [] for k in fronts}
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        archive = mopso(f, low, high, settings, np.random.default_rng(seed))
        times["ours"].append(time.perf_counter() - t0)
        fronts["ours"].append(archive.f)
        for name, algorithm in (("pymoo MOPSO-CD", MOPSO_CD(pop_size=settings.particles)),
                                ("pymoo NSGA-II", NSGA2(pop_size=settings.particles))):
            t0 = time.perf_counter()
            res = minimize(_Wrapped(f, low, high), algorithm, ("n_gen", generations), seed=seed, verbose=False)
            times[name].append(time.perf_counter() - t0)
            fronts[name].append(np.atleast_2d(res.F))
    union = np.concatenate([g for runs in fronts.values() for g in runs])
    union = union[non_dominated(union)]
    lo, hi = union.min(axis=0), union.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    hv = HV(ref_point=np.full(4, 1.1))
    rows = {}
    print(f"{'optimiser':<16} {'hypervolume':>12} {'(min..max)':>16} {'time ms':>9} {'front size':>11}")
    for name in fronts:
        values = [float(hv((np.clip(g, lo, None) - lo) / span)) for g in fronts[name]]
        rows[name] = {"hypervolume": values, "seconds": times[name], "front_sizes": [len(g) for g in fronts[name]]}
        print(f"{name:<16} {np.mean(values):>12.4f} {f'{min(values):.3f}..{max(values):.3f}':>16} "
              f"{1e3 * np.mean(times[name]):>9.1f} {np.mean(rows[name]['front_sizes']):>11.1f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"evaluations": settings.particles * generations, "results": rows}, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
