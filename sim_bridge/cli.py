"""``sim-bridge``: the built-in quadrotor simulator.

Commands:
  run   a fleet of simulated vehicles that speak MAVLink like PX4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gcs.core.vehicle_types import VehicleConfigError


def _address(address: tuple) -> str:
    return ":".join(map(str, address))


def charge(text: str) -> tuple[int | None, float]:
    """``--battery``'s value: ``PCT`` for every vehicle, or ``SYSID=PCT`` for one."""
    sysid, _, pct = text.rpartition("=")
    try:
        out = (int(sysid) if sysid else None, float(pct))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected PCT or SYSID=PCT, e.g. 3=25") from None
    if not 0 < out[1] <= 100:
        raise argparse.ArgumentTypeError(f"{text!r}: the charge must be above 0 and at most 100 %")
    return out


def with_charges(config, charges: list[tuple[int | None, float]]):
    """The fleet file's config with ``--battery``'s charges: one without a sysid for the whole fleet, the others
    for their vehicles (a sysid the fleet lacks is an error)."""
    from sim_bridge.fleet import FleetConfigError

    vehicles = {v.sysid: v for v in config.vehicles}
    update: dict = {}
    for sysid, pct in charges:
        if sysid is None:
            update["battery"] = pct
        elif sysid not in vehicles:
            raise FleetConfigError(f"--battery {sysid}={pct:g}: the fleet has no vehicle {sysid} "
                                   f"(its sysids: {', '.join(map(str, vehicles))})")
        else:
            vehicles[sysid] = vehicles[sysid].model_copy(update={"battery": pct})
    return config.model_copy(update=update | {"vehicles": list(vehicles.values())})


def run_fleet(args: argparse.Namespace) -> int:
    """Serve the fleet until SIGINT/SIGTERM (or --duration); print where each vehicle talks."""
    import signal

    from gcs.vehicle.warmup import compile_kernels
    from sim_bridge.fleet import FleetConfigError, SimFleet, load_fleet
    from sim_bridge.run import Runner

    try:
        config, scenario = load_fleet(args.fleet)
        config = with_charges(config, args.battery)
        compile_kernels()
        fleet = SimFleet(config, scenario, base_port=args.base_port)
    except (FleetConfigError, VehicleConfigError) as exc:
        raise SystemExit(f"error: {exc}") from exc
    except OSError as exc:
        raise SystemExit(f"error: cannot open the vehicles' UDP sockets: {exc}") from exc
    runner = Runner(fleet, args.speed)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: runner.request_stop())
    print(f"sim-bridge: fleet {config.name!r}, {fleet.size} vehicles, speed {args.speed:g}x"
          + (", MAVLink 2 signing on" if config.signing_key else ""))
    if fleet.shared is not None:
        print(f"sim-bridge: ports shared: every vehicle on one socket, {_address(fleet.shared.address)}; "
              f"one udpin link carries them all, told apart by sysid")
    else:
        print("sim-bridge: ports per_vehicle: each vehicle on its own socket; a udpin link per vehicle, one for all "
              "where they send to one port, or a udpout link to each vehicle's socket")
    print(f"{'sysid':>5} {'type':<8} {'listens on':<21} {'sends to':<21} {'home (lat, lon, alt)':<35} battery")
    for v, ep, home, share in zip(config.vehicles, fleet.endpoints, fleet.homes, fleet.battery, strict=True):
        print(f"{v.sysid:>5} {v.type:<8} {_address(ep.transport.address):<21} {_address(ep.transport.remote):<21} "
              f"{f'{home.lat / 1e7:.7f}, {home.lon / 1e7:.7f}, {home.alt / 1e3:.2f}':<35} {share * 100:.0f} %")
    print(f"sim-bridge: serving {fleet.size} vehicles (Ctrl-C stops)", flush=True)  # gcs.core.processes.SERVING
    try:
        stats = runner.run(args.duration)
    finally:
        fleet.close()
    counts = " ".join(f"{k}={n}" for k, n in sorted(fleet.counts().items()))
    print(f"sim-bridge: stopped at t={fleet.now:.2f} s after {stats.wall_s:.2f} s wall, "
          f"{stats.cpu_s:.2f} s CPU, {stats.late_chunks} late chunks; {counts}", flush=True)
    streams = fleet.setpoint_streams()
    for sysid, stream in streams.items():
        if stream["setpoints"] > 1:
            print(f"  vehicle {sysid}: {stream['setpoints']} setpoints, gap p50 {stream['gap_p50_ms']:.1f} ms "
                  f"p99 {stream['gap_p99_ms']:.1f} ms max {stream['gap_max_ms']:.1f} ms", flush=True)
    if args.stats is not None:
        args.stats.parent.mkdir(parents=True, exist_ok=True)
        args.stats.write_text(json.dumps({"sim_time_s": fleet.now, "wall_s": stats.wall_s, "cpu_s": stats.cpu_s,
                                          "late_chunks": stats.late_chunks, "counts": fleet.counts(),
                                          "setpoint_streams": streams}, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim-bridge", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="a fleet of simulated PX4 vehicles over MAVLink 2 / UDP",
                         description="Simulate the fleet of a fleet file: each vehicle a MAVLink 2 endpoint "
                         "(own sysid, compid 1) sending to 127.0.0.1:base_port + i (with ports: shared, every "
                         "vehicle on one socket sending to base_port) and answering whoever talks to it, all "
                         "stepped as one batch at 1 kHz. Stop with Ctrl-C or SIGTERM.")
    run.add_argument("fleet", type=Path, help="fleet file, e.g. configs/fleets/paper4.yaml")
    run.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default: 1)")
    run.add_argument("--base-port", type=int, default=None,
                     help="vehicle i sends to this port + i, or all to it with shared ports (default: the file's "
                     "base_port, 14540)")
    run.add_argument("--battery", type=charge, action="append", default=[], metavar="[SYSID=]PCT",
                     help="start with this charge (%%): every vehicle, or with SYSID= one of them (repeatable; "
                     "default: the fleet file's battery, 100)")
    run.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    run.add_argument("--stats", type=Path, default=None,
                     help="on stop, write the link counters and each vehicle's setpoint-stream gaps here (JSON)")
    args = parser.parse_args(argv)
    if not args.speed > 0:
        parser.error("--speed must be positive")
    return run_fleet(args)


if __name__ == "__main__":
    sys.exit(main())
