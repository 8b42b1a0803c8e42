"""The ground station against simulated PX4 vehicles over in-memory MAVLink, on virtual time.

Everything runs in one process on :func:`gcs.core.clock.run_virtual`: the station's
``memory:`` link, the fleet's in-memory transports (MAVLink 2 encoding, parsing, the fault
model) and the fleet stepped chunk by chunk by :func:`sim_bridge.run.run_on_clock`. Times
asserted here are virtual, so they are exact to a chunk (10 ms) however busy the machine is.
"""

from __future__ import annotations

import asyncio
import itertools
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4, wire
from gcs.core.scenario import GeodeticOrigin
from gcs.link.commands import ACK_QUIET, CommandError
from gcs.link.station import GroundStation, Vehicle
from gcs.link.streamer import SetpointStreamer
from sim_bridge.fleet import FleetConfig, SimFleet
from sim_bridge.run import run_on_clock
from tests.conftest import on_clock_until as until

ORIGIN = GeodeticOrigin(latitude=47.397742, longitude=8.545594, altitude=488.0)
SPAWNS = [[3.0, 4.0, 0.0], [-5.0, 2.0, 0.0], [0.0, -6.0, 0.0]]
CHUNK = 0.01  # s: the fleet's default chunk, the resolution of every virtual time below
_hubs = itertools.count()


def fly(body, vehicles: int = 2, retries: int = 3, **config):
    """``await body(station, fleet)`` with a fleet of ``vehicles`` (quad_a, quad_b, ...) on a fresh memory hub,
    the station's commands tried ``retries`` times 0.3 s apart."""
    types = ("quad_a", "quad_b")
    spec = [{"sysid": k + 1, "type": types[k % 2], "spawn": SPAWNS[k]} for k in range(vehicles)]
    cfg = FleetConfig.model_validate({"name": "memory", "prearm_delay": 0.0, "origin": ORIGIN.model_dump(),
                                      "vehicles": spec} | config)
    name = f"test-{next(_hubs)}"
    fleet = SimFleet(cfg, memory=name)

    async def main():
        station = await GroundStation([f"memory:{name}"], command_timeout=0.3, command_retries=retries).start()
        sim = asyncio.create_task(run_on_clock(fleet))
        try:
            return await body(station, fleet)
        finally:
            sim.cancel()
            await station.stop()
            fleet.close()

    return clock.run_virtual(main)


def introduced(station: GroundStation, n: int) -> bool:
    return len(station.vehicles) == n and all(
        v.state.home and v.state.local_origin and v.state.attitude and "SYS_AUTOSTART" in v.state.params
        for v in station.vehicles.values())


def here(v: Vehicle) -> np.ndarray:
    return v.state.world_state(v.state.frame(ORIGIN), clock.now())[:3]


async def take_off_into_offboard(v: Vehicle, height: float) -> tuple[SetpointStreamer, np.ndarray]:
    """Take off to ``height`` above home, then hold that point in OFFBOARD from a 50 Hz SetpointStreamer."""
    await v.arm()
    await v.takeoff(v.state.home[2] + height)
    await until(lambda: v.state.mode == px4.HOLD and abs(here(v)[2] - height) < 0.1, 20.0)
    point, zero = here(v).copy(), np.zeros(3)
    streamer = SetpointStreamer(v, v.state.frame(ORIGIN), lambda t: (point, zero, zero), 50.0).start()
    await asyncio.sleep(0.2)
    await v.set_mode(px4.OFFBOARD_MODE)
    return streamer, point


