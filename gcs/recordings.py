"""Recorded missions as regression references: record one, re-fly it, say how far the re-flight strays.

A recording is a folder: ``scenario.yaml`` (the document as flown), ``trajectory.npz`` (every
vehicle's position and target, decimated to ``SAMPLE_RATE`` Hz, float32: a 30 s four-vehicle
flight is about 60 kB) and ``recording.json`` (how it was recorded, its Table 6 metrics and
its discrete outcome). Two paths record and re-fly: ``offline`` (planner and simulator in one
loop, bit-reproducible) and ``mavlink`` (a sim_bridge fleet on real UDP, the ground station's
links, mission manager and executor, in real time, optionally with packet loss on every link
or an operator abort mid-flight; ``gcs record --path mavlink``). A MAVLink recording also keeps
the flight's .tlog, filtered to what a replay reads and decimated (``flight.tlog.gz``, about
200 kB), and its replayed metrics. The comparison is by deviation, not by bytes, so it also
serves flights whose timing is not bit-reproducible.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import json
import shutil
import socket
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from gcs.core.settings import find_scenario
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
# MAVLink-path flights are real time with the planner in the loop: when a plan comes 20 ms later, the telemetry it
# starts from differs, MOPSO picks another candidate and the formation takes a turn a little wider or later, so
# re-flights of unchanged code are not reproducible and their bars come from their measured spread. Measured on
# this 2-core machine shared with two other engineers' test runs (load 1-5; planning cycle p50 49-125 ms against
# 48 ms unloaded), paper scenario, twelve re-flights of unchanged code that ended as recorded (10 % loss: completed;
# abort at 12 s: aborted): distance 0.4-35 m apart (up to 13 %), flight time 0.01-4.8 s (30.6-31.0 s at load 1,
# 34.5-35.4 s at load 3-5: cycles late, then the settle at the end), speed 0.04-0.89 m/s (the same cause),
# tracking 0.003-0.074 m, stability 0, clearance 0.02-0.84 m (an abort recorded at load 5 against re-flights at
# load 2). Each bar is the worst of those and about half again. A wrong frame mapping costs a tracking error of
# decimetres to metres; a lost vehicle or a breach changes the outcome.
MAVLINK_TOLERANCES = {
    "total_distance_m": (15.0, 0.1),
    "flight_time_s": (7.0, 0.0),
    "mean_speed_mps": (1.3, 0.0),
    "tracking_error_m": (0.12, 0.0),
    "formation_stability": (0.05, 0.0),
    "min_obstacle_clearance_m": (1.2, 0.0),
}
MAVLINK_OUTCOMES = ("reached_target", "collision", "state", "reason")
# Over MAVLink a re-flight's timing differs by seconds (the settle, cycles late under load), so its deviation is
# measured by path, not by time: each recorded sample's distance to the nearest point of the same vehicle's re-flown
# path. Measured (seven re-flights of unchanged code): p50 0.12-0.8 m, p95 0.7-4.3 m, in one 7.9 m (a wider turn
# round a cylinder, planning p95 132 ms); the bar is 5 m for at most 10 % of samples, which the worst exceeded.
MAVLINK_DEVIATION_LIMIT = 5.0
MAVLINK_DEVIATING_SHARE = 0.1
# `gcs replay` of a whole .tlog against the live executor's result.json: not bit-exact, because the executor samples
# on the monotonic clock whenever its sampler task wakes (late by 0-20 ms on a loaded machine), the log keeps the
# wall-clock arrival of each message truncated to the microsecond, and the executor's targets are its 1 ms plan
# while the log holds the 50 Hz setpoints sent from it; the replayed flight runs from the first all-OFFBOARD
# heartbeat to the ground station's next command, while the executor starts sampling after its 50 ms poll has seen
# that heartbeat and the store has recorded the transition (0.03-0.3 s later under load: hovering time the replay
# counts and the executor does not). Measured on 26 flights (two e2e runs, four recordings, 20 re-flights; load
# 1-5): distance 0.002-1.7 m, time 0.001-0.30 s, speed 0.0006-0.12 m/s, tracking 0.0001-0.0015 m, clearance
# 0.0002-0.0045 m, stability equal; each bar about 1.5-2x the worst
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


def _fmt(x) -> str:
    return f"{x:.3f}" if isinstance(x, float) else str(x)


def decimate(mission: Mission) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time, positions, targets) of a flown mission at ``SAMPLE_RATE`` Hz.

    An offline mission is sampled every ms: every 50th sample. The executor's record (MAVLink path) is sampled on
    the wall clock every predictor step, not exactly evenly: it is interpolated onto the 20 Hz grid.
    """
    stride = round(1.0 / (SAMPLE_RATE * DT))
    if len(mission.time) > 1 and np.allclose(np.diff(mission.time), DT):
        return (mission.time[::stride], mission.state[::stride, :, :3].astype(np.float32),
                mission.targets[::stride].astype(np.float32))
    t = np.arange(0.0, mission.time[-1] + 1e-9, 1.0 / SAMPLE_RATE)
    return (t, _positions_at(mission.time, mission.state[:, :, :3], t).astype(np.float32),
            _positions_at(mission.time, mission.targets, t).astype(np.float32))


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
    p95: float = 0.0  # m: the 95th percentile over samples of the worst vehicle's deviation
    limit: float = DEVIATION_LIMIT  # m: the path's deviation limit ...
    allowed_share: float = DEVIATING_SHARE  # ... and the share of samples allowed beyond it

    @property
    def passed(self) -> bool:
        return self.deviating_share <= self.allowed_share and not self.metric_changes and not self.outcome_changes

    def explain(self, recording: Recording) -> str:
        vehicle, at, metres = self.worst
        sysid = recording.scenario.formation.vehicles[vehicle].sysid
        lines = [f"{self.deviating_share:.1%} of samples deviate by more than {self.limit} m "
                 f"(allowed {self.allowed_share:.0%}); worst: vehicle {sysid} at t = {at:.2f} s, {metres:.2f} m "
                 f"(time shift {self.shift:+.2f} s)"]
        lines += [f"{k}: recorded {_fmt(a)}, re-flown {_fmt(b)}" for k, (a, b) in self.metric_changes.items()]
        lines += [f"{k}: recorded {a}, re-flown {b}" for k, (a, b) in self.outcome_changes.items()]
        return "; ".join(lines)


