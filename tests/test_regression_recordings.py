"""Recorded missions re-flown: the planner and simulator must still fly them the way they were recorded.

Each folder under tests/recordings/ holds a mission recorded with `gcs record` (its
recording.json says how). The comparison is by deviation (gcs.recordings): at most 5 % of
samples more than 0.15 m off the recorded trajectory after time alignment, every metric
within its tolerance (gcs.recordings.METRIC_TOLERANCES), the same discrete outcome. A failure
names the vehicle, the time and the deviation, and writes a plot of both flights.
"""

from pathlib import Path

import pytest

from gcs.plots import plot_regression
from gcs.recordings import compare, load_recording, refly

RECORDINGS = sorted(p for p in (Path(__file__).parent / "recordings").iterdir() if (p / "recording.json").exists())
ARTIFACTS = Path(__file__).parents[1] / "out" / "regression"


@pytest.mark.parametrize("folder", RECORDINGS, ids=[p.name for p in RECORDINGS])
def test_recorded_mission_flies_as_recorded(folder):
    recording = load_recording(folder)
    mission = refly(recording)
    result = compare(recording, mission)
    if not result.passed:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        plot = ARTIFACTS / f"{folder.name}.png"
        plot_regression(recording, mission, plot, title=f"{folder.name}: {result.explain(recording)}")
        pytest.fail(f"{folder.name}: {result.explain(recording)} (plot: {plot})")
