"""The geofence on the vehicle: the fence mission protocol from the station (gcs.link.fence) against sim_bridge's
mission manager over in-memory MAVLink, and sim_bridge enforcing the uploaded fence as PX4 SITL does.

Everything runs on virtual time (:func:`gcs.core.clock.run_virtual`), so times are exact to the fleet's 10 ms chunk.
"""

from __future__ import annotations

import asyncio
import itertools

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4
from gcs.core.geofence import PX4_FENCE_POINTS, FenceGeometry, FenceItem, Geofence
from gcs.core.scenario import GeodeticOrigin
from gcs.link.fence import FenceError, download_fence, load_fence, upload_fence
from gcs.link.station import GroundStation, Vehicle
from gcs.link.streamer import SetpointStreamer
from sim_bridge.fleet import FleetConfig, SimFleet
from sim_bridge.px4 import ABOVE, OUTSIDE
from sim_bridge.run import run_on_clock
from tests.conftest import on_clock_until as until

ORIGIN = GeodeticOrigin(latitude=47.397742, longitude=8.545594, altitude=488.0)
CHUNK = 0.01  # s: the fleet's chunk, the resolution of every virtual time here
HALF = 15.0  # m: half the side of the inclusion square about the origin
HEIGHT = 5.0  # m: the height the breach flights cross the fence at
SPEED = 3.0  # m/s: how fast they cross it
FENCE = Geofence(inclusion=[[-HALF, -HALF], [HALF, -HALF], [HALF, HALF], [-HALF, HALF]],
                 exclusions=[{"polygon": [[-8.0, 2.0], [-4.0, 2.0], [-6.0, 6.0]]},
                             {"center": [6.0, -6.0], "radius": 2.5}])
_hubs = itertools.count()


def fly(body, vehicle_type: str = "px4_sih_quadx"):
    """``await body(vehicle, fleet)``: one vehicle at the origin on a fresh memory hub, introduced to a station
    whose commands are tried 3 times 0.3 s apart."""
    cfg = FleetConfig.model_validate({"name": "fence", "prearm_delay": 0.0, "origin": ORIGIN.model_dump(),
                                      "vehicles": [{"sysid": 1, "type": vehicle_type, "spawn": [0.0, 0.0, 0.0]}]})
    name = f"fence-{next(_hubs)}"
    fleet = SimFleet(cfg, memory=name)

    async def main():
        station = await GroundStation([f"memory:{name}"], command_timeout=0.3, command_retries=3).start()
        sim = asyncio.create_task(run_on_clock(fleet))
        try:
            await until(lambda: 1 in station.vehicles and station.vehicles[1].state.local_origin is not None
                        and "SYS_AUTOSTART" in station.vehicles[1].state.params, 5.0)
            return await body(station.vehicles[1], fleet)
        finally:
            sim.cancel()
            await station.stop()
            fleet.close()

    return clock.run_virtual(main)


def test_from_items_is_the_inverse_of_items_and_refuses_what_a_geofence_cannot_hold():
    items = FENCE.items(ORIGIN)
    back = Geofence.from_items(items, ORIGIN, max_altitude=30.0, action="land")
    assert [a.same(b) for a, b in zip(items, back.items(ORIGIN), strict=True)] == [True] * len(items)
    # 1e-7 deg is 1.1 cm of latitude: the vertices come back to within that
    assert np.allclose(back.inclusion, FENCE.inclusion, atol=0.011)
    assert (back.max_altitude, back.action) == (30.0, "land")
    vertex = items[0]
    for bad, why in ((items[:3], "no polygon of 4 vertices"), (items[:4] + items[:4], "a second inclusion polygon"),
                     ([FenceItem(mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, vertex.lat_e7, vertex.lon_e7)],
                      "no place")):
        with pytest.raises(ValueError, match=why):
            Geofence.from_items(bad, ORIGIN)