def tolerances(recording: Recording) -> tuple[dict, tuple, float, float]:
    """(metric tolerances, outcomes compared, deviation limit, deviating share) for the recording's path."""
    if recording.info["path"] == "mavlink":
        return MAVLINK_TOLERANCES, MAVLINK_OUTCOMES, MAVLINK_DEVIATION_LIMIT, MAVLINK_DEVIATING_SHARE
    return METRIC_TOLERANCES, OUTCOMES, DEVIATION_LIMIT, DEVIATING_SHARE


def compare(recording: Recording, mission: Mission) -> Comparison:
    """Deviation of ``mission`` from ``recording`` after the best time shift, and changed metrics and outcomes."""
    metric_tolerances, outcomes, limit, share = tolerances(recording)
    t, positions, _ = decimate(mission)
    shifts = np.arange(-MAX_SHIFT, MAX_SHIFT + 1e-9, 1.0 / SAMPLE_RATE)
    best = None
    if recording.info["path"] == "mavlink":
        best = (0.0, path_deviation(recording.positions, mission.state[:, :, :3]))
        shifts = []
    for shift in shifts:
        flown = _positions_at(t + shift, positions, recording.time)
        deviation = np.linalg.norm(flown - recording.positions, axis=-1)  # (T, N)
        if best is None or deviation.mean() < best[1].mean():
            best = (float(shift), deviation)
    shift, deviation = best
    k, vehicle = np.unravel_index(int(np.argmax(deviation)), deviation.shape)
    metric_changes = {}
    for key, (absolute, relative) in metric_tolerances.items():
        a, b = recording.info["metrics"].get(key), mission.metrics.get(key)
        if a is None or b is None:
            if a != b:
                metric_changes[key] = (a, b)
        elif abs(b - a) > absolute + relative * abs(a):
            metric_changes[key] = (a, b)
    outcome_changes = {key: (recording.info["outcome"].get(key), mission.metrics.get(key)) for key in outcomes
                       if recording.info["outcome"].get(key) != mission.metrics.get(key)}
    return Comparison(shift, float((deviation > limit).any(axis=1).mean()),
                      (int(vehicle), float(recording.time[k]), float(deviation[k, vehicle])),
                      metric_changes, outcome_changes, float(np.percentile(deviation.max(axis=1), 95)), limit, share)


