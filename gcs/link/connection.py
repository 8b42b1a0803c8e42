"""MAVLink 2 links of the ground station, one class per transport, made from a URL by :func:`make_link`.

URLs as MAVProxy and MAVSDK write them: ``udpin:HOST:PORT`` listens (PX4 sends its API link
to it and we answer each vehicle at the address it sends from), ``udpout:HOST:PORT`` sends
first, ``tcp:HOST:PORT`` connects, ``serial:DEVICE:BAUD`` (or MAVSDK's
``serial:///dev/ttyUSB0:57600``) opens a telemetry radio or a flight controller's USB port
raw, 8N1, and ``memory:NAME`` attaches to the in-process hub of that name
(:mod:`gcs.core.wire`), which behaves like ``udpin``. A stream link (TCP, serial) that drops
or cannot open is retried every ``RECONNECT`` seconds, and it sheds what it cannot send: a
radio slower than the stream must not queue seconds of stale setpoints.

Every datagram is parsed on its own, by the link's one parser (its buffer emptied first), so that a flood from
any number of source addresses holds no state per address. What cannot be decoded is counted by kind in
``bad`` (:data:`BAD_KINDS`), never raised: ``noise``, bytes outside any frame (no start marker where one must
be); ``truncated``, a datagram that ends inside the frame it starts; ``bad_crc``, a whole frame whose checksum
fails (damaged in flight, or a message id sent with another dialect's CRC_EXTRA); ``malformed``, a frame
pymavlink cannot unpack (a bad length for its id, unknown incompatibility flags); ``replayed``, a frame of a
vehicle's that the link took already (:class:`ReplayWindow`). A frame damaged so that its checksum still
passes is a well-formed message, judged by what it says (:mod:`gcs.link.state`'s checks). A
frame of a message the dialect lacks (PX4 sends several) is counted and handed on with the
sysid, component and sequence number of its header (pymavlink reports it from sysid 0), but
its checksum cannot be checked, so it never tells where a vehicle is.
Every message in either direction goes to the taps (the .tlog recorder) as its wire bytes, and
what a datagram or read brings that passes those checks goes to the relays (:mod:`gcs.link.forward`) as its
frames' bytes, together.
Several vehicles share a link, told apart by sysid.

A replay without signing is caught within :data:`REPLAY_WINDOW` frames of the vehicle's component: a vehicle
numbers its frames 0-255 in turn, so a frame with the sequence number, message id and checksum of one of its
last 128 is a copy, never a new one (a datagram the network duplicated counts too). An older copy cannot be
told from a frame after lost ones by its number; what it says is checked as any message is. With signing every
replay is refused: its timestamp is not newer than its stream's (``bad_signature``, and ``replayed``).

A vehicle's address is pinned when the station first hears it (:meth:`Link.pin`): what it is
sent goes there only, and a message with its sysid from any other address is dropped before
the taps and the station see it, counted on the vehicle and logged as spoofing. Otherwise
whoever sent last as sysid 2 would get vehicle 2's setpoints and commands (a takeover).

A link with a signing key (MAVLink 2 signing, :func:`gcs.core.px4.enable_signing`) signs what
it sends, its timestamps never behind the wall clock, and drops what arrives unsigned or
badly signed (undecodable frames included: their signatures are checked too), counting per
sysid which (``signing_rejects``) and why the last was dropped (``last_rejection``), so that
the station can say why a vehicle is not heard, and how many signed messages it took
(``signing_accepted``). A link without a key notes the sysids that sign (``signed_by``): they
ignore its commands.

A link counts the bytes it receives and sends (``received``, ``sent``: :class:`gcs.link.traffic.ByteRate`,
each datagram or read as it arrives, each message as many times as it is handed to the transport). Its
``capacity`` in bytes per second is what it can carry: the URL's ``?capacity=BYTES_PER_S`` (a SiK
radio: about 1200), else a serial port's baud rate over the 10 bits a byte takes at 8N1, else none (UDP,
TCP and the hub carry what the host can).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import math
import os
import socket
import termios
import time
from collections import Counter
from collections.abc import Callable
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4, wire
from gcs.core.px4 import GCS_COMPID, GCS_SYSID
from gcs.link.traffic import ByteRate

Tap = Callable[[bytes, float], None]  # wire bytes, wall time (s)
Relay = Callable[[bytes, int], None]  # frames' wire bytes, how many frames
RECONNECT = 1.0  # s between attempts to (re)open a stream link
# bytes a stream link may hold unsent before it drops new messages: at 57600 baud about 0.5 s of a radio's time
SEND_BACKLOG = 3000
SPOOF_LOG_PERIOD = 5.0  # s between spoofing warnings for one vehicle: an attacker at 50 Hz must not flood the log
BAD_KINDS = ("noise", "truncated", "bad_crc", "malformed", "replayed")
REPLAY_WINDOW = 128  # frames of a vehicle's component remembered: half the sequence numbers' 256
# bytes a UDP link's socket may queue (the kernel's default is about 200 KiB; it caps this at net.core.rmem_max): about
# a second of a 5000-datagram/s flood spread on four links, so that a stall of the event loop under a flood drops
# none of a vehicle's heartbeats; no deeper, as the station would then read telemetry seconds old
RECEIVE_BUFFER = 1 << 20
MARKERS = (mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1)
log = logging.getLogger(__name__)


class LinkError(ValueError):
    pass


def host_port(url: str, rest: str) -> tuple[str, int]:
    """(HOST, PORT) of ``rest``, a part of link ``url``; raises LinkError naming the link."""
    try:
        host, port = rest.split(":")
        port = int(port)
    except ValueError:
        raise LinkError(f"link {url!r}: expected {url.partition(':')[0]}:HOST:PORT") from None
    if not host or not 0 < port < 65536:
        raise LinkError(f"link {url!r}: port {port} out of range")
    return host, port


def split_options(url: str) -> tuple[str, float | None]:
    """``url`` without its ``?capacity=BYTES_PER_S``, and that capacity (None where it has none)."""
    base, _, query = url.partition("?")
    if not query:
        return base, None
    name, _, value = query.partition("=")
    if name != "capacity":
        raise LinkError(f"link {url!r}: unknown option {name!r} (known: capacity)")
    try:
        capacity = float(value)
    except ValueError:
        capacity = math.nan
    if not math.isfinite(capacity) or capacity <= 0:
        raise LinkError(f"link {url!r}: capacity {value!r} is not a positive number of bytes per second")
    return base, capacity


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


def _address(peer) -> str:
    """A peer as a log line or the API shows it: HOST:PORT, a hub's NAME:N, or 'the stream'."""
    return "the stream" if peer is None else ":".join(map(str, peer))


