"""Recorded missions as regression references: record one, re-fly it, say how far the re-flight strays.

A recording is a folder: ``scenario.yaml`` (the document as flown), ``trajectory.npz`` (every
vehicle's position and target, decimated to ``SAMPLE_RATE`` Hz, float32: a 30 s four-vehicle
flight is about 60 kB) and ``recording.json`` (how it was recorded, its Table 6 metrics and
its discrete outcome). This module covers missions flown by the offline path (planner and
simulator, ``gcs record``); the comparison is by deviation, not by bytes, so it also serves
flights whose timing is not bit-reproducible.
"""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from gcs.planning.runner import Mission, fly_mission
from gcs.planning.scenario import Scenario, load_scenario
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.dynamics import DT

SAMPLE_RATE = 20  # Hz: fine enough for a 0.15 m deviation check at 10 m/s (0.5 m between samples is interpolated)
DEVIATION_LIMIT = 0.15  # m from the recorded trajectory ...
DEVIATING_SHARE = 0.05  # ... for at most this share of samples (issue 7)
MAX_SHIFT = 0.5  # s: the largest time offset the alignment searches
# allowed change of each metric: (absolute, relative); what a re-flight on another machine or library build may
# move without the flight having changed (float round-off grows through 300 chaotic planning choices)
METRIC_TOLERANCES = {
    "total_distance_m": (1.0, 0.02),
    "flight_time_s": (0.5, 0.02),
    "mean_speed_mps": (0.1, 0.02),
    "tracking_error_m": (0.03, 0.1),
    "formation_stability": (0.02, 0.0),
    "min_obstacle_clearance_m": (0.3, 0.0),
}
OUTCOMES = ("reached_target", "collision")


@dataclass
class Recording:
    """A recorded mission: its scenario, its decimated trajectory and what it measured."""

    scenario: Scenario
    time: np.ndarray  # (T,) s
    positions: np.ndarray  # (T, N, 3) m
    targets: np.ndarray  # (T, N, 3) m
    info: dict  # how it was recorded, metrics, outcome

    @property
    def wind(self) -> Disturbances | None:
        return Disturbances.load(self.info["wind"]) if self.info.get("wind") else None


