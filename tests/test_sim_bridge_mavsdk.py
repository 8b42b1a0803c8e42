"""An independent PX4 client flies the simulator: MAVSDK 4 (native, in-process) against a `sim-bridge run`
process, two vehicles on one UDP port, through the whole flow of a PX4 offboard flight."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from tests.conftest import free_port_block

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

REACH = 0.2  # m: the bar for reaching a setpoint
SETPOINTS = {1: [(0.0, 0.0, -3.0), (4.0, 2.0, -4.0)], 2: [(0.0, 0.0, -2.5), (-3.0, 1.0, -3.5)]}
pytestmark = [pytest.mark.realtime, pytest.mark.subprocess]  # MAVSDK's server and sim-bridge fly in real time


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


async def fly(system, sysid: int, log: list[str]) -> list[float]:
    """Arm, offboard through the setpoints, hold, land, disarm; the distance to each setpoint once reached."""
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
    for n, e, d in SETPOINTS[sysid]:
        await offboard.set_position_ned(PositionNedYaw(n, e, d, 0.0))

        def close(pv, n=n, e=e, d=d):
            p, v = pv.position, pv.velocity
            gap = ((p.north_m - n) ** 2 + (p.east_m - e) ** 2 + (p.down_m - d) ** 2) ** 0.5
            return gap < REACH and (v.north_m_s ** 2 + v.east_m_s ** 2 + v.down_m_s ** 2) ** 0.5 < 0.2

        await until(telemetry.subscribe_position_velocity_ned(), close, 30)
        await asyncio.sleep(1.0)  # then judge where it holds, not where it first crossed the bar
        p = (await until(telemetry.subscribe_position_velocity_ned(), lambda _: True, 5)).position
        gap = ((p.north_m - n) ** 2 + (p.east_m - e) ** 2 + (p.down_m - d) ** 2) ** 0.5
        errors.append(gap)
        log.append(f"{sysid}: reached ({n}, {e}, {d}) within {gap:.3f} m")
    await action.hold()
    mode = await until(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5)
    log.append(f"{sysid}: flight mode {mode.name}")
    await action.land()
    await until(telemetry.subscribe_in_air(), lambda air: not air, 30)
    log.append(f"{sysid}: landed")
    try:
        await action.disarm()
    except Exception as exc:  # it may already have disarmed itself (COM_DISARM_LAND)
        log.append(f"{sysid}: disarm: {exc}")
    await until(telemetry.subscribe_armed(), lambda armed: not armed, 10)
    log.append(f"{sysid}: disarmed")
    return errors


async def mission(port: int, log: list[str]) -> dict[int, list[float]]:
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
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


def test_mavsdk_flies_two_vehicles(tmp_path):
    port = free_port_block(1)
    fleet = {"name": "mavsdk", "prearm_delay": 1.0, "vehicles": [
        {"sysid": 1, "type": "quad_a", "spawn": [0.0, 0.0, 0.0], "gcs_port": port},
        {"sysid": 2, "type": "quad_b", "spawn": [4.0, 0.0, 0.0], "gcs_port": port}]}
    path = tmp_path / "fleet.yaml"
    path.write_text(yaml.safe_dump(fleet))
    # --duration: a bound on its life should this test process die without stopping it
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "run", str(path), "--duration", "300"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=os.environ | {"PYTHONUNBUFFERED": "1"})
    log: list[str] = []
    try:
        errors = asyncio.run(asyncio.wait_for(mission(port, log), 240))
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        print("\n".join(log))
        print(out)
    assert proc.returncode == 0
    assert sorted(errors) == [1, 2]
    for sysid, gaps in errors.items():
        assert len(gaps) == len(SETPOINTS[sysid]) and max(gaps) < REACH
    assert "stopped at" in out