def _signed(frame: bytes) -> bool:
    """Whether a frame carries a MAVLink 2 signature."""
    return frame[0] == mavlink.PROTOCOL_MARKER_V2 and bool(frame[2] & mavlink.MAVLINK_IFLAG_SIGNED)


def _rejection(frame: bytes, parser: mavlink.MAVLink) -> str:
    """Why ``parser``, which has a key, dropped ``frame``, in plain words. pymavlink says only "Invalid
    signature": a signature that matches the key means its timestamp was refused, either not newer than the
    last of its stream (a replay) or, for a new stream, more than a minute behind the link's clock."""
    if not _signed(frame):
        return "unsigned"
    signing = parser.signing
    if hashlib.sha256(signing.secret_key + frame[:-6]).digest()[:6] != frame[-6:]:
        return "bad signature"
    header = _frame_header(frame)
    if (frame[-13], header.srcSystem, header.srcComponent) in signing.stream_timestamps:
        return "replayed timestamp"
    return "timestamp over a minute old"


def _frame_header(frame: bytes) -> mavlink.MAVLink_header:
    """The header of a MAVLink 1 or 2 frame, read from its bytes."""
    if frame[0] == mavlink.PROTOCOL_MARKER_V1:
        length, seq, sysid, compid, msg_id = frame[1:6]
        return mavlink.MAVLink_header(msg_id, 0, 0, length, seq, sysid, compid)
    length, incompat, compat, seq, sysid, compid = frame[1:7]
    return mavlink.MAVLink_header(int.from_bytes(frame[7:10], "little"), incompat, compat, length, seq, sysid, compid)