def test_vehicles_appear_answer_commands_and_fly_offboard_with_the_tlog_tap_seeing_both_ways():
    async def body(station: GroundStation, fleet: SimFleet):
        tlog: list[tuple[bytes, float]] = []
        station.taps.append(lambda buf, wall: tlog.append((buf, wall)))
        out = {"introduced_s": await until(lambda: introduced(station, 3), 10.0)}
        out["airframes"] = [station.vehicles[k].state.params["SYS_AUTOSTART"][0] for k in (1, 2, 3)]
        out["ages"] = [v.state.heartbeat_age(clock.now()) for v in station.vehicles.values()]
        # the station's 1 Hz heartbeat goes to pinned vehicles only: the first after they were heard
        await until(lambda: all(ap.last_gcs_heartbeat is not None for ap in fleet.autopilots), 1.0 + CHUNK)
        out["gcs_beats"] = [clock.now() - ap.last_gcs_heartbeat for ap in fleet.autopilots]  # the station's, broadcast
        out["world"] = [here(station.vehicles[k]).tolist() for k in (1, 2, 3)]
        v1, v2 = station.vehicles[1], station.vehicles[2]
        await v1.set_mode(px4.OFFBOARD_MODE)
        with pytest.raises(CommandError) as refused:
            await v1.arm()  # OFFBOARD without a setpoint stream
        out["refused"] = str(refused.value)
        await v1.set_mode(px4.HOLD)
        sysid, v2.sysid = v2.sysid, 77  # commands addressed to a sysid nobody has
        started = clock.now()
        with pytest.raises(CommandError) as silent:
            await v2.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out["timeout"], out["timeout_s"] = str(silent.value), clock.now() - started
        v2.sysid = sysid
        streamer, point = await take_off_into_offboard(v1, 3.0)
        errors = []
        for _ in range(100):  # 10 s in OFFBOARD, sampled every 0.1 s
            await asyncio.sleep(0.1)
            errors.append(float(np.linalg.norm(here(v1) - point)))
        out["offboard"] = v1.state.mode == px4.OFFBOARD_MODE and v1.state.armed
        # after 1 s: the point was taken in Hold, which the vehicle may still be settling into (0.15 m, decaying)
        out["held_m"], out["sent"] = max(errors[10:]), streamer.sent
        await streamer.stop()
        out["tlog_sources"] = {mavlink.MAVLink(None).parse_char(buf).get_srcSystem() for buf, _ in tlog}
        walls = np.array([w for _, w in tlog])
        out["tlog_span_s"], out["tlog_monotone"] = walls[-1] - walls[0], bool(np.all(np.diff(walls) >= 0))
        out["texts"] = [(t - walls[0], text) for t, _, text in v1.state.statustexts]
        out["virtual_s"] = clock.now()  # since the loop began at 0, when the fleet sent its first chunk
        out["quality"] = v1.state.quality
        return out

    out = fly(body, vehicles=3)
    assert out["introduced_s"] < 1.0  # home, origin, stream rates and SYS_AUTOSTART: a few round trips of 10 ms
    assert out["airframes"] == [4901, 4902, 4901]  # quad_a's and quad_b's SYS_AUTOSTART
    assert max(out["ages"]) <= 1.0 + CHUNK  # 1 Hz heartbeats
    assert max(out["gcs_beats"]) <= 1.0 + CHUNK  # the station's 1 Hz heartbeat (sysid None) reaches every vehicle
    assert np.allclose(out["world"], SPAWNS, atol=0.02)  # each local origin is its spawn; 0.02 m: 1e-7 deg encoding
    assert "COMPONENT_ARM_DISARM failed: TEMPORARILY_REJECTED" in out["refused"]
    assert "no COMMAND_ACK" in out["timeout"] and "3 tries" in out["timeout"]
    assert out["timeout_s"] == pytest.approx(3 * 0.3, abs=1e-9)  # virtual time: exactly 3 tries x 0.3 s
    assert out["offboard"]
    assert out["held_m"] < 0.1  # the simulated PX4 holds an offboard point within centimetres in calm air
    # 50 Hz for the 0.2 s lead-in, the mode change (ACK_QUIET after its ACK for a refusal, as PX4 may send one) and
    # 10 s held, +-1 tick
    assert out["sent"] == pytest.approx(50 * (10.2 + ACK_QUIET), abs=2)
    assert out["tlog_sources"] == {1, 2, 3, 255}  # the three vehicles' messages and the station's own
    # the tlog's wall stamps follow virtual time, to a chunk at either end
    assert out["tlog_monotone"] and out["tlog_span_s"] == pytest.approx(out["virtual_s"], abs=2 * CHUNK)
    texts = {text.rstrip("\t"): t for t, text in out["texts"]}  # stamped on the same virtual wall clock as the tlog
    assert 0 < texts["Arming denied: Resolve system health failures first"] < texts["Armed by external command"]
    q = out["quality"]
    assert q.received > 1000 and q.dropped == 0 and q.corrupt == 0


