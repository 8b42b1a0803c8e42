"""Recorded missions re-flown: the ground station must still fly them the way they were recorded.

Each folder under tests/recordings/ holds a mission recorded with `gcs record` (its
recording.json says how) and is re-flown the same way on virtual time:

- ``offline``: the mission executor and planner against the vehicle model;
- ``mavlink``: the whole ground station over in-memory MAVLink against simulated PX4 vehicles,
  with the recording's packet loss and abort, each planning cycle charged a fixed compute time.

Both repeat bit for bit on one machine; the bars (gcs.mission.recordings) leave room for float round-off
elsewhere: at most 5 % of samples more than 0.15 m off the recorded trajectory after time
alignment, every metric within METRIC_TOLERANCES, and the same outcome (reached, collided,
completed / failed / aborted and why). A MAVLink re-flight's own .tlog replayed (`gcs replay`)
must also agree with the result the executor computed live (REPLAY_TOLERANCES).

A failure names the vehicle, the time and the deviation, and writes a plot of both flights.
"""

from pathlib import Path

import pytest

from gcs.core.plots import plot_regression
from gcs.link.replay import replay
from gcs.mission.recordings import REPLAY_TOLERANCES, compare, load_recording, refly, run_folder

RECORDINGS = sorted(p for p in (Path(__file__).parent / "recordings").iterdir() if (p / "recording.json").exists())
ARTIFACTS = Path(__file__).parents[1] / "out" / "regression"


# the two slowest re-flights are left to the full suite: every mutation they catch is also caught by the pocket
# (offline) and the aborted paper flight over MAVLink (tests/tools/mutation_check.py), which stay in the fast tier
SLOW = {"paper", "paper_mavlink_loss10"}


@pytest.mark.parametrize("folder", [pytest.param(p, id=p.name, marks=[pytest.mark.slow] if p.name in SLOW else [])
                                    for p in RECORDINGS])
@pytest.mark.slow
def test_recorded_mission_flies_as_recorded(folder, tmp_path):
    recording = load_recording(folder)
    flown = refly(recording, tmp_path)
    mission = flown.mission
    result = compare(recording, mission)
    vehicle, at, metres = result.worst
    print(f"{folder.name}: {result.deviating_share:.1%} of samples over the limit, p95 {result.p95:.3f} m, worst "
          f"{metres:.3f} m (vehicle index {vehicle}, t {at:.2f} s, shift {result.shift:+.2f} s); " + ", ".join(
              f"{k} {recording.info['metrics'][k]:.4f} -> {mission.metrics[k]:.4f}" for k in recording.info["metrics"]))
    if not result.passed:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        plot = ARTIFACTS / f"{folder.name}.png"
        plot_regression(recording, mission, plot, title=f"{folder.name}: {result.explain(recording)}")
        pytest.fail(f"{folder.name}: {result.explain(recording)} (plot: {plot})")
    if recording.options["path"] != "mavlink":
        return
    # the ground station's live result against `gcs replay` of the log it wrote meanwhile
    replayed = replay(run_folder(tmp_path) / "flight.tlog", recording.scenario).metrics
    for key, (absolute, relative) in REPLAY_TOLERANCES.items():
        live = flown.result[key]
        assert abs(replayed[key] - live) <= absolute + relative * abs(live), (
            f"{folder.name}: replay of the live .tlog gives {key} {replayed[key]:.4f}, the live result {live:.4f}")
    if flown.state.value != "aborted":  # an abort ends mid-flight, where the leader's arrival is not settled
        for key in ("reached_target", "collision"):
            assert replayed[key] == flown.result[key], key
