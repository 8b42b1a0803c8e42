"""An attacker on the vehicles' link, on virtual time: the station flies on, believes nothing forged, says so.

The attacker is another party on the rig's in-memory hub (another address, as another UDP
port would be) sending MAVLink 2 as sysid 2 during a flight of tests.test_executor_mavlink's
SMALL mission; it records every datagram the station sends it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4, wire
from gcs.core.metrics import json_safe
from gcs.link.station import GroundStation
from gcs.mission.snapshot import State
from gcs.station.config import load_config
from gcs.station.manager import MissionConflictError
from testbed.virtual import VirtualRig
from tests.conftest import free_port_block
from tests.test_executor_mavlink import SMALL

ATTACK_S, ATTACK_HZ = 3.0, 10.0  # the takeover probe: 3 s of messages as sysid 2, here 10 a second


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

    @staticmethod
    def heartbeat(status: int = mavlink.MAV_STATE_ACTIVE, mode=px4.OFFBOARD_MODE):
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, flags,
                                                 px4.encode_mode(mode), status, 3)


async def _during_flight(rig: VirtualRig, attack) -> None:
    """Wait for the flying phase of the rig's mission, then ``await attack()``."""
    while not rig.manager.live or next(iter(rig.manager.live.values())).state != State.FLYING:
        await asyncio.sleep(0.05)
    await asyncio.sleep(2.0)  # well into the flight: the first cycles are planned and streaming
    await attack()


def _fly_attacked(tmp_path, forge, own_address: bool = False, **options):
    """Fly SMALL on a VirtualRig(**options) while an attacker sends ``forge(rig, k)`` as sysid 2 (nothing for None),
    k = 0, 1, ... at ATTACK_HZ for ATTACK_S, from an address of its own or from vehicle 2's; (executor, attacker,
    GET /vehicles at the end, the rig)."""
    async def main():
        async with VirtualRig(SMALL, tmp_path, charge=lambda _: 0.04, **options) as rig:
            attacker = Attacker(rig.hub)
            if own_address:
                attacker.address = rig.fleet.endpoints[1].transport.address

            async def attack():
                for k in range(round(ATTACK_S * ATTACK_HZ)):
                    msg = forge(rig, k)
                    if msg is not None:
                        attacker.send(msg)
                    await asyncio.sleep(1 / ATTACK_HZ)

            probe = asyncio.get_running_loop().create_task(_during_flight(rig, attack))
            ex = await rig.fly()
            await probe
            api = rig.api()
            async with api:
                vehicles = (await api.get("/api/v1/vehicles")).json()
            return ex, attacker, vehicles, rig
    return clock.run_virtual(main)


def _off(rig: VirtualRig, shift, **fields):
    """A LOCAL_POSITION_NED of vehicle 2 where it is now moved by ``shift`` (m, NED), stamped a ms after its last."""
    st = rig.station.vehicles[2].state
    x, y, z = st.position_ned + shift
    report = {"time_boot_ms": st._position_ms + 1, "x": x, "y": y, "z": z, "vx": 0.0, "vy": 0.0, "vz": 0.0} | fields
    return mavlink.MAVLink_local_position_ned_message(**report)


@pytest.mark.slow
def test_takeover_probe_gets_nothing_and_the_flight_completes(tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="gcs.link.connection")
    ex, attacker, vehicles, rig = _fly_attacked(tmp_path, lambda rig, k: Attacker.heartbeat())
    assert ex.state == State.COMPLETED and ex.result["reached_target"], ex.reason
    assert attacker.sent == 30
    # a station that believed the probe would send it vehicle 2's setpoints and commands: it gets nothing at all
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
                a.send(Attacker.heartbeat(mavlink.MAV_STATE_STANDBY, px4.HOLD))
            await asyncio.sleep(0.5)
            return sorted(station.vehicles), station.links[0].corrupt
        finally:
            await station.stop()
    heard, corrupt = clock.run_virtual(main)
    assert heard == [3]  # the garbage made up no vehicle: no phantom sysid 0, no vehicle 255
    assert corrupt > 0  # the garbage was seen, counted, and made nothing up


