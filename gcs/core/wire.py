"""An in-process MAVLink wire: a named hub that one ground station and any number of vehicles attach to.

It stands in for PX4's UDP API link without a socket: each vehicle's bytes go to the station,
tagged with the vehicle's address on the hub; the station answers one address or all of them.
Nothing is delivered inside the sender's call: every delivery is a callback on the running
event loop, so a hub behaves alike on the real loop and on a virtual-time one, and a station
that has not attached yet loses what vehicles send (as a UDP port no one listens on would).
"""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Callable

Receiver = Callable[[bytes, object], None]  # datagram, sender's address on the hub (None: from the station)

_hubs: dict[str, MemoryHub] = {}


class MemoryHub:
    def __init__(self, name: str):
        self.name = name
        self.station: Receiver | None = None
        self.vehicles: dict[tuple[str, int], Receiver] = {}
        self._addresses = itertools.count(1)

    def attach_station(self, receive: Receiver) -> None:
        if self.station is not None:
            raise RuntimeError(f"memory:{self.name}: a ground station is already attached")
        self.station = receive

    def detach_station(self) -> None:
        self.station = None
        self._forget()

    def attach_vehicle(self, receive: Receiver) -> tuple[str, int]:
        """The vehicle's address on the hub, as the station sees it."""
        address = (self.name, next(self._addresses))
        self.vehicles[address] = receive
        return address

    def detach_vehicle(self, address: tuple[str, int]) -> None:
        self.vehicles.pop(address, None)
        self._forget()

    def to_station(self, data: bytes, sender: tuple[str, int]) -> None:
        if self.station is not None:
            asyncio.get_running_loop().call_soon(self.station, bytes(data), sender)

    def to_vehicles(self, data: bytes, address: tuple[str, int] | None) -> None:
        """To the vehicle at ``address``, or to every attached vehicle for None."""
        loop = asyncio.get_running_loop()
        targets = self.vehicles.values() if address is None else [self.vehicles.get(address)]
        for receive in targets:
            if receive is not None:
                loop.call_soon(receive, bytes(data), None)

    def _forget(self) -> None:
        if self.station is None and not self.vehicles:
            _hubs.pop(self.name, None)


def hub(name: str) -> MemoryHub:
    """The hub called ``name``, made on first use and forgotten when the last party detaches."""
    found = _hubs.get(name)
    if found is None:
        found = _hubs[name] = MemoryHub(name)
    return found