def bad_kind(msg: mavlink.MAVLink_bad_data) -> str:
    """Which of :data:`BAD_KINDS` pymavlink's BAD_DATA is (a bad signature is the signing's to count)."""
    if msg.reason == "Bad prefix":
        return "noise"
    if msg.reason.startswith("invalid MAVLink CRC"):
        return "bad_crc"
    return "malformed"


def first_frame(data: bytes) -> int:
    """Where the first byte that may start a frame is in ``data`` (-1: none). pymavlink looks byte by byte in
    Python; this is bytes.find's speed, so that a flood of noise costs little to count."""
    found = [k for k in (data.find(m) for m in MARKERS) if k >= 0]
    return min(found, default=-1)


def empty(parser: mavlink.MAVLink) -> None:
    """Drop what ``parser`` holds of a frame not yet whole."""
    parser.buf, parser.buf_index, parser.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2


def decode(parser: mavlink.MAVLink, data: bytes, datagram: bool) -> list | None:
    """The messages ``parser`` finds in ``data``, BAD_DATA among them; None where pymavlink raised on a malformed
    frame (it does on some even when robust). A ``datagram`` is whole: what a bad one left half-parsed is dropped
    first, so that it cannot swallow this one."""
    if datagram:
        empty(parser)
    try:
        return parser.parse_buffer(data) or []
    except Exception:  # pymavlink's own errors and the struct and index errors of its decoders
        return None


class ReplayWindow:
    """The last REPLAY_WINDOW frames of each component of one vehicle, as (sequence number, message id, checksum)."""

    def __init__(self):
        self._seen: dict[int, dict[tuple, None]] = {}  # component -> its frames, oldest first

    def seen(self, msg) -> bool:
        """Whether ``msg`` is a copy of a frame remembered."""
        frames = self._seen.get(msg.get_srcComponent())
        return frames is not None and (msg.get_seq(), msg.get_msgId(), msg.get_crc()) in frames

    def add(self, msg) -> None:
        frames = self._seen.setdefault(msg.get_srcComponent(), {})
        frames[msg.get_seq(), msg.get_msgId(), msg.get_crc()] = None
        if len(frames) > REPLAY_WINDOW:
            del frames[next(iter(frames))]


class _Encoder:
    """pymavlink's MAVLink object writes to a file: this one hands the bytes back."""

    def __init__(self):
        self.buf = b""

    def write(self, data: bytes) -> None:
        self.buf = bytes(data)


