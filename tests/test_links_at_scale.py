"""Links at the scale of 64 vehicles: one udpin link carrying a shared-port fleet told apart by sysid, one port per
vehicle with many udpin or udpout links, each link's byte counters against bytes counted at the other end, and the
warning that a link cannot carry its vehicles' setpoints; real MAVLink over real UDP, or the in-memory hub on
virtual time where timing is irrelevant."""

from __future__ import annotations

import asyncio
import logging
import socket

import numpy as np
import pytest
from pydantic import ValidationError
from pymavlink.dialects.v20 import common as ma

from gcs.core import clock
from gcs.link.connection import LinkError, make_link
from gcs.link.state import LinkQuality
from gcs.link.station import GroundStation
from gcs.link.streamer import TYPE_MASK
from gcs.link.traffic import BIN, WINDOW, ByteRate, setpoint_need
from gcs.station.config import ServeConfig
from sim_bridge.fleet import FleetConfig, SimFleet
from sim_bridge.run import Runner, run_on_clock

from .conftest import free_port_block
from .test_sim_bridge_commander import LIGHT

FLEET = 64
HEARD_TIMEOUT = 120.0  # s for 64 vehicles to be heard and pinned: seconds when idle, far less than this when loaded
DELIVERY_WAIT = 3.0  # s for setpoints sent over loopback to be read by the fleet's 10 ms chunks, on a loaded machine


