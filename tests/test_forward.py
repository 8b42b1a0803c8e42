"""Forwarding to another ground station: a served station with real UDP links to a simulated fleet, and a
pymavlink listener where QGroundControl would be, on the forward's port. It hears every vehicle; what it sends a
vehicle is dropped and counted unless the forward allows commands; signed frames reach it signed."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import httpx
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as ma

from gcs.core import px4
from gcs.station.config import ServeConfig, load_config
from gcs.station.serve import Server
from sim_bridge.run import Runner

from .test_links_at_scale import fleet_of

VEHICLES = 3
KEY = "5c2e" * 16  # 64 hex digits: the key itself
QGC_SYSID, QGC_COMPID = 254, ma.MAV_COMP_ID_MISSIONPLANNER  # QGroundControl, given a system ID of its own
HEARD_TIMEOUT = 30.0  # s for every vehicle's heartbeat to come through the station (a loaded machine)
EXAMPLE = Path(__file__).resolve().parents[1] / "configs" / "gcs.yaml"  # this checkout's
ANSWER_WAIT = 2.0  # s a vehicle has to answer a command (it answers within a 10 ms chunk)


class Rig:
    """A listener on ``forward_port``, a served station on ``api_port`` with a udpin link per vehicle from
    ``link_port`` on, forwarding there, and the fleet flying in real time."""

    def __init__(self, tmp_path, link_port: int, forward_port: int, api_port: int, allow_commands: bool = False,
                 key: str | None = None):
        self.listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{forward_port}", source_system=QGC_SYSID,
                                                   source_component=QGC_COMPID)
        if key is not None:  # MAVLink 2 first: mavutil's switch to it at the first frame would drop the signing
            self.listener.auto_mavlink_version(bytes([ma.PROTOCOL_MARKER_V2]))
            self.listener.setup_signing(px4.signing_key(key), sign_outgoing=False)  # unsigned frames: BAD_DATA
        config = ServeConfig(api={"host": "127.0.0.1", "port": api_port},
                             links=[f"udpin:127.0.0.1:{link_port + i}" for i in range(VEHICLES)],
                             forward=[{"url": f"udpout:127.0.0.1:{forward_port}", "allow_commands": allow_commands}],
                             signing_key=key, database=tmp_path / "gcs.sqlite", runs=tmp_path / "runs")
        self.server = Server(config, token="").start_thread()
        self.api = httpx.Client(base_url=self.server.url, timeout=10)
        self.runner = Runner(fleet_of(VEHICLES, base_port=link_port, signing_key=key))
        self.runner.start()

    def close(self) -> None:
        self.runner.stop()
        self.runner.fleet.close()
        self.api.close()
        self.server.stop_thread()
        self.listener.close()

    def heartbeats(self) -> dict[int, list]:
        """Each vehicle's HEARTBEATs heard at the listener until every vehicle's is (the listener's GCS own aside)."""
        heard: dict[int, list] = {}
        deadline = time.monotonic() + HEARD_TIMEOUT
        while len(heard) < VEHICLES:
            assert time.monotonic() < deadline, f"heard {sorted(heard)} of {VEHICLES} vehicles"
            msg = self.listener.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.type != ma.MAV_TYPE_GCS:
                heard.setdefault(msg.get_srcSystem(), []).append(msg)
        return heard

    def arm(self, sysid: int, source: int = QGC_SYSID) -> list:
        """Send vehicle ``sysid`` an arm command as QGroundControl does, as system ID ``source``; the COMMAND_ACKs
        of it heard back."""
        mav = ma.MAVLink(None, srcSystem=source, srcComponent=QGC_COMPID)
        self.listener.write(mav.command_long_encode(sysid, ma.MAV_COMP_ID_AUTOPILOT1, ma.MAV_CMD_COMPONENT_ARM_DISARM,
                                                    0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
        acks, deadline = [], time.monotonic() + ANSWER_WAIT
        while time.monotonic() < deadline:
            msg = self.listener.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if (msg is not None and msg.command == ma.MAV_CMD_COMPONENT_ARM_DISARM
                    and msg.target_system == source):
                acks.append((msg.get_srcSystem(), msg.result))
        return acks

    def forward(self) -> dict:
        [forward] = self.api.get("/forwards").json()
        return forward

    def armed(self, sysid: int) -> bool:
        return self.api.get(f"/vehicles/{sysid}").json()["armed"]


@pytest.fixture
def rig(tmp_path, request):
    rig = Rig(tmp_path, **request.param)
    yield rig
    rig.close()


@pytest.mark.realtime
@pytest.mark.parametrize("rig", [{"link_port": 15100, "forward_port": 15110, "api_port": 8750}], indirect=True)
def test_a_forward_hears_every_vehicle_and_drops_what_it_sends_them(rig, caplog):
    heard = rig.heartbeats()
    assert sorted(heard) == [1, 2, 3]
    with caplog.at_level(logging.WARNING, logger="gcs.link.forward"):
        acks = [rig.arm(2), rig.arm(2)]
    rig.listener.mav.heartbeat_send(ma.MAV_TYPE_GCS, ma.MAV_AUTOPILOT_INVALID, 0, 0, ma.MAV_STATE_ACTIVE)
    arm = bytearray(rig.listener.mav.command_long_encode(2, 1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[0] * 6)
                    .pack(rig.listener.mav))
    arm[12] ^= 0xFF  # a payload byte: the checksum no longer matches
    rig.listener.write(bytes(arm))
    rig.listener.write(b"\xfd\x09garbage")  # a MAVLink 2 start and a length, then no whole frame
    time.sleep(0.5)
    assert acks == [[], []] and rig.armed(2) is False  # the vehicle never had the command
    forward = rig.forward()
    assert forward["from_station"] == {"messages": 3, "routed": 0, "dropped": {"COMMAND_LONG": 2},
                                       "undecodable": 2}  # the heartbeat is let go uncounted
    sent = forward["forwarded"]
    assert sent["messages"] > sum(map(len, heard.values())) and sent["bytes"] > 0 and sent["shed"] == 0
    drops = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    assert drops == ["forward udpout:127.0.0.1:15110: dropped COMMAND_LONG from the other ground station: the "
                     "forward is read-only (allow_commands: false); counting more in GET /api/v1/forwards"]


@pytest.mark.realtime
@pytest.mark.parametrize("rig", [{"link_port": 15120, "forward_port": 15130, "api_port": 8751,
                                  "allow_commands": True}], indirect=True)
def test_a_forward_that_allows_commands_routes_them_to_the_vehicle_they_name(rig):
    rig.heartbeats()
    assert rig.arm(9) == []  # no vehicle 9 is heard
    assert rig.arm(2, source=px4.GCS_SYSID) == [] and rig.armed(2) is False  # as the station itself: not routed
    assert rig.arm(2) == [(2, ma.MAV_RESULT_ACCEPTED)]
    deadline = time.monotonic() + ANSWER_WAIT
    while not rig.armed(2):
        assert time.monotonic() < deadline, "vehicle 2 did not arm"
        time.sleep(0.1)
    assert rig.armed(1) is False and rig.armed(3) is False
    assert rig.forward()["from_station"] == {"messages": 3, "routed": 1, "dropped": {"COMMAND_LONG": 2},
                                             "undecodable": 0}


@pytest.mark.realtime
@pytest.mark.parametrize("rig", [{"link_port": 15140, "forward_port": 15150, "api_port": 8752, "key": KEY}],
                         indirect=True)
def test_forwarded_frames_stay_signed(rig):
    heard = rig.heartbeats()  # the listener checks each signature with the fleet's key and drops unsigned frames
    assert sorted(heard) == [1, 2, 3]
    for msgs in heard.values():
        assert all(m.get_signed() and m.get_msgbuf()[2] & ma.MAVLINK_IFLAG_SIGNED for m in msgs)
    rig.runner.stop()  # the vehicles fall silent: what was forwarded is all there is to read
    while rig.listener.recv_match(blocking=True, timeout=0.5) is not None:
        pass
    mav, sent = rig.listener.mav, rig.forward()["forwarded"]
    assert mav.total_receive_errors == 0  # every frame carried a signature the fleet's key checks
    assert (sent["messages"], sent["bytes"], sent["shed"]) == (mav.total_packets_received, mav.total_bytes_received,
                                                               0)


def test_forward_entries_in_gcs_yaml_are_checked_naming_the_field(tmp_path):
    example = EXAMPLE.read_text()
    (tmp_path / "gcs.yaml").write_text(example.replace("# forward:", "forward:").replace("#   - ", "  - "))
    assert load_config(tmp_path / "gcs.yaml").forwards() == {"udpout:127.0.0.1:14550": False,
                                                              "udpout:192.168.1.20:14550": True}
    assert load_config(EXAMPLE).forwards() == {}  # commented out: none
    url = "udpout:127.0.0.1:14550"
    bad = {"[udpin:127.0.0.1:14550]": "forward.0.url: Value error, forward 'udpin:127.0.0.1:14550': expected "
           "udpout:HOST:PORT (the other ground station's address)",
           f"[{{url: '{url}', allow: true}}]": "forward.0.allow: Extra inputs are not permitted",
           f"[{{url: '{url}', allow_commands: sometimes}}]": "forward.0.allow_commands: Input should be a valid "
           "boolean",
           f"['{url}', '{url}']": f"forward: Value error, forward.1.url: {url!r} is forward.0 already"}
    for entry, error in bad.items():
        (tmp_path / "gcs.yaml").write_text(f"forward: {entry}\n")
        with pytest.raises(ValueError) as refused:
            load_config(tmp_path / "gcs.yaml")
        assert str(refused.value).startswith(f"{tmp_path / 'gcs.yaml'}: {error}"), str(refused.value)