@pytest.mark.slow
def test_forged_failsafe_and_positions_from_another_address_change_nothing(tmp_path):
    # believed, one CRITICAL heartbeat would fail a flying mission, and a position 20 m off would read as "breached
    # an obstacle"; here both, alternating, 15 of each over 3 s
    ex, attacker, vehicles, _ = _fly_attacked(tmp_path, lambda rig, k: _off(rig, [20.0, 0.0, 0.0]) if k % 2 else
                                              Attacker.heartbeat(mavlink.MAV_STATE_CRITICAL, px4.RETURN))
    assert ex.state == State.COMPLETED and ex.result["reached_target"], ex.reason
    two = next(v for v in vehicles if v["sysid"] == 2)
    assert two["spoofed_messages"] == 30 and two["rejected"] == {}  # dropped at the link: never even checked
    assert sum(attacker.got.values()) == 0


@pytest.mark.slow
def test_one_nan_one_jump_and_one_critical_heartbeat_from_the_vehicles_own_address_do_not_fail_it(tmp_path):
    forged = {0: lambda rig: _off(rig, [0.0, 0.0, 0.0], x=math.nan),  # NaN compares False: it passed every check
              10: lambda rig: _off(rig, [20.0, 0.0, 0.0]),  # 20 m in 1 ms: 20 km/s
              20: lambda rig: Attacker.heartbeat(mavlink.MAV_STATE_CRITICAL, px4.RETURN)}
    ex, _, vehicles, rig = _fly_attacked(tmp_path, lambda rig, k: forged[k](rig) if k in forged else None,
                                         own_address=True)
    assert ex.state == State.COMPLETED and ex.result["reached_target"], ex.reason
    two = next(v for v in vehicles if v["sysid"] == 2)
    # the NaN and the jump were not believed; the heartbeat was (one heartbeat is all a heartbeat can be checked
    # for), but one alone is no failsafe (executor.EVIDENCE): the vehicle's next one said OFFBOARD and ACTIVE again
    assert two["rejected"] == {"non_finite": 1, "jump": 1} and two["spoofed_messages"] == 0
    assert ex.result["tracking_error_m"] <= 0.3  # as unattacked (test_executor_mavlink): the jump moved nothing

    def no_constants(name):
        raise ValueError(f"result.json holds a bare {name}")
    json.loads((rig.run_folder / "result.json").read_text(), parse_constant=no_constants)


def test_a_vehicle_pinned_on_one_link_cannot_be_spoken_for_on_another():
    async def main():
        station = await GroundStation(["memory:pin-a", "memory:pin-b"]).start()
        try:
            vehicle, impostor = Attacker("pin-a"), Attacker("pin-b")
            vehicle.send(Attacker.heartbeat(mavlink.MAV_STATE_STANDBY, px4.HOLD))
            await asyncio.sleep(0.1)
            impostor.send(Attacker.heartbeat(mavlink.MAV_STATE_CRITICAL, px4.RETURN))
            await asyncio.sleep(0.1)
            return station.vehicles[2].state
        finally:
            await station.stop()
    state = clock.run_virtual(main)
    assert state.system_status == mavlink.MAV_STATE_STANDBY and state.mode == px4.HOLD  # the forgery changed nothing
    assert state.quality.spoofed == 1 and state.quality.spoofed_from == "pin-b:1"


def test_a_configured_address_is_pinned_before_anyone_is_heard():
    async def main():
        # the hub gives its parties addresses 1, 2, ... in the order they attach: the vehicle will be pin-c:2
        station = await GroundStation(["memory:pin-c"], pins={"memory:pin-c": {2: ("pin-c", 2)}}).start()
        try:
            first = Attacker("pin-c")  # an impostor that speaks before the vehicle does
            first.send(Attacker.heartbeat(mavlink.MAV_STATE_CRITICAL, px4.RETURN))
            await asyncio.sleep(0.1)
            heard_first = sorted(station.vehicles)
            vehicle = Attacker("pin-c")
            vehicle.send(Attacker.heartbeat(mavlink.MAV_STATE_STANDBY, px4.HOLD))
            await asyncio.sleep(0.1)
            return heard_first, station.vehicles[2].state, dict(first.got), dict(vehicle.got)
        finally:
            await station.stop()
    heard_first, state, impostor_got, vehicle_got = clock.run_virtual(main)
    assert heard_first == []  # at first contact it would have been pinned; configured, it is refused
    assert state.system_status == mavlink.MAV_STATE_STANDBY and state.quality.spoofed == 1
    assert state.quality.spoofed_from == "pin-c:1" and impostor_got == {}
    assert vehicle_got["COMMAND_LONG"] >= 1  # the station's introduction went to the configured address


# ---------------------------------------------------------------- MAVLink 2 signing
KEY = "a3f1" * 16  # 64 hex digits: the key itself (anything else is a passphrase, hashed: px4.signing_key)
OTHER_KEY = "0b7e" * 16


