"""The station against PX4 as it really is: a vehicle that speaks as PX4 SITL did over MAVLink (docs/px4.md).

:class:`Px4Like` sends real MAVLink 2 bytes, encoded by pymavlink, with what a real PX4 SIH
vehicle was seen to do and sim_bridge does not: about 5 s of UNINIT before it is ready,
frames of messages pymavlink cannot decode (ids 8, 380, 410, 411, 436), two ACKs for every
DO_SET_MODE, texts numbered from 0 with a tab on those that are events and long ones in two
pieces, a failsafe that says "Failsafe activated" and switches to Return, GPS-derived origins
0.74 m off its home and a local z on the ground of up to +1.5 m. The station, its links and the
executor's checks are the real ones; most tests run on virtual time over a ``memory:`` link.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import socket
import struct
import time

import httpx
import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4, wire
from gcs.core.frames import VehicleFrame, enu_to_geodetic, geodetic_to_enu, vector_ned_to_enu
from gcs.core.scenario import parse_scenario
from gcs.link.commands import ACK_QUIET, CommandError
from gcs.link.station import GroundStation
from gcs.mission.executor import MissionExecutor
from gcs.mission.settings import MissionSettings
from gcs.mission.watch import MissionError, Watch
from gcs.station.config import ServeConfig
from gcs.station.serve import Server
from tests.conftest import free_port_block

# one PX4 SIH vehicle, its formation start at (10, 20, 5)
SCENARIO = parse_scenario({
    "name": "px4-one", "map": {"min": [0, 0, 0], "max": [60, 40, 20], "resolution": 1.0},
    "obstacles": [{"kind": "cylinder", "center": [30, 20], "radius": 3, "top": 20}],
    "formation": {"leader_start": [10, 20, 5], "vehicles": [{"sysid": 1, "type": "px4_sih_quadx",
                                                             "offset": [0, 0, 0]}]},
    "target": [50, 20, 5], "planner": {"method": "mass-point"}})
ORIGIN = SCENARIO.origin
UNDECODABLE = (8, 380, 410, 411, 436)  # what PX4 SITL sent that pymavlink 2.4.50 has no definition of
_hubs = itertools.count()


def unknown_frame(msg_id: int, sysid: int = 1, seq: int = 0, payload: bytes = b"\x01\x02\x03") -> bytes:
    """A MAVLink 2 frame of a message id pymavlink lacks, as PX4 sends them (its checksum cannot be checked here)."""
    assert msg_id not in mavlink.mavlink_map
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, 1, msg_id & 0xFFFF, msg_id >> 16)
    crc = mavlink.x25crc(header[1:] + payload)
    return header + payload + struct.pack("<H", crc.crc)


class Px4Like:
    """One vehicle as PX4 SIH was seen to speak, on a memory hub (``hub``) or to a UDP port (``udp``).

    ``home`` is where it stands (world ENU); its EKF origin is ``origin_up`` above that and
    its LOCAL_POSITION_NED reads ``ground`` (north, east, down) there. ``booting`` s of UNINIT
    come first. DO_SET_MODE is answered twice, after ``latency`` (a list: one a command, then
    0.002 s): ACCEPTED, then ``second_ack`` later the verdict, TEMPORARILY_REJECTED for main
    modes other than AUTO and OFFBOARD. While ``silent`` it answers no command.
    """

    def __init__(self, home, *, hub: str | None = None, udp: int | None = None, sysid: int = 1,
                 booting: float = 4.7, origin_up: float = 0.74, ground=(0.5, 0.9, 1.5),
                 second_ack: float = 0.008, latency=()):
        self.sysid = sysid
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        lat, lon, alt = enu_to_geodetic(np.asarray(home, dtype=np.float64), ORIGIN.latitude, ORIGIN.longitude,
                                        ORIGIN.altitude)
        self.home_geodetic = (float(np.float32(lat)), float(lon), float(alt))  # SIH's home latitude is a float32
        self.origin_geodetic = (self.home_geodetic[0], self.home_geodetic[1], self.home_geodetic[2] + origin_up)
        self.local = np.array(ground, dtype=np.float64)  # NED in its own frame
        self.booting, self.second_ack, self.latency = booting, second_ack, list(latency)
        self.silent = False
        self.status, self.mode, self.armed = mavlink.MAV_STATE_UNINIT, px4.HOLD, False
        self.booted = False
        self.commands: list[tuple[float, int, float]] = []  # (time, command, param 2) of each COMMAND_LONG
        self._text_ids = itertools.count()  # PX4 numbers every text on a link from 0
        self._hub, self._udp = hub, udp
        self._sock: socket.socket | None = None
        self._address = None

    # -------------------------------------------------------------- the wire
    def attach(self) -> Px4Like:
        if self._hub is not None:
            self._address = wire.hub(self._hub).attach_vehicle(self.receive)
        else:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("127.0.0.1", 0))
            asyncio.get_running_loop().add_reader(self._sock.fileno(), self._read_socket)
        return self

    def detach(self) -> None:
        if self._hub is not None:
            wire.hub(self._hub).detach_vehicle(self._address)
        else:
            asyncio.get_running_loop().remove_reader(self._sock.fileno())
            self._sock.close()

    def raw(self, data: bytes) -> None:
        if self._hub is not None:
            wire.hub(self._hub).to_station(data, self._address)
        else:
            self._sock.sendto(data, ("127.0.0.1", self._udp))

    def send(self, msg) -> None:
        self.raw(msg.pack(self.mav))
        self._counted()

    def _counted(self) -> None:
        """The next frame's sequence number, counted as MAVLink.send counts: one stream for all the frames."""
        self.mav.seq = (self.mav.seq + 1) % 256

    def _read_socket(self) -> None:
        self.receive(self._sock.recv(65536), None)

    # -------------------------------------------------------------- what it says unasked
    async def run(self) -> None:
        start, k = clock.now(), 0
        while True:
            if not self.booted and clock.now() - start >= self.booting:
                self.status, self.booted = mavlink.MAV_STATE_STANDBY, True
            if k % 10 == 0:
                self.heartbeat()
                for mid in UNDECODABLE:
                    self.raw(unknown_frame(mid, self.sysid, self.mav.seq))
                    self._counted()
                ready = self.status != mavlink.MAV_STATE_UNINIT
                health = mavlink.MAV_SYS_STATUS_PREARM_CHECK if ready else 0
                self.send(mavlink.MAVLink_sys_status_message(0, 0, health, 500, 12150, -1, 90, 0, 0, 0, 0, 0, 0))
                self.send(self.home_position())
            self.send(mavlink.MAVLink_local_position_ned_message(int(clock.now() * 1e3), *self.local, 0.0, 0.0, 0.0))
            self.send(mavlink.MAVLink_attitude_message(int(clock.now() * 1e3), 0.0, 0.0, 0.1, 0.0, 0.0, 0.0))
            k += 1
            await clock.sleep_until(start + k * 0.1)

    def heartbeat(self) -> None:
        base = 29 | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)  # PX4 SITL's base_mode
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                                    px4.encode_mode(self.mode), self.status, 3))

    def home_position(self):
        """HOME_POSITION where it stands, as PX4 reports it: its estimate there, in local xyz and in geodetic
        coordinates (the EKF origin moved by the local xyz)."""
        x, y, z = self.local
        lat, lon, alt = (float(c) for c in enu_to_geodetic(vector_ned_to_enu(self.local), *self.origin_geodetic))
        return mavlink.MAVLink_home_position_message(round(lat * 1e7), round(lon * 1e7), round(alt * 1e3),
                                                     x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def origin(self):
        lat, lon, alt = self.origin_geodetic
        return mavlink.MAVLink_gps_global_origin_message(round(lat * 1e7), round(lon * 1e7), round(alt * 1e3))

    def say(self, severity: int, text: str) -> None:
        """A STATUSTEXT as PX4's mavlink module sends it: one id a text, 50-byte chunks, no empty one after."""
        data, chunk_id = text.encode(), next(self._text_ids) % 65536
        for seq, k in enumerate(range(0, len(data), px4.STATUSTEXT_LENGTH)):
            self.send(mavlink.MAVLink_statustext_message(severity, data[k:k + px4.STATUSTEXT_LENGTH], chunk_id, seq))

    def failsafe(self, mode=px4.RETURN, critical: bool = True) -> None:
        """What PX4 SITL did when its setpoints stopped: the texts, then the mode (and CRITICAL) in its heartbeat."""
        self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated\t")
        self.say(mavlink.MAV_SEVERITY_INFO, "RTL: start return at 492 m (4 m above destination)\t")
        self.say(mavlink.MAV_SEVERITY_INFO, "RTL: land at destination\t")
        self.mode = mode
        if critical:
            self.status = mavlink.MAV_STATE_CRITICAL

    # -------------------------------------------------------------- what it answers
    def receive(self, data: bytes, _sender) -> None:
        for m in self.parser.parse_buffer(data) or []:
            kind = m.get_type()
            if kind == "COMMAND_LONG" and m.target_system == self.sysid:
                self.commands.append((clock.now(), m.command, m.param2))
                if not self.silent:
                    self._command(m)
            elif kind == "PARAM_REQUEST_READ" and m.target_system == self.sysid:
                self.send(mavlink.MAVLink_param_value_message(b"SYS_AUTOSTART", px4.encode_param(10040, True),
                                                              px4.param_type(True), 888, 0))

    def _ack(self, command: int, result: int) -> None:
        self.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, 255, mavlink.MAV_COMP_ID_MISSIONPLANNER))

    def _command(self, m) -> None:
        loop = asyncio.get_running_loop()
        c = m.command
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            verdict = mavlink.MAV_RESULT_ACCEPTED if int(m.param2) in (px4.MainMode.AUTO, px4.MainMode.OFFBOARD) \
                else mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # and "Unsupported main mode"
            if verdict == mavlink.MAV_RESULT_ACCEPTED:
                self.mode = (int(m.param2), int(m.param3) if int(m.param2) == px4.MainMode.AUTO else 0)
            delay = self.latency.pop(0) if self.latency else 0.002
            loop.call_later(delay, self._ack, c, mavlink.MAV_RESULT_ACCEPTED)  # PX4's first ACK: always this
            loop.call_later(delay + self.second_ack, self._ack, c, verdict)
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if self.status == mavlink.MAV_STATE_UNINIT:
                self._ack(c, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                return
            self.armed, self.status = bool(m.param1), mavlink.MAV_STATE_ACTIVE
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:  # PX4 climbs until its altitude estimate reads param 7
            self.mode = px4.TAKEOFF
            self.local[2] = -(m.param7 - self.origin_geodetic[2])
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
            if int(m.param1) == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                self.send(self.origin())
            elif int(m.param1) == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self.send(self.home_position())
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        else:
            self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)


