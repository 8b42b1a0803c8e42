"""One vehicle's MAVLink 2 endpoint: parse with drop counters, encode, sign, apply link faults; over a transport.

What a vehicle sends in one chunk of the fleet's step goes out as one datagram at the chunk's end
(:meth:`Endpoint.flush`), several MAVLink frames in it, as PX4 sends what one iteration of its
MAVLink thread made: a system call a chunk instead of one a message.

Like PX4 in UDP mode, it sends to its ground-station address and, once something valid
arrives, answers whoever last talked to it. Each datagram is parsed on its own: corrupt,
truncated, wrong-CRC and unknown bytes are dropped and counted, never raised. With a
signing key, outgoing messages are signed and incoming ones must carry a valid signature
(PX4's MAV_SIGN_CFG: only RADIO_STATUS may come unsigned). Every message is stamped
(``_timestamp``, pymavlink's receive-time attribute) with the wall time its datagram arrived
at the transport, not when the fleet's 10 ms chunk read it, which would blur the setpoint
stream's timing by a chunk. The transport is a UDP socket (:class:`UdpTransport`, stamped by
the kernel where it can: Linux SO_TIMESTAMP) or an in-process hub (:class:`MemoryTransport`,
stamped from :func:`gcs.core.clock.wall`); the fault model sits between it and the codec.

A fleet whose ``ports`` are ``shared`` serves every vehicle through one UDP socket, as a MAVLink
router delivers many vehicles on one port (:class:`SharedSocket`): each vehicle's transport is a
:class:`SharedPort` of it, with its own ground-station address. What arrives is cut into frames
and routed by the target system in each frame's payload (at the offset pymavlink's wire format
gives, as mavlink-router does), a frame without one (a HEARTBEAT) to every vehicle; bytes that
are no whole MAVLink frame are dropped and counted (``unroutable``).
"""

from __future__ import annotations

import heapq
import itertools
import re
import socket
import struct
import sys
import time
from collections import Counter
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, wire
from gcs.core.px4 import enable_signing
from sim_bridge.faults import LinkFaults

RECEIVE_BUFFER = 1 << 20  # bytes: room for a burst of setpoints and commands between two chunks
SO_TIMESTAMP = 29  # Linux's (asm-generic) SO_TIMESTAMP / SCM_TIMESTAMP: a struct timeval per datagram
KERNEL_STAMPS = sys.platform == "linux"
# bytes at most in one datagram: a vehicle sends what one chunk made as one datagram, as PX4's MAVLink thread fills
# a buffer per iteration, within an Ethernet frame (1500 less the IP and UDP headers)
DATAGRAM = 1472
_FIELD = re.compile(r"(\d*)([a-zA-Z?])")  # one field of a pymavlink wire format: a count and a struct code


def _target_offset(cls) -> int | None:
    """Where ``target_system`` sits in the payload of message class ``cls`` (None: it has none)."""
    if "target_system" not in cls.ordered_fieldnames:
        return None
    fields = _FIELD.findall(cls.unpacker.format[1:])
    before = fields[:cls.ordered_fieldnames.index("target_system")]
    return struct.calcsize("<" + "".join(count + code for count, code in before))


TARGET_OFFSETS = {mid: _target_offset(cls) for mid, cls in mavlink.mavlink_map.items()}


class Transport(Protocol):
    """Moves datagrams for an endpoint; ``receive`` returns (data, sender, arrival wall time) for each and counts
    its own errors in the endpoint's ``counts``."""

    def sendto(self, buf: bytes) -> None: ...

    def receive(self, counts: Counter[str]) -> list[tuple[bytes, object, float]]: ...

    def answer(self, sender) -> None: ...

    def close(self) -> None: ...