def path_deviation(recorded: np.ndarray, flown: np.ndarray) -> np.ndarray:
    """(T, N): each recorded sample's distance to the nearest point of the same vehicle's flown path (any time)."""
    out = np.empty(recorded.shape[:2])
    for k in range(recorded.shape[1]):
        d = recorded[:, None, k, :] - flown[None, :, k, :]  # (T, F, 3)
        out[:, k] = np.sqrt(np.min(np.einsum("tfi,tfi->tf", d, d), axis=1))
    return out


def _positions_at(t: np.ndarray, positions: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Positions (T, N, 3) sampled at times ``t`` interpolated to times ``at``; held beyond either end."""
    flat = positions.reshape(len(t), -1)
    return np.stack([np.interp(at, t, flat[:, j]) for j in range(flat.shape[1])], axis=1).reshape(
        len(at), *positions.shape[1:])


def refly(recording: Recording, work: Path | None = None) -> Mission:
    """Fly a recording's scenario again by the path it was recorded with (``work``: the MAVLink run's folder)."""
    path = recording.info["path"]
    if path == "offline":
        return fly_mission(recording.scenario, recording.wind, progress=False)
    if path == "mavlink":
        m = recording.info["mavlink"]
        flight = fly_mavlink(recording.scenario, work, m["loss_pct"], m["abort_at_s"], m["seed"])
        if flight.mission is None:
            raise RuntimeError(f"the mission never flew: {flight.state}: {flight.reason}")
        return flight.mission
    raise ValueError(f"recording {recording.info['name']!r} was made by an unknown path {path!r}")


# ---------------------------------------------------------------------------------------------- the MAVLink path
RUNS_KEPT = Path("out/record")  # where `gcs record --path mavlink` leaves the whole run of each recording
READY_TIMEOUT = 60.0  # s for the fleet to boot, be heard and pass its pre-arm checks (1 s prearm_delay here)
FLIGHT_TIMEOUT = 300.0  # s from start to a terminal state (the paper flight takes 45-60 s with take-off)


@dataclass
class MavlinkFlight:
    """A mission flown through the ground station over UDP against a sim_bridge fleet, in this process."""

    mission: Mission | None  # the executor's record (metrics: its result, state and reason), None if it never flew
    result: dict | None  # runs/<id>/result.json as the ground station wrote it
    run: Path  # runs/<id>/: flight.tlog, result.json, flight.png
    state: str
    reason: str | None
    wall_s: float


def _free_udp_ports(n: int) -> list[int]:
    """``n`` UDP ports on 127.0.0.1 that the system just handed out as free."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def fly_mavlink(scenario: Scenario, work: Path | None = None, loss_pct: float = 0.0, abort_at: float | None = None,
                seed: int = 7) -> MavlinkFlight:
    """Fly ``scenario`` as `gcs serve` flies it: a `sim-bridge run` fleet (every vehicle landed at its formation start,
    ``loss_pct`` % of datagrams lost each way on every link, faults seeded by ``seed``) as a child process, the ground
    station's links, mission manager and executor on an event loop, real UDP, real time. ``abort_at``: the
    operator aborts that many seconds into the flying phase. ``work`` holds the store and runs/ (a temporary folder
    when None; then :attr:`MavlinkFlight.run` is gone once this returns unless copied)."""
    from gcs.processes import sim_bridge_command, stop

    if work is None:
        work = Path(tempfile.mkdtemp(prefix="gcs-mavlink-"))
    work.mkdir(parents=True, exist_ok=True)
    n = len(scenario.formation.vehicles)
    ports = _free_udp_ports(n)
    starts = scenario.starts()
    # the fleet file tests/test_mission_e2e.py flies: landed at the formation start, 1 s pre-arm, seeded faults
    fleet = {"name": f"record-{scenario.name}", "prearm_delay": 1.0, "seed": seed,
             "origin": scenario.origin.model_dump(), "faults": {"loss": loss_pct / 100.0},
             "vehicles": [{"sysid": v.sysid, "type": v.type, "spawn": [float(starts[k, 0]), float(starts[k, 1]), 0.0],
                           "gcs_port": ports[k]} for k, v in enumerate(scenario.formation.vehicles)]}
    (work / "scenario.yaml").write_text(yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False))
    fleet["scenario"] = str((work / "scenario.yaml").resolve())  # obstacles: the simulator reports collisions
    (work / "fleet.yaml").write_text(yaml.safe_dump(fleet, sort_keys=False))
    started = time.monotonic()
    # the simulator in a process of its own, as `gcs demo` starts it: in this process its 1 kHz physics would share
    # the interpreter lock with the ground station's event loop and delay telemetry and setpoints
    with open(work / "sim-bridge.log", "wb") as log:
        sim = subprocess.Popen([*sim_bridge_command(), "run", str(work / "fleet.yaml")], stdout=log, stderr=log)
    try:
        state, reason, ex, run = asyncio.run(_fly_station(scenario, ports, work, loss_pct, abort_at, sim))
    finally:
        stop(sim)
    result_file = run / "result.json"
    result = json.loads(result_file.read_text()) if result_file.exists() else None
    mission = ex.mission
    if mission is not None:
        mission.metrics = dict(ex.result) | {"state": state, "reason": reason}
    return MavlinkFlight(mission, result, run, state, reason, time.monotonic() - started)