def fly_virtual(body, home=(10.3, 19.8, 0.0), command_timeout: float = 0.3, **vehicle):
    """``await body(station, vehicle)`` on virtual time: the station on a fresh memory hub, one Px4Like on it."""
    name = f"px4-like-{next(_hubs)}"

    async def main():
        station = await GroundStation([f"memory:{name}"], command_timeout=command_timeout, command_retries=3).start()
        v = Px4Like(home, hub=name, **vehicle).attach()
        task = asyncio.create_task(v.run())
        try:
            return await body(station, v)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            v.detach()
            await station.stop()

    return clock.run_virtual(main)


async def until(condition, timeout: float) -> float:
    start = clock.now()
    while not condition():
        if clock.now() - start > timeout:
            raise AssertionError(f"not within {timeout} s")
        await asyncio.sleep(0.01)
    return clock.now() - start


def executor(station) -> MissionExecutor:
    return MissionExecutor(SCENARIO, station, MissionSettings(), lambda *_: None)


# ---------------------------------------------------------------- undecodable messages and phantom vehicles
def test_undecodable_frames_and_strangers_never_make_a_vehicle_in_the_api(tmp_path):
    """Real bytes on a real UDP link into the served station: only an autopilot's HEARTBEAT makes a vehicle."""
    port = free_port_block(1)
    config = ServeConfig(api={"host": "127.0.0.1", "port": free_port_block(1)}, links=[f"udpin:127.0.0.1:{port}"],
                         database=tmp_path / "gcs.sqlite", runs=tmp_path / "runs")
    server = Server(config, token="").start_thread()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def heartbeat(sysid: int, compid: int, kind: int, autopilot: int) -> bytes:
        m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return mavlink.MAVLink_heartbeat_message(kind, autopilot, 29, 0, mavlink.MAV_STATE_STANDBY, 3).pack(m)

    try:
        with httpx.Client(base_url=server.url, timeout=10) as api:
            for mid in UNDECODABLE:  # sysid 1's frames of messages pymavlink lacks: pymavlink says sysid 0
                sender.sendto(unknown_frame(mid), ("127.0.0.1", port))
            sender.sendto(mavlink.MAVLink_local_position_ned_message(0, 1, 2, 3, 0, 0, 0).pack(out),
                          ("127.0.0.1", port))  # a vehicle's data before its heartbeat
            strangers = [heartbeat(0, 1, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4),  # the broadcast id
                         heartbeat(7, 100, mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID),  # a camera
                         heartbeat(8, 1, mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID),  # a ground station
                         heartbeat(9, 1, mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID)]  # no autopilot
            for data in strangers:
                sender.sendto(data, ("127.0.0.1", port))
            time.sleep(0.5)
            assert api.get("/vehicles").json() == []
            assert api.get("/health").json()["vehicles"] == 0
            assert [api.get(f"/vehicles/{s}").status_code for s in (0, 1, 7, 8, 9)] == [404] * 5
            sender.sendto(heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4), ("127.0.0.1", port))
            for mid in UNDECODABLE:
                sender.sendto(unknown_frame(mid, seq=1), ("127.0.0.1", port))
            sender.sendto(mavlink.MAVLink_local_position_ned_message(0, 1, 2, 3, 0, 0, 0).pack(out),
                          ("127.0.0.1", port))
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and (not (listed := api.get("/vehicles").json())
                                                   or listed[0]["position_ned"] is None):
                time.sleep(0.05)
            assert [v["sysid"] for v in listed] == [1]
            assert listed[0]["position_ned"] == [1.0, 2.0, 3.0]  # its messages count once it exists
            assert listed[0]["link"]["unknown"] == 10 and listed[0]["link"]["corrupt"] == 0  # counted, not parsed
            assert api.get("/health").json()["vehicles"] == 1
    finally:
        sender.close()
        server.stop_thread()