class Link:
    """A connection; ``on_message(link, msg, now, peer)`` gets every decoded message not dropped as spoofed.

    A transport is a subclass with a ``scheme`` (its key in :data:`LINKS`), :meth:`parse`
    (the part of the URL after the scheme, checked, into ``address``), :meth:`open`,
    :meth:`close` and :meth:`_transmit`; it feeds what it receives to :meth:`_feed` with the
    peer it came from (None on a stream, which has one).
    """

    scheme: ClassVar[str]

    def __init__(self, url: str, on_message: Callable, taps: list[Tap], key: bytes | None = None):
        self.url = url
        base, capacity = split_options(url)
        self.address = self.parse(url, base.partition(":")[2])
        self.capacity = capacity if capacity is not None else self.carries()  # bytes/s; None: no limit known
        self.received, self.sent = ByteRate(), ByteRate()
        self.on_message = on_message
        self.taps = taps
        self.relays: list[Relay] = []
        self.key = key
        self.key_id = None if key is None else px4.key_id(key)
        self.bad: Counter[str] = Counter(dict.fromkeys(BAD_KINDS, 0))  # what could not be taken, by kind
        self.unknown = 0  # frames of messages this dialect lacks (their checksums unchecked)
        self.signing_rejects: dict[int, Counter[str]] = {}  # sysid -> messages dropped: unsigned, bad_signature
        self.last_rejection: dict[int, tuple[str, float]] = {}  # sysid -> why its last was dropped, wall time
        self.signing_accepted: Counter[int] = Counter()  # sysid -> signed messages its key verified
        self.signed_by: set[int] = set()  # sysids whose messages are signed, heard without a key
        self.connected = True
        self._encoder = _Encoder()
        self._mav = mavlink.MAVLink(self._encoder, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        if key is not None:
            px4.enable_signing(self._mav, key)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        if key is not None:
            px4.enable_signing(self._parser, key)
        self._peers: dict[int, object] = {}  # sysid -> the peer it was pinned to
        self._replays: dict[int, ReplayWindow] = {}  # sysid pinned here -> the frames taken from it
        self._elsewhere: dict[int, str] = {}  # sysid -> the other link it was pinned on
        self._quality: dict[int, object] = {}  # sysid -> the LinkQuality its rejected messages are counted in
        self._spoof_logged: dict[int, float] = {}  # sysid -> when its last spoofing warning was logged

    @property
    def corrupt(self) -> int:
        """Datagrams and frames that could not be decoded: every bad kind but replays."""
        return self.bad.total() - self.bad["replayed"]

    @staticmethod
    def parse(url: str, rest: str) -> tuple:
        raise NotImplementedError

    async def open(self) -> Link:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _transmit(self, buf: bytes, sysid: int | None) -> int:
        """Hand ``buf`` to the transport; how many copies went (one a peer, 0 where it could not go)."""
        raise NotImplementedError

    def carries(self) -> float | None:
        """Bytes per second the transport itself can carry (None: no limit known)."""
        return None

    def pin(self, sysid: int, peer, quality) -> None:
        """From now on ``sysid`` is only heard from, and only sent to, ``peer``; ``quality`` (a
        :class:`~gcs.link.state.LinkQuality`) counts what arrives as ``sysid`` from elsewhere."""
        self._peers[sysid], self._quality[sysid] = peer, quality
        self._replays[sysid] = ReplayWindow()

    def pin_elsewhere(self, sysid: int, url: str, quality) -> None:
        """``sysid`` is pinned on link ``url``: whatever comes as ``sysid`` here is spoofed."""
        self._elsewhere[sysid], self._quality[sysid] = url, quality

    def _spoofed(self, sysid: int, peer, msg, now: float) -> bool:
        """Whether ``msg`` claims a pinned sysid from another peer; such a message is counted and logged."""
        if sysid in self._elsewhere:
            pinned = f"link {self._elsewhere[sysid]}"
        else:
            pinned = self._peers.get(sysid, peer)
            if pinned == peer:
                return False
            pinned = _address(pinned)
        q = self._quality[sysid]
        q.spoofed += 1
        q.spoofed_from = _address(peer)
        if now - self._spoof_logged.get(sysid, -SPOOF_LOG_PERIOD) >= SPOOF_LOG_PERIOD:
            self._spoof_logged[sysid] = now
            log.warning("spoofing alert: link %s: %s as vehicle %d from %s, which is pinned to %s; dropped "
                        "(%d so far)", self.url, msg.get_type(), sysid, _address(peer), pinned, q.spoofed)
        return True

    def _feed(self, data: bytes, peer) -> None:
        self.received.add(len(data), clock.now())
        parser, datagram = self._parser, peer is not None  # a stream has no peer
        start = first_frame(data) if datagram else 0
        if start < 0:
            self.bad["noise"] += 1
            return
        messages = decode(parser, data[start:] if start else data, datagram)
        if messages is None:
            self.bad["malformed"] += 1
            return
        if datagram and parser.buf_len():
            self.bad["truncated"] += 1
        now, wall = clock.now(), clock.wall()
        accepted, noise = [], start > 0
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                if self.key is not None and msg.reason == "Invalid signature":
                    self._signing_rejected(bytes(msg.data), parser, wall)
                    continue
                kind = bad_kind(msg)
                if kind == "noise" and datagram:  # pymavlink reports noise in runs between frames: once a datagram
                    noise = True
                else:
                    self.bad[kind] += 1
                continue
            signed = _signed(msg.get_msgbuf())
            if isinstance(msg, mavlink.MAVLink_unknown):  # no checksum to check: it never says where a vehicle is
                self.unknown += 1
                msg._header = _frame_header(msg.get_msgbuf())  # pymavlink leaves it all 0: "from sysid 0"
                if self.key is not None and (not signed or not parser.check_signature(
                        bytearray(msg.get_msgbuf()), msg.get_srcSystem(), msg.get_srcComponent())):
                    self._signing_rejected(msg.get_msgbuf(), parser, wall)  # pymavlink checks none on these
                    continue
            elif self.key is None and signed:
                self.signed_by.add(msg.get_srcSystem())
            if signed and self.key is not None:
                self.signing_accepted[msg.get_srcSystem()] += 1
            replays = self._replays.get(msg.get_srcSystem())
            if replays is not None and replays.seen(msg):
                self.bad["replayed"] += 1
                continue
            if self._spoofed(msg.get_srcSystem(), peer, msg, now):
                continue
            if replays is not None:
                replays.add(msg)
            for tap in self.taps:
                tap(msg.get_msgbuf(), wall)
            accepted.append(msg.get_msgbuf())
            msg._timestamp = wall  # pymavlink's receive-time attribute, as a .tlog reader sets it
            self.on_message(self, msg, now, peer)
        self.bad["noise"] += noise
        if self.relays and accepted:
            data = b"".join(accepted)
            for relay in self.relays:
                relay(data, len(accepted))

    def _signing_rejected(self, frame: bytes, parser: mavlink.MAVLink, wall: float) -> None:
        """Count, note why (and log, the first time per sysid and kind) a frame dropped as unsigned or badly signed."""
        sysid = _frame_header(frame).srcSystem
        kind = "bad_signature" if _signed(frame) else "unsigned"
        counts = self.signing_rejects.setdefault(sysid, Counter())
        counts[kind] += 1
        reason = self.last_rejection[sysid] = _rejection(frame, parser), wall
        if reason[0] == "replayed timestamp":
            self.bad["replayed"] += 1
        quality = self._quality.get(sysid)
        if quality is not None:
            setattr(quality, kind, getattr(quality, kind) + 1)
        if counts[kind] == 1:
            log.warning("link %s: dropped a%s message as sysid %d: %s", self.url,
                        "n unsigned" if kind == "unsigned" else " badly signed", sysid,
                        "the link has a signing key" if kind == "unsigned" else "its signature does not match the "
                        "link's key (or replays an old timestamp)")

    def signing(self, sysid: int) -> dict:
        """What the operator sees of this link's signing for ``sysid``: whether the link signs, its key's id
        (:func:`gcs.core.px4.key_id`, never the key), the signed messages taken and those dropped, the last drop."""
        last, rejects = self.last_rejection.get(sysid), self.signing_rejects.get(sysid, Counter())
        return {"signed": self.key is not None, "key_id": self.key_id,
                "accepted": self.signing_accepted[sysid], "rejected": rejects.total(),
                "last_rejection": None if last is None else {"reason": last[0], "at": round(last[1], 3)}}

    def _targets(self, sysid: int | None) -> list:
        """The peers a message for ``sysid`` goes to (None: every vehicle pinned on this link)."""
        if sysid is None:
            return list(dict.fromkeys(self._peers.values()))  # once each: vehicles may share a peer
        peer = self._peers.get(sysid)
        return [] if peer is None else [peer]

    def send(self, sysid: int | None, msg) -> None:
        """Encode ``msg`` and send it to vehicle ``sysid`` (None: to every vehicle heard on this link)."""
        if self.key is not None:  # a peer takes a new stream only within a minute of its own clock (a vehicle rebooted)
            signing = self._mav.signing
            signing.timestamp = max(signing.timestamp, px4.signing_timestamp(time.time()))
        self._mav.send(msg)
        self.send_frame(sysid, self._encoder.buf)

    def send_frame(self, sysid: int | None, buf: bytes) -> bool:
        """Send ``buf``, whole MAVLink frames as they are, to vehicle ``sysid`` (None: to every vehicle heard on this
        link); whether any copy went."""
        wall = clock.wall()
        for tap in self.taps:
            tap(buf, wall)
        copies = self._transmit(buf, sysid)
        self.sent.add(len(buf) * copies, clock.now())
        return copies > 0

    @property
    def mav(self):
        """Message constructors (``link.mav.heartbeat_encode(...)``)."""
        return self._mav


class _DatagramLink(Link, asyncio.DatagramProtocol):
    def __init__(self, url: str, on_message: Callable, taps: list[Tap], key: bytes | None = None):
        super().__init__(url, on_message, taps, key)
        self._transport: asyncio.DatagramTransport | None = None

    parse = staticmethod(host_port)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    def connection_made(self, transport) -> None:
        self._transport = transport
        transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)

    def datagram_received(self, data: bytes, addr) -> None:
        self._feed(data, addr)