def test_fence_round_trip_limit_and_clear_on_sim_bridge():
    async def body(v: Vehicle, fleet: SimFleet):
        out = {}
        items = FENCE.items(ORIGIN)
        started = clock.now()
        await upload_fence(v, items)
        out["upload_s"] = clock.now() - started
        out["held"] = await download_fence(v)
        out["geometry"] = fleet.autopilots[0].fence is not None
        # PX4 refuses 65 items at their count and keeps the fence it has
        circles = [FenceItem(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 5.0, 473980000 + 10 * k, 85455940)
                   for k in range(PX4_FENCE_POINTS + 1)]
        with pytest.raises(FenceError) as refused:
            await upload_fence(v, circles)
        out["refused"] = str(refused.value)
        out["kept"] = await download_fence(v)
        await upload_fence(v, circles[:PX4_FENCE_POINTS])
        out["full"] = len(await download_fence(v))
        await upload_fence(v, [])  # a count of 0 clears it
        out["cleared"] = await download_fence(v)
        out["cleared_geometry"] = fleet.autopilots[0].fence
        # the preflight's one call: the fence, its GF_* parameters confirmed, read back equal
        params = Geofence(inclusion=FENCE.inclusion, max_altitude=20.0, action="return").parameters(0.0)
        await load_fence(v, items, params)
        out["params"] = {name: fleet.autopilots[0].params[name] for name in params}
        # a fence sim_bridge cannot enforce (a return point has no place in a Geofence) is refused
        with pytest.raises(FenceError) as odd:
            await upload_fence(v, [FenceItem(mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, items[0].lat_e7,
                                             items[0].lon_e7)])
        out["odd"] = str(odd.value)
        return out

    out = fly(body)
    items = FENCE.items(ORIGIN)
    assert len(items) == 8  # 4 inclusion vertices, 3 exclusion vertices, a circle
    assert len(out["held"]) == 8 and all(a.same(b) for a, b in zip(items, out["held"], strict=True))
    assert out["geometry"]
    # a round trip a step: the count and 8 items, each answered within the chunk it arrives in (10 ms)
    assert out["upload_s"] <= 9 * 2 * CHUNK + 1e-9
    assert out["refused"] == ("vehicle 1: fence upload of 65 items, after MISSION_COUNT 65: refused: "
                              "MISSION_ACK MAV_MISSION_NO_SPACE")
    assert len(out["kept"]) == 8 and all(a.same(b) for a, b in zip(items, out["kept"], strict=True))
    assert out["full"] == PX4_FENCE_POINTS
    assert out["cleared"] == [] and out["cleared_geometry"] is None
    assert out["params"] == {"GF_ACTION": 3, "GF_MAX_VER_DIST": 20.0}
    assert "after item 0: refused: MISSION_ACK MAV_MISSION_ERROR" in out["odd"]


def test_mission_types_sim_bridge_cannot_store_are_refused_as_px4_refuses_them():
    """PX4 SITL refused MAV_MISSION_TYPE_ALL and unknown types with NO_SPACE at the count, a local frame with
    UNSUPPORTED_FRAME; it lists 0 items of a type it does not have."""
    async def body(v: Vehicle, fleet: SimFleet):
        mav, answers = v.link.mav, {}

        def ack(m):
            return m.get_type() == "MISSION_ACK"

        for kind in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_RALLY, mavlink.MAV_MISSION_TYPE_ALL):
            got = await v.ask(mav.mission_count_encode(1, 1, 1, kind), ack)
            answers[kind] = (got.type, got.mission_type)
        got = await v.ask(mav.mission_request_list_encode(1, 1, mavlink.MAV_MISSION_TYPE_RALLY),
                          lambda m: m.get_type() == "MISSION_COUNT")
        answers["list"] = (got.count, got.mission_type)
        v.send(mav.mission_ack_encode(1, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_RALLY))
        await v.ask(mav.mission_count_encode(1, 1, 1, mavlink.MAV_MISSION_TYPE_FENCE),
                    lambda m: m.get_type() == "MISSION_REQUEST_INT")
        got = await v.ask(mav.mission_item_int_encode(
            1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 0, 1, 5.0, 0, 0, 0,
            0, 0, 0.0, mavlink.MAV_MISSION_TYPE_FENCE), ack)
        answers["local"] = got.type
        return answers

    out = fly(body)
    for kind in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_RALLY, mavlink.MAV_MISSION_TYPE_ALL):
        assert out[kind] == (mavlink.MAV_MISSION_NO_SPACE, kind)
    assert out["list"] == (0, mavlink.MAV_MISSION_TYPE_RALLY)
    assert out["local"] == mavlink.MAV_MISSION_UNSUPPORTED_FRAME