class UdpTransport:
    """A UDP socket that sends to the ground station's address, then to whoever last sent something valid."""

    def __init__(self, host: str, gcs_port: int, bind_port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        self.sock.bind((host, bind_port))
        self.sock.setblocking(False)
        if KERNEL_STAMPS:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMP, 1)
        self.remote = (host, gcs_port)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def sendto(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.remote)

    def receive(self, counts: Counter[str]) -> list[tuple[bytes, object, float]]:
        got = []
        while True:
            try:
                data, ancillary, _, addr = self.sock.recvmsg(65535, socket.CMSG_SPACE(16))
            except (BlockingIOError, InterruptedError):
                return got
            except OSError:  # an ICMP error from an earlier send surfaces here on some systems
                counts["socket_errors"] += 1
                continue
            got.append((data, addr, self._arrival(ancillary)))

    @staticmethod
    def _arrival(ancillary) -> float:
        """Wall time the datagram reached the socket: the kernel's stamp, or now where there is none."""
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMP and len(data) >= 16:
                seconds, micros = struct.unpack_from("qq", data)
                return seconds + micros * 1e-6
        return time.time()

    def answer(self, sender) -> None:
        self.remote = sender

    def close(self) -> None:
        self.sock.close()


def frames(data: bytes) -> tuple[list[tuple[bytes, int]], int]:
    """The whole MAVLink 1 and 2 frames of a datagram, each with its target system (0: every vehicle), and how many
    bytes at its end are no whole frame."""
    out, at = [], 0
    while at < len(data):
        marker = data[at]
        if marker == mavlink.PROTOCOL_MARKER_V2 and at + mavlink.HEADER_LEN_V2 <= len(data):
            header, msg_id = mavlink.HEADER_LEN_V2, int.from_bytes(data[at + 7:at + 10], "little")
            tail = 2 + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if data[at + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        elif marker == mavlink.PROTOCOL_MARKER_V1 and at + mavlink.HEADER_LEN_V1 <= len(data):
            header, msg_id, tail = mavlink.HEADER_LEN_V1, data[at + 5], 2
        else:
            break
        length = data[at + 1]
        end = at + header + length + tail
        if end > len(data):
            break
        offset = TARGET_OFFSETS.get(msg_id)
        # MAVLink 2 cuts a payload's trailing zeros: a target beyond its end is 0
        target = data[at + header + offset] if offset is not None and offset < length else 0
        out.append((data[at:end], target))
        at = end
    return out, len(data) - at


class SharedSocket:
    """One UDP socket for a whole fleet, routing what arrives to each vehicle's :class:`SharedPort` by target."""

    def __init__(self, host: str, bind_port: int = 0):
        self.udp = UdpTransport(host, 0, bind_port)
        self.ports: dict[int, SharedPort] = {}

    @property
    def address(self) -> tuple[str, int]:
        return self.udp.address

    def port(self, sysid: int, gcs_port: int) -> SharedPort:
        """Vehicle ``sysid``'s transport, first sending to the ground station at ``gcs_port``."""
        self.ports[sysid] = port = SharedPort(self, (self.udp.remote[0], gcs_port))
        return port

    def pump(self, counts: Counter[str]) -> None:
        """Read every datagram waiting and queue its frames at their vehicles; errors counted in ``counts``."""
        for data, addr, arrival in self.udp.receive(counts):
            found, left = frames(data)
            if left:
                counts["unroutable"] += 1
            for frame, target in found:
                ports = self.ports.values() if target == 0 else filter(None, [self.ports.get(target)])
                for port in ports:
                    port.queue.append((frame, addr, arrival))

    def close(self) -> None:
        self.udp.close()


class SharedPort:
    """A vehicle's share of a :class:`SharedSocket`: its own queue and ground-station address."""

    def __init__(self, shared: SharedSocket, remote: tuple[str, int]):
        self.shared, self.remote = shared, remote
        self.queue: list[tuple[bytes, object, float]] = []

    @property
    def address(self) -> tuple[str, int]:
        return self.shared.address

    def sendto(self, buf: bytes) -> None:
        self.shared.udp.sock.sendto(buf, self.remote)

    def receive(self, counts: Counter[str]) -> list[tuple[bytes, object, float]]:
        self.shared.pump(counts)
        got, self.queue = self.queue, []
        return got

    def answer(self, sender) -> None:
        self.remote = sender

    def close(self) -> None:
        self.shared.ports = {k: p for k, p in self.shared.ports.items() if p is not self}
        if not self.shared.ports:
            self.shared.close()


class MemoryTransport:
    """A vehicle's end of an in-process hub (``memory:NAME``): everything goes to the station attached there.

    Datagrams are queued as the loop delivers them, stamped with the loop's wall clock.
    """

    def __init__(self, name: str):
        self.hub = wire.hub(name)
        self.address = self.hub.attach_vehicle(self._deliver)
        self._queue: list[tuple[bytes, object, float]] = []

    def _deliver(self, data: bytes, sender) -> None:
        self._queue.append((data, sender, clock.wall()))

    def sendto(self, buf: bytes) -> None:
        self.hub.to_station(buf, self.address)

    def receive(self, counts: Counter[str]) -> list[tuple[bytes, object, float]]:
        got, self._queue = self._queue, []
        return got

    def answer(self, sender) -> None:
        pass  # the hub has one station

    def close(self) -> None:
        self.hub.detach_vehicle(self.address)


class Endpoint:
    """A transport + pymavlink codec for system ``sysid``, component 1."""

    def __init__(self, sysid: int, transport: Transport, faults: LinkFaults, key: bytes | None = None):
        self.transport = transport
        self.faults = faults
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        if key is not None:
            enable_signing(self.mav, key)
        self.counts: Counter[str] = Counter()
        self._outgoing: list[tuple[float, int, bytes]] = []  # delayed by the faults: due, order, frame
        self._datagram = bytearray()  # what goes out at the next flush
        self._messages = 0  # ... as so many messages
        self._incoming: list[tuple[float, int, bytes, tuple, float]] = []  # due, order, data, from, arrival
        self._order = itertools.count()
        self._now = 0.0

    def close(self) -> None:
        self.transport.close()

    # pymavlink calls write() from mav.send(); the fault model sits between it and the datagram
    def write(self, buf: bytes) -> None:
        if not self.faults.active:
            self._queue(buf)
        elif self.faults.lost(self._now):
            self.counts["lost_out"] += 1
        else:
            heapq.heappush(self._outgoing, (self._now + self.faults.delay(), next(self._order), bytes(buf)))

    def send(self, msg, now: float) -> None:
        """Queue ``msg`` for the datagram that :meth:`flush` sends."""
        self._now = now
        self.mav.send(msg)

    def _queue(self, buf: bytes) -> None:
        if len(self._datagram) + len(buf) > DATAGRAM:
            self._send_datagram()
        self._datagram += buf
        self._messages += 1

    def _send_datagram(self) -> None:
        if not self._datagram:
            return
        try:
            self.transport.sendto(bytes(self._datagram))
            self.counts["sent"] += self._messages
        except OSError:
            self.counts["send_errors"] += 1
        self._datagram.clear()
        self._messages = 0

    def receive(self, now: float) -> list:
        """Every valid message that has arrived by ``now`` (after the link's faults)."""
        self._now = now
        for data, addr, arrival in self.transport.receive(self.counts):
            if not self.faults.active:
                self._incoming.append((now, next(self._order), data, addr, arrival))
            elif self.faults.lost(now):
                self.counts["lost_in"] += 1
            else:
                heapq.heappush(self._incoming, (now + self.faults.delay(), next(self._order), data, addr, arrival))
        messages = []
        while self._incoming and self._incoming[0][0] <= now:
            _, _, data, addr, arrival = heapq.heappop(self._incoming)
            for m in self._parse(data, addr):
                m._timestamp = arrival
                messages.append(m)
        return messages

    def flush(self, now: float) -> None:
        """Send what was queued and the delayed messages now due, as one datagram (more where they pass DATAGRAM)."""
        self._now = now
        while self._outgoing and self._outgoing[0][0] <= now:
            self._queue(heapq.heappop(self._outgoing)[2])
        self._send_datagram()

    def _parse(self, data: bytes, addr) -> list:
        mav = self.mav
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        try:
            messages = mav.parse_buffer(data) or []
        except Exception:  # a malformed datagram must never take the vehicle down
            self.counts["corrupt"] += 1
            return []
        if mav.buf_len():
            self.counts["truncated"] += 1
        good = []
        for m in messages:
            kind = m.get_type()
            if kind == "BAD_DATA":
                reason = str(m.reason)
                self.counts["bad_signature" if "signature" in reason else "bad_crc" if "CRC" in reason
                            else "corrupt"] += 1
            elif kind.startswith("UNKNOWN_"):
                self.counts["unknown"] += 1
            else:
                good.append(m)
        if good:
            self.counts["received"] += len(good)
            self.transport.answer(addr)
        return good
