"""Does the regression suite catch real regressions? Re-fly the recordings under each mutation.

    .venv/bin/python tests/tools/mutation_check.py [--json out/mutations.json] [--only NAME ...]

Each mutation is a change a careless edit could make; the check passes when every mutation
makes at least one recording fail its comparison (gcs.mission.recordings.compare, what
tests/test_regression_recordings.py asserts in the fast tier) while the unchanged code passes
all of them. Every recording is flown on virtual time in this process, planner, station and
simulated vehicles alike, so a mutation patched here reaches every path it touches: the
controller gain, the APF step and the J3 weight both paths, the frame mapping the MAVLink path
(the offline path flies the vehicle model without frames). It takes minutes, not seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np

import gcs.mission.direct as direct
import gcs.planning.planner as planner
import sim_bridge.fleet as sim_fleet
from gcs.core.frames import VehicleFrame
from gcs.link.station import Vehicle
from gcs.mission.recordings import compare, load_recording, refly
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


_TURN = np.radians(0.5)
_ROTATION = np.array([[np.cos(_TURN), -np.sin(_TURN), 0.0], [np.sin(_TURN), np.cos(_TURN), 0.0], [0.0, 0.0, 1.0]])


class _TurnedFrame(VehicleFrame):
    """World -> local NED half a degree off about the vehicle's origin (a heading slip in the projection)."""

    def to_local(self, p_enu):
        offset = np.asarray(p_enu, dtype=np.float64) - self.origin_enu
        return super().to_local(self.origin_enu + offset @ _ROTATION.T)


_stream = Vehicle.stream


def _turned_stream(self, frame, *args):
    """The station's setpoint streams only: the simulated vehicles keep the true frames."""
    return _stream(self, _TurnedFrame(frame.origin_enu), *args)


@contextlib.contextmanager
def _both(*patches):
    with contextlib.ExitStack() as stack:
        for p in patches:
            stack.enter_context(p)
        yield


# name: (patch, the recording paths it reaches)
MUTATIONS = {
    "unchanged": (contextlib.nullcontext, {"offline", "mavlink"}),
    "controller gain +20 % (position reaching gain)": (
        lambda: _both(mock.patch.object(direct, "Fleet", _StifferFleet),
                      mock.patch.object(sim_fleet, "Fleet", _StifferFleet)), {"offline", "mavlink"}),
    "APF step normalisation: Delta_r flies 10 % faster": (
        lambda: mock.patch.object(planner, "leader_paths", _scaled_steps(planner.leader_paths)),
        {"offline", "mavlink"}),
    "cost weight: J3 x 2": (lambda: mock.patch.object(planner, "costs", _weighted_costs(planner.costs)),
                            {"offline", "mavlink"}),
    "frame mapping: world -> local NED turned 0.5 degree": (
        lambda: mock.patch.object(Vehicle, "stream", _turned_stream), {"mavlink"}),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("out/mutations.json"))
    parser.add_argument("--only", nargs="*", help="run only the mutations whose names start with these words")
    args = parser.parse_args()
    folders = sorted(p for p in RECORDINGS.iterdir() if (p / "recording.json").exists())
    results = {}
    for name, (patch, paths) in MUTATIONS.items():
        if args.only and not any(name.startswith(w) for w in args.only):
            continue
        results[name] = {}
        with patch():
            for folder in folders:
                recording = load_recording(folder)
                if recording.options["path"] not in paths:
                    continue
                with tempfile.TemporaryDirectory(prefix="mutation-") as work:
                    try:
                        comparison = compare(recording, refly(recording, Path(work)).mission)
                        passed, why = comparison.passed, comparison.explain(recording)
                    except Exception as exc:  # a mission that cannot fly at all fails its regression test too
                        passed, why = False, f"the re-flight failed: {exc}"
                results[name][folder.name] = {"passed": passed, "why": why}
                print(f"{name:<52} {folder.name:<22} {'passes' if passed else 'FAILS'}: {why}", flush=True)
    caught = {name: not all(r["passed"] for r in rows.values()) for name, rows in results.items()}
    clean = not caught.pop("unchanged") if "unchanged" in caught else None  # None: not flown (--only)
    print(f"unchanged code passes every recording: {'not flown' if clean is None else clean}; mutations caught: "
          f"{sum(caught.values())} of {len(caught)}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"results": results, "caught": caught, "clean": clean}, indent=1))


if __name__ == "__main__":
    main()
