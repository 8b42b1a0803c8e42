"""``gcs calibrate``: fly a bounded excitation on live vehicles and keep its logs for ``gcs learn``.

The vehicles are the station config's links (``--config``, ``--link``), or a PX4 SIH fleet
this command starts at the formation's start (``--px4``), optionally with parameters of its own
(``--px4-param``: another airframe) and faster than real time (``--speed``: PX4's speed factor,
the station's clock run as fast). Ctrl-C aborts: every vehicle holds (or lands, by default).
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
from pathlib import Path

import numpy as np

from gcs.core import clock
from gcs.core.formation import load_formation
from gcs.core.scenario import GeodeticOrigin
from gcs.core.settings import STATION_CONFIG
from gcs.link.px4_sitl import Px4Fleet, Px4SitlError, sitl_dir

from .excitation import Limits, Settings, draw
from .flight import (
    ExcitationPlanner,
    calibration_scenario,
    check_fits,
    excitation_end,
    free_box,
    paper_layout,
    takeoff_point,
)

READY_TIMEOUT = 60.0  # s (on the vehicles' clock) for every vehicle to be heard and pass its pre-arm checks


def _floats(text: str, count: int, what: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count or not all(np.isfinite(values)):
        raise ValueError(f"{what}: expected {count} comma-separated numbers, got {text!r}")
    return values


def _params(items: list[str]) -> dict[str, float]:
    params = {}
    for item in items:
        name, _, value = item.partition("=")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--px4-param {item!r}: expected NAME=NUMBER, e.g. SIH_MASS=1.5") from None
    return params


async def _fly(scenario, links: list[str], keys: dict, mission, out: Path, planner, land: bool, processes) -> dict:
    """The calibration mission through the station's mission manager: stored, recorded, shown with progress."""
    from gcs.link.station import GroundStation
    from gcs.mission.flight_paths import run_mission
    from gcs.station.manager import MissionManager
    from gcs.station.store import Store

    station = await GroundStation(links, mission.command_timeout, mission.command_retries, keys).start()
    # without the station's own position loop: the log is to show how the vehicle itself answers its setpoints
    manager = MissionManager(station, Store(out / "gcs.sqlite"), mission, out / "runs", planner=planner,
                             station_loop=False)
    loop, main = asyncio.get_running_loop(), asyncio.current_task()
    loop.add_signal_handler(signal.SIGINT, main.cancel)
    try:
        print(f"waiting for vehicles {', '.join(str(v.sysid) for v in scenario.formation.vehicles)} on "
              f"{', '.join(links)}", file=sys.stderr)
        await _ready(station, [v.sysid for v in scenario.formation.vehicles], processes)
        mission_id = await manager.upload(scenario.model_dump(mode="json"), land=land)
        await manager.start(mission_id)
        executor = manager.live[mission_id]
        loop.add_signal_handler(signal.SIGINT, lambda: loop.create_task(manager.abort(mission_id)))
        await run_mission(executor, progress=True)
        while not (await manager.get(mission_id))["recording"]:
            await asyncio.sleep(0.1)
        return await manager.get(mission_id)
    finally:
        loop.remove_signal_handler(signal.SIGINT)
        await manager.shutdown()
        await station.stop()


async def _ready(station, sysids: list[int], processes) -> None:
    """``station.until_ready``, failing at once where a vehicle's process this command started has died."""
    waiting = asyncio.ensure_future(station.until_ready(sysids, READY_TIMEOUT))
    while not waiting.done():
        dead = [k for k, p in enumerate(processes) if p.poll() is not None]
        if dead:
            waiting.cancel()
            raise RuntimeError(f"PX4 instance(s) {dead} exited at start: see their console.log")
        await asyncio.wait([waiting], timeout=0.5)
    waiting.result()