def here(v: Vehicle) -> np.ndarray:
    return v.state.world_state(v.state.frame(ORIGIN), clock.now())[:3]


async def cross(v: Vehicle, fleet: SimFleet, fence: Geofence, direction, texts_after: float = 0.0) -> dict:
    """Load ``fence``, take off to HEIGHT, then fly in OFFBOARD along ``direction`` (world ENU, a unit vector) at
    SPEED until past the fence; the vehicle's true track from the chunk it crossed out on, sampled every chunk."""
    await load_fence(v, fence.items(ORIGIN), fence.parameters(0.0))
    await v.arm()
    await v.takeoff(v.state.home[2] + HEIGHT)
    await until(lambda: v.state.mode == px4.HOLD and abs(here(v)[2] - HEIGHT) < 0.1, 20.0)
    start, zero, heading = here(v).copy(), np.zeros(3), SPEED * np.asarray(direction, dtype=np.float64)
    began = clock.now() + 0.2
    streamer = SetpointStreamer(v, v.state.frame(ORIGIN),
                                lambda t: (start + heading * max(0.0, t - began), heading, zero), 50.0).start()
    await asyncio.sleep(0.2)
    await v.set_mode(px4.OFFBOARD_MODE)
    ap, geometry = fleet.autopilots[0], fence.local(ORIGIN)
    walls = FenceGeometry(geometry)
    track, crossed = [], None
    while clock.now() < began + 40.0:
        await asyncio.sleep(CHUNK)
        p = fleet.physics.state[0, :3].copy()
        if crossed is None and walls.margin(p) < 0:
            crossed = clock.now()
        if crossed is not None:
            track.append((clock.now() - crossed, p, ap.mode, ap.armed, float(walls.margin(p))))
        if crossed is not None and clock.now() - crossed > 30.0:
            break
    await streamer.stop()
    texts = [(t, text.rstrip("\t")) for t, _, text in v.state.statustexts]
    return {"track": track, "crossed": crossed, "texts": texts}


def reaction(track, mode) -> float:
    return next(t for t, _, m, _, _ in track if m == mode)


# the velocity loop stops a vehicle as v(t) = v0 exp(-K t) (K = MPC_XY_VEL_P_ACC, 1.8 /s: the hold's position loop
# only pulls it back sooner), so it runs on v0 / K = 1.67 m past the point of the breach at 3 m/s, plus a chunk's
# flight (0.03 m) before the breach is seen; 1.8 m bounds it
STOP_WITHIN = SPEED / 1.8 + SPEED * CHUNK + 0.1


