"""One MAVLink 2 connection (UDP in/out, TCP, serial), several vehicles on it told apart by sysid.

URLs as MAVProxy and MAVSDK write them: ``udpin:HOST:PORT`` listens (PX4 sends its API link
to it and we answer each vehicle at the address it sends from), ``udpout:HOST:PORT`` sends
first, ``tcp:HOST:PORT`` connects, ``serial:DEVICE:BAUD`` (or MAVSDK's
``serial:///dev/ttyUSB0:57600``) opens a telemetry radio or a flight controller's USB port
raw, 8N1. A stream link (TCP, serial) that drops or cannot open is retried every
``RECONNECT`` seconds, and it sheds what it cannot send: a radio slower than the stream
must not queue seconds of stale setpoints. Every datagram is parsed on its own with a
parser per peer; what cannot be decoded is counted, never raised. Every message in either
direction goes to the taps (the .tlog recorder) as its wire bytes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import termios
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

# QGroundControl's ids: what PX4 expects of a ground station
GCS_SYSID, GCS_COMPID = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER

Tap = Callable[[bytes, float], None]  # wire bytes, wall time (s)
RECONNECT = 1.0  # s between attempts to (re)open a stream link
# bytes a stream link may hold unsent before it drops new messages: at 57600 baud about 0.5 s of a radio's time
SEND_BACKLOG = 3000
log = logging.getLogger(__name__)


class LinkError(ValueError):
    pass


def parse_url(url: str) -> tuple[str, str, int]:
    """(kind, host or serial device, port or baud rate) of a link URL."""
    kind, _, rest = url.partition(":")
    if kind == "serial":
        device, _, baud = rest.removeprefix("//").rpartition(":")
        if not device.startswith("/") or not baud.isdigit():
            raise LinkError(f"link {url!r}: expected serial:DEVICE:BAUD, e.g. serial:/dev/ttyUSB0:57600")
        if not hasattr(termios, f"B{baud}"):
            raise LinkError(f"link {url!r}: {baud} is not a baud rate this system's serial ports support")
        return kind, device, int(baud)
    try:
        host, port = rest.split(":")
        port = int(port)
    except ValueError:
        raise LinkError(f"link {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT "
                        "or serial:DEVICE:BAUD") from None
    if kind not in ("udpin", "udpout", "tcp") or not 0 < port < 65536:
        raise LinkError(f"link {url!r}: unknown kind {kind!r} or port {port} out of range")
    return kind, host, port


def open_serial(device: str, baud: int) -> int:
    """A non-blocking raw 8N1 file descriptor on ``device`` at ``baud``."""
    fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        attrs = termios.tcgetattr(fd)
        speed = getattr(termios, f"B{baud}")
        attrs[0] = 0  # iflag: no input processing, no software flow control
        attrs[1] = 0  # oflag: no output processing
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # 8 bits, no parity, 1 stop bit, no modem lines
        attrs[3] = 0  # lflag: raw, no echo
        attrs[4] = attrs[5] = speed
        attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 0, 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (termios.error, OSError):
        os.close(fd)
        raise
    return fd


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
        self.shed = 0  # messages a stream link dropped because it could not send them in time
        self.connected = self.kind in ("udpin", "udpout")
        self._encoder = _Encoder()
        self._mav = mavlink.MAVLink(self._encoder, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._parsers: dict = {}
        self._peers: dict[int, tuple] = {}  # sysid -> address it sends from
        self._transport = None
        self._writer: asyncio.StreamWriter | None = None
        self._read_pipe: asyncio.ReadTransport | None = None  # a serial port's reading side
        self._reader_task: asyncio.Task | None = None

    async def open(self) -> Link:
        loop = asyncio.get_running_loop()
        if self.kind == "udpin":
            await loop.create_datagram_endpoint(lambda: self, local_addr=(self.host, self.port))
        elif self.kind == "udpout":
            await loop.create_datagram_endpoint(lambda: self, remote_addr=(self.host, self.port))
        else:
            self._reader_task = asyncio.create_task(self._keep_stream())
        return self

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
        if self._reader_task is not None:
            self._reader_task.cancel()
        self._close_stream()

    def _close_stream(self) -> None:
        for transport in (self._read_pipe, self._writer and self._writer.transport):
            if transport is not None:
                transport.close()
        self._read_pipe = self._writer = None

    async def _keep_stream(self) -> None:
        """Open the TCP or serial stream, read it until it ends, and open it again."""
        warned = False
        while True:
            try:
                reader = await self._open_stream()
            except OSError as exc:
                if not warned:
                    log.warning("link %s: cannot open (%s); retrying every %.0f s", self.url, exc, RECONNECT)
                warned = True
            else:
                self.connected, warned = True, False
                with contextlib.suppress(OSError):
                    await self._read_stream(reader)
                self.connected = False
                self._close_stream()
                self._parsers.pop(None, None)  # a half-received frame from before the break is not to be continued
                log.warning("link %s: closed; reconnecting", self.url)
            await asyncio.sleep(RECONNECT)

    async def _open_stream(self) -> asyncio.StreamReader:
        if self.kind == "tcp":
            reader, self._writer = await asyncio.open_connection(self.host, self.port)
            return reader
        loop = asyncio.get_running_loop()
        fd = open_serial(self.host, self.port)
        reader = asyncio.StreamReader()
        self._read_pipe, _ = await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader),
                                                          os.fdopen(fd, "rb", 0))
        transport, protocol = await loop.connect_write_pipe(asyncio.streams.FlowControlMixin,
                                                            os.fdopen(os.dup(fd), "wb", 0))
        self._writer = asyncio.StreamWriter(transport, protocol, reader, loop)
        return reader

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
        if self.kind in ("tcp", "serial"):
            if self._writer is None or self._writer.transport.get_write_buffer_size() > SEND_BACKLOG:
                self.shed += 1
            else:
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
