"""Bad input at a station's UDP port: each kind counted as what it is, none of it believed, nothing kept per sender.

A vehicle here is a UDP socket sending pymavlink's frames as sysid 1 (a heartbeat and positions); the hostile
datagrams are testbed.hostile's, from other sockets, to the same port of a real GroundStation.
"""

from __future__ import annotations

import asyncio
import gc
import socket
import tracemalloc

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4
from gcs.link.connection import REPLAY_WINDOW
from gcs.link.station import GroundStation
from testbed import hostile
from tests.conftest import free_port_block

KEY = bytes(range(32))


class Vehicle:
    """sysid 1 on a socket of its own: heartbeats and positions, each frame kept as sent."""

    def __init__(self, port: int, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = port
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        if key is not None:
            px4.enable_signing(self.mav, key)
        self.frames: list[bytes] = []

    def send(self, k: int) -> bytes:
        msg = (mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                                 mavlink.MAV_STATE_STANDBY, 3) if k % 10 == 0 else
               mavlink.MAVLink_local_position_ned_message(20 * k, 0.01 * k, 0.0, -1.0, 0.5, 0.0, 0.0))
        frame = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256  # as MAVLink.send numbers its frames
        self.sock.sendto(frame, ("127.0.0.1", self.port))
        self.frames.append(frame)
        return frame


async def _settle(station: GroundStation, received: int) -> None:
    """Until vehicle 1 has ``received`` messages and the port's queue is drained (at most 5 s)."""
    for _ in range(500):
        await asyncio.sleep(0.01)
        v = station.vehicles.get(1)
        if v is not None and v.state.quality.received >= received:
            break
    await asyncio.sleep(0.2)


def _send_all(port: int, datagrams: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))


def test_each_kind_is_counted_as_what_it_is_and_none_is_believed():
    port = free_port_block(1)

    async def main():
        station = await GroundStation([f"udpin:127.0.0.1:{port}"], command_timeout=0.2, command_retries=1).start()
        try:
            vehicle = Vehicle(port)
            for k in range(600):  # over two laps of the sequence numbers: none of it is a replay
                vehicle.send(k)
                if k % 50 == 49:
                    await asyncio.sleep(0.01)
            await _settle(station, 600)
            state, link = station.vehicles[1].state, station.links[0]
            clean = dict(link.bad), state.quality.received, state.position_ned.copy()
            pools = hostile.pools(7, [1])
            for kind in pools:  # a kind at a time, with pauses: the kernel's buffer drops nothing
                for k in range(0, hostile.POOL, 64):
                    _send_all(port, pools[kind][k:k + 64])
                    await asyncio.sleep(0.005)
            recent = vehicle.frames[-REPLAY_WINDOW:]
            _send_all(port, recent)  # replayed from another address
            await asyncio.sleep(0.3)
            vehicle.sock.sendto(recent[-1], ("127.0.0.1", port))  # and from the vehicle's own (a duplicate)
            await asyncio.sleep(0.3)
            return clean, dict(link.bad), state
        finally:
            await station.stop()

    (clean, received, position), bad, state = asyncio.run(main())
    assert clean == dict.fromkeys(clean, 0) and received == 600  # the vehicle's own traffic: all taken, none bad
    n = hostile.POOL
    assert bad == {"noise": n, "truncated": n, "bad_crc": 2 * n, "malformed": 0, "replayed": REPLAY_WINDOW + 1}
    assert state.quality.spoofed == n  # the wild positions in vehicle 1's name, from another address
    assert state.quality.received == 600 and state.rejected == {}  # nothing of it reached the vehicle's state
    assert np.allclose(state.position_ned, position)


def test_a_flood_from_thousands_of_addresses_holds_nothing_per_address():
    """20,000 datagrams of every kind from 2,000 source ports: the station's memory grows by less than 64 KiB."""
    port = free_port_block(1)
    pools = hostile.pools(11, [1])
    datagrams = [d for pool in pools.values() for d in pool]

    async def flood(station: GroundStation, rounds: int) -> None:
        for r in range(rounds):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a new source port each round
                for d in datagrams[(r * 10) % len(datagrams):][:10]:
                    s.sendto(d, ("127.0.0.1", port))
            await asyncio.sleep(0 if r % 20 else 0.002)  # the station reads between rounds: the kernel drops none
        await asyncio.sleep(0.3)

    async def main():
        station = await GroundStation([f"udpin:127.0.0.1:{port}"], command_timeout=0.2, command_retries=1).start()
        try:
            vehicle = Vehicle(port)
            for k in range(50):
                vehicle.send(k)
            await _settle(station, 50)
            await flood(station, 200)  # warm: the counters' and pymavlink's first allocations
            gc.collect()
            tracemalloc.start()
            before = tracemalloc.get_traced_memory()[0]
            await flood(station, 2000)
            gc.collect()
            grown = tracemalloc.get_traced_memory()[0] - before
            tracemalloc.stop()
            return grown, station.links[0].bad.total() + hostile.kernel_drops([port])
        finally:
            await station.stop()

    grown, counted = asyncio.run(main())
    assert counted >= 22_000 * 5 / 6 - 10  # five kinds in six are bad at the link (wild: spoofed), or were dropped
    assert grown < 64 * 1024


def test_a_forged_signed_frame_cannot_lock_a_vehicle_out():
    """pymavlink records a stream's timestamp before it checks the signature; the station checks it first."""
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    px4.enable_signing(vehicle, KEY)
    station = mavlink.MAVLink(None)
    station.robust_parsing = True
    px4.enable_signing(station, KEY)
    heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
    assert station.parse_buffer(heartbeat.pack(vehicle))[0].get_type() == "HEARTBEAT"
    rng = np.random.default_rng(3)
    for _ in range(1000):  # the furthest timestamp, a wrong signature, from every link id
        forged = bytearray(heartbeat.pack(vehicle))
        forged[-13] = int(rng.integers(0, 256))
        forged[-12:] = (2 ** 48 - 1).to_bytes(6, "little") + rng.bytes(6)
        assert station.parse_buffer(bytes(forged))[0].get_type() == "BAD_DATA"
    assert station.parse_buffer(heartbeat.pack(vehicle))[0].get_type() == "HEARTBEAT"
    assert len(station.signing.stream_timestamps) == 1  # the vehicle's stream only


def test_a_signed_replay_is_refused_by_its_timestamp_and_counted():
    port = free_port_block(1)

    async def main():
        station = await GroundStation([f"udpin:127.0.0.1:{port}"], keys={f"udpin:127.0.0.1:{port}": KEY},
                                      command_timeout=0.2, command_retries=1).start()
        try:
            vehicle = Vehicle(port, KEY)
            for k in range(300):
                vehicle.send(k)
                if k % 50 == 49:
                    await asyncio.sleep(0.01)
            await _settle(station, 300)
            old = vehicle.frames[:200]  # beyond the window of sequence numbers: only the signing can tell
            _send_all(port, old)
            await asyncio.sleep(0.3)
            link = station.links[0]
            return dict(link.bad), link.signing(1), station.vehicles[1].state.quality.received
        finally:
            await station.stop()

    bad, signing, received = asyncio.run(main())
    assert bad["replayed"] == 200 and signing["rejected"] == 200
    assert signing["last_rejection"]["reason"] == "replayed timestamp"
    assert received == 300