def fleet_of(size: int, **config) -> SimFleet:
    """``size`` vehicles 3 m apart, pre-arm passed at once, light telemetry (the station's parsing is not tested)."""
    spec = [{"sysid": k + 1, "type": ("quad_a", "quad_b")[k % 2], "spawn": [3.0 * (k % 8), 3.0 * (k // 8), 0.0]}
            for k in range(size)]
    return SimFleet(FleetConfig.model_validate({"name": "scale", "prearm_delay": 0.0, "telemetry": LIGHT,
                                                "vehicles": spec} | config))


async def heard(station: GroundStation, size: int) -> None:
    deadline = clock.now() + HEARD_TIMEOUT
    while len(station.vehicles) < size:
        assert clock.now() < deadline, f"heard {len(station.vehicles)} of {size} vehicles in {HEARD_TIMEOUT} s"
        await asyncio.sleep(0.2)


def setpoint(sysid: int):
    """A position setpoint that names its vehicle: x = sysid."""
    return ma.MAVLink_set_position_target_local_ned_message(0, sysid, ma.MAV_COMP_ID_AUTOPILOT1,
                                                            ma.MAV_FRAME_LOCAL_NED, TYPE_MASK, float(sysid),
                                                            0.0, -2.0, *[0.0] * 8)


def send_own(station: GroundStation, per_vehicle: int) -> None:
    """Send ``per_vehicle`` setpoints to each vehicle through the station, each naming its vehicle."""
    for _ in range(per_vehicle):
        for vehicle in station.vehicles.values():
            vehicle.send(setpoint(vehicle.sysid))


def check_own(fleet: SimFleet, per_vehicle: int) -> None:
    """Each vehicle took exactly its own setpoints, none of another's."""
    for i, sysid in enumerate(fleet.sysids):
        assert len(fleet.setpoint_arrivals[i]) == per_vehicle, sysid
        assert fleet.autopilots[i].setpoint.pos[0] == sysid
        assert fleet.endpoints[i].counts["setpoints_rejected"] == 0


def fly_station(fleet: SimFleet, urls: list[str], per_vehicle: int = 5) -> GroundStation:
    """Serve ``fleet`` on a thread, hear every vehicle on ``urls`` and send each its setpoints."""

    async def main():
        station = await GroundStation(urls).start()
        try:
            await heard(station, fleet.size)
            send_own(station, per_vehicle)
            await asyncio.sleep(DELIVERY_WAIT)
            return station
        finally:
            await station.stop()

    with Runner(fleet):
        station = asyncio.run(main())
    check_own(fleet, per_vehicle)
    return station


@pytest.mark.realtime
def test_one_udpin_link_carries_a_64_vehicle_shared_port_fleet_told_apart_by_sysid():
    port = free_port_block(1)
    fleet = fleet_of(FLEET, ports="shared", base_port=port)
    assert len({ep.transport.address for ep in fleet.endpoints}) == 1  # one socket for all
    station = fly_station(fleet, [f"udpin:127.0.0.1:{port}"])
    assert sorted(station.vehicles) == list(range(1, FLEET + 1))
    link = station.links[0]
    assert len(set(link._peers.values())) == 1 and len(link._peers) == FLEET  # 64 sysids pinned to one peer
    assert all(v.state.quality.spoofed == 0 for v in station.vehicles.values())


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["udpin", "udpout"])
def test_one_port_per_vehicle_with_a_link_per_vehicle(kind):
    base = free_port_block(2 * FLEET)
    listen = base + FLEET
    fleet = fleet_of(FLEET, base_port=base, listen_port=listen)
    assert [ep.transport.address[1] for ep in fleet.endpoints] == list(range(listen, listen + FLEET))
    port = base if kind == "udpin" else listen  # udpin: where vehicle i sends; udpout: where it listens
    station = fly_station(fleet, [f"{kind}:127.0.0.1:{port + i}" for i in range(FLEET)])
    for sysid, vehicle in station.vehicles.items():  # each on the link of its own port
        assert vehicle.link.url == f"{kind}:127.0.0.1:{port + sysid - 1}"


@pytest.mark.realtime
def test_the_byte_counters_equal_the_bytes_counted_at_the_other_end():
    port = free_port_block(1)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    vehicle = ma.MAVLink(None, srcSystem=7, srcComponent=1)

    async def main():
        link = await make_link(f"udpin:127.0.0.1:{port}", lambda *_: None, []).open()
        try:
            sizes = []
            for k in range(200):  # datagrams of one to several messages, as vehicles send them
                data = b"".join(vehicle.attitude_encode(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(vehicle)
                                for _ in range(1 + k % 4))
                peer.sendto(data, ("127.0.0.1", port))
                sizes.append(len(data))
            while link.received.total < sum(sizes):
                await asyncio.sleep(0.05)  # loopback delivers within milliseconds; pytest's timeout bounds a loss
            link.pin(7, peer.getsockname(), LinkQuality())
            for k in range(100):
                link.send(7, link.mav.command_long_encode(7, 1, ma.MAV_CMD_NAV_LAND, 0, *[float(k)] * 7))
            got = 0
            for _ in range(100):
                got += len(await asyncio.get_running_loop().sock_recv(peer, 65535))
            # everything went in well under a second: all of it lies in the window (WINDOW s) up to now
            now = clock.now()
            return sum(sizes), link.received, got, link.sent, now
        finally:
            link.close()

    peer.setblocking(False)
    try:
        sent_by_peer, received, got, sent, now = asyncio.run(main())
    finally:
        peer.close()
    assert received.total == sent_by_peer and sent.total == got
    assert received.rate(now) * WINDOW == pytest.approx(sent_by_peer, rel=1e-12)
    assert sent.rate(now) * WINDOW == pytest.approx(got, rel=1e-12)


def test_a_rate_covers_the_last_window_only():
    rate = ByteRate()
    for k in range(100):  # 100 B in each bin from t = 0 to 10 s (mid-bin, off the bins' float edges): 1000 B/s
        rate.add(100, (k + 0.5) * BIN)
    assert rate.rate(9.95) == pytest.approx(1000.0)
    assert rate.rate(9.95 + WINDOW) == 0.0 and rate.total == 10_000


def test_the_capacity_warning_for_a_radio_with_one_vehicle_at_50_hz(caplog):
    """On virtual time: a 1,200 B/s link (a SiK radio) cannot carry one vehicle's 50 Hz setpoints."""
    fleet = SimFleet(FleetConfig.model_validate({"name": "radio", "prearm_delay": 0.0, "telemetry": LIGHT,
                                                 "vehicles": [{"sysid": 1, "type": "quad_a",
                                                               "spawn": [0.0, 0.0, 0.0]}]}), memory="radio-capacity")

    async def main():
        station = await GroundStation(["memory:radio-capacity?capacity=1200"]).start()
        sim = asyncio.create_task(run_on_clock(fleet))
        try:
            await heard(station, 1)
            vehicle = station.vehicles[1]
            for _ in range(150):  # 3 s at 50 Hz
                vehicle.send(setpoint(1))
                await asyncio.sleep(0.02)
            await asyncio.sleep(1.0)  # the next check
            return vehicle.state.summary(clock.now())["link"]
        finally:
            sim.cancel()
            await station.stop()
            fleet.close()

    with caplog.at_level(logging.WARNING, logger="gcs.link.station"):
        link = clock.run_virtual(main)
    need = setpoint_need(1, 50.0, None, 1.0)
    assert need > 1200  # SET_POSITION_TARGET_LOCAL_NED is 65 bytes: 50 Hz is 3250 B/s
    warnings = [r.getMessage() for r in caplog.records if "cannot carry" in r.getMessage()]
    assert len(warnings) == 2, warnings  # each condition once, however many checks saw it
    assert f"need {need:.0f} B/s, more than its capacity of 1200 B/s" in warnings[0]
    assert "it sends" in warnings[1]
    assert link["capacity_bytes_s"] == 1200 and link["sent_bytes_s"] > 1200
    assert "more than its capacity" in link["warning"]


@pytest.mark.realtime
def test_no_capacity_warning_on_a_udp_link_without_a_capacity(caplog):
    port = free_port_block(1)
    fleet = fleet_of(1, base_port=port)

    async def main():
        station = await GroundStation([f"udpin:127.0.0.1:{port}"]).start()
        try:
            await heard(station, 1)
            for _ in range(100):  # 2 s at 50 Hz
                station.vehicles[1].send(setpoint(1))
                await asyncio.sleep(0.02)
            station.check_links(clock.now())
            return station.vehicles[1].state.summary(clock.now())["link"]
        finally:
            await station.stop()

    with caplog.at_level(logging.WARNING, logger="gcs.link.station"), Runner(fleet):
        link = asyncio.run(main())
    assert not [r for r in caplog.records if "cannot carry" in r.getMessage()]
    assert link["capacity_bytes_s"] is None and link["warning"] is None
    assert link["sent_bytes_s"] > 0 and link["received_bytes_s"] > 0


@pytest.mark.parametrize(("url", "says"), [
    ("udpin:127.0.0.1:25000?capacity=fast", "capacity 'fast' is not a positive number of bytes per second"),
    ("udpin:127.0.0.1:25000?capacity=-5", "capacity '-5' is not a positive number"),
    ("udpin:127.0.0.1:25000?capacity=nan", "capacity 'nan' is not a positive number"),
    ("udpin:127.0.0.1:25000?speed=5", "unknown option 'speed' (known: capacity)"),
])
def test_bad_capacities_name_the_link_and_the_field(url, says):
    with pytest.raises(LinkError) as exc:
        make_link(url, lambda *_: None, [])
    assert url in str(exc.value) and says in str(exc.value)
    with pytest.raises(ValidationError) as exc:
        ServeConfig.model_validate({"links": [url]})
    assert "links.0" in str(exc.value)
    assert says in str(exc.value)


def test_capacities_from_the_url_and_from_a_serial_ports_baud_rate():
    assert make_link("udpin:127.0.0.1:25000", lambda *_: None, []).capacity is None
    assert make_link("udpin:127.0.0.1:25000?capacity=1200", lambda *_: None, []).capacity == 1200
    assert make_link("serial:/dev/ttyUSB0:57600", lambda *_: None, []).capacity == 5760  # 10 bits a byte at 8N1
    assert np.isclose(setpoint_need(2, 50.0, b"k" * 32, 1.0) - setpoint_need(2, 50.0, None, 1.0), 13 * 101)