class UdpInLink(_DatagramLink):
    """Listens; answers each vehicle at the address it sends from."""

    scheme = "udpin"

    async def open(self) -> Link:
        await asyncio.get_running_loop().create_datagram_endpoint(lambda: self, local_addr=self.address)
        return self

    def _transmit(self, buf: bytes, sysid: int | None) -> int:
        if self._transport is None:
            return 0
        targets = self._targets(sysid)
        for addr in targets:
            self._transport.sendto(buf, addr)
        return len(targets)


class UdpOutLink(_DatagramLink):
    """Sends first, to one address, whatever the sysid."""

    scheme = "udpout"

    async def open(self) -> Link:
        await asyncio.get_running_loop().create_datagram_endpoint(lambda: self, remote_addr=self.address)
        return self

    def _transmit(self, buf: bytes, sysid: int | None) -> int:
        if self._transport is None:
            return 0
        self._transport.sendto(buf)
        return 1


class _StreamLink(Link):
    """One byte stream to every vehicle behind it, reopened when it breaks; sheds what it cannot send."""

    def __init__(self, url: str, on_message: Callable, taps: list[Tap], key: bytes | None = None):
        super().__init__(url, on_message, taps, key)
        self.connected = False
        self.shed = 0  # messages dropped because they could not be sent in time
        self._writer: asyncio.StreamWriter | None = None
        self._read_pipe: asyncio.ReadTransport | None = None  # a serial port's reading side
        self._reader_task: asyncio.Task | None = None

    async def open(self) -> Link:
        self._reader_task = asyncio.create_task(self._keep_stream())
        return self

    def close(self) -> None:
        if self._reader_task is not None:
            self._reader_task.cancel()
        self._close_stream()

    def _close_stream(self) -> None:
        for transport in (self._read_pipe, self._writer and self._writer.transport):
            if transport is not None:
                transport.close()
        self._read_pipe = self._writer = None

    async def _open_stream(self) -> asyncio.StreamReader:
        raise NotImplementedError

    async def _keep_stream(self) -> None:
        """Open the stream, read it until it ends, and open it again."""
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
                    while data := await reader.read(4096):
                        self._feed(data, None)
                self.connected = False
                self._close_stream()
                empty(self._parser)  # a half-received frame from before the break is not to be continued
                log.warning("link %s: closed; reconnecting", self.url)
            await asyncio.sleep(RECONNECT)

    def _transmit(self, buf: bytes, sysid: int | None) -> int:
        if self._writer is None or self._writer.transport.get_write_buffer_size() > SEND_BACKLOG:
            self.shed += 1
            return 0
        self._writer.write(buf)
        return 1