@pytest.mark.slow
def test_a_minute_of_flight_at_ten_percent_loss_still_holds_the_formation():
    """60 s of OFFBOARD flight with 10 % of datagrams lost each way, through the fault model.

    The flight runs on virtual time, so it takes seconds of wall time, not a minute; the test
    prints the wall time it took.
    """
    async def body(station: GroundStation, fleet: SimFleet):
        await until(lambda: introduced(station, 2), 30.0)  # lossy: SYS_AUTOSTART may take a retry or two
        flights = [await take_off_into_offboard(v, 2.0 + k) for k, v in enumerate(station.vehicles.values())]
        wall, errors = time.perf_counter(), []
        for _ in range(600):
            await asyncio.sleep(0.1)
            errors.append(max(float(np.linalg.norm(here(v) - p)) for v, (_, p) in
                              zip(station.vehicles.values(), flights, strict=True)))
        wall = time.perf_counter() - wall
        modes = [v.state.mode for v in station.vehicles.values()]
        for s, _ in flights:
            await s.stop()
        return {"wall_s": wall, "held_m": max(errors), "modes": modes, "counts": fleet.counts(),
                "dropped": [v.state.quality.dropped for v in station.vehicles.values()],
                "received": [v.state.quality.received for v in station.vehicles.values()]}

    out = fly(body, retries=8, faults={"loss": 0.1}, seed=4)  # a round trip fails 19 % of the time: 8 tries
    print(f"60 s of virtual flight in {out['wall_s']:.1f} s of wall time")
    assert out["modes"] == [px4.OFFBOARD_MODE] * 2  # a lost setpoint now and then is far from COM_OF_LOSS_T (1 s)
    assert out["held_m"] < 0.1  # the held setpoint is resent at 50 Hz: a loss changes nothing the vehicle flies
    counts = out["counts"]
    lost_in = counts["lost_in"] / (counts["lost_in"] + counts["received"])
    # over 6000 datagrams each way: 3 sigma of a binomial share at p = 0.1 is 3 x sqrt(0.09 / 6000) = 0.012
    assert abs(lost_in - 0.1) < 0.012
    for dropped, received in zip(out["dropped"], out["received"], strict=True):
        assert abs(dropped / (dropped + received) - 0.1) < 0.012  # the station's sequence gaps: the same 10 %


