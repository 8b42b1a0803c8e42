"""An attacker on the vehicles' link, on virtual time: the station flies on, believes nothing forged, says so.

The attacker is another party on the rig's in-memory hub (another address, as another UDP
port would be) sending MAVLink 2 as sysid 2 during a flight of tests.test_executor_mavlink's
SMALL mission; it records every datagram the station sends it.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter

import httpx
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.api.app import create_app
from gcs.core import clock, px4, wire
from gcs.link.station import GroundStation
from gcs.mission.executor import State
from testbed.virtual import VirtualRig
from tests.test_executor_mavlink import SMALL

ATTACK_S, ATTACK_HZ = 3.0, 10.0  # the probe: 3 s of messages as sysid 2, here 10 a second


class Attacker:
    """A party on the hub that sends as ``sysid`` and counts what it receives, by message type."""

    def __init__(self, hub: str, sysid: int = 2):
        self.hub = wire.hub(hub)
        self.address = self.hub.attach_vehicle(self._receive)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.parser = mavlink.MAVLink(None)
        self.got: Counter[str] = Counter()
        self.sent = 0

    def _receive(self, data: bytes, _sender) -> None:
        for m in self.parser.parse_buffer(data) or []:
            self.got[m.get_type()] += 1

    def send(self, msg) -> None:
        self.hub.to_station(msg.pack(self.mav), self.address)
        self.sent += 1

    def heartbeat(self, status: int = mavlink.MAV_STATE_ACTIVE, mode=px4.OFFBOARD_MODE):
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, flags,
                                                 px4.encode_mode(mode), status, 3)


async def _during_flight(rig: VirtualRig, attack) -> None:
    """Wait for the flying phase of the rig's mission, then ``await attack()``."""
    while not rig.manager.live or next(iter(rig.manager.live.values())).state != State.FLYING:
        await asyncio.sleep(0.05)
    await asyncio.sleep(2.0)  # well into the flight: the first cycles are planned and streaming
    await attack()


def _fly_attacked(tmp_path, messages):
    """Fly SMALL while an attacker sends ``messages(attacker)`` (a list) as sysid 2, cycling through it at
    ATTACK_HZ for ATTACK_S; (executor, attacker, GET /vehicles's answer at the end, the rig)."""
    async def main():
        async with VirtualRig(SMALL, tmp_path, charge=lambda _: 0.04) as rig:
            attacker = Attacker(rig.hub)

            async def attack():
                batch = messages(attacker)
                for k in range(round(ATTACK_S * ATTACK_HZ)):
                    attacker.send(batch[k % len(batch)])
                    await asyncio.sleep(1 / ATTACK_HZ)

            probe = asyncio.get_running_loop().create_task(_during_flight(rig, attack))
            ex = await rig.fly()
            await probe
            api = httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(rig.manager, None)),
                                    base_url="http://127.0.0.1")
            async with api:
                vehicles = (await api.get("/api/v1/vehicles")).json()
            return ex, attacker, vehicles, rig
    return clock.run_virtual(main)


def test_takeover_probe_gets_nothing_and_the_flight_completes(tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="gcs.link.connection")
    ex, attacker, vehicles, rig = _fly_attacked(tmp_path, lambda a: [a.heartbeat()])
    assert ex.state == State.COMPLETED and ex.result["reached_target"], ex.reason
    assert attacker.sent == 30
    # the issue's probe got all 145 of vehicle 2's setpoints and a COMMAND_LONG: now nothing at all
    assert attacker.got["SET_POSITION_TARGET_LOCAL_NED"] == 0 and attacker.got["COMMAND_LONG"] == 0
    assert sum(attacker.got.values()) == 0  # not even the station's heartbeat: it goes to pinned vehicles only
    # vehicle 2's stream never paused: its largest gap is the 20 ms rig chunk it is read in, plus one chunk
    assert rig.fleet.setpoint_streams()[2]["gap_max_ms"] <= 40.0
    two = next(v for v in vehicles if v["sysid"] == 2)
    assert two["spoofed_messages"] == 30 and two["spoofed_from"] == ":".join(map(str, attacker.address))
    assert next(v for v in vehicles if v["sysid"] == 1)["spoofed_messages"] == 0
    alerts = [r.getMessage() for r in caplog.records if "spoofing alert" in r.getMessage()]
    # one warning per vehicle every 5 s (SPOOF_LOG_PERIOD): 3 s of attack is one, naming both addresses
    assert len(alerts) == 1 and "vehicle 2 from " + two["spoofed_from"] in alerts[0], alerts


def test_garbage_and_the_broadcast_or_station_sysid_never_make_a_vehicle():
    rng = np.random.default_rng(16)

    async def main():
        station = await GroundStation(["memory:garbage"]).start()
        try:
            for sysid in (0, 255, 3):  # broadcast, the station's own, and a real one last (the control)
                a = Attacker("garbage", sysid)
                for _ in range(50):  # 50 seeded random datagrams of 1-300 bytes, some starting with a MAVLink 2 magic
                    junk = rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8).tobytes()
                    a.hub.to_station(bytes([mavlink.PROTOCOL_MARKER_V2]) + junk if rng.random() < 0.5 else junk,
                                     a.address)
                a.send(a.heartbeat(mavlink.MAV_STATE_STANDBY, px4.HOLD))
            await asyncio.sleep(0.5)
            return sorted(station.vehicles), station.links[0].corrupt
        finally:
            await station.stop()
    heard, corrupt = clock.run_virtual(main)
    assert heard == [3]  # a phantom sysid 0 and a vehicle 255 (issue 16, item 10) are gone
    assert corrupt > 0  # the garbage was seen, counted, and made nothing up