@pytest.mark.slow
def test_the_station_flies_a_signed_fleet_and_drops_unsigned_forgeries_from_the_vehicles_own_address(tmp_path):
    forged = [Attacker.heartbeat(mavlink.MAV_STATE_CRITICAL, px4.RETURN), None]  # and a position 20 m off
    ex, _, vehicles, rig = _fly_attacked(tmp_path, lambda rig, k: forged[k % 2] or _off(rig, [20.0, 0.0, 0.0]),
                                         own_address=True, fleet={"signing_key": KEY}, signing_key=KEY)
    assert ex.state == State.COMPLETED and ex.result["reached_target"], ex.reason
    # the vehicles took every setpoint the station sent, signed (they drop unsigned and badly signed ones and count
    # them: none here)
    streams = rig.fleet.setpoint_streams()
    for sysid, endpoint in zip((1, 2), rig.fleet.endpoints, strict=True):
        assert streams[sysid]["setpoints"] == ex.result["setpoints_sent"][str(sysid)] > 500  # 10 s and more at 50 Hz
        assert endpoint.counts["bad_signature"] == 0 and endpoint.counts["received"] > streams[sysid]["setpoints"]
    two = next(v for v in vehicles if v["sysid"] == 2)
    # the 30 forgeries came from vehicle 2's own address: pinning cannot tell them, signing does; none was believed
    assert two["link"]["unsigned"] == 30 and two["link"]["bad_signature"] == 0
    assert two["spoofed_messages"] == 0 and two["rejected"] == {}
    assert rig.station.signing_problem(2, heard=True) is None  # vehicle 2 itself signs right: no key mismatch


@pytest.mark.parametrize(("fleet_key", "station_key", "reason"), [
    (OTHER_KEY, KEY, "vehicle {n}'s signatures do not match the signing key of link memory:{hub}"),
    (None, KEY, "vehicle {n} sends unsigned messages but link memory:{hub} has a signing key"),
    (KEY, None, "vehicle {n} signs its messages (MAVLink 2 signing) but link memory:{hub} has no signing key"),
])
def test_a_signing_mismatch_refuses_the_start_naming_it(tmp_path, fleet_key, station_key, reason):
    async def main():
        async with VirtualRig(SMALL, tmp_path, fleet={"signing_key": fleet_key}, signing_key=station_key) as rig:
            await asyncio.sleep(3.0)  # past the 1 s pre-arm: what the vehicles say has come (or been dropped)
            mission = await rig.manager.upload(SMALL.model_dump(mode="json"))
            with pytest.raises(MissionConflictError) as refused:
                await rig.manager.start(mission)
            return str(refused.value), rig.hub, [e.counts["received"] for e in rig.fleet.endpoints]
    why, hub, received = clock.run_virtual(main)
    problems = why.split("; ")
    assert [p[:len(reason.format(n=n, hub=hub))] for n, p in zip((1, 2), problems, strict=True)] == [
        reason.format(n=n, hub=hub) for n in (1, 2)]
    if fleet_key and station_key:
        assert received == [0, 0]  # the station's heartbeats and requests, signed with the other key: all dropped


def test_signing_keys_in_gcs_yaml_per_link_or_for_all_and_never_shown(tmp_path):
    key_file = tmp_path / "link2.key"
    key_file.write_text(OTHER_KEY + "\n")
    config_file = tmp_path / "gcs.yaml"
    config_file.write_text(f"signing_key: {KEY}\nlinks:\n  - udpin:127.0.0.1:14540\n"
                           f"  - {{url: 'udpin:127.0.0.1:14541', signing_key_file: {key_file}, "
                           "vehicles: {2: '127.0.0.1:14581'}}\n")
    config = load_config(config_file)
    assert config.urls == ["udpin:127.0.0.1:14540", "udpin:127.0.0.1:14541"]
    assert config.pins() == {"udpin:127.0.0.1:14541": {2: ("127.0.0.1", 14581)}}
    assert config.keys() == {"udpin:127.0.0.1:14540": bytes.fromhex(KEY), "udpin:127.0.0.1:14541": bytes.fromhex(
        OTHER_KEY)}
    assert KEY not in repr(config) and KEY not in str(config.model_dump())  # pydantic's SecretStr: '**********'
    # what is wrong is named with the file and the field
    bad = {"signing_key: x\nsigning_key_file: /nonexistent\n": "gcs.yaml: signing_key_file: Path does not point to "
           "a file", f"links: [{{url: 'udpin:127.0.0.1:1', signing_key: x, signing_key_file: {key_file}}}]\n":
           "gcs.yaml: links.0: Value error, signing_key and signing_key_file: give one of them",
           "signing_key: '  '\n": "gcs.yaml: (document): Value error, signing_key: empty",
           "links: [{url: 'tcp:127.0.0.1:5760', vehicles: {1: '127.0.0.1:1'}}]\n": "gcs.yaml: links.0: Value error, "
           "vehicles: link 'tcp:127.0.0.1:5760' has one peer (it is tcp): nothing to pin",
           "links: [{url: 'udpin:127.0.0.1:1', vehicles: {255: '127.0.0.1:1'}}]\n": "gcs.yaml: links.0.vehicles.255."
           "[key]: Input should be less than 255",
           "links: [{url: 'udpin:127.0.0.1:1', vehicles: {3: '127.0.0.1'}}]\n": "gcs.yaml: links.0: Value error, "
           "vehicles.3: '127.0.0.1' is not HOST:PORT"}
    for text, error in bad.items():
        config_file.write_text(text)
        with pytest.raises(ValueError) as refused:
            load_config(config_file)
        assert str(refused.value).startswith(f"{tmp_path}/{error}"), str(refused.value)


