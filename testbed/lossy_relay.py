"""A UDP relay that loses a share of the datagrams both ways: a lossy radio between the station and PX4 SITL.

PX4 sends its API link to a fixed port (14540 + instance); the relay takes that port, hands
what survives to the station on another (``port + shift``), and sends the station's answers
back to PX4 from the port PX4 sent to, as a radio would. Each datagram is lost with
probability ``loss``, drawn from a seeded generator, independently in each direction, and one
that passes is held for a uniform draw in [0, ``jitter``] seconds first, so that datagrams
closer together than the jitter may arrive out of order, as over a congested network.
"""

from __future__ import annotations

import asyncio
import random
import threading


class _Side(asyncio.DatagramProtocol):
    def __init__(self, relay: LossyRelay, name: str):
        self.relay, self.name = relay, name
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.relay.forward(self.name, data, addr)


class LossyRelay:
    """Relay UDP ``ports`` (where PX4 sends) to ``port + shift`` (where the station listens), losing ``loss`` and
    delaying each datagram by up to ``jitter`` s."""

    def __init__(self, ports: list[int], shift: int, loss: float, seed: int = 1, jitter: float = 0.0):
        self.ports, self.shift, self.loss, self.jitter = ports, shift, loss, jitter
        self.rng = random.Random(seed)
        self.passed = self.lost = 0
        self._vehicle_side: dict[int, _Side] = {}
        self._station_side: dict[int, _Side] = {}
        self._px4_address: dict[int, tuple] = {}
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)

    @property
    def links(self) -> list[str]:
        return [f"udpin:127.0.0.1:{p + self.shift}" for p in self.ports]

    def start(self) -> LossyRelay:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._open(), self._loop).result(5)
        return self

    async def _open(self) -> None:
        for p in self.ports:
            _, self._vehicle_side[p] = await self._loop.create_datagram_endpoint(
                lambda p=p: _Side(self, f"v{p}"), local_addr=("127.0.0.1", p))
            _, self._station_side[p] = await self._loop.create_datagram_endpoint(
                lambda p=p: _Side(self, f"s{p}"), remote_addr=("127.0.0.1", p + self.shift))

    def forward(self, name: str, data: bytes, addr) -> None:
        if self.rng.random() < self.loss:
            self.lost += 1
            return
        self.passed += 1
        if self.jitter:
            self._loop.call_later(self.rng.uniform(0.0, self.jitter), self._pass, name, data, addr)
        else:
            self._pass(name, data, addr)

    def _pass(self, name: str, data: bytes, addr) -> None:
        port = int(name[1:])
        if name[0] == "v":  # from PX4: on to the station
            self._px4_address[port] = addr
            self._station_side[port].transport.sendto(data)
        elif port in self._px4_address:  # from the station: back to PX4
            self._vehicle_side[port].transport.sendto(data, self._px4_address[port])

    def stop(self) -> None:
        """Sockets closed before the loop stops (a transport closes its socket a callback later), so that the
        next relay can take the same ports."""
        def close():
            for side in (*self._vehicle_side.values(), *self._station_side.values()):
                side.transport.close()
            self._loop.call_soon(self._loop.stop)
        self._loop.call_soon_threadsafe(close)
        self._thread.join(5)
        self._loop.close()