def calibrate_command(args) -> int:
    from gcs.station.config import load_config

    config = load_config(args.config)
    formation = load_formation(args.formation) if args.formation else paper_layout(args.types)
    origin = GeodeticOrigin(**dict(zip(("latitude", "longitude", "altitude"),
                                       _floats(args.origin, 3, "--origin"), strict=True)))
    box = _floats(args.box, 6, "--box")
    low, high = np.array(box[:3]), np.array(box[3:])
    mission = config.mission
    types = formation.vehicle_types()
    limits = Limits.of(types, args.share, args.max_speed)
    settings = Settings(duration=args.duration, seed=args.seed)
    check_fits(formation, low, high, mission.takeoff_altitude)
    takeoff = mission.takeoff_altitude
    planned = draw(takeoff_point(formation, takeoff), excitation_end(formation, low, high, takeoff),
                   *free_box(low, high, formation.offsets), limits, settings)  # refused here, not in the air
    scenario = calibration_scenario(formation, origin, low, high, mission.takeoff_altitude, args.duration)
    out = args.out or Path("out/calibration") / f"{'-'.join(sorted({t.name for t in types}))}-seed{args.seed}"
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    print(f"calibration of {len(types)} vehicle(s) ({', '.join(t.name for t in types)}): about "
          f"{planned.duration:.0f} s of excitation in the box {low.tolist()}..{high.tolist()}, at most "
          f"{limits.speed:.1f} m/s, climbing {limits.climb:.1f} and descending {limits.descent:.1f} m/s, "
          f"{limits.acceleration:.1f} m/s^2; records in {out}")

    def planner(sc, leader):
        return ExcitationPlanner(sc, leader, low, high, limits, settings)

    fleet, params = None, _params(args.px4_param)
    if args.px4 is not None:
        fleet = Px4Fleet.for_scenario(sitl_dir(args.px4 or None), out / "px4", scenario,
                                      first_instance=args.px4_first_instance, params=params,
                                      speed=args.speed)
    links = fleet.links if fleet else (args.link or config.urls)
    try:
        if fleet is not None:
            fleet.start()
        row = clock.run_scaled(lambda: _fly(scenario, links, {} if fleet else config.keys(), mission, out, planner,
                                            not args.hold, fleet.processes if fleet else []), args.speed)
    except (Px4SitlError, TimeoutError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except asyncio.CancelledError:  # Ctrl-C before the flight began (once it has, the mission is aborted)
        print("interrupted before the calibration flew", file=sys.stderr)
        return 130
    finally:
        if fleet is not None:
            fleet.stop()
    tlog = Path(row["recording"])
    record = {"mission": row["id"], "state": row["state"], "reason": row["reason"], "tlog": str(tlog),
              "ulogs": [str(p) for p in fleet.logs()] if fleet else [], "types": [t.name for t in types],
              "box": box, "limits": limits.__dict__, "settings": settings.__dict__, "speed": args.speed,
              "px4_params": params if fleet else {}, "result": row["result"]}
    (out / "calibration.json").write_text(json.dumps(record, indent=1))
    print(f"\n{row['state']}{': ' + row['reason'] if row['reason'] else ''}\nflight log {tlog}")
    if record["ulogs"]:
        print(f"PX4 logs   {', '.join(record['ulogs'])}")
    if row["state"] != "completed":
        return 1
    names = sorted({t.name for t in types})
    for name in names:
        sysids = [str(v.sysid) for v in formation.vehicles if v.type == name]
        which = f" --sysid {' '.join(sysids)}" if len(names) > 1 else ""
        print(f"next: gcs learn {tlog} --type {name} --window 8{which}")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("calibrate", help="fly a bounded excitation on live vehicles and record it for gcs learn",
                       description="Fly planner-like references (speed steps, turns, climbs, descents, stops) drawn "
                       "from a seed, inside a box and within the vehicle types' limits, with the missions' preflight, "
                       "failsafes and abort (Ctrl-C), and record the flight's .tlog (and PX4's ULogs) for gcs learn.")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--types", nargs="+", metavar="TYPE", help="one vehicle type per vehicle, sysids 1..N, in rows of "
                     "two 4 m apart from (0, 0, 0) (the homes a PX4 SITL fleet and the paper formation have)")
    who.add_argument("--formation", type=Path, help="a scenario file whose formation section flies instead")
    p.add_argument("--box", required=True, metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="the volume every vehicle stays in, world ENU m from the origin (corner, opposite corner); it "
                   "must hold the formation at its take-off height")
    p.add_argument("--origin", default="47.397742,8.545594,488.0", metavar="LAT,LON,ALT",
                   help="geodetic origin of the world frame (default: PX4 SITL's)")
    p.add_argument("--duration", type=float, default=120.0, help="s of excitation before its last leg "
                   "(default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--share", type=float, default=0.8,
                   help="of the types' velocity, climb, descent and acceleration limits to ask for (default: 0.8)")
    p.add_argument("--max-speed", type=float, help="m/s, horizontally, below the types' share")
    p.add_argument("--hold", action="store_true", help="hold at the end instead of landing")
    p.add_argument("--config", type=Path, default=STATION_CONFIG,
                   help="station config: links, signing keys, mission settings (default: the packaged gcs.yaml)")
    p.add_argument("--link", action="append", metavar="URL", help="a MAVLink link instead of the config's (repeatable)")
    p.add_argument("--px4", nargs="?", const="", metavar="DIR",
                   help="start PX4 SIH autopilots at the formation's start from the PX4 build DIR (default: "
                   "$PX4_SITL_DIR) and calibrate them")
    p.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                   help="with --px4: a PX4 parameter set at start (repeatable), e.g. SIH_MASS=1.5")
    p.add_argument("--px4-first-instance", type=int, default=0, metavar="K")
    p.add_argument("--speed", type=float, default=1.0,
                   help="the vehicles' simulation speed factor (PX4 SIH's with --px4, else the one the simulator was "
                   "started with, e.g. sim-bridge run --speed): the station's clock runs as fast (default: 1)")
    p.add_argument("--out", type=Path, help="database, runs and calibration.json (default: "
                   "out/calibration/<types>-seed<seed>)")
    p.set_defaults(func=calibrate_command)