def test_results_are_json_without_nan_whatever_a_metric_gives():
    result = {"tracking_error_m": math.nan, "per_vehicle": {"1": [0.5, math.inf]}, "speed": np.float64(-math.inf),
              "cycles": 3, "pair": (1.5, math.nan)}
    assert json.dumps(json_safe(result), allow_nan=False) == (
        '{"tracking_error_m": null, "per_vehicle": {"1": [0.5, null]}, "speed": null, "cycles": 3, '
        '"pair": [1.5, null]}')


@pytest.mark.slow
def test_on_udp_a_second_port_speaking_as_a_pinned_vehicle_gets_nothing():
    """The takeover probe on real UDP sockets: vehicle 2 heard from one port is pinned there; another local port
    sending heartbeats as sysid 2 gets none of what the station sends vehicle 2 (a setpoint, a command, the
    station's heartbeat) and is counted as spoofing, while the vehicle's own port gets them all."""
    port = free_port_block(1)

    async def main():
        station = await GroundStation([f"udpin:127.0.0.1:{port}"]).start()
        loop = asyncio.get_running_loop()
        vehicle, attacker = [await loop.create_datagram_endpoint(_Counting, local_addr=("127.0.0.1", 0))
                             for _ in range(2)]
        try:
            mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
            hb = Attacker.heartbeat(mavlink.MAV_STATE_STANDBY, px4.HOLD).pack(mav)
            vehicle[0].sendto(hb, ("127.0.0.1", port))
            await until_async(lambda: 2 in station.vehicles, 5.0)
            for _ in range(10):  # 10 heartbeats as sysid 2 from the second port, 0.1 s apart, each answered
                attacker[0].sendto(hb, ("127.0.0.1", port))
                station.vehicles[2].send(mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 2, 1, mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0))
                await asyncio.sleep(0.1)
            asyncio.get_running_loop().create_task(station.vehicles[2].request_message(
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))  # a COMMAND_LONG, left unanswered
            await asyncio.sleep(1.2)  # past the station's 1 Hz heartbeat, and the command's first try
            return station.vehicles[2].state.summary(clock.now()), vehicle[1].got, attacker[1].got
        finally:
            for transport, _ in (vehicle, attacker):
                transport.close()
            await station.stop()

    summary, to_vehicle, to_attacker = asyncio.run(main())
    assert to_attacker == Counter()  # not one datagram
    assert to_vehicle["SET_POSITION_TARGET_LOCAL_NED"] == 10 and to_vehicle["COMMAND_LONG"] >= 1
    assert to_vehicle["HEARTBEAT"] >= 1
    assert summary["spoofed_messages"] == 10


class _Counting(asyncio.DatagramProtocol):
    """A UDP socket that counts the MAVLink it receives, by type."""

    def __init__(self):
        self.parser = mavlink.MAVLink(None)
        self.got: Counter[str] = Counter()

    def datagram_received(self, data: bytes, _addr) -> None:
        for m in self.parser.parse_buffer(data) or []:
            self.got[m.get_type()] += 1


async def until_async(condition, timeout: float) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not condition():
        assert asyncio.get_running_loop().time() < deadline, "not within the timeout"
        await asyncio.sleep(0.02)
