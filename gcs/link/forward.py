"""Forwarding to another ground station (QGroundControl alongside): every vehicle's MAVLink, as it arrived.

A :class:`Forward` sends to one ``udpout:HOST:PORT`` what the station's links accept from their vehicles (signed
and pinned as :mod:`gcs.link.connection` checks them), each datagram's accepted frames as they came, so that a
signed frame stays signed and the other station can check it. The send is the socket's, never awaited: a
station that reads too slowly loses what does not fit in the socket's buffer (``shed``), and the setpoint
streams on the same event loop never wait for it.

What the other station sends back is parsed first, from its address only (the socket is connected to it): an
undecodable frame is dropped and counted. A forward is read-only unless it allows commands: then a message that
names a heard vehicle (its ``target_system``) goes to that vehicle over its link as it came, and only then; on a
signed link the other station signs it with the link's key, or the vehicle ignores it. It must come from a system
ID other than the station's own (255, QGroundControl's default too): a vehicle answers a system ID, and the
station would take the answers to the other's commands for answers to its own. Everything else is
dropped and counted by message type, each type logged when its drops begin; the other station's HEARTBEAT and
time-sync traffic, which act on no vehicle, are let go uncounted.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock
from gcs.core.px4 import GCS_SYSID
from gcs.link.connection import LinkError, decode, host_port, split_options
from gcs.link.traffic import ByteRate

BACKLOG = 1 << 16  # bytes the socket's user-space buffer may hold before forwarded datagrams are shed
QUIET = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
                   mavlink.MAVLINK_MSG_ID_TIMESYNC})  # from the other station: act on no vehicle, never routed
Route = Callable[[int, bytes], bool]  # (target sysid, frame) -> whether a heard vehicle's link took it
log = logging.getLogger(__name__)


def parse_forward(url: str) -> tuple[str, int]:
    """(HOST, PORT) of a forward's ``udpout:HOST:PORT``; raises LinkError naming what is wrong."""
    scheme, _, rest = url.partition(":")
    if scheme != "udpout" or split_options(url)[1] is not None:
        raise LinkError(f"forward {url!r}: expected udpout:HOST:PORT (the other ground station's address)")
    return host_port(url, rest)


class Forward(asyncio.DatagramProtocol):
    """One other ground station; :meth:`relay` sends it vehicles' frames, ``route`` takes what it may send them."""

    def __init__(self, url: str, allow_commands: bool, route: Route):
        self.url, self.address = url, parse_forward(url)
        self.allow_commands = allow_commands
        self.route = route
        self.sent = ByteRate()
        self.messages = 0  # vehicles' messages forwarded
        self.shed = 0  # ... and dropped because the socket's buffer was full
        self.received = 0  # messages from the other station, decoded
        self.routed = 0  # ... handed to a vehicle's link
        self.dropped: Counter[str] = Counter()  # ... dropped, by message type
        self.undecodable = 0  # frames from the other station that did not decode
        self._transport: asyncio.DatagramTransport | None = None
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True

    async def open(self) -> Forward:
        await asyncio.get_running_loop().create_datagram_endpoint(lambda: self, remote_addr=self.address)
        return self

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def connection_made(self, transport) -> None:
        self._transport = transport

    def error_received(self, exc: OSError) -> None:
        """The socket's error for an earlier datagram (nothing listens there yet: ICMP port unreachable); the next
        datagram tries again."""

    def relay(self, data: bytes, messages: int) -> None:
        """Send ``data``, ``messages`` whole frames a link accepted, unless the socket's buffer is full."""
        if self._transport is None or self._transport.get_write_buffer_size() > BACKLOG:
            self.shed += messages
            return
        self._transport.sendto(data)
        self.messages += messages
        self.sent.add(len(data), clock.now())

    def datagram_received(self, data: bytes, addr) -> None:
        messages = decode(self._parser, data, datagram=True)
        if messages is None:
            self.undecodable += 1
            return
        if self._parser.buf_len():  # a frame cut short: the rest of a datagram never comes
            self.undecodable += 1
        for msg in messages:
            if msg.get_type() == "BAD_DATA" or isinstance(msg, mavlink.MAVLink_unknown):
                self.undecodable += 1
                continue
            self.received += 1
            if msg.get_msgId() in QUIET:
                continue
            if not self.allow_commands:
                self._drop(msg, "the forward is read-only (allow_commands: false)")
            elif msg.get_srcSystem() == GCS_SYSID:
                self._drop(msg, f"it comes as system ID {GCS_SYSID}, the station's own (give the other ground "
                           "station another: the vehicles' answers to it would be taken for answers to the station)")
            elif not self.route(getattr(msg, "target_system", 0), msg.get_msgbuf()):  # 0: every system
                self._drop(msg, "it names no vehicle heard (target_system)")
            else:
                self.routed += 1

    def _drop(self, msg, why: str) -> None:
        kind = msg.get_type()
        self.dropped[kind] += 1
        if self.dropped[kind] == 1:
            log.warning("forward %s: dropped %s from the other ground station: %s; counting more in "
                        "GET /api/v1/forwards", self.url, kind, why)

    def summary(self, now: float) -> dict:
        """What the API shows: what went each way, and what was dropped."""
        return {"url": self.url, "allow_commands": self.allow_commands,
                "forwarded": {"messages": self.messages, "bytes": self.sent.total,
                              "bytes_s": round(self.sent.rate(now), 1), "shed": self.shed},
                "from_station": {"messages": self.received, "routed": self.routed,
                                 "dropped": dict(self.dropped), "undecodable": self.undecodable}}
