"""Does the regression suite catch real regressions? Re-fly every offline recording under each mutation.

    .venv/bin/python tests/tools/mutation_check.py [--json out/mutations.json]

Each mutation is a change a careless edit could make; the check passes when every mutation
makes at least one recording fail its comparison (gcs.recordings.compare) while the
unchanged code passes all of them. Not part of the suite: it flies every recording once per
mutation (about two minutes).
"""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path
from unittest import mock

import gcs.planning.planner as planner
import gcs.planning.runner as runner
from gcs.recordings import compare, load_recording, refly
from gcs.vehicle.params import P
from gcs.vehicle.simulation import Fleet

RECORDINGS = Path(__file__).parents[1] / "recordings"


class _StifferFleet(Fleet):
    """The simulated vehicles' position-loop reaching gain 20 % higher."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.params[:, P.POS_K] *= 1.2


def _scaled_steps(paths):
    def leader_paths(gridmap, start, target, steps, *args, **kwargs):
        return paths(gridmap, start, target, 1.1 * steps, *args, **kwargs)
    return leader_paths


def _weighted_costs(costs):
    def weighted(*args, **kwargs):
        j = costs(*args, **kwargs)
        j[:, 2] *= 2.0  # the obstacle-risk cost J3 counted twice
        return j
    return weighted


MUTATIONS = {
    "unchanged": contextlib.nullcontext,
    "controller gain +20 % (position reaching gain)": lambda: mock.patch.object(runner, "Fleet", _StifferFleet),
    "APF step normalisation: Delta_r flies 10 % faster": lambda: mock.patch.object(
        planner, "leader_paths", _scaled_steps(planner.leader_paths)),
    "cost weight: J3 x 2": lambda: mock.patch.object(planner, "costs", _weighted_costs(planner.costs)),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("out/mutations.json"))
    args = parser.parse_args()
    folders = sorted(p for p in RECORDINGS.iterdir() if (p / "recording.json").exists())
    results = {}
    for name, patch in MUTATIONS.items():
        results[name] = {}
        with patch():
            for folder in folders:
                recording = load_recording(folder)
                comparison = compare(recording, refly(recording))
                results[name][folder.name] = {"passed": comparison.passed, "why": comparison.explain(recording)}
                print(f"{name:<52} {folder.name:<10} {'passes' if comparison.passed else 'FAILS'}: "
                      f"{comparison.explain(recording)}", flush=True)
    caught = {name: not all(r["passed"] for r in rows.values()) for name, rows in results.items()}
    clean = not caught.pop("unchanged")
    print(f"unchanged code passes every recording: {clean}; mutations caught: "
          f"{sum(caught.values())} of {len(caught)}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"results": results, "caught": caught, "clean": clean}, indent=1))


if __name__ == "__main__":
    main()
