"""Recorded missions as regression references: record one, re-fly it, say how far the re-flight strays.

A recording is a folder: ``scenario.yaml`` (the document as flown), ``trajectory.npz`` (every
vehicle's position and target, decimated to ``SAMPLE_RATE`` Hz, float32: a 30 s four-vehicle
flight is about 60 kB) and ``recording.json`` (how it was recorded, its Table 6 metrics and
its discrete outcome). A recording is flown, and re-flown, by a flight path of
:mod:`gcs.mission.flight_paths`, on virtual time: ``offline`` (the executor and planner against
the vehicle model) or ``mavlink`` (the whole ground station over in-memory MAVLink against
simulated PX4 vehicles, optionally with packet loss on every link or an operator abort
mid-flight). Both repeat bit for bit on one machine: the MAVLink path charges every planning
cycle a fixed ``RECORDING_CHARGE`` instead of its measured compute time. A MAVLink recording also
keeps the flight's .tlog, filtered to what a replay reads and decimated (``flight.tlog.gz``), and
its replayed metrics. The comparison is by deviation, with tolerances for float round-off on
another machine or library build.
"""

from __future__ import annotations

import gzip
import json
import math
import shutil
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from gcs.core.metrics import Mission
from gcs.core.scenario import Scenario, load_scenario
from gcs.core.settings import find_scenario
from gcs.link.replay import STEP, Replay, metrics_of, plot_replay, replay
from gcs.logs.tlog import flight_window, median_setpoint_period, read_tlog
from gcs.mission.executor import MissionExecutor
from gcs.mission.flight_paths import flight_paths

SAMPLE_RATE = 20  # Hz: fine enough for a 0.15 m deviation check at 10 m/s (0.5 m between samples is interpolated)
DEVIATION_LIMIT = 0.15  # m from the recorded trajectory ...
DEVIATING_SHARE = 0.05  # ... for at most this share of samples: room for other machines' and libraries' round-off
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
OUTCOMES = ("reached_target", "collision", "state", "reason")
# s of planner compute charged to every cycle of a MAVLink-path recording: a fixed charge makes the flight repeat bit
# for bit (the measured one follows the machine's load); about a typical cycle's compute time (docs/planning.md)
RECORDING_CHARGE = 0.04
# `gcs replay` of a whole .tlog against the executor's result.json: not bit-exact, because the log keeps each
# message's arrival truncated to the microsecond, the executor's targets are its 1 ms plan while the log holds the
# 50 Hz setpoints sent from it, and the replayed flight runs from the first all-OFFBOARD heartbeat to the ground
# station's next command, while the executor samples from its first planned segment on
REPLAY_TOLERANCES = {
    "total_distance_m": (2.5, 0.0),
    "flight_time_s": (0.5, 0.0),
    "mean_speed_mps": (0.2, 0.0),
    "tracking_error_m": (0.003, 0.0),
    "formation_stability": (0.01, 0.0),
    "min_obstacle_clearance_m": (0.008, 0.0),
}
TLOG_KEEP = {"HEARTBEAT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "LOCAL_POSITION_NED", "ATTITUDE",
             "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_ACK", "STATUSTEXT"}  # what a replay reads
TLOG_MARGIN = 2.0  # s of the streams kept before and after the offboard flight (take-off's end, the hold)
TLOG_DECIMATE = {"LOCAL_POSITION_NED": 3, "ATTITUDE": 3, "SET_POSITION_TARGET_LOCAL_NED": 3}  # 30/50 Hz -> 10/17 Hz
RUNS_KEPT = Path("out/record")  # where `gcs record --path mavlink` leaves the whole run of each recording


@dataclass
class Recording:
    """A recorded mission: its scenario, its decimated trajectory and what it measured."""

    scenario: Scenario
    time: np.ndarray  # (T,) s
    positions: np.ndarray  # (T, N, 3) m
    targets: np.ndarray  # (T, N, 3) m
    info: dict  # how it was recorded, metrics, outcome

    @property
    def options(self) -> dict:
        """How it was flown: ``path`` and that path's options (wind, loss, abort_at, seed)."""
        return self.info["flown"]


