"""PX4's commander over in-memory MAVLink with a pymavlink ground station, on virtual time: heartbeat,
commands and their ACKs, every refusal, offboard, auto-disarm, failsafes and the parameter protocol, with
PX4's STATUSTEXTs.

The fleet and the station share one virtual-time event loop (``tests.conftest.on_virtual``): every time
below is simulated time, exact to a 10 ms chunk, whatever else the machine runs.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as ma

from gcs.core import clock
from gcs.core import px4 as protocol
from sim_bridge import px4
from tests.conftest import on_virtual

HOLD, TAKEOFF, LAND, RTL, OFFBOARD = 0x03040000, 0x02040000, 0x06040000, 0x05040000, 0x00060000
LIGHT = {"ATTITUDE": 10.0, "ATTITUDE_QUATERNION": 5.0, "GLOBAL_POSITION_INT": 5.0, "HEARTBEAT": 10.0}
ARM, DISARM_FORCE = (1.0,), (0.0, 21196.0)
DENIED_TEXT = "Arming denied: Resolve system health failures first"
POSITION_YAW = protocol.VELOCITY_IGNORE | protocol.ACCELERATION_IGNORE | ma.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
POSITION = POSITION_YAW | ma.POSITION_TARGET_TYPEMASK_YAW_IGNORE  # position only


def mode_is(custom: int):
    return lambda m: m.custom_mode == custom


async def fly_up(gs, sysid: int, alt: float = 2.0) -> dict:
    """Stream a position setpoint, switch to offboard, arm: the vehicle climbs to ``alt``; return the setpoint."""
    sp = {"mask": POSITION_YAW, "pos": (0.0, 0.0, -alt), "yaw": 0.0}
    gs.stream_setpoints(sysid, sp)
    await asyncio.sleep(0.2)
    assert (await gs.command(sysid, ma.MAV_CMD_DO_SET_MODE, 1, 6)).result == ma.MAV_RESULT_ACCEPTED
    assert (await gs.command(sysid, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
    await gs.wait("LOCAL_POSITION_NED", sysid, 20, where=lambda m: abs(m.z + alt) < 0.1)
    return sp


def test_heartbeat_says_px4_quadrotor_in_hold():
    async def body(_, gs):
        hb = await gs.wait("HEARTBEAT", 1)
        assert (hb.autopilot, hb.type, hb.base_mode, hb.custom_mode) == (12, 2, 29, HOLD)  # custom, auto, guided...
        assert (hb.system_status, hb.mavlink_version) == (ma.MAV_STATE_STANDBY, 3)
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
        hb = await gs.wait("HEARTBEAT", 1, since=clock.now(), where=lambda m: m.base_mode & 128)
        assert (hb.base_mode, hb.system_status) == (29 | 128, ma.MAV_STATE_ACTIVE)

    on_virtual(body, 1, telemetry=LIGHT)


def test_arming_before_prearm_is_refused_unless_forced():
    async def body(_, gs):
        status = await gs.wait("SYS_STATUS", 1)
        assert status.onboard_control_sensors_present & ma.MAV_SYS_STATUS_PREARM_CHECK
        assert not status.onboard_control_sensors_health & ma.MAV_SYS_STATUS_PREARM_CHECK
        assert (await gs.wait("HEARTBEAT", 1)).system_status == ma.MAV_STATE_UNINIT  # the estimator converging
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_TEMPORARILY_REJECTED
        await asyncio.sleep(0.3)
        assert gs.statustexts(1, t) == []  # as SITL: no text
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196.0)).result == ma.MAV_RESULT_ACCEPTED
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)).result == ma.MAV_RESULT_ACCEPTED
        await asyncio.sleep(0.3)
        assert gs.statustexts(1, t) == ["Armed by external command", "Disarmed by external command"]

    on_virtual(body, 1, telemetry=LIGHT, prearm_delay=600.0)


def test_offboard_refusals_without_a_setpoint_stream():
    async def body(_, gs):
        # disarmed, PX4 takes the mode (as SIH does) ...
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 1, 6)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("HEARTBEAT", 1, since=clock.now(), where=mode_is(OFFBOARD))
        # ... but refuses to arm in it
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_TEMPORARILY_REJECTED
        await asyncio.sleep(0.3)
        assert gs.statustexts(1, t) == [DENIED_TEXT]
        assert gs.every("STATUSTEXT", 1, t)[0].text == DENIED_TEXT[:50]  # with its tab, 52 bytes in two chunks
        # armed and flying in hold, the switch to offboard itself is refused
        assert (await gs.command(1, ma.MAV_CMD_NAV_TAKEOFF)).result == ma.MAV_RESULT_ACCEPTED
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("HEARTBEAT", 1, 20, since=clock.now(), where=mode_is(HOLD))
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 129, 6)).result == ma.MAV_RESULT_TEMPORARILY_REJECTED
        await asyncio.sleep(0.3)
        assert gs.statustexts(1, t) == ["Switching to Offboard is currently not available"]
        assert (await gs.wait("HEARTBEAT", 1, since=clock.now())).custom_mode == HOLD
        # with a live stream it is taken
        gs.stream_setpoints(1, {"mask": POSITION, "pos": (1.0, 0.0, -2.5)})
        await asyncio.sleep(0.2)
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 129, 6)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("LOCAL_POSITION_NED", 1, 10, where=lambda m: abs(m.x - 1.0) < 0.1)

    on_virtual(body, 1, telemetry=LIGHT)


def test_disarm_in_the_air_needs_force_and_the_vehicle_falls_to_the_ground():
    async def body(_, gs):
        await fly_up(gs, 1, 3.0)
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)).result == ma.MAV_RESULT_TEMPORARILY_REJECTED
        await asyncio.sleep(0.2)
        assert gs.statustexts(1, t) == ["Disarming denied: not landed"]
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *DISARM_FORCE)).result == ma.MAV_RESULT_ACCEPTED
        t = clock.now()
        await gs.wait("EXTENDED_SYS_STATE", 1, 10, since=t,
                      where=lambda m: m.landed_state == ma.MAV_LANDED_STATE_ON_GROUND)
        await asyncio.sleep(0.3)
        z = [m.z for m in gs.every("LOCAL_POSITION_NED", 1, t)]
        assert max(z) == 0.0  # on the ground, never through it (the ground is the spawn height, z = 0)
        servo = gs.every("SERVO_OUTPUT_RAW", 1, t)[-1]
        assert servo.servo1_raw == servo.servo4_raw == 900  # disarmed outputs (PWM_MAIN_DISARM)

    on_virtual(body, 1, telemetry=LIGHT)


def test_unknown_unsupported_and_duplicate_commands():
    async def body(_, gs):
        assert (await gs.command(1, 31000)).result == ma.MAV_RESULT_UNSUPPORTED
        assert (await gs.command(1, ma.MAV_CMD_REQUEST_MESSAGE, 9999)).result == ma.MAV_RESULT_DENIED
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 0, 6)).result == ma.MAV_RESULT_DENIED  # no custom-mode flag
        t = clock.now()
        # Manual: RC
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 1, 1)).result == ma.MAV_RESULT_TEMPORARILY_REJECTED
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
        # a retry of a done command
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 1, 4, 3)).result == ma.MAV_RESULT_ACCEPTED
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 1, 4, 3)).result == ma.MAV_RESULT_ACCEPTED
        await asyncio.sleep(0.3)
        assert gs.statustexts(1, t) == ["Switching to Manual is currently not available",
                                        "Armed by external command"]
        # a command for another system is not answered
        since = clock.now()
        gs.send(1, gs.mav.command_long_encode(7, 1, ma.MAV_CMD_COMPONENT_ARM_DISARM, 0, *([math.nan] * 7)))
        await asyncio.sleep(0.5)
        assert gs.every("COMMAND_ACK", 1, since) == []

    on_virtual(body, 1, telemetry=LIGHT)


def test_takeoff_hold_land_and_auto_disarm():
    async def body(fleet, gs):
        t0 = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_NAV_TAKEOFF)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("HEARTBEAT", 1, since=t0, where=mode_is(TAKEOFF))
        await gs.wait("EXTENDED_SYS_STATE", 1, since=clock.now())  # disarmed in takeoff mode it stays on the ground
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("HEARTBEAT", 1, 20, since=t0, where=mode_is(HOLD))  # a finished takeoff hands over to hold
        lp = await gs.wait("LOCAL_POSITION_NED", 1, since=clock.now())
        assert abs(lp.z + 2.5) < 0.1  # MIS_TAKEOFF_ALT, handed over within TAKEOFF_DONE
        await gs.wait("EXTENDED_SYS_STATE", 1, since=clock.now(),
                      where=lambda m: m.landed_state == ma.MAV_LANDED_STATE_IN_AIR)
        t1 = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_NAV_LAND)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("HEARTBEAT", 1, 30, since=t1, where=lambda m: not m.base_mode & 128)
        states = [m.landed_state for m in gs.every("EXTENDED_SYS_STATE", 1, t0)]
        order = [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]]
        assert order == [ma.MAV_LANDED_STATE_ON_GROUND, ma.MAV_LANDED_STATE_TAKEOFF, ma.MAV_LANDED_STATE_IN_AIR,
                         ma.MAV_LANDED_STATE_LANDING, ma.MAV_LANDED_STATE_ON_GROUND]
        assert max(m.z for m in gs.every("LOCAL_POSITION_NED", 1, t0)) == 0.0  # never below the ground
        assert gs.statustexts(1, t0)[:3] == ["Using default takeoff altitude: 2.5 m", "Armed by external command",
                                             "Takeoff detected"]
        texts = gs.statustexts(1, t1)
        assert texts == ["Landing at current position", "Landing detected", "Disarmed by landing"]
        touch = next(m.time_boot_ms for m in gs.every("LOCAL_POSITION_NED", 1, t1) if m.z == 0.0) / 1e3
        # the land detector fires LAND_DETECT after touch-down, the disarm COM_DISARM_LAND = 2 s later: to within a
        # 10 Hz SERVO_OUTPUT_RAW period and a chunk
        assert abs(disarm_time(gs, t1) - touch - px4.LAND_DETECT - 2.0) < 0.15
        assert not fleet.autopilots[0].armed

    on_virtual(body, 1, telemetry=LIGHT)


def disarm_time(gs, since: float) -> float:
    """Simulated time (s) of the first disarmed SERVO_OUTPUT_RAW after ``since``."""
    return next(m.time_usec for m in gs.every("SERVO_OUTPUT_RAW", 1, since) if m.servo1_raw == 900) / 1e6


def test_auto_disarm_when_idle_on_the_ground():
    async def body(_, gs):
        gs.send(1, gs.mav.param_set_encode(1, 1, b"COM_DISARM_PRFLT", 2.0, ma.MAV_PARAM_TYPE_REAL32))
        assert (await gs.wait("PARAM_VALUE", 1)).param_value == 2.0
        t = clock.now()
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("HEARTBEAT", 1, 10, since=t, where=lambda m: not m.base_mode & 128)
        assert gs.statustexts(1, t) == ["Armed by external command", "Disarmed by auto preflight disarming"]
        armed = next(m.time_usec for m in gs.every("SERVO_OUTPUT_RAW", 1, t) if m.servo1_raw != 900) / 1e6
        assert abs(disarm_time(gs, t) - armed - 2.0) < 0.15  # COM_DISARM_PRFLT; two 10 Hz servo samples and a chunk

    on_virtual(body, 1, telemetry=LIGHT)


def test_offboard_setpoints_are_filtered_by_target_and_flown_in_their_frames():
    async def body(fleet, gs):
        # vehicle 1 hears only setpoints for system 7: no proof of life for it, so arming in offboard is refused
        gs.stream_setpoints(1, {"mask": POSITION, "pos": (0.0, 0.0, -2.0), "target": 7})
        # FORCE_SET is not a setpoint PX4 takes
        gs.stream_setpoints(1, {"mask": POSITION | ma.POSITION_TARGET_TYPEMASK_FORCE_SET, "pos": (0.0, 0.0, -2.0)})
        await asyncio.sleep(0.3)
        assert (await gs.command(1, ma.MAV_CMD_DO_SET_MODE, 1, 6)).result == ma.MAV_RESULT_ACCEPTED
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_TEMPORARILY_REJECTED
        assert fleet.endpoints[0].counts["setpoints_rejected"] > 0
        # vehicle 2: position + yaw in LOCAL_NED; it reaches the point and the heading
        sp = await fly_up(gs, 2, 2.0)
        sp.update(pos=(3.0, -1.0, -2.5), yaw=math.pi / 2)
        await gs.wait("LOCAL_POSITION_NED", 2, 15,
                      where=lambda m: math.dist((m.x, m.y, m.z), (3.0, -1.0, -2.5)) < 0.1
                      and math.hypot(m.vx, m.vy) < 0.05)
        await gs.wait("ATTITUDE", 2, 10, where=lambda m: abs(m.yaw - math.pi / 2) < 0.02)
        # velocity in BODY_NED: 1 m/s forward while facing east is 1 m/s east
        sp.clear()
        sp.update(mask=0b110111000111, frame=ma.MAV_FRAME_BODY_NED, vel=(1.0, 0.0, 0.0))
        await asyncio.sleep(2.0)
        lp = gs.every("LOCAL_POSITION_NED", 2)[-1]
        assert abs(lp.vy - 1.0) < 0.05 and abs(lp.vx) < 0.05 and abs(lp.vz) < 0.05  # steady state of the SMC loop
        # a broadcast (target 0) setpoint is proof of life for vehicle 1
        gs.stream_setpoints(1, {"mask": POSITION, "pos": (0.0, 0.0, -1.5), "target": 0})
        await asyncio.sleep(0.3)
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED

    on_virtual(body, 2, telemetry=LIGHT)


@pytest.mark.parametrize(("action", "mode"), [(0, RTL), (4, LAND), (5, HOLD)])
def test_offboard_loss_triggers_the_configured_failsafe(action, mode):
    async def body(fleet, gs):
        sp = await fly_up(gs, 1, 2.0)
        sp.update(pos=(4.0, 3.0, -2.0))
        await gs.wait("LOCAL_POSITION_NED", 1, 15, where=lambda m: math.dist((m.x, m.y), (4.0, 3.0)) < 0.1)
        # every later setpoint is invalid: the stream is lost
        sp.update(mask=POSITION | ma.POSITION_TARGET_TYPEMASK_FORCE_SET)
        t = clock.now()
        await gs.wait("HEARTBEAT", 1, 10, since=t, where=mode_is(mode))
        switched = (await gs.wait("LOCAL_POSITION_NED", 1, since=clock.now())).time_boot_ms / 1e3
        lost = fleet.autopilots[0].last_setpoint  # simulated time of the last valid setpoint
        # COM_OF_LOSS_T = 1 s; the switch is seen within a 20 Hz heartbeat, stamped by the next 30 Hz
        # LOCAL_POSITION_NED, give or take a 10 ms chunk and the wait's 10 ms poll
        assert 1.0 <= switched - lost <= 1.0 + 0.05 + 1 / 30 + 0.02
        hb = gs.every("HEARTBEAT", 1, t)[-1]
        assert hb.system_status == ma.MAV_STATE_CRITICAL
        await asyncio.sleep(0.2)
        assert gs.statustexts(1, t)[0] == "Failsafe activated"  # no cause, as SITL says it
        if mode == RTL:  # climbs to RTL_RETURN_ALT, flies home, lands, disarms; then shows the user's OFFBOARD again
            assert gs.statustexts(1, t)[1] == "RTL: start return at 490 m (2 m above destination)"
            await gs.wait("HEARTBEAT", 1, 30, since=t, where=lambda m: not m.base_mode & 128)
            assert gs.statustexts(1, t)[2:] == ["RTL: land at destination", "Landing detected", "Disarmed by landing"]
            lp = await gs.wait("LOCAL_POSITION_NED", 1, since=clock.now())
            assert math.hypot(lp.x, lp.y) < 0.5 and lp.z == 0.0  # within RTL_ARRIVED of home, on the ground
            assert min(m.z for m in gs.every("LOCAL_POSITION_NED", 1, t)) < -2.9  # it climbed to 3 m first
            await gs.wait("HEARTBEAT", 1, 5, since=clock.now(), where=mode_is(OFFBOARD))

    on_virtual(body, 1, telemetry=LIGHT | {"HEARTBEAT": 20.0},
               params={"COM_OBL_RC_ACT": action, "RTL_RETURN_ALT": 3.0, "RTL_MIN_DIST": 3.0})  # 5 m out: far


def test_datalink_loss_triggers_nav_dll_act():
    async def body(_, gs):
        beat = gs.start_heartbeat(1, rate=2.0)
        assert (await gs.command(1, ma.MAV_CMD_NAV_TAKEOFF)).result == ma.MAV_RESULT_ACCEPTED
        assert (await gs.command(1, ma.MAV_CMD_COMPONENT_ARM_DISARM, *ARM)).result == ma.MAV_RESULT_ACCEPTED
        await gs.wait("HEARTBEAT", 1, 20, since=clock.now(), where=mode_is(HOLD))
        beat.cancel()
        t = clock.now()
        await gs.wait("HEARTBEAT", 1, 10, since=t, where=mode_is(LAND))
        # COM_DL_LOSS_T = 2 s, counted from the last beat (up to 0.5 s before t); seen within a 10 Hz heartbeat,
        # a 10 ms chunk and the wait's 10 ms poll
        assert 2.0 - 0.5 - 0.01 <= clock.now() - t <= 2.0 + 0.1 + 0.02
        assert gs.statustexts(1, t)[:1] == ["Failsafe activated"]  # "lost" is sent into the dead link: not yet
        t = clock.now()
        gs.start_heartbeat(1, rate=2.0)
        await gs.wait("STATUSTEXT", 1, 5, since=t, where=lambda m: m.text == "GCS connection regained\t")
        assert gs.statustexts(1, t) == ["Connection to ground station lost", "GCS connection regained"]

    on_virtual(body, 1, telemetry=LIGHT, params={"NAV_DLL_ACT": 3, "COM_DL_LOSS_T": 2})


def test_parameter_protocol():
    async def body(_, gs):
        t = clock.now()
        gs.send(1, gs.mav.param_request_list_encode(1, 1))
        await asyncio.sleep(0.5)
        values = gs.every("PARAM_VALUE", 1, t)
        assert sorted(v.param_index for v in values) == list(range(len(px4.PARAMETERS)))
        assert {v.param_count for v in values} == {len(px4.PARAMETERS)}
        got = {v.param_id: v for v in values}
        loss_t = got["COM_OF_LOSS_T"]
        assert loss_t.param_value == 1.0 and loss_t.param_type == ma.MAV_PARAM_TYPE_REAL32
        sysid = got["MAV_SYS_ID"]
        assert sysid.param_type == ma.MAV_PARAM_TYPE_INT32 and protocol.decode_param(sysid.param_value, True) == 1
        t = clock.now()
        gs.send(1, gs.mav.param_request_read_encode(1, 1, b"COM_DISARM_PRFLT", -1))
        assert (await gs.wait("PARAM_VALUE", 1, since=t)).param_value == 10.0
        t = clock.now()
        gs.send(1, gs.mav.param_request_read_encode(1, 1, b"", px4.PARAM_NAMES.index("NAV_DLL_ACT")))
        assert (await gs.wait("PARAM_VALUE", 1, since=t)).param_id == "NAV_DLL_ACT"
        t = clock.now()
        gs.send(1, gs.mav.param_set_encode(1, 1, b"NAV_DLL_ACT", protocol.encode_param(2, True),
                                           ma.MAV_PARAM_TYPE_INT32))
        echo = await gs.wait("PARAM_VALUE", 1, since=t)
        assert echo.param_id == "NAV_DLL_ACT" and protocol.decode_param(echo.param_value, True) == 2
        t = clock.now()
        gs.send(1, gs.mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, ma.MAV_PARAM_TYPE_REAL32))
        gs.send(1, gs.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
        await asyncio.sleep(1.0)
        assert gs.every("PARAM_VALUE", 1, t) == gs.every("STATUSTEXT", 1, t) == []  # PX4 stays silent

    on_virtual(body, 1, telemetry=LIGHT)


def test_offboard_reference_moves_on_along_the_velocity_feed_forward_between_setpoints():
    ap = px4.Autopilot(1, prearm_delay=0.0)
    ap.armed, ap.landed, ap.user_mode = True, False, protocol.OFFBOARD_MODE
    position_velocity = 3576 & ~0b111000  # position and velocity, the rest ignored
    sp = px4.Setpoint(np.array([0.0, 0.0, -10.0]), np.array([8.0, 0.0, -2.0]), np.full(3, np.nan), math.nan,
                      math.nan, position_velocity)
    assert ap.offer_setpoint(sp, now=1.0)
    ref = ap.update(1.02, 0.01, np.array([0.0, 0.0, -10.0]), np.array([8.0, 0.0, -2.0]), 0.0, False)
    # 20 ms after the setpoint a 50 Hz stream's next one is due: the track has moved on 8 x 0.02 m and 2 x 0.02 m up
    assert np.allclose(ref.pos, [0.16, 0.0, -10.04]) and np.allclose(ref.vel, [8.0, 0.0, -2.0])
