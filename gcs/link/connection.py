"""One MAVLink 2 connection (UDP in/out, TCP), several vehicles on it told apart by sysid.

URLs as MAVProxy and MAVSDK write them: ``udpin:HOST:PORT`` listens (PX4 sends its API link
to it and we answer each vehicle at the address it sends from), ``udpout:HOST:PORT`` sends
first, ``tcp:HOST:PORT`` connects. Every datagram is parsed on its own with a parser per
peer; what cannot be decoded is counted, never raised. Every message in either direction
goes to the taps (the .tlog recorder) as its wire bytes.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

GCS_SYSID, GCS_COMPID = 255, 190  # QGroundControl's ids: what PX4 expects a ground station to use

Tap = Callable[[bytes, float], None]  # wire bytes, wall time (s)


class LinkError(ValueError):
    pass


def parse_url(url: str) -> tuple[str, str, int]:
    try:
        kind, host, port = url.split(":")
        port = int(port)
    except ValueError:
        raise LinkError(f"link {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT") from None
    if kind not in ("udpin", "udpout", "tcp") or not 0 < port < 65536:
        raise LinkError(f"link {url!r}: unknown kind {kind!r} or port {port} out of range")
    return kind, host, port


class _Encoder:
    """pymavlink's MAVLink object writes to a file: this one hands the bytes back."""

    def __init__(self):
        self.buf = b""

    def write(self, data: bytes) -> None:
        self.buf = bytes(data)


class Link(asyncio.DatagramProtocol):
    """A connection; ``on_message(link, msg, now)`` gets every decoded message."""

    def __init__(self, url: str, on_message: Callable, taps: list[Tap]):
        self.url = url
        self.kind, self.host, self.port = parse_url(url)
        self.on_message = on_message
        self.taps = taps
        self.corrupt = 0
        self._encoder = _Encoder()
        self._mav = mavlink.MAVLink(self._encoder, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._parsers: dict = {}
        self._peers: dict[int, tuple] = {}  # sysid -> address it sends from
        self._transport = None
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task | None = None

    async def open(self) -> Link:
        loop = asyncio.get_running_loop()
        if self.kind == "udpin":
            await loop.create_datagram_endpoint(lambda: self, local_addr=(self.host, self.port))
        elif self.kind == "udpout":
            await loop.create_datagram_endpoint(lambda: self, remote_addr=(self.host, self.port))
        else:
            reader, self._writer = await asyncio.open_connection(self.host, self.port)
            self._reader_task = asyncio.create_task(self._read_stream(reader))
        return self

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
        if self._writer is not None:
            self._writer.close()
        if self._reader_task is not None:
            self._reader_task.cancel()

    # ------------------------------------------------------------------ receiving
    def connection_made(self, transport) -> None:
        self._transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self._feed(data, addr)

    async def _read_stream(self, reader: asyncio.StreamReader) -> None:
        while data := await reader.read(4096):
            self._feed(data, None)

    def _feed(self, data: bytes, addr) -> None:
        parser = self._parsers.get(addr)
        if parser is None:
            parser = self._parsers[addr] = mavlink.MAVLink(None)
            parser.robust_parsing = True
        try:
            messages = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed frames even when robust
            self.corrupt += 1
            return
        now, wall = time.monotonic(), time.time()
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self.corrupt += 1
                continue
            if addr is not None:
                self._peers[msg.get_srcSystem()] = addr
            for tap in self.taps:
                tap(msg.get_msgbuf(), wall)
            self.on_message(self, msg, now)

    # ------------------------------------------------------------------ sending
    def send(self, sysid: int | None, msg) -> None:
        """Encode ``msg`` and send it to vehicle ``sysid`` (None: to every vehicle heard on this link)."""
        self._mav.send(msg)
        buf = self._encoder.buf
        for tap in self.taps:
            tap(buf, time.time())
        if self._writer is not None:
            self._writer.write(buf)
        elif self.kind == "udpout":
            self._transport.sendto(buf)
        elif self._transport is not None:
            targets = self._peers.values() if sysid is None else [self._peers.get(sysid)]
            for addr in targets:
                if addr is not None:
                    self._transport.sendto(buf, addr)

    @property
    def mav(self):
        """Message constructors (``link.mav.heartbeat_encode(...)``)."""
        return self._mav
