"""gcs.link against simulated PX4 vehicles over real UDP: demultiplexing, state cache, commands, frames, streams."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from gcs.link import px4
from gcs.link.commands import CommandError
from gcs.link.connection import LinkError, parse_url
from gcs.link.frames import VehicleFrame
from gcs.link.station import GroundStation
from gcs.link.streamer import SetpointStreamer
from gcs.planning.scenario import GeodeticOrigin
from tests.conftest import StreamRelay, start_fleet

ORIGIN = GeodeticOrigin(latitude=47.397742, longitude=8.545594, altitude=488.0)
SPAWNS = [[3.0, 4.0, 0.0], [-5.0, 2.0, 0.0]]


def test_frame_mapping_round_trip_and_axes():
    frame = VehicleFrame(np.array([10.0, -4.0, 1.0]))  # local origin 10 m east, 4 m south, 1 m up of the world's
    assert frame.to_local([10.0, -4.0, 1.0]) == pytest.approx([0, 0, 0])
    assert frame.to_local([10.0, -2.0, 4.0]) == pytest.approx([2.0, 0.0, -3.0])  # north 2, up 3 -> NED (2, 0, -3)
    p = np.array([33.3, 17.1, 50.0])
    assert frame.to_world(frame.to_local(p)) == pytest.approx(p, abs=1e-12)
    north = VehicleFrame.from_geodetic(ORIGIN.latitude + 1e-4, ORIGIN.longitude, ORIGIN.altitude + 2.0, ORIGIN)
    assert north.origin_enu == pytest.approx([0.0, 11.12, 2.0], abs=0.01)  # 1e-4 deg of latitude is 11.12 m


def test_urls_are_checked():
    assert parse_url("udpin:0.0.0.0:14540") == ("udpin", "0.0.0.0", 14540)
    assert parse_url("serial:/dev/ttyUSB0:57600") == ("serial", "/dev/ttyUSB0", 57600)
    assert parse_url("serial:///dev/ttyACM0:921600") == ("serial", "/dev/ttyACM0", 921600)  # MAVSDK's form
    for bad in ("udp:1.2.3.4:5", "udpin:host", "tcp:host:99999", "serial:ttyUSB0:57600", "serial:/dev/ttyS0:12345"):
        with pytest.raises(LinkError):
            parse_url(bad)


async def _session(url: str, relay: StreamRelay | None = None):
    station = await GroundStation([url], command_timeout=0.3, command_retries=3).start()
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (
                len(station.vehicles) == 2 and all(v.state.home and v.state.local_origin and v.state.attitude
                                                   and "SYS_AUTOSTART" in v.state.params and v.state.last_heartbeat
                                                   for v in station.vehicles.values())):
            await asyncio.sleep(0.05)
        out = {"sysids": sorted(station.vehicles)}
        out["airframes"] = [station.vehicles[k].state.params.get("SYS_AUTOSTART", (None,))[0] for k in (1, 2)]
        v1 = station.vehicles[1]
        out["mode"], out["armed"], out["prearm"] = v1.state.mode, v1.state.armed, v1.state.prearm_ok
        out["world"] = [v.state.world_state(v.state.frame(ORIGIN), time.monotonic())[:3].tolist()
                        for _, v in sorted(station.vehicles.items())]
        # refusals and silence surface as errors that say what happened
        try:
            await v1.set_mode(px4.OFFBOARD_MODE)
            await v1.arm()
        except CommandError as exc:
            out["refused"] = str(exc)
        await v1.set_mode(px4.HOLD)
        ghost = station.vehicles[2]
        ghost_sysid, ghost.sysid = ghost.sysid, 77  # commands addressed to a sysid nobody has
        started = time.monotonic()
        try:
            await ghost.command(400, 1)
        except CommandError as exc:
            out["timeout"], out["timeout_s"] = str(exc), time.monotonic() - started
        ghost.sysid = ghost_sysid
        # a 50 Hz stream of the current position, armed, in OFFBOARD: the vehicle holds it
        frame = v1.state.frame(ORIGIN)
        here = v1.state.world_state(frame, time.monotonic())[:3] + [0.0, 0.0, 2.0]
        zero = np.zeros(3)
        streamer = SetpointStreamer(v1, frame, lambda t: (here, zero, zero), 50.0).start()
        await asyncio.sleep(0.3)
        await v1.arm()
        await v1.set_mode(px4.OFFBOARD_MODE)
        await asyncio.sleep(5.0)
        out["offboard"] = v1.state.mode == px4.OFFBOARD_MODE and v1.state.armed
        out["held"] = float(np.linalg.norm(v1.state.world_state(frame, time.monotonic())[:3] - here))
        out["sent"] = streamer.sent
        await v1.set_mode(px4.HOLD)
        await streamer.stop()
        out["quality"] = v1.state.quality
        if relay is not None and relay.kind == "tcp":  # the stream breaks: the station reconnects by itself
            link, before = station.links[0], v1.state.quality.received
            relay.drop()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not (link.connected and v1.state.quality.received > before + 50):
                await asyncio.sleep(0.05)
            out["reconnected"] = link.connected and v1.state.quality.received > before + 50
        return out
    finally:
        await station.stop()


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["udpin", "tcp", "serial"])
def test_station_against_two_vehicles_on_one_link(kind):
    """Two vehicles on one UDP port, or behind one TCP connection or serial port (a radio, a bridge)."""
    runner, port = start_fleet(2, spawns=SPAWNS, origin=ORIGIN.model_dump())
    relay = None if kind == "udpin" else StreamRelay(kind, port)
    try:
        out = asyncio.run(_session(relay.url if relay else f"udpin:127.0.0.1:{port}", relay))
    finally:
        runner.stop()
        runner.fleet.close()
        if relay is not None:
            relay.close()
    assert out["sysids"] == [1, 2]
    assert out["airframes"] == [4901, 4902]  # read at first contact: quad_a's and quad_b's SYS_AUTOSTART
    assert out["mode"] == px4.HOLD and not out["armed"] and out["prearm"]  # a landed PX4 idles in Hold
    assert np.allclose(out["world"], SPAWNS, atol=0.02)  # each local origin is its spawn: mapped back to the world
    assert "COMPONENT_ARM_DISARM failed: TEMPORARILY_REJECTED" in out["refused"]  # offboard without a stream
    assert "no COMMAND_ACK" in out["timeout"] and "3 tries" in out["timeout"]
    assert 0.85 <= out["timeout_s"] <= 1.5  # 3 tries x 0.3 s, plus the event loop's scheduling
    assert out["offboard"]
    assert out["held"] < 0.1  # the simulator holds an offboard point within centimetres
    assert 5.0 * 50 * 0.9 <= out["sent"] <= 5.6 * 50 * 1.05  # 50 Hz for 5.3-5.6 s of streaming
    assert out["quality"].received > 500 and out["quality"].dropped == 0 and out["quality"].corrupt == 0
    if kind == "tcp":
        assert out["reconnected"]  # within 5 s: RECONNECT is 1 s, and 50 messages take 0.2 s