def _fmt(x) -> str:
    return f"{x:.3f}" if isinstance(x, float) else str(x)


def decimate(mission: Mission) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time, positions, targets) of a flown mission interpolated onto a ``SAMPLE_RATE`` Hz grid."""
    t = np.arange(0.0, mission.time[-1] + 1e-9, 1.0 / SAMPLE_RATE)
    return (t, _positions_at(mission.time, mission.state[:, :, :3], t).astype(np.float32),
            _positions_at(mission.time, mission.targets, t).astype(np.float32))


def fly(scenario: Scenario, options: dict, work: Path | None = None) -> MissionExecutor:
    """Fly ``scenario`` by ``options["path"]`` with that path's options (``work``: the MAVLink run's folder)."""
    options = dict(options)
    path = options.pop("path")
    if path == "mavlink":
        options |= {"charge": lambda _: RECORDING_CHARGE, "work": work}
    flown = flight_paths()[path]()(scenario, progress=False, **options)
    if flown.mission is None:
        raise RuntimeError(f"the mission never flew: {flown.state.value}: {flown.reason}")
    flown.mission.metrics = dict(flown.result) | {"state": flown.state.value, "reason": flown.reason}
    return flown


def run_folder(work: Path) -> Path:
    """runs/<mission id>/ (flight.tlog, result.json) that a MAVLink flight with ``work`` left there."""
    folder, = (work / "runs").iterdir()
    return folder


def record(scenario: Scenario, out: Path, options: dict, command: str = "") -> Recording:
    """Fly ``scenario`` (see :func:`fly`) and write it as a recording in folder ``out``."""
    work = RUNS_KEPT / out.name  # a MAVLink run (full .tlog, result.json, plot) stays here, outside the corpus
    shutil.rmtree(work, ignore_errors=True)
    return write_recording(fly(scenario, options, work), scenario, out, options, command, work)


def write_recording(flown: MissionExecutor, scenario: Scenario, out: Path, options: dict, command: str = "",
                    work: Path | None = None) -> Recording:
    """A mission :func:`fly` flew, as a recording in folder ``out``; ``work``: the MAVLink flight's (its .tlog)."""
    mission = flown.mission
    t, positions, targets = decimate(mission)
    info = {
        "name": scenario.name, "command": command, "flown": options,
        "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "commit": _commit(),
        "sample_rate_hz": SAMPLE_RATE, "metrics": {k: v for k, v in mission.metrics.items() if k in METRIC_TOLERANCES},
        "outcome": {k: mission.metrics[k] for k in OUTCOMES},
        "planning": {"late_cycles": mission.metrics["late_cycles"],
                     "planning_cycle_ms": mission.metrics["planning_cycle_ms"]},
    }
    out.mkdir(parents=True, exist_ok=True)
    if options["path"] == "mavlink":
        info |= _keep_tlog(run_folder(work) / "flight.tlog", scenario, out)
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False))
    np.savez_compressed(out / "trajectory.npz", time=t, positions=positions, targets=targets)
    (out / "recording.json").write_text(json.dumps(info, indent=1))
    return Recording(scenario, t, positions, targets, info)


def _keep_tlog(tlog: Path, scenario: Scenario, out: Path) -> dict:
    """The small .tlog into ``out``, and what `gcs replay` measures on it and on the whole one."""
    full = replay(tlog, scenario)
    size, period = write_small_tlog(tlog, out / "flight.tlog.gz", [v.sysid for v in scenario.formation.vehicles])
    small = replay(out / "flight.tlog.gz", scenario, setpoint_period=period)
    return {"replay_full_tlog": {k: full.metrics[k] for k in REPLAY_TOLERANCES},
            "tlog": {"file": "flight.tlog.gz", "bytes": size, "keeps": sorted(TLOG_KEEP), "decimated": TLOG_DECIMATE,
                     "margin_s": TLOG_MARGIN, "setpoint_period_s": period},
            "replay": small.metrics}