def decimate(mission: Mission) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time, positions, targets) of a flown mission at ``SAMPLE_RATE`` Hz."""
    stride = round(1.0 / (SAMPLE_RATE * DT))
    return (mission.time[::stride], mission.state[::stride, :, :3].astype(np.float32),
            mission.targets[::stride].astype(np.float32))


def record(scenario: Scenario, out: Path, wind: str | None = None, command: str = "") -> Recording:
    """Fly ``scenario`` offline and write it as a recording in folder ``out``."""
    mission = fly_mission(scenario, Disturbances.load(wind) if wind else None)
    t, positions, targets = decimate(mission)
    info = {
        "name": scenario.name, "path": "offline", "command": command, "wind": wind,
        "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "commit": _commit(),
        "sample_rate_hz": SAMPLE_RATE, "metrics": {k: v for k, v in mission.metrics.items() if k in METRIC_TOLERANCES},
        "outcome": {k: mission.metrics[k] for k in OUTCOMES},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False))
    np.savez_compressed(out / "trajectory.npz", time=t, positions=positions, targets=targets)
    (out / "recording.json").write_text(json.dumps(info, indent=1))
    return Recording(scenario, t, positions, targets, info)


def load_recording(folder: Path) -> Recording:
    data = np.load(folder / "trajectory.npz")
    info = json.loads((folder / "recording.json").read_text())
    return Recording(load_scenario(folder / "scenario.yaml"), data["time"], data["positions"], data["targets"], info)


@dataclass
class Comparison:
    """How a re-flight differs from its recording."""

    shift: float  # s added to the re-flight's clock that aligns it best
    deviating_share: float  # share of samples with some vehicle more than DEVIATION_LIMIT off
    worst: tuple[int, float, float]  # (vehicle index, recorded time s, deviation m) of the largest deviation
    metric_changes: dict[str, tuple[float, float]]  # metric: (recorded, re-flown), those out of tolerance
    outcome_changes: dict[str, tuple[bool, bool]]  # outcome: (recorded, re-flown), those that differ

    @property
    def passed(self) -> bool:
        return self.deviating_share <= DEVIATING_SHARE and not self.metric_changes and not self.outcome_changes

    def explain(self, recording: Recording) -> str:
        vehicle, at, metres = self.worst
        sysid = recording.scenario.formation.vehicles[vehicle].sysid
        lines = [f"{self.deviating_share:.1%} of samples deviate by more than {DEVIATION_LIMIT} m "
                 f"(allowed {DEVIATING_SHARE:.0%}); worst: vehicle {sysid} at t = {at:.2f} s, {metres:.2f} m "
                 f"(time shift {self.shift:+.2f} s)"]
        lines += [f"{k}: recorded {a:.3f}, re-flown {b:.3f}" for k, (a, b) in self.metric_changes.items()]
        lines += [f"{k}: recorded {a}, re-flown {b}" for k, (a, b) in self.outcome_changes.items()]
        return "; ".join(lines)


def compare(recording: Recording, mission: Mission) -> Comparison:
    """Deviation of ``mission`` from ``recording`` after the best time shift, and changed metrics and outcomes."""
    t, positions, _ = decimate(mission)
    shifts = np.arange(-MAX_SHIFT, MAX_SHIFT + 1e-9, 1.0 / SAMPLE_RATE)
    best = None
    for shift in shifts:
        flown = _positions_at(t + shift, positions, recording.time)
        deviation = np.linalg.norm(flown - recording.positions, axis=-1)  # (T, N)
        if best is None or deviation.mean() < best[1].mean():
            best = (float(shift), deviation)
    shift, deviation = best
    k, vehicle = np.unravel_index(int(np.argmax(deviation)), deviation.shape)
    metric_changes = {}
    for key, (absolute, relative) in METRIC_TOLERANCES.items():
        a, b = recording.info["metrics"][key], mission.metrics[key]
        if abs(b - a) > absolute + relative * abs(a):
            metric_changes[key] = (a, b)
    outcome_changes = {key: (recording.info["outcome"][key], mission.metrics[key]) for key in OUTCOMES
                       if recording.info["outcome"][key] != mission.metrics[key]}
    return Comparison(shift, float((deviation > DEVIATION_LIMIT).any(axis=1).mean()),
                      (int(vehicle), float(recording.time[k]), float(deviation[k, vehicle])),
                      metric_changes, outcome_changes)


def _positions_at(t: np.ndarray, positions: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Positions (T, N, 3) sampled at times ``t`` interpolated to times ``at``; held beyond either end."""
    flat = positions.reshape(len(t), -1)
    return np.stack([np.interp(at, t, flat[:, j]) for j in range(flat.shape[1])], axis=1).reshape(
        len(at), *positions.shape[1:])


def refly(recording: Recording) -> Mission:
    """Fly a recording's scenario again by the path it was recorded with."""
    if recording.info["path"] != "offline":
        raise ValueError(f"recording {recording.info['name']!r} was made by the {recording.info['path']} path")
    return fly_mission(recording.scenario, recording.wind, progress=False)


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def record_command(args) -> int:
    scenario = load_scenario(args.scenario)
    command = f"gcs record {args.scenario} --out {args.out}" + (f" --wind {args.wind}" if args.wind else "")
    rec = record(scenario, args.out, str(args.wind) if args.wind else None, command)
    m = rec.info["metrics"]
    print(f"recorded {scenario.name} in {args.out}: reached {rec.info['outcome']['reached_target']}, "
          f"collision {rec.info['outcome']['collision']}, {m['flight_time_s']:.1f} s, {m['mean_speed_mps']:.2f} m/s, "
          f"{len(rec.time)} samples")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("record", help="fly a scenario offline and keep it as a regression recording",
                       description="Fly a scenario with the offline planner and simulator and write its scenario, "
                       f"trajectory ({SAMPLE_RATE} Hz) and metrics into a folder, such as tests/recordings/NAME.")
    p.add_argument("scenario", type=Path)
    p.add_argument("--out", type=Path, required=True, help="the recording's folder")
    p.add_argument("--wind", type=Path, help="disturbance file (default: calm)")
    p.set_defaults(func=record_command)
