"""An independent PX4 client flies the simulator: MAVSDK 4 (native, in-process) against a `sim-bridge run`
process, two vehicles on one UDP port, through the whole flow of a PX4 offboard flight; and the same flight,
the same code, against two real PX4 SITL autopilots (the px4 tier), so that both are flown alike.

Each leg holds its setpoint for LEG_S and is judged by the mean distance to it over the leg's last JUDGE_S.
sim_bridge's vehicles settle on a setpoint (0.000-0.001 m after 6 s). PX4's SIH quadrotors, with PX4's stock
controllers, arrive slower (a 5 m climb in 4.1 s, against 2.2 s) and do not settle: hovering they wander
0.2-0.9 m about a held setpoint at up to 0.7 m/s, a swing of about 8 s (0.17-0.48 m at the end of 6 s legs,
up to 0.94 m in a 14 s hover), hence their bar of 1 m.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from tests.conftest import free_port_block

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

REACH = 0.2  # m: the bar for reaching a setpoint (sim_bridge)
PX4_REACH = 1.0  # m: PX4 SIH's hover wander about its setpoint (above)
LEG_S, JUDGE_S = 8.0, 2.0  # s each setpoint is held; s at its end over which the distance to it is averaged
SETPOINTS = {1: [(0.0, 0.0, -3.0), (4.0, 2.0, -4.0)], 2: [(0.0, 0.0, -2.5), (-3.0, 1.0, -3.5)]}
SPAWNS = {1: [0.0, 0.0, 0.0], 2: [4.0, 0.0, 0.0]}  # world ENU, landed
pytestmark = [pytest.mark.realtime, pytest.mark.subprocess]  # MAVSDK and the vehicles fly in real time


async def until(agen, pred, timeout: float):
    """The first item of an async telemetry stream that satisfies ``pred``."""
    async def first():
        async for item in agen:
            if pred(item):
                return item
    try:
        return await asyncio.wait_for(first(), timeout)
    finally:
        await agen.aclose()  # ends the native subscription before MAVSDK is destroyed


async def gaps_for(telemetry, target, seconds: float) -> list[float]:
    """The distance from ``target`` (NED) of every position the vehicle reports for ``seconds``."""
    out: list[float] = []
    end = time.monotonic() + seconds
    await until(telemetry.subscribe_position_velocity_ned(), lambda pv: out.append(float(np.linalg.norm(
        [pv.position.north_m - target[0], pv.position.east_m - target[1], pv.position.down_m - target[2]])))
        or time.monotonic() >= end, seconds + 5)
    return out


async def fly(system, sysid: int, log: list[str]) -> list[float]:
    """Arm, offboard through the setpoints, hold, land, disarm; the mean distance to each setpoint at its leg's end."""
    action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
    await until(telemetry.subscribe_health_all_ok(), bool, 30)
    await until(telemetry.subscribe_health(), lambda h: h.is_armable, 30)
    log.append(f"{sysid}: health all ok, armable")
    await action.arm()
    log.append(f"{sysid}: armed")
    await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
    await offboard.start()
    mode = await until(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5)
    log.append(f"{sysid}: flight mode {mode.name}")
    errors = []
    for target in SETPOINTS[sysid]:
        await offboard.set_position_ned(PositionNedYaw(*target, 0.0))
        await asyncio.sleep(LEG_S - JUDGE_S)
        gaps = await gaps_for(telemetry, target, JUDGE_S)
        errors.append(float(np.mean(gaps)))
        log.append(f"{sysid}: at {target} within {errors[-1]:.3f} m on average over the leg's last {JUDGE_S:g} s "
                   f"(at most {max(gaps):.3f} m)")
    await action.hold()
    mode = await until(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5)
    log.append(f"{sysid}: flight mode {mode.name}")
    await action.land()
    # PX4 refuses to disarm in the air ("Disarming denied: not landed") until its land detector fires, which is
    # when the landed state leaves in-air (from 4 m: 10.7 s after the land command on PX4 SIH)
    await until(telemetry.subscribe_in_air(), lambda air: not air, 30)
    log.append(f"{sysid}: landed")
    try:
        await action.disarm()
    except Exception as exc:  # it may already have disarmed itself (COM_DISARM_LAND)
        log.append(f"{sysid}: disarm: {exc}")
    await until(telemetry.subscribe_armed(), lambda armed: not armed, 10)
    log.append(f"{sysid}: disarmed")
    return errors


async def mission(ports: list[int], log: list[str]) -> dict[int, list[float]]:
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        for port in ports:
            await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        deadline = time.monotonic() + 60
        systems = []
        while time.monotonic() < deadline:
            systems = [s for s in await drone.get_systems() if await s.has_autopilot()]
            if len(systems) == 2:
                break
            await asyncio.sleep(0.2)
        assert len(systems) == 2, f"found {len(systems)} autopilots"
        ids = [await s.get_system_id() for s in systems]
        log.append(f"discovered systems {sorted(ids)}")
        tasks = [asyncio.create_task(fly(s, i, log)) for s, i in zip(systems, ids, strict=True)]
        try:
            results = await asyncio.gather(*tasks)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        return dict(zip(ids, results, strict=True))
    finally:
        drone.destroy()


def fly_and_judge(ports: list[int], reach: float) -> None:
    log: list[str] = []
    try:
        errors = asyncio.run(asyncio.wait_for(mission(ports, log), 240))
    finally:
        print("\n".join(log))
    assert sorted(errors) == [1, 2]
    for sysid, gaps in errors.items():
        assert len(gaps) == len(SETPOINTS[sysid]) and max(gaps) < reach


def test_mavsdk_flies_two_vehicles(tmp_path):
    port = free_port_block(1)
    fleet = {"name": "mavsdk", "prearm_delay": 1.0, "vehicles": [
        {"sysid": 1, "type": "quad_a", "spawn": SPAWNS[1], "gcs_port": port},
        {"sysid": 2, "type": "quad_b", "spawn": SPAWNS[2], "gcs_port": port}]}
    path = tmp_path / "fleet.yaml"
    path.write_text(yaml.safe_dump(fleet))
    # --duration: a bound on its life should this test process die without stopping it
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "run", str(path), "--duration", "300"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=os.environ | {"PYTHONUNBUFFERED": "1"})
    try:
        fly_and_judge([port], REACH)
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        print(out)
    assert proc.returncode == 0
    assert "stopped at" in out


@pytest.mark.px4
def test_mavsdk_flies_two_px4_vehicles(px4_fleet):
    """The same flight against PX4 SIH: each instance on its own API port, sysids 1 and 2 by parameter."""
    fleet = px4_fleet(load_scenario(PAPER_SCENARIO), homes=[SPAWNS[1], SPAWNS[2]])
    fly_and_judge(fleet.ports, PX4_REACH)