def load_recording(folder: Path) -> Recording:
    data = np.load(folder / "trajectory.npz")
    info = json.loads((folder / "recording.json").read_text())
    wind = info["flown"].get("wind")
    if wind and (folder / wind).is_file():  # a wind file kept beside the recording (a campaign's)
        info["flown"]["wind"] = str(folder / wind)
    return Recording(load_scenario(folder / "scenario.yaml"), data["time"], data["positions"], data["targets"], info)


@dataclass
class Comparison:
    """How a re-flight differs from its recording."""

    shift: float  # s added to the re-flight's clock that aligns it best
    deviating_share: float  # share of samples with some vehicle more than DEVIATION_LIMIT off
    worst: tuple[int, float, float]  # (vehicle index, recorded time s, deviation m) of the largest deviation
    metric_changes: dict[str, tuple[float, float]]  # metric: (recorded, re-flown), those out of tolerance
    outcome_changes: dict[str, tuple[bool, bool]]  # outcome: (recorded, re-flown), those that differ
    p95: float = 0.0  # m: the 95th percentile over samples of the worst vehicle's deviation

    @property
    def passed(self) -> bool:
        return self.deviating_share <= DEVIATING_SHARE and not self.metric_changes and not self.outcome_changes

    def explain(self, recording: Recording) -> str:
        vehicle, at, metres = self.worst
        sysid = recording.scenario.formation.vehicles[vehicle].sysid
        lines = [f"{self.deviating_share:.1%} of samples deviate by more than {DEVIATION_LIMIT} m "
                 f"(allowed {DEVIATING_SHARE:.0%}); worst: vehicle {sysid} at t = {at:.2f} s, {metres:.2f} m "
                 f"(time shift {self.shift:+.2f} s)"]
        lines += [f"{k}: recorded {_fmt(a)}, re-flown {_fmt(b)}" for k, (a, b) in self.metric_changes.items()]
        lines += [f"{k}: recorded {a}, re-flown {b}" for k, (a, b) in self.outcome_changes.items()]
        return "; ".join(lines)


def compare(recording: Recording, mission: Mission) -> Comparison:
    """Deviation of ``mission`` from ``recording`` after the best time shift, and changed metrics and outcomes."""
    t, positions, _ = decimate(mission)
    best = None
    for shift in np.arange(-MAX_SHIFT, MAX_SHIFT + 1e-9, 1.0 / SAMPLE_RATE):
        flown = _positions_at(t + shift, positions, recording.time)
        deviation = np.linalg.norm(flown - recording.positions, axis=-1)  # (T, N)
        if best is None or deviation.mean() < best[1].mean():
            best = (float(shift), deviation)
    shift, deviation = best
    k, vehicle = np.unravel_index(int(np.argmax(deviation)), deviation.shape)
    metric_changes = {}
    for key, (absolute, relative) in METRIC_TOLERANCES.items():
        a, b = recording.info["metrics"].get(key), mission.metrics.get(key)
        if a is None or b is None:
            if a != b:
                metric_changes[key] = (a, b)
        elif abs(b - a) > absolute + relative * abs(a):
            metric_changes[key] = (a, b)
    outcome_changes = {key: (recording.info["outcome"].get(key), mission.metrics.get(key)) for key in OUTCOMES
                       if recording.info["outcome"].get(key) != mission.metrics.get(key)}
    return Comparison(shift, float((deviation > DEVIATION_LIMIT).any(axis=1).mean()),
                      (int(vehicle), float(recording.time[k]), float(deviation[k, vehicle])),
                      metric_changes, outcome_changes, float(np.percentile(deviation.max(axis=1), 95)))