def test_a_link_cut_grows_the_heartbeat_age_and_fires_the_offboard_loss_failsafe():
    async def body(station: GroundStation, fleet: SimFleet):
        await until(lambda: introduced(station, 2), 10.0)
        v1 = station.vehicles[1]
        streamer, _ = await take_off_into_offboard(v1, 3.0)
        await asyncio.sleep(1.0)
        cut_at = clock.now()
        v1.send(v1.link.mav.param_set_encode(1, 1, b"SIM_CUT_S", 4.0, mavlink.MAV_PARAM_TYPE_REAL32))
        ages = []
        for _ in range(35):  # 3.5 s into the 4 s cut
            await asyncio.sleep(0.1)
            ages.append(v1.state.heartbeat_age(clock.now()))
        other = station.vehicles[2].state.heartbeat_age(clock.now())
        last_setpoint = fleet.autopilots[0].last_setpoint  # the vehicle's clock: the fleet's, the loop's
        await until(lambda: v1.state.mode != px4.OFFBOARD_MODE, 5.0, step=CHUNK)
        seen = clock.now()
        ap = fleet.autopilots[0]
        await streamer.stop()
        return {"ages": ages, "other_age": other, "mode": v1.state.mode, "failsafe": ap.failsafe_mode,
                "texts": [t for _, _, t in v1.state.statustexts], "cut_at": cut_at, "seen": seen,
                "last_setpoint": last_setpoint}

    out = fly(body)
    ages = np.array(out["ages"])
    assert ages[-1] > 3.0 and np.all(np.diff(ages[10:]) > 0)  # after the last beat before the cut: only growing
    assert out["other_age"] <= 1.0 + CHUNK  # vehicle 2 is not cut
    assert out["mode"] == px4.RETURN == out["failsafe"]  # COM_OBL_RC_ACT 0 without RC: PX4 returns
    # the last setpoint the vehicle took was sent as the cut began (within a 50 Hz period) ...
    assert out["cut_at"] - 0.02 - CHUNK <= out["last_setpoint"] <= out["cut_at"] + CHUNK
    # ... and the station learns of the failsafe from the first heartbeat (1 Hz) after the 4 s cut
    assert out["cut_at"] + 4.0 <= out["seen"] <= out["cut_at"] + 4.0 + 1.0 + 2 * CHUNK
    assert "Failsafe activated\t" not in out["texts"]  # said during the cut: lost with everything else


def test_the_hub_delivers_through_the_loop_and_loses_what_no_station_hears():
    async def main():
        hub = wire.hub("unit")
        got: list[tuple[str, bytes, object]] = []
        a = hub.attach_vehicle(lambda data, sender: got.append(("a", data, sender)))
        b = hub.attach_vehicle(lambda data, sender: got.append(("b", data, sender)))
        hub.to_station(b"before", a)  # no station yet: lost, as on a UDP port no one listens on
        hub.attach_station(lambda data, sender: got.append(("station", data, sender)))
        with pytest.raises(RuntimeError):
            hub.attach_station(lambda data, sender: None)  # one ground station per hub, as PX4's API link has
        hub.to_station(b"hello", b)
        hub.to_vehicles(b"to a", a)
        hub.to_vehicles(b"to all", None)
        queued = list(got)  # nothing is delivered inside the sender's call ...
        await asyncio.sleep(0)
        delivered = list(got)  # ... but on the loop's next turn, in order
        hub.detach_vehicle(a)
        hub.detach_vehicle(b)
        hub.detach_station()
        return queued, delivered, wire.hub("unit") is hub

    queued, delivered, same = clock.run_virtual(main)
    assert queued == []
    assert delivered == [("station", b"hello", ("unit", 2)), ("a", b"to a", None), ("a", b"to all", None),
                         ("b", b"to all", None)]
    assert not same  # forgotten once everyone detached: a later hub of that name starts empty


def test_the_virtual_driver_keeps_simulated_time_on_the_loops_clock_until_cancelled():
    cfg = FleetConfig.model_validate({"name": "driver", "vehicles": [{"sysid": 1, "type": "quad_a",
                                                                      "spawn": [0.0, 0.0, 0.0]}]})
    fleet = SimFleet(cfg, memory="driver")

    async def main():
        sim = asyncio.create_task(run_on_clock(fleet))
        seen = []
        for _ in range(3):
            await asyncio.sleep(1.0)
            seen.append((clock.now(), fleet.now))
        sim.cancel()
        await asyncio.gather(sim, return_exceptions=True)
        stopped = fleet.now
        await asyncio.sleep(1.0)
        return seen, stopped, fleet.now

    try:
        seen, stopped, later = clock.run_virtual(main, start=100.0)
    finally:
        fleet.close()
    # a chunk at 100.00, 100.01, ...: by loop time 100 + t the fleet has flown t s (the chunk due at t itself may
    # run before or after the sleeper wakes: one chunk either way)
    for loop_time, sim_time in seen:
        assert abs(sim_time - (loop_time - 100.0)) <= CHUNK + 1e-9
    assert later == stopped  # cancelled: no chunk after it