# ---------------------------------------------------------------- double ACKs
def test_a_second_ack_of_a_mode_change_never_answers_the_next_command():
    async def body(station, v):
        await until(lambda: 1 in station.vehicles and station.vehicles[1].state.booted, 10.0)
        vehicle = station.vehicles[1]
        await asyncio.sleep(1.0)  # the introduction's commands done
        out = {}
        await vehicle.set_mode(px4.HOLD)  # ACCEPTED, and ACCEPTED again 8 ms later
        out["hold_s"] = clock.now() - v.commands[-1][0]
        with pytest.raises(CommandError) as refused:
            await vehicle.set_mode((px4.MainMode.RATTITUDE, 0))  # ACCEPTED, then TEMPORARILY_REJECTED 8 ms later
        out["refused"] = str(refused.value)
        sets = [t for t, c, _ in v.commands if c == mavlink.MAV_CMD_DO_SET_MODE]
        out["gap"] = sets[-1] - sets[-2]
        # another command id is never answered by a DO_SET_MODE's ACK
        await vehicle.set_mode(px4.HOLD)
        arm = asyncio.create_task(vehicle.arm())
        await arm
        out["armed"] = v.armed
        # a slow answer (0.45 s > the 0.3 s timeout) makes the station try again; both tries are answered twice
        v.latency = [0.45, 0.45]
        await vehicle.set_mode(px4.OFFBOARD_MODE)
        tries = [t for t, c, p2 in v.commands if c == mavlink.MAV_CMD_DO_SET_MODE and p2 == px4.MainMode.OFFBOARD]
        out["tries"], out["slow_s"] = len(tries), clock.now() - tries[0]
        v.silent = True  # the next is never answered: the second try's late ACKs must not answer it
        with pytest.raises(CommandError) as late:
            await vehicle.set_mode(px4.HOLD)
        out["late"] = str(late.value)
        out["after_retry"] = next(t for t, c, _ in v.commands if c == mavlink.MAV_CMD_DO_SET_MODE
                                  and t > tries[-1]) - tries[-1]  # from the slow one's second try to the next
        return out

    out = fly_virtual(body)
    assert out["hold_s"] == pytest.approx(0.002 + ACK_QUIET, abs=0.005)  # its first ACK, then the wait for a second
    assert out["refused"] == "vehicle 1: DO_SET_MODE failed: TEMPORARILY_REJECTED"
    assert ACK_QUIET + 0.002 - 0.001 <= out["gap"] <= ACK_QUIET + 0.03  # the next one 0.1 s after the last ACK
    assert out["armed"]
    assert out["tries"] == 2 and out["slow_s"] == pytest.approx(0.45 + ACK_QUIET, abs=0.01)  # the first try's
    assert out["late"] == "vehicle 1: DO_SET_MODE failed: no COMMAND_ACK: 3 tries 0.3 s apart"
    # the next one waited for the second try's two answers (0.45 s and 0.458 s after it) and ACK_QUIET more
    assert out["after_retry"] == pytest.approx(0.458 + ACK_QUIET, abs=0.01)