def _positions_at(t: np.ndarray, positions: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Positions (T, N, 3) sampled at times ``t`` interpolated to times ``at``; held beyond either end."""
    flat = positions.reshape(len(t), -1)
    return np.stack([np.interp(at, t, flat[:, j]) for j in range(flat.shape[1])], axis=1).reshape(
        len(at), *positions.shape[1:])


def refly(recording: Recording, work: Path | None = None) -> MissionExecutor:
    """Fly a recording's scenario again as it was flown (``work``: the MAVLink run's folder)."""
    return fly(recording.scenario, recording.options, work)


def write_small_tlog(source: Path, out: Path, sysids: list[int]) -> tuple[int, float]:
    """``source``'s messages that a replay reads (TLOG_KEEP), gzipped; the 30-50 Hz streams only from
    TLOG_MARGIN before the offboard flight to TLOG_MARGIN after it and decimated (TLOG_DECIMATE) per vehicle and
    direction. Returns (bytes written, the setpoint period of the whole log, which a replay of this one needs)."""
    records = read_tlog(source).records
    _, start, end = flight_window(records, sysids)
    counts: dict = {}
    buf = bytearray()
    for t, msg in records:
        kind = msg.get_type()
        if kind not in TLOG_KEEP:
            continue
        every = TLOG_DECIMATE.get(kind, 1)
        if every > 1:
            if not start - TLOG_MARGIN <= t <= end + TLOG_MARGIN:
                continue
            key = (kind, msg.get_srcSystem(), getattr(msg, "target_system", 0))
            counts[key] = counts.get(key, 0) + 1
            if (counts[key] - 1) % every:
                continue
        buf += struct.pack(">Q", round(t * 1e6)) + msg.get_msgbuf()
    out.write_bytes(gzip.compress(bytes(buf), 9, mtime=0))
    return out.stat().st_size, median_setpoint_period(records, sysids)


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def record_command(args) -> int:
    scenario = load_scenario(find_scenario(args.scenario))
    options = {"path": args.path} | ({"wind": str(args.wind)} if args.wind else {})
    if args.path == "mavlink":
        options |= {"loss": args.loss / 100.0, "abort_at": args.abort_at, "seed": args.seed}
    elif args.loss or args.abort_at is not None:
        raise ValueError("--loss and --abort-at need --path mavlink")
    command = f"gcs record {args.scenario} --out {args.out} --path {args.path}" + (
        f" --wind {args.wind}" if args.wind else "") + (
        f" --loss {args.loss:g}" if args.loss else "") + (
        f" --abort-at {args.abort_at:g}" if args.abort_at is not None else "") + (
        f" --seed {args.seed}" if args.path == "mavlink" else "")
    rec = record(scenario, args.out, options, command)
    m, o = rec.info["metrics"], rec.info["outcome"]
    print(f"recorded {scenario.name} ({args.path}) in {args.out}: {o['state']}" + (
        f" ({o['reason']})" if o["reason"] else "") + f", reached {o['reached_target']}, collision {o['collision']}, "
          f"{m['flight_time_s']:.1f} s, {m['mean_speed_mps']:.2f} m/s, {len(rec.time)} samples")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("record", help="fly a scenario (offline, or over MAVLink) and keep it as a regression recording",
                       description="Fly a scenario on virtual time and write its scenario, trajectory "
                       f"({SAMPLE_RATE} Hz), metrics and outcome into a folder, such as tests/recordings/NAME. "
                       "--path offline (default): the executor and planner against the vehicle model. --path "
                       "mavlink: the whole ground station over in-memory MAVLink against simulated PX4 vehicles, "
                       f"each planning cycle charged {RECORDING_CHARGE * 1e3:g} ms; the folder also gets a small, "
                       "decimated flight.tlog.gz.")
    p.add_argument("scenario", help="scenario file, or a name in the scenario folders")
    p.add_argument("--out", type=Path, required=True, help="the recording's folder")
    p.add_argument("--path", choices=sorted(flight_paths()), default="offline", help="default: %(default)s")
    p.add_argument("--wind", type=Path, help="disturbance file (default: calm)")
    p.add_argument("--loss", type=float, default=0.0, help="%% of datagrams lost each way on every link (mavlink)")
    p.add_argument("--abort-at", type=float, help="abort this many seconds into the flight (mavlink)")
    p.add_argument("--seed", type=int, default=7, help="the fleet's fault streams (mavlink; default: %(default)s)")
    p.set_defaults(func=record_command)


# ---------------------------------------------------------------------------------------------- gcs replay
def replay_recording(folder: Path, step: float = STEP) -> tuple[Replay, Scenario]:
    """A recording's folder (``gcs record``, ``gcs campaign``) read back with its scenario: its .tlog where it kept
    one (a MAVLink flight's), else the trajectory it keeps (every vehicle's position and target at 20 Hz)."""
    rec = load_recording(folder)
    if "tlog" in rec.info:
        return replay(folder / rec.info["tlog"]["file"], rec.scenario, step,
                      rec.info["tlog"]["setpoint_period_s"]), rec.scenario
    positions, targets = rec.positions.astype(np.float64), rec.targets.astype(np.float64)
    metrics = metrics_of(rec.scenario, rec.time, positions, targets, 1.0 / SAMPLE_RATE)
    return Replay([v.sysid for v in rec.scenario.formation.vehicles], rec.time, positions, targets, targets, 0.0,
                  "recorded trajectory", metrics, None, 0, []), rec.scenario


def replay_command(args) -> int:
    scenario = load_scenario(find_scenario(args.scenario)) if args.scenario else None
    try:
        if args.tlog.is_dir():
            result, scenario = replay_recording(args.tlog, args.step)
        else:
            result = replay(args.tlog, scenario, args.step, args.setpoint_period)
    except (OSError, ValueError) as exc:
        print(f"error: {args.tlog}: {exc}", file=sys.stderr)
        return 2
    for w in result.warnings:
        print(f"warning: {args.tlog}: {w}", file=sys.stderr)
    m = result.metrics
    every = float(np.median(np.diff(result.time))) if len(result.time) > 1 else args.step
    print(f"{args.tlog}: vehicles {result.sysids}, " + (f"{result.messages} messages, " if result.messages else "")
          + f"{result.window} flight of {m['flight_time_s']:.2f} s ({len(result.time)} samples every "
          f"{every * 1e3:.3g} ms)")
    for key, value in m.items():
        if isinstance(value, float):
            print(f"  {key:<28} {value:.4f}" if math.isfinite(value) else f"  {key:<28} {value}")
        else:
            print(f"  {key:<28} {value}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result.summary(), indent=1))
    if args.plot:
        plot_replay(result, args.plot, scenario)
    return 1 if result.damage else 0


def add_replay_command(sub) -> None:
    p = sub.add_parser("replay", help="read a recorded .tlog back: paths, Table 6 metrics, damage",
                       description="Read a MAVLink telemetry log (ours or any PX4 .tlog; .tlog.gz too) through the "
                       "ground station's telemetry decoding, align the vehicles in time and in the world frame and "
                       "compute the Table 6 metrics of the flight. A damaged log is read up to the damage (exit 1).")
    p.add_argument("tlog", type=Path, help="a .tlog (.tlog.gz), or a recording's folder (gcs record, gcs campaign)")
    p.add_argument("--scenario", help="the mission's scenario (a file or a name): world origin, formation, target, "
                   "obstacles")
    p.add_argument("--json", type=Path, help="write the metrics and what was read here")
    p.add_argument("--plot", type=Path, help="plot the paths here (.png)")
    p.add_argument("--step", type=float, default=STEP, help="sampling step in s (default: the executor's %(default)s)")
    p.add_argument("--setpoint-period", type=float, help="s between the station's setpoints to one vehicle "
                   "(default: the median gap in the log; give it for a log whose setpoints were decimated)")
    p.set_defaults(func=replay_command)
