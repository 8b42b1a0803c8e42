"""The simulator's MAVLink side: stream rates, frames and geodetic home, message signing, link faults and
obstacle collisions over in-memory MAVLink on virtual time; the kernel's arrival stamps and malformed
datagrams over real UDP, which only real sockets show."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as ma

from gcs.core import clock, frames
from gcs.core.px4 import signing_timestamp
from gcs.core.scenario import parse_scenario
from sim_bridge.telemetry import STREAMS

from .conftest import on_virtual
from .test_sim_bridge_commander import LIGHT, fly_up

RATE_TOLERANCE = 0.10  # the bar for measured against configured rates
STAMP = {"ATTITUDE": "time_boot_ms", "ATTITUDE_QUATERNION": "time_boot_ms", "LOCAL_POSITION_NED": "time_boot_ms",
         "GLOBAL_POSITION_INT": "time_boot_ms", "POSITION_TARGET_LOCAL_NED": "time_boot_ms",
         "SERVO_OUTPUT_RAW": "time_usec", "HOME_POSITION": "time_usec"}
SCALE = {"time_boot_ms": 1e-3, "time_usec": 1e-6}
CHUNK = 0.01  # s: the fleet's default chunk; vehicles read and write once per chunk


def sim_rate(messages, field: str) -> float:
    """Messages per simulated second from their own time stamps."""
    t = np.array([getattr(m, field) for m in messages]) * SCALE[field]
    return (len(t) - 1) / (t[-1] - t[0])


def test_default_rates_are_px4_onboard_rates_and_set_message_interval_changes_them():
    configured = {"SERVO_OUTPUT_RAW": 25.0}  # a fleet file's override of one default

    async def body(_, gs):
        t0 = clock.now()
        await asyncio.sleep(6.0)
        t1 = clock.now()
        for build, hz in STREAMS.values():
            if hz == 0:
                continue
            name = build.__name__.upper()
            hz = configured.get(name, hz)
            got = gs.every(name, 1, t0)
            arrived = len(got) / (t1 - t0)
            if name in STAMP:
                stamped = sim_rate(got, STAMP[name])
                assert abs(stamped / hz - 1) < RATE_TOLERANCE, (name, hz, stamped)
            if hz >= 5:  # counted over 6 s by arrival: +-1 message is under 10 % from 5 Hz up
                assert abs(arrived / hz - 1) < RATE_TOLERANCE, (name, hz, arrived)
        beats = [t for t, m in gs.log if m.get_type() == "HEARTBEAT" and t >= t0]
        assert np.mean(np.diff(beats)) == pytest.approx(1.0, abs=CHUNK)  # 1 Hz by arrival times, to a chunk
        # 20 Hz on request, off with -1, back to the default 30 Hz with 0; GET_MESSAGE_INTERVAL reports it
        lpn = ma.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        for interval, hz in ((50_000, 20.0), (-1, 0.0), (0, 30.0)):
            ack = await gs.command(1, ma.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, interval)
            assert ack.result == ma.MAV_RESULT_ACCEPTED
            t = clock.now()
            await asyncio.sleep(2.0)
            got = gs.every("LOCAL_POSITION_NED", 1, t + CHUNK)
            if hz == 0:
                assert got == []
            else:
                assert abs(sim_rate(got, "time_boot_ms") / hz - 1) < RATE_TOLERANCE
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_GET_MESSAGE_INTERVAL, lpn)).result == ma.MAV_RESULT_ACCEPTED
        assert (await gs.wait("MESSAGE_INTERVAL", 1, since=t)).interval_us == round(1e6 / 30)
        assert (await gs.command(1, ma.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)).result == ma.MAV_RESULT_FAILED

    on_virtual(body, 1, telemetry=configured)


def test_each_vehicle_is_its_own_local_origin_and_home_is_geodetic():
    origin = {"latitude": 52.5, "longitude": 13.4, "altitude": 34.0}
    spawns = [[0.0, 0.0, 0.0], [30.0, 40.0, 0.0]]

    async def body(_, gs):
        for sysid, spawn in zip((1, 2), spawns, strict=True):
            for msg_id, kind in ((ma.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
                                 (ma.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")):
                t = clock.now()
                assert (await gs.command(sysid, ma.MAV_CMD_REQUEST_MESSAGE, msg_id)).result == ma.MAV_RESULT_ACCEPTED
                m = await gs.wait(kind, sysid, since=t)
                enu = frames.geodetic_to_enu(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3,
                                             origin["latitude"], origin["longitude"], origin["altitude"])
                assert np.allclose(enu, spawn, atol=0.02)  # 1e-7 deg is 1.1 cm: the integer encoding's step
            lp = await gs.wait("LOCAL_POSITION_NED", sysid, since=clock.now())
            assert (lp.x, lp.y, lp.z) == (0.0, 0.0, 0.0)  # landed at its own origin
        # fly vehicle 2 to local (north 5, east -1, down -2): the world sees spawn + (east -1, north 5, up 2)
        sp = await fly_up(gs, 2, 2.0)
        sp.update(pos=(5.0, -1.0, -2.0))
        await gs.wait("LOCAL_POSITION_NED", 2, 15, where=lambda m: math.dist((m.x, m.y, m.z), (5, -1, -2)) < 0.05)
        g = await gs.wait("GLOBAL_POSITION_INT", 2, since=clock.now())
        enu = frames.geodetic_to_enu(g.lat / 1e7, g.lon / 1e7, g.alt / 1e3, *origin.values())
        assert np.allclose(enu, [29.0, 45.0, 2.0], atol=0.1)  # the 0.05 m hold above plus the encoding's 1 cm
        assert abs(g.relative_alt - 2000) < 100  # mm above home
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_REQUEST_MESSAGE, ma.MAVLINK_MSG_ID_AUTOPILOT_VERSION)).result \
            == ma.MAV_RESULT_ACCEPTED
        version = await gs.wait("AUTOPILOT_VERSION", 1, since=t)
        assert version.capabilities & ma.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.flight_sw_version >> 24 == 1 and version.flight_sw_version >> 16 & 0xFF == 14

    on_virtual(body, 2, telemetry=LIGHT, spawns=spawns, origin=origin)


def test_estimator_errors_are_sitls_and_flown_by():
    """With ``estimator_errors`` a vehicle reports what PX4 SITL's estimator did: a float32 home, an origin altitude
    off by 0.5-1 m, a local z of +0.2..+1.5 m on the ground; and it flies its setpoints in that estimated frame."""
    origin = {"latitude": 47.397742, "longitude": 8.545594, "altitude": 488.0}

    async def body(fleet, gs):
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_REQUEST_MESSAGE, ma.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)).result \
            == ma.MAV_RESULT_ACCEPTED
        gps = await gs.wait("GPS_GLOBAL_ORIGIN", 1, since=t)
        home = await gs.wait("HOME_POSITION", 1)
        assert home.latitude == round(float(np.float32(origin["latitude"])) * 1e7) != round(origin["latitude"] * 1e7)
        assert 500 <= gps.altitude - home.altitude <= 1000
        await asyncio.sleep(1.0)
        z = [m.z for m in gs.every("LOCAL_POSITION_NED", 1)]
        assert 0.2 - 0.1 < np.mean(z) < 1.5 + 0.1 and 0.005 < np.std(z) < 0.05  # bias, and 2 cm of noise
        await fly_up(gs, 1, 2.0)
        await asyncio.sleep(3.0)
        true_z = fleet.physics.state[0, 2] - fleet.spawn[0, 2]
        assert true_z == pytest.approx(2.0 + fleet.estimator.offset[0, 2], abs=0.1)  # 2 m up in its own frame

    on_virtual(body, 1, telemetry=LIGHT, origin=origin, estimator_errors=True, seed=3)


def test_in_memory_setpoints_are_stamped_with_the_loops_wall_clock_as_they_arrive():
    async def body(fleet, gs):
        start = clock.wall()
        gs.stream_setpoints(1, {"mask": 0b110111111000, "pos": (0.0, 0.0, -2.0)}, rate=50.0)
        await asyncio.sleep(2.0 + 1.5 * CHUNK)  # the 100th is read by the chunk after it arrives; no 101st
        arrived = np.array(fleet.setpoint_arrivals[0]) - start
        stream = fleet.setpoint_streams()[1]
        return arrived, stream

    arrived, stream = on_virtual(body, 1, telemetry=LIGHT)
    # sent at k / 50 s; stamped as the loop delivers them, not when the next 10 ms chunk reads them (1e-6 s: the
    # float resolution of a Unix time in seconds is 2.4e-7)
    assert np.allclose(arrived, np.arange(1, 101) / 50.0, atol=1e-6)
    assert stream["setpoints"] == 100 and stream["gap_p50_ms"] == stream["gap_max_ms"] == 20.0  # rounded to 0.01


@pytest.mark.realtime
def test_setpoints_are_stamped_when_they_reach_the_vehicle_not_when_the_chunk_reads_them(sim):
    fleet, gs = sim(1, telemetry=LIGHT)
    sent = []
    for _ in range(100):  # 2 s at 50 Hz
        sent.append(time.time())
        gs.send(1, gs.mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0b110111111000, 0, 0, -2, 0, 0, 0,
                                                               0, 0, 0, 0, 0))
        time.sleep(0.02)
    time.sleep(0.1)
    arrived = np.array(fleet.setpoint_arrivals[0])
    assert len(arrived) == len(sent)
    # loopback delivers in tens of microseconds; a stamp taken when the 10 ms chunk reads the socket would lag by
    # up to 10 ms (5 ms on average), so 1 ms separates the two with room for a busy machine's scheduling
    lag = arrived - np.array(sent)
    assert lag.min() >= 0.0 and np.percentile(lag, 95) < 1e-3, lag
    stream = fleet.setpoint_streams()[1]
    assert stream["setpoints"] == 100 and 19.0 <= stream["gap_p50_ms"] <= 22.0  # sleep(0.02) plus the send


@pytest.mark.realtime
def test_malformed_datagrams_from_a_socket_are_dropped_and_counted(sim):
    fleet, gs = sim(1, speed=2.0, telemetry=LIGHT)
    good = gs.mav.command_long_encode(1, 1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0, *([math.nan] * 7)).pack(gs.mav)
    gs.raw(1, b"garbage that is not MAVLink")
    gs.raw(1, good[:20])  # truncated
    gs.raw(1, good[:-1] + bytes([good[-1] ^ 0xFF]))  # wrong CRC
    gs.raw(1, bytes([0xFD, 1, 0, 0, 0, 255, 190, 0xFF, 0xFF, 0x0F, 0x42, 0x12, 0x34]))  # unknown message id
    rng = np.random.default_rng(5)
    for _ in range(20):
        gs.raw(1, rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())  # seeded noise
    time.sleep(0.3)
    counts = fleet.endpoints[0].counts
    assert counts["truncated"] >= 1 and counts["bad_crc"] >= 1 and counts["unknown"] == 1
    assert counts["corrupt"] >= 1
    # the vehicle is unharmed
    assert gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == ma.MAV_RESULT_ACCEPTED


def test_signing_rejects_unsigned_and_wrongly_signed_commands():
    key = bytes(range(32))

    async def body(fleet, gs):
        hb = await gs.wait("HEARTBEAT", 1, since=clock.now())
        assert hb.get_header().incompat_flags & ma.MAVLINK_IFLAG_SIGNED  # the vehicle signs what it sends
        counts = fleet.endpoints[0].counts
        for secret in (None, bytes(32)):  # unsigned, then signed with the wrong key
            gs.mav.signing.secret_key, gs.mav.signing.sign_outgoing = secret, secret is not None
            gs.mav.signing.timestamp = signing_timestamp(time.time())
            before = counts["bad_signature"]
            t = clock.now()
            gs.send(1, gs.mav.command_long_encode(1, 1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, *([math.nan] * 6)))
            await asyncio.sleep(0.5)
            assert gs.every("COMMAND_ACK", 1, t) == []
            assert counts["bad_signature"] == before + 1
        gs.mav.signing.secret_key, gs.mav.signing.sign_outgoing = key, True
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)).result == ma.MAV_RESULT_ACCEPTED

    on_virtual(body, 1, key=key, telemetry=LIGHT, signing_key=key.hex())


FAULT_TELEMETRY = LIGHT | {"ATTITUDE": 100.0}


def test_loss_cuts_and_per_vehicle_faults_from_the_config():
    async def body(_, gs):
        await asyncio.sleep(6.0)
        return gs

    gs = on_virtual(body, 2, wait=False, telemetry=FAULT_TELEMETRY, seed=3,
                    faults={"loss": 0.3, "cuts": [{"start": 1.0, "duration": 1.5}]}, vehicle_faults={2: {"loss": 1.0}})
    stamps = np.array([m.time_boot_ms for m in gs.every("ATTITUDE", 1)]) / 1e3
    assert not np.any((stamps > 1.0) & (stamps < 2.5))  # nothing crosses the cut
    after = stamps[stamps >= 2.5]
    share = len(after) / ((after[-1] - after[0]) * 100.0)
    assert abs(share - 0.7) < 0.08  # 1 - loss; 0.08 is over 3 sigma of a binomial on 350 samples
    assert gs.every("HEARTBEAT", 2) == [] and gs.every("ATTITUDE", 2) == []  # vehicle 2's own faults: all lost


def test_latency_and_jitter_delay_both_ways():
    async def body(_, gs):
        await gs.wait("HEARTBEAT", 1, 5)
        trips = []
        for _ in range(5):
            t = clock.now()
            assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)).result == ma.MAV_RESULT_ACCEPTED
            trips.append(clock.now() - t)
        return trips

    trips = on_virtual(body, 1, wait=False, telemetry=FAULT_TELEMETRY,
                       faults={"latency_ms": 100.0, "jitter_ms": 20.0})
    # 2 x 100 ms plus up to 2 x 20 ms jitter; the vehicle reads and writes once per 10 ms chunk, and the station
    # polls for the ACK every 10 ms: two chunks and a poll on top
    assert min(trips) >= 0.2 and max(trips) <= 0.2 + 0.04 + 3 * CHUNK + 1e-9


def test_a_hung_vehicle_stops_responding_for_the_time_set_at_run_time():
    async def body(fleet, gs):
        gs.send(1, gs.mav.param_set_encode(1, 1, b"SIM_HANG_S", 2.0, ma.MAV_PARAM_TYPE_REAL32))
        t = clock.now()
        await asyncio.sleep(0.2)
        gs.send(1, gs.mav.command_long_encode(1, 1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, *([math.nan] * 6)))
        await asyncio.sleep(1.2)  # still inside the 2 s hang
        assert gs.every("COMMAND_ACK", 1, t) == []
        await gs.wait("HEARTBEAT", 1, 5, since=t)
        stamps = np.array([m.time_boot_ms for m in gs.every("LOCAL_POSITION_NED", 1)]) / 1e3
        assert np.max(np.diff(stamps)) > 2.0 - 0.05  # the silence lasted SIM_HANG_S of simulated time
        assert not fleet.autopilots[0].armed  # the command sent while hung was never read
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)).result == ma.MAV_RESULT_ACCEPTED
        gs.send(1, gs.mav.param_set_encode(1, 1, b"SIM_CUT_S", 1.0, ma.MAV_PARAM_TYPE_REAL32))
        await asyncio.sleep(0.05)  # what the vehicle sent before it read the PARAM_SET may still be on its way
        t = clock.now()
        await asyncio.sleep(0.9)
        assert gs.every("LOCAL_POSITION_NED", 1, t) == []  # the link is cut for 1 s
        await gs.wait("LOCAL_POSITION_NED", 1, 0.2, since=t)  # and back after it

    on_virtual(body, 1, telemetry=LIGHT)


def test_collision_with_an_obstacle_is_reported_and_the_vehicle_falls():
    scenario = parse_scenario({
        "name": "wall", "map": {"min": [-10, -10, -1], "max": [10, 20, 10]},
        "obstacles": [{"kind": "cylinder", "center": [0.0, 6.0], "radius": 1.0, "top": 10.0}],
        "formation": {"vehicles": [{"sysid": 1, "type": "quad_a", "offset": [0, 0, 0]}]}, "target": [0, 15, 2]})

    async def body(fleet, gs):
        sp = await fly_up(gs, 1, 2.0)
        t = clock.now()
        sp.update(pos=(10.0, 0.0, -2.0))  # north, through the cylinder at 5-7 m
        await gs.wait("STATUSTEXT", 1, 20, since=t, where=lambda m: m.text.startswith("Collision with an obstacle"))
        await gs.wait("EXTENDED_SYS_STATE", 1, 10, since=t,
                      where=lambda m: m.landed_state == ma.MAV_LANDED_STATE_ON_GROUND)
        lp = await gs.wait("LOCAL_POSITION_NED", 1, since=clock.now())
        # on the ground at the cylinder: its face at 5 m less the arm (0.23 m), plus one chunk of flight into it, less
        # what it drifts back falling with its rotors at idle, tilted as the hit left it (0.12 m measured)
        assert lp.z == 0.0 and 5.0 - 0.23 - 0.2 < lp.x < 5.0 - 0.23 + 0.1
        assert fleet.collisions == [1] and not fleet.autopilots[0].armed
        assert "Disarmed by collision" in gs.statustexts(1, t)

    on_virtual(body, 1, telemetry=LIGHT, scenario=scenario)


def test_px4_response_is_the_sih_types_unless_the_fleet_or_the_vehicle_says_otherwise():
    from sim_bridge.fleet import FleetConfig, SimFleet

    spec = [{"sysid": 1, "type": "px4_sih_quadx", "spawn": [0.0, 0.0, 0.0]},
            {"sysid": 2, "type": "quad_a", "spawn": [3.0, 0.0, 0.0]},
            {"sysid": 3, "type": "px4_sih_quadx", "spawn": [6.0, 0.0, 0.0], "response": "sliding_mode"},
            {"sysid": 4, "type": "quad_b", "spawn": [9.0, 0.0, 0.0], "response": "px4"}]
    fleet = SimFleet(FleetConfig.model_validate({"name": "t", "vehicles": spec}), memory="response-choice")
    try:
        assert fleet.px4_rows.tolist() == [0, 3]
        assert [ap.hold_setpoints for ap in fleet.autopilots] == [True, False, False, True]
    finally:
        fleet.close()