# ---------------------------------------------------------------- start-up
def test_start_up_uninit_gets_a_clear_reason_and_then_passes():
    async def body(station, v):
        started = clock.now()
        await until(lambda: 1 in station.vehicles, 2.0)
        await asyncio.sleep(1.0)
        out = {"at_1s": executor(station).check()}
        with pytest.raises(CommandError) as early:
            await station.vehicles[1].arm()
        out["arm"] = str(early.value)
        await until(lambda: station.vehicles[1].state.prearm_ok, 10.0)
        out["ready_at"] = clock.now() - started
        await asyncio.sleep(1.0)
        out["after"] = executor(station).check()
        v.status = mavlink.MAV_STATE_UNINIT  # as PX4 SITL was after its failsafe landing: pre-flight checks failing
        await asyncio.sleep(1.1)
        out["again"] = executor(station).check()
        return out

    out = fly_virtual(body)
    assert out["at_1s"] == ["vehicle 1 is still starting up (UNINIT)"]
    assert out["arm"] == "vehicle 1: COMPONENT_ARM_DISARM failed: TEMPORARILY_REJECTED"
    assert 4.7 <= out["ready_at"] <= 5.05  # ready with the first SYS_STATUS (1 Hz here) after 4.7 s of UNINIT
    assert out["after"] == []  # ready, at its start within PX4's offsets, of the right airframe (10040)
    assert out["again"] == ["vehicle 1 is not ready: it reports UNINIT while disarmed, as PX4 does while its "
                            "pre-flight checks fail"]