async def _fly_station(scenario: Scenario, ports: list[int], work: Path, loss_pct: float, abort_at: float | None,
                       sim: subprocess.Popen):
    from gcs.link.station import GroundStation
    from gcs.mission.executor import TERMINAL, State
    from gcs.mission.manager import MissionConflictError, MissionManager
    from gcs.mission.settings import MissionSettings
    from gcs.store import Store

    # as tests/test_mission_e2e.py: with 10 % loss a vehicle is lost after 5 s without a heartbeat (at 1 Hz, 3 s
    # would call a healthy vehicle lost every few minutes of flight); lossless, PX4's / MAVSDK's 3 s
    settings = MissionSettings(lost_timeout=5.0 if loss_pct else 3.0)
    station = await GroundStation([f"udpin:127.0.0.1:{p}" for p in ports], settings.command_timeout,
                                  settings.command_retries).start()
    try:
        manager = MissionManager(station, Store(work / "gcs.sqlite"), settings, work / "runs")
        mission_id = manager.upload(scenario.model_dump(mode="json"))
        deadline = time.monotonic() + READY_TIMEOUT
        while True:  # ready when the manager's own preflight check passes (connected, armable, at the start, ...)
            try:
                manager.start(mission_id)
                break
            except MissionConflictError as exc:
                if time.monotonic() > deadline or sim.poll() is not None:
                    raise RuntimeError(f"the fleet was not ready within {READY_TIMEOUT:g} s: {exc} (sim-bridge "
                                       f"{'exited ' + str(sim.returncode) if sim.poll() is not None else 'running'}"
                                       f", log {work / 'sim-bridge.log'})") from exc
            await asyncio.sleep(0.2)
        ex = manager.live[mission_id]
        deadline = time.monotonic() + FLIGHT_TIMEOUT
        flying_since = None
        while not (ex.state in TERMINAL and manager.store.get(mission_id)["recording"]):
            if flying_since is None and ex.state == State.FLYING:
                flying_since = time.monotonic()
            if abort_at is not None and flying_since is not None and time.monotonic() - flying_since >= abort_at \
                    and ex.state not in TERMINAL:
                await manager.abort(mission_id)
                abort_at = None
            if time.monotonic() > deadline:
                await manager.abort(mission_id)
                raise RuntimeError(f"the mission did not end within {FLIGHT_TIMEOUT:g} s")
            await asyncio.sleep(0.05)
        return ex.state.value, ex.reason, ex, work / "runs" / mission_id
    finally:
        with contextlib.suppress(Exception):
            await station.stop()


def write_small_tlog(source: Path, out: Path, sysids: list[int]) -> tuple[int, float]:
    """``source``'s messages that a replay reads (TLOG_KEEP), gzipped; the 30-50 Hz streams only from
    TLOG_MARGIN before the offboard flight to TLOG_MARGIN after it and decimated (TLOG_DECIMATE) per vehicle and
    direction. Returns (bytes written, the setpoint period of the whole log, which a replay of this one needs)."""
    from gcs.replay import flight_window, median_setpoint_period, read_tlog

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


