"""Recorded missions re-flown: the ground station must still fly them the way they were recorded.

Each folder under tests/recordings/ holds a mission recorded with `gcs record` (its
recording.json says how) and is re-flown by the same path:

- ``offline``: the planner and simulator in one loop, bit-reproducible for the fixed seeds; at most
  5 % of samples more than 0.15 m off the recorded trajectory after time alignment, every metric
  within gcs.recordings.METRIC_TOLERANCES, the same outcome (reached, collided).
- ``mavlink``: a `sim-bridge run` fleet over real UDP, the ground station's links, mission manager
  and executor in real time (about 50 s for the paper flight), with the recording's packet loss and
  abort. Its timing is not reproducible, so the bars are gcs.recordings.MAVLINK_* (set from the
  measured spread of unchanged re-flights), and the discrete outcome (reached, collided, completed /
  failed / aborted and why) must be equal. The re-flight's own .tlog replayed (`gcs replay`) must
  also agree with the result.json the ground station wrote live (gcs.recordings.REPLAY_TOLERANCES).

A failure names the vehicle, the time and the deviation, and writes a plot of both flights.
"""

from pathlib import Path

import pytest

from gcs.plots import plot_regression
from gcs.recordings import REPLAY_TOLERANCES, compare, fly_mavlink, load_recording, refly
from gcs.replay import replay

RECORDINGS = sorted(p for p in (Path(__file__).parent / "recordings").iterdir() if (p / "recording.json").exists())
ARTIFACTS = Path(__file__).parents[1] / "out" / "regression"


def _fail(folder, recording, mission, result):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    plot = ARTIFACTS / f"{folder.name}.png"
    plot_regression(recording, mission, plot, title=f"{folder.name}: {result.explain(recording)}")
    pytest.fail(f"{folder.name}: {result.explain(recording)} (plot: {plot})")


# A MAVLink re-flight is real time: a machine too busy to plan within the 100 ms cycle flies a different mission
# (measured here, 2 cores shared with two other engineers' test runs at load 3-4: the planning cycle's p50 went from
# 48 to 94-114 ms and the paper flight with 10 % loss failed in 3 of 4 tries: left the formation, breached an
# obstacle, the planner fell behind). So a re-flight that does not match is flown again, up to ATTEMPTS in all, and
# the test fails only when none matches; every attempt is reported. A real regression (the frame-mapping mutation)
# fails every attempt. An attempt whose planner did not keep real time (planning cycle p95 over the 100 ms cycle it
# plans, or the executor's "the planner fell behind") did not fly under the recording's conditions (recorded at p95
# 89-143 ms): when every attempt failed so, the test is skipped with the figures instead of failed, since it says
# nothing about the code (the planner's own speed has its tests and benchmarks).
ATTEMPTS = 3
REAL_TIME_P95_MS = 150.0  # the 100 ms cycle and half again: the abort recording itself was made at p95 143 ms


@pytest.mark.parametrize("folder", [
    pytest.param(p, id=p.name, marks=[pytest.mark.realtime, pytest.mark.subprocess])  # sim-bridge, real time
    if load_recording(p).info["path"] == "mavlink" else pytest.param(p, id=p.name) for p in RECORDINGS])
def test_recorded_mission_flies_as_recorded(folder, tmp_path):
    recording = load_recording(folder)
    if recording.info["path"] != "mavlink":
        mission = refly(recording)
        result = _report(folder, recording, mission)
        if not result.passed:
            _fail(folder, recording, mission, result)
        return
    m = recording.info["mavlink"]
    attempts, overloaded = [], 0
    for attempt in range(ATTEMPTS):
        flight = fly_mavlink(recording.scenario, tmp_path / str(attempt), m["loss_pct"], m["abort_at_s"], m["seed"])
        mission = flight.mission
        cycle = (mission.metrics.get("planning_cycle_ms") or {}) if mission is not None else {}
        print(f"{folder.name} attempt {attempt + 1}: {flight.state} ({flight.reason}), wall {flight.wall_s:.0f} s, "
              f"planning cycle p50 {cycle.get('p50', float('nan')):.0f} ms p95 {cycle.get('p95', float('nan')):.0f} ms")
        if mission is None:
            attempts.append(f"attempt {attempt + 1}: never flew: {flight.state}: {flight.reason}")
            continue
        result = _report(folder, recording, mission)
        if result.passed:
            break
        overloaded += cycle.get("p95", 0.0) > REAL_TIME_P95_MS or "planner fell behind" in (flight.reason or "")
        attempts.append(f"attempt {attempt + 1} ({flight.state}, planning p95 {cycle.get('p95', float('nan')):.0f} ms):"
                        f" {result.explain(recording)}")
    else:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        plot = ARTIFACTS / f"{folder.name}.png"
        if mission is not None:
            plot_regression(recording, mission, plot, title=f"{folder.name}: {attempts[-1]}")
        if overloaded == ATTEMPTS:
            pytest.skip(f"{folder.name}: the machine did not keep real time in any of {ATTEMPTS} re-flights "
                        f"(planning cycle p95 over {REAL_TIME_P95_MS:g} ms): " + " | ".join(attempts))
        pytest.fail(f"{folder.name}: no re-flight of {ATTEMPTS} matches the recording: " + " | ".join(attempts)
                    + f" (plot of the last: {plot})")
    # the ground station's live result against `gcs replay` of the log it wrote meanwhile
    replayed = replay(flight.run / "flight.tlog", recording.scenario).metrics
    print(f"{folder.name}: replay - live: " + ", ".join(f"{k} {replayed[k] - flight.result[k]:+.4f}"
                                                       for k in REPLAY_TOLERANCES))
    for key, (absolute, relative) in REPLAY_TOLERANCES.items():
        live = flight.result[key]
        assert abs(replayed[key] - live) <= absolute + relative * abs(live), (
            f"{folder.name}: replay of the live .tlog gives {key} {replayed[key]:.4f}, the live result {live:.4f}")
    if flight.result["state"] != "aborted":  # an abort ends mid-flight, where the leader's arrival is not settled
        for key in ("reached_target", "collision"):
            assert replayed[key] == flight.result[key], key


def _report(folder, recording, mission):
    result = compare(recording, mission)
    vehicle, at, metres = result.worst
    print(f"{folder.name}: {result.deviating_share:.1%} of samples over {result.limit} m, p95 {result.p95:.3f} m, "
          f"worst {metres:.3f} m "
          f"(vehicle index {vehicle}, t {at:.2f} s, shift {result.shift:+.2f} s); " + ", ".join(
              f"{k} {recording.info['metrics'][k]:.4f} -> {mission.metrics[k]:.4f}" for k in recording.info["metrics"]))
    return result