class TcpLink(_StreamLink):
    scheme = "tcp"
    parse = staticmethod(host_port)

    async def _open_stream(self) -> asyncio.StreamReader:
        reader, self._writer = await asyncio.open_connection(*self.address)
        return reader


class SerialLink(_StreamLink):
    scheme = "serial"

    @staticmethod
    def parse(url: str, rest: str) -> tuple[str, int]:
        device, _, baud = rest.removeprefix("//").rpartition(":")
        if not device.startswith("/") or not baud.isdigit():
            raise LinkError(f"link {url!r}: expected serial:DEVICE:BAUD, e.g. serial:/dev/ttyUSB0:57600")
        if not hasattr(termios, f"B{baud}"):
            raise LinkError(f"link {url!r}: {baud} is not a baud rate this system's serial ports support")
        return device, int(baud)

    def carries(self) -> float:
        return self.address[1] / 10  # 8N1: a start bit, 8 data bits and a stop bit a byte

    async def _open_stream(self) -> asyncio.StreamReader:
        loop = asyncio.get_running_loop()
        fd = open_serial(*self.address)
        reader = asyncio.StreamReader()
        self._read_pipe, _ = await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader),
                                                          os.fdopen(fd, "rb", 0))
        transport, protocol = await loop.connect_write_pipe(asyncio.streams.FlowControlMixin,
                                                            os.fdopen(os.dup(fd), "wb", 0))
        self._writer = asyncio.StreamWriter(transport, protocol, reader, loop)
        return reader


