"""The paper mission on real PX4 SITL vehicles beside sim_bridge beside offline: Table 6, same machine.

Each PX4 flight starts a fresh fleet of PX4 SIH autopilots at the formation's start
(gcs.link.px4_sitl), serves the ground station's API in this process and flies the scenario
through it as `gcs demo --px4` does (upload, start, poll), optionally landing (``--land``) and over a
link that loses a share of the datagrams both ways (``--loss``, a seeded relay). Then the
same scenario flies on the vehicle model (offline) and on sim_bridge over in-memory MAVLink
(virtual time). Prints one row per flight and path, writes JSON (needs PX4_SITL_DIR).

    PX4_SITL_DIR=... python bench/px4_paper.py --flights 3 --land --out out/bench/px4_paper.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import httpx

from gcs.core.scenario import load_scenario
from gcs.core.settings import find_scenario
from gcs.demo import fly_through_the_api, serve
from gcs.link.px4_sitl import Px4Fleet, sitl_dir
from gcs.mission.flight_paths import flight_paths
from gcs.mission.settings import MissionSettings
from testbed.lossy_relay import LossyRelay

COLUMNS = (("reached_target", "reached", "{}"), ("collision", "collision", "{}"),
           ("mean_speed_mps", "m/s", "{:.2f}"), ("tracking_error_m", "tracking m", "{:.3f}"),
           ("formation_stability", "stability", "{:.1%}"), ("flight_time_s", "time s", "{:.1f}"))
RELAY_SHIFT = 1000  # the station listens this far above PX4's ports when a lossy relay sits between


def fly_px4(path: Path, work: Path, api_port: int, land: bool, loss: float, seed: int,
            vehicle_params: dict[int, dict[str, float]]) -> dict:
    fleet = Px4Fleet.for_scenario(sitl_dir(), work / "px4", load_scenario(path), vehicle_params=vehicle_params)
    relay = LossyRelay(fleet.ports, RELAY_SHIFT, loss, seed) if loss > 0 else None
    settings = MissionSettings(lost_timeout=5.0) if loss > 0 else None  # 3 s misfires at 10 % loss
    server = serve(work, relay.links if relay else fleet.links, api_port, settings)
    try:
        if relay is not None:
            relay.start()
        fleet.start()
        mission = fly_through_the_api(server, path, fleet.processes, "PX4 instance", len(fleet.ports), land)
        after = httpx.get(f"{server.url}/vehicles", timeout=30).json()
    finally:
        server.stop_thread()
        if relay is not None:
            relay.stop()
        fleet.stop()
    row = dict(mission["result"] or {}) | {"state": mission["state"], "reason": mission["reason"],
                                           "sysids": sorted(v["sysid"] for v in after)}
    if land:
        row["after_landing"] = [(v["sysid"], "armed" if v["armed"] else "disarmed", v["landed_state"]) for v in after]
        row["landed_and_disarmed"] = all(not v["armed"] and v["landed_state"] == "on_ground" for v in after)
    if relay is not None:
        row["relay_lost_share"] = relay.lost / max(1, relay.lost + relay.passed)
    return row


def show(label: str, row: dict) -> None:
    cells = "  ".join(f"{name} {fmt.format(row[key])}" for key, name, fmt in COLUMNS if key in row)
    extra = "".join(f"  {k} {row[k]}" for k in ("after_landing", "sysids") if k in row)
    print(f"{label:<14} {row.get('state', 'completed'):<9} {cells}{extra}" +
          (f"  ({row['reason']})" if row.get("reason") else ""), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper_px4")
    p.add_argument("--flights", type=int, default=3)
    p.add_argument("--land", action="store_true", help="land at the end (?land=true): every vehicle must disarm")
    p.add_argument("--loss", type=float, default=0.0, help="share of datagrams lost each way (0.1: 10 %%)")
    p.add_argument("--vehicle-param", action="append", default=[], metavar="SYSID:NAME=VALUE",
                   help="a PX4 parameter of one vehicle (repeatable), e.g. 2:SIH_MASS=1.5: different airframes")
    p.add_argument("--api-port", type=int, default=8690)
    p.add_argument("--work", type=Path, default=Path("out/px4_paper"))
    p.add_argument("--out", type=Path, default=Path("out/bench/px4_paper.json"))
    args = p.parse_args()
    path = find_scenario(args.scenario)
    vehicle_params: dict[int, dict[str, float]] = {}
    for item in args.vehicle_param:
        sysid, _, setting = item.partition(":")
        name, _, value = setting.partition("=")
        vehicle_params.setdefault(int(sysid), {})[name] = float(value)
    rows = {}
    for k in range(args.flights):
        rows[f"px4 {k + 1}"] = row = fly_px4(path, (args.work / f"flight{k + 1}").resolve(), args.api_port,
                                             args.land, args.loss, seed=k + 1, vehicle_params=vehicle_params)
        show(f"px4 {k + 1}", row)
    scenario = load_scenario(path)
    for name, fly in flight_paths().items():
        rows[name] = row = fly()(scenario).result
        show(name, row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