@pytest.mark.parametrize("action", ["hold", "return", "land"])
def test_a_vehicle_flown_across_the_fence_takes_gf_action(action):
    fence = FENCE.model_copy(update={"action": action, "exclusions": []})

    async def body(v: Vehicle, fleet: SimFleet):
        return await cross(v, fleet, fence, [0.0, 1.0, 0.0])

    out = fly(body)
    track, texts = out["track"], out["texts"]
    assert out["crossed"] is not None
    hold_t = reaction(track, px4.HOLD)
    assert hold_t <= CHUNK + 1e-9  # seen on the chunk it crossed on: PX4 SITL's text came 0.1-0.2 s after
    overshoot = max(-margin for _, _, _, _, margin in track)
    assert 0.3 < overshoot < STOP_WITHIN
    said = [text for _, text in texts]
    assert OUTSIDE in said
    if action == "hold":
        assert said[said.index(OUTSIDE) + 1] == "Failsafe activated"
        assert all(m == px4.HOLD for t, _, m, _, _ in track if t >= hold_t)
        # it holds where it stopped: outside, still within the stopping distance
        assert all(-STOP_WITHIN < margin < 0 for t, _, _, _, margin in track if t > 5.0)
        return
    # return and land hold COM_FAIL_ACT_T (5 s) first, as PX4 SITL did
    assert said[said.index(OUTSIDE) + 1] == "Failsafe activated: entering Hold for 5 seconds"
    then = px4.RETURN if action == "return" else px4.LAND
    assert reaction(track, then) == pytest.approx(5.0, abs=CHUNK + 1e-9)
    assert "Failsafe activated" in said[said.index(OUTSIDE) + 2:]
    if action == "land":
        assert not track[-1][3] and track[-1][1][2] == pytest.approx(0.0, abs=0.05)  # landed and disarmed
    else:
        assert max(p[2] for _, p, _, _, _ in track) > 29.0  # climbs to RTL_RETURN_ALT (30 m): 15 m from home


def test_the_ceiling_holds_a_vehicle_that_climbs_through_it():
    fence = Geofence(max_altitude=HEIGHT + 5.0, action="hold")

    async def body(v: Vehicle, fleet: SimFleet):
        return await cross(v, fleet, fence, [0.0, 0.0, 1.0])

    out = fly(body)
    track = out["track"]
    assert reaction(track, px4.HOLD) <= CHUNK + 1e-9
    overshoot = max(-margin for _, _, _, _, margin in track)
    # the vertical loop (MPC_Z_VEL_P_ACC 4 /s) stops a 3 m/s climb within 3 / 4 = 0.75 m, plus a chunk's climb
    assert 0.1 < overshoot < SPEED / 4.0 + SPEED * CHUNK + 0.1
    said = [text for _, text in out["texts"]]
    assert said[said.index(ABOVE) + 1] == "Failsafe activated"



def test_answers_out_of_order_or_of_another_mission_type_end_the_transfer_with_a_reason():
    """sim_bridge's mission manager made to answer wrongly, as a faulty or forged vehicle might."""
    async def body(v: Vehicle, fleet: SimFleet):
        items, server, out = FENCE.items(ORIGIN), fleet.missions[0], {}
        await upload_fence(v, items)
        right = server._send_item

        def other_type(mav, partner, seq, floats):
            msg = right(mav, partner, seq, floats)
            msg.mission_type = mavlink.MAV_MISSION_TYPE_MISSION
            return msg

        server._send_item = other_type
        with pytest.raises(FenceError) as wrong_type:
            await download_fence(v)
        out["type"] = str(wrong_type.value)
        server._send_item, server.state = right, 0
        real_count = server._count_of

        def past_the_end(mav, count, mission_type, partner, now):
            real_count(mav, count, mission_type, partner, now)
            return [mav.mission_request_int_encode(*partner, count, mission_type)]

        server._count_of = past_the_end
        with pytest.raises(FenceError) as past:
            await upload_fence(v, items)
        out["past"] = str(past.value)
        return out

    out = fly(body)
    assert out["type"] == ("vehicle 1: fence download of 8 items, after MISSION_REQUEST_INT 0: answered "
                           "MISSION_ITEM_INT 0 for mission type MAV_MISSION_TYPE_MISSION, not the fence's")
    assert out["past"] == "vehicle 1: fence upload of 8 items, after MISSION_COUNT 8: asked for item 8 of 8"