def record_mavlink(scenario: Scenario, out: Path, loss_pct: float = 0.0, abort_at: float | None = None,
                   seed: int = 7, command: str = "") -> Recording:
    """Fly ``scenario`` over MAVLink (:func:`fly_mavlink`) and write it as a recording in folder ``out``."""
    from gcs.replay import replay

    work = RUNS_KEPT / out.name  # the whole run (full .tlog, result.json, plot) stays here, outside the corpus
    shutil.rmtree(work, ignore_errors=True)
    flight = fly_mavlink(scenario, work, loss_pct, abort_at, seed)
    if flight.mission is None:
        raise RuntimeError(f"the mission never flew: {flight.state}: {flight.reason}")
    mission = flight.mission
    out.mkdir(parents=True, exist_ok=True)
    full = replay(flight.run / "flight.tlog", scenario)
    sysids = [v.sysid for v in scenario.formation.vehicles]
    size, period = write_small_tlog(flight.run / "flight.tlog", out / "flight.tlog.gz", sysids)
    small = replay(out / "flight.tlog.gz", scenario, setpoint_period=period)
    t, positions, targets = decimate(mission)
    metrics = {k: mission.metrics[k] for k in MAVLINK_TOLERANCES}
    info = {
        "name": scenario.name, "path": "mavlink", "command": command, "wind": None,
        "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "commit": _commit(),
        "sample_rate_hz": SAMPLE_RATE, "metrics": metrics,
        "outcome": {k: mission.metrics[k] for k in MAVLINK_OUTCOMES},
        "mavlink": {"loss_pct": loss_pct, "abort_at_s": abort_at, "seed": seed, "wall_s": round(flight.wall_s, 1),
                    "late_cycles": mission.metrics.get("late_cycles"),
                    "planning_cycle_ms": mission.metrics.get("planning_cycle_ms")},
        # what `gcs replay` measured on the whole .tlog of this flight, and on the small one kept here
        "replay_full_tlog": {k: full.metrics[k] for k in MAVLINK_TOLERANCES},
        "tlog": {"file": "flight.tlog.gz", "bytes": size, "keeps": sorted(TLOG_KEEP), "decimated": TLOG_DECIMATE,
                 "margin_s": TLOG_MARGIN, "setpoint_period_s": period},
        "replay": small.metrics,
    }
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False))
    np.savez_compressed(out / "trajectory.npz", time=t, positions=positions, targets=targets)
    (out / "recording.json").write_text(json.dumps(info, indent=1))
    return Recording(scenario, t, positions, targets, info)


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def record_command(args) -> int:
    scenario = load_scenario(find_scenario(args.scenario))
    command = f"gcs record {args.scenario} --out {args.out}"
    if args.path == "mavlink":
        command += " --path mavlink" + (f" --loss {args.loss:g}" if args.loss else "") + (
            f" --abort-at {args.abort_at:g}" if args.abort_at is not None else "") + f" --seed {args.seed}"
        rec = record_mavlink(scenario, args.out, args.loss, args.abort_at, args.seed, command)
    else:
        if args.loss or args.abort_at is not None:
            raise ValueError("--loss and --abort-at need --path mavlink")
        command += f" --wind {args.wind}" if args.wind else ""
        rec = record(scenario, args.out, str(args.wind) if args.wind else None, command)
    m, o = rec.info["metrics"], rec.info["outcome"]
    print(f"recorded {scenario.name} ({rec.info['path']}) in {args.out}: reached {o['reached_target']}, "
          f"collision {o['collision']}" + (f", {o['state']}" + (f" ({o['reason']})" if o["reason"] else "")
                                           if "state" in o else "")
          + f", {m['flight_time_s']:.1f} s, {m['mean_speed_mps']:.2f} m/s, {len(rec.time)} samples")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("record", help="fly a scenario (offline, or over MAVLink) and keep it as a regression recording",
                       description="Fly a scenario and write its scenario, trajectory "
                       f"({SAMPLE_RATE} Hz), metrics and outcome into a folder, such as tests/recordings/NAME. "
                       "--path offline (default): the planner and simulator in one loop. --path mavlink: a "
                       "sim_bridge fleet, the ground station and its mission executor in this process over real "
                       "UDP in real time; the folder also gets a small, decimated flight.tlog.gz.")
    p.add_argument("scenario", help="scenario file, or a name in the scenario folders")
    p.add_argument("--out", type=Path, required=True, help="the recording's folder")
    p.add_argument("--path", choices=("offline", "mavlink"), default="offline", help="default: %(default)s")
    p.add_argument("--wind", type=Path, help="disturbance file (offline path; default: calm)")
    p.add_argument("--loss", type=float, default=0.0, help="%% of datagrams lost each way on every link (mavlink)")
    p.add_argument("--abort-at", type=float, help="abort this many seconds into the flight (mavlink)")
    p.add_argument("--seed", type=int, default=7, help="the fleet's fault streams (mavlink; default: %(default)s)")
    p.set_defaults(func=record_command)