class MemoryLink(Link):
    """The station's end of an in-process hub: answers each vehicle at its hub address, broadcasts to all."""

    scheme = "memory"

    def __init__(self, url: str, on_message: Callable, taps: list[Tap], key: bytes | None = None):
        super().__init__(url, on_message, taps, key)
        self._hub: wire.MemoryHub | None = None

    @staticmethod
    def parse(url: str, rest: str) -> tuple[str]:
        if not rest or ":" in rest:
            raise LinkError(f"link {url!r}: expected memory:NAME, a name without colons")
        return (rest,)

    async def open(self) -> Link:
        self._hub = wire.hub(self.address[0])
        self._hub.attach_station(self._feed)
        return self

    def close(self) -> None:
        if self._hub is not None:
            self._hub.detach_station()
            self._hub = None

    def _transmit(self, buf: bytes, sysid: int | None) -> int:
        if self._hub is None:
            return 0
        targets = self._targets(sysid)
        for peer in targets:  # a broadcast too goes to the pinned vehicles only, as on UDP
            self._hub.to_vehicles(buf, peer)
        return len(targets)


LINKS: dict[str, type[Link]] = {c.scheme: c for c in (UdpInLink, UdpOutLink, TcpLink, SerialLink, MemoryLink)}


def parse_url(url: str) -> tuple[str, tuple]:
    """(scheme, address) of a link URL; raises LinkError naming what is wrong."""
    scheme, _, rest = split_options(url)[0].partition(":")
    cls = LINKS.get(scheme)
    if cls is None:
        raise LinkError(f"link {url!r}: unknown kind {scheme!r} (known: {', '.join(LINKS)})")
    return scheme, cls.parse(url, rest)


def make_link(url: str, on_message: Callable, taps: list[Tap], key: bytes | None = None) -> Link:
    """The link for ``url``, not yet open; ``key``: MAVLink 2 signing's."""
    return LINKS[parse_url(url)[0]](url, on_message, taps, key)
