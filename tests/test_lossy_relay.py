"""The lossy radio of the PX4 benches (testbed.lossy_relay): what it loses, both ways, and its ports freed."""

from __future__ import annotations

import itertools
import socket
import threading
import time

import pytest

from testbed.lossy_relay import LossyRelay
from tests.conftest import free_port_block

SHIFT = 1000


def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # 500 datagrams wait to be read
    s.bind(("127.0.0.1", port))
    s.settimeout(5)
    return s


def _drain(s: socket.socket, quiet: float = 0.5) -> tuple[list[bytes], set]:
    """What arrived, and from where."""
    s.settimeout(quiet)
    got, senders = [], set()
    try:
        while True:
            data, sender = s.recvfrom(64)
            got.append(data)
            senders.add(sender)
    except TimeoutError:
        return got, senders


@pytest.mark.slow
def test_the_relay_loses_its_share_both_ways_and_frees_its_ports():
    port = free_port_block(1)
    for seed in (1, 2):  # a second relay on the same ports: the first one's sockets are closed
        station = _udp(port + SHIFT)
        vehicle = _udp()
        relay = LossyRelay([port], SHIFT, 0.2, seed).start()
        try:
            for k in range(500):
                vehicle.sendto(b"v%d" % k, ("127.0.0.1", port))
                time.sleep(0.0005)
            up, [relay_side] = _drain(station)
            for k in range(500):  # answered as the station does: to where the vehicle's messages came from
                station.sendto(b"s%d" % k, relay_side)
                time.sleep(0.0005)
            down, [sender] = _drain(vehicle)
        finally:
            relay.stop()
            station.close()
            vehicle.close()
        # 500 draws of a 0.8 chance each way: 400 expected, sd 9; 360-440 is over 4 sd
        assert 360 <= len(up) <= 440 and 360 <= len(down) <= 440, (len(up), len(down))
        assert set(up) <= {b"v%d" % k for k in range(500)} and set(down) <= {b"s%d" % k for k in range(500)}
        assert sender == ("127.0.0.1", port)  # the vehicle hears the station from the port it sends to
        assert relay.lost + relay.passed == 1000 and relay.passed == len(up) + len(down)


@pytest.mark.slow
def test_the_relay_delays_each_datagram_within_its_jitter_and_so_reorders_them():
    port = free_port_block(1)
    station, vehicle = _udp(port + SHIFT), _udp()
    relay = LossyRelay([port], SHIFT, 0.0, 3, jitter=0.05).start()
    got, sent = [], {}

    def receive() -> None:  # as they arrive, while the vehicle sends
        station.settimeout(1.0)
        for _ in range(200):
            data = station.recv(64)
            got.append((data, time.monotonic()))

    receiver = threading.Thread(target=receive)
    receiver.start()
    try:
        for k in range(200):  # 2 ms apart: 25 to a jitter's width
            sent[b"v%d" % k] = time.monotonic()
            vehicle.sendto(b"v%d" % k, ("127.0.0.1", port))
            time.sleep(0.002)
        receiver.join()
    finally:
        relay.stop()
        station.close()
        vehicle.close()
    order = [int(d[1:]) for d, _ in got]
    assert sorted(order) == list(range(200))  # none lost
    assert sum(b < a for a, b in itertools.pairwise(order)) > 40  # out of order: about half the neighbours
    delays = sorted(t - sent[d] for d, t in got)
    # uniform in [0, 50 ms]: the median about 25 ms; the largest 50 ms and the relay thread's scheduling (under 40 ms
    # on a loaded machine)
    assert 0.015 <= delays[100] <= 0.045 and delays[-1] <= 0.09