# ---------------------------------------------------------------- frames with PX4's offsets
def test_world_position_and_takeoff_height_with_px4_offsets():
    """Origin 0.74 m above the home, local z +1.5 m on the ground, home latitude a float32: the world z the
    station computes is PX4's altitude less the mission origin's, so a take-off to an AMSL height reads that
    height; the start check (horizontal) accepts the vehicle."""
    home = np.array([10.3, 19.8, 0.0])

    async def body(station, v):
        await until(lambda: 1 in station.vehicles and station.vehicles[1].state.local_origin is not None
                    and station.vehicles[1].state.prearm_ok and "SYS_AUTOSTART" in station.vehicles[1].state.params,
                    15.0)
        await asyncio.sleep(0.5)
        st = station.vehicles[1].state
        by_origin = st.frame(ORIGIN)
        origin_saved, st.local_origin = st.local_origin, None
        by_home = st.frame(ORIGIN)  # the fallback: HOME_POSITION less its local xyz
        st.local_origin = origin_saved
        out = {"origin_enu": by_origin.origin_enu, "home_frame_enu": by_home.origin_enu,
               "landed": st.world_state(by_origin, clock.now())[:3], "check": executor(station).check()}
        await station.vehicles[1].arm()
        await station.vehicles[1].takeoff(ORIGIN.altitude + 5.0)
        await asyncio.sleep(0.3)
        out["flown"] = st.world_state(by_origin, clock.now())[:3]
        return out

    out = fly_virtual(body, home=tuple(home))
    lat0 = ORIGIN.latitude + math.degrees(home[1] / 6371000.0)
    assert abs(float(np.float32(lat0)) - lat0) * 111195 < 0.25  # float32 latitude: within half a 0.42 m step
    assert out["origin_enu"][2] == pytest.approx(0.74, abs=0.002)
    assert np.linalg.norm(out["origin_enu"][:2] - home[:2]) < 0.25
    assert out["home_frame_enu"] == pytest.approx(out["origin_enu"], abs=0.02)  # both ways agree within 2 cm
    # on the ground: the origin's 0.74 m less the local 1.5 m below it; 0.5 m north and 0.9 m east of the origin
    assert out["landed"][2] == pytest.approx(0.74 - 1.5, abs=0.002)
    assert out["landed"][:2] == pytest.approx(out["origin_enu"][:2] + [0.9, 0.5], abs=0.002)
    assert out["origin_enu"][1] == pytest.approx(19.8 - 0.152, abs=0.001)  # its float32 latitude, 0.15 m south
    assert np.linalg.norm(out["landed"][:2] - [10.0, 20.0]) == pytest.approx(1.21, abs=0.01)
    assert out["check"] == []  # 1.21 m off its start and 0.76 m below the ground: within PX4's offsets
    assert out["flown"][2] == pytest.approx(5.0, abs=0.002)  # the take-off height the executor waits for


def test_start_check_still_refuses_a_vehicle_too_far_from_its_start():
    async def body(station, v):
        await until(lambda: 1 in station.vehicles and station.vehicles[1].state.prearm_ok
                    and station.vehicles[1].state.local_origin is not None, 15.0)
        await asyncio.sleep(0.5)
        return executor(station).check()

    problems = fly_virtual(body, home=(11.5, 19.8, 0.0), ground=(0.5, 0.9, 1.5))
    assert problems == ["vehicle 1 is 2.4 m from its formation start (10.0, 20.0), more than 1.5 m"]


# ---------------------------------------------------------------- failsafes and link events
@pytest.mark.parametrize(("mode", "critical", "did"), [
    (px4.RETURN, True, "it switched to Return"),  # what PX4 SITL did when its setpoints stopped
    (px4.RETURN, False, "it switched to Return"),  # a Return without CRITICAL is a failsafe all the same
    (px4.LAND, True, "it switched to Land"),
])
def test_failsafe_is_recognised_from_mode_and_state_and_named(mode, critical, did):
    async def body(station, v):
        await until(lambda: 1 in station.vehicles and station.vehicles[1].state.prearm_ok, 10.0)
        ex = executor(station)
        # as a mission's run makes it: what a vehicle said before the mission started is not its evidence
        watch = Watch(ex.scenario, ex.settings, ex.vehicles, clock.wall())
        await station.vehicles[1].arm()
        v.mode = px4.OFFBOARD_MODE
        await asyncio.sleep(1.5)
        v.say(mavlink.MAV_SEVERITY_INFO, "Connection to ground station lost\t")  # after a GCS link gap
        v.say(mavlink.MAV_SEVERITY_INFO, "GCS connection regained\t")
        await asyncio.sleep(1.5)
        watch.vehicles_ok()  # link events are no failure
        out = {"events": [t for _, t in station.vehicles[1].state.link_events]}
        v.failsafe(mode, critical)
        await asyncio.sleep(2.1)  # the next two heartbeats: one alone is no evidence (gcs.mission.watch.EVIDENCE)
        with pytest.raises(MissionError) as failed:
            watch.vehicles_ok()
        out["reason"] = str(failed.value)
        return out

    out = fly_virtual(body)
    assert out["events"] == ["Connection to ground station lost", "GCS connection regained"]
    assert out["reason"] == (f"vehicle 1 is failing safe: {did}, 2 heartbeats in a row "
                             "(Failsafe activated; RTL: start return at 492 m "
                             "(4 m above destination); RTL: land at destination)")


def test_a_texts_pieces_and_event_marks_reach_the_state_joined():
    async def body(station, v):
        await until(lambda: 1 in station.vehicles, 2.0)
        v.say(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first\t")
        v.say(mavlink.MAV_SEVERITY_INFO, "x" * 50)  # fills its only chunk: complete 0.5 s later
        await asyncio.sleep(0.3)
        early = [t for _, _, t in station.vehicles[1].state.statustexts]
        await asyncio.sleep(0.5)
        return early, [(s, t) for _, s, t in station.vehicles[1].state.statustexts]

    early, texts = fly_virtual(body)
    assert early == ["Arming denied: Resolve system health failures first"]
    assert texts == [(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first"),
                     (mavlink.MAV_SEVERITY_INFO, "x" * 50)]


def test_geodetic_round_trip_of_px4_origin_numbers():
    """The origin PX4 SITL reported for a home 5 m east and 3 m south of the paper origin (integers as sent)."""
    east, north, up = geodetic_to_enu(473977149 / 1e7, 85456622 / 1e7, 488.425, ORIGIN.latitude, ORIGIN.longitude,
                                      ORIGIN.altitude)
    assert (east, north, up) == pytest.approx((5.14, -3.01, 0.425), abs=0.01)
    frame = VehicleFrame(np.array([east, north, up]))
    landed = frame.to_world([0.143, -0.189, 0.149])  # its LOCAL_POSITION_NED on the ground then
    assert landed == pytest.approx([4.95, -2.87, 0.28], abs=0.01)
    assert frame.to_world(frame.to_local(landed)) == pytest.approx(landed, abs=1e-9)
    assert vector_ned_to_enu([1.0, 2.0, 3.0]) == pytest.approx([2.0, 1.0, -3.0])
