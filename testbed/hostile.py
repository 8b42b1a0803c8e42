"""Hostile datagrams for the station's UDP ports, each kind made from seeded randomness, sent at a set rate.

A kind is what an attacker or a broken network sends, and :data:`KINDS` names the counter the station files it
under (:mod:`gcs.link.connection`'s ``bad`` kinds, and ``spoofed`` on the vehicle whose sysid it claims):

- ``random``: bytes with no MAVLink start marker in them -> ``noise``;
- ``truncated``: a valid frame cut short -> ``truncated``;
- ``bad_crc``: a whole frame checksummed with another message's CRC_EXTRA -> ``bad_crc``;
- ``mutated``: a valid frame with 1-3 bytes of its payload or checksum changed -> ``bad_crc`` (a change the
  16-bit checksum misses, 1 in 65536, is a well-formed message: ``spoofed``, as ``wild``);
- ``replayed``: a frame a vehicle sent, heard from the station's forward, sent again within the station's replay
  window (gcs.link.connection.REPLAY_WINDOW) -> ``replayed``;
- ``wild``: a well-formed LOCAL_POSITION_NED in a vehicle's name with non-finite or far-off values, from the
  fuzzer's own address -> ``spoofed`` (from the vehicle's address, state.py's checks would reject it).

The fuzzer sends from a new source port every :data:`PORT_EVERY` datagrams, so that a flood comes from
thousands of addresses, as a spoofed-source flood does.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import Counter, deque

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

KINDS = {"random": "noise", "truncated": "truncated", "bad_crc": "bad_crc", "mutated": "bad_crc",
         "replayed": "replayed", "wild": "spoofed"}
POOL = 512  # datagrams made beforehand of each kind but replayed
PORT_EVERY = 100  # datagrams sent from one source port before the next
TICK = 0.005  # s between bursts of the sender
GENUINE = 32  # recent frames of the vehicles kept for replaying


def _frames(rng: np.random.Generator, sysids: list[int], n: int) -> list[bytes]:
    """``n`` valid MAVLink 2 frames of kinds PX4 sends, as the vehicles ``sysids``."""
    mavs = [mavlink.MAVLink(None, srcSystem=s, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1) for s in sysids]
    out = []
    for k in range(n):
        mav = mavs[k % len(mavs)]
        x, y, z = rng.uniform(-50, 50, 3)
        msg = (mavlink.MAVLink_local_position_ned_message(k * 20, x, y, z, 1.0, 0.5, 0.0) if k % 3 else
               mavlink.MAVLink_attitude_message(k * 20, *rng.uniform(-0.3, 0.3, 6)) if k % 2 else
               mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                                 mavlink.MAV_STATE_STANDBY, 3))
        out.append(bytes(msg.pack(mav)))
    return out


def _random(rng: np.random.Generator) -> bytes:
    data = rng.integers(0, 256, int(rng.integers(1, 281)), dtype=np.uint8)
    data[(data == mavlink.PROTOCOL_MARKER_V1) | (data == mavlink.PROTOCOL_MARKER_V2)] = 0x55
    return data.tobytes()


def _bad_crc(rng: np.random.Generator, frame: bytes) -> bytes:
    """``frame`` checksummed as if its message id's CRC_EXTRA were another."""
    msg_id = int.from_bytes(frame[7:10], "little")
    extra = (mavlink.mavlink_map[msg_id].crc_extra + int(rng.integers(1, 256))) % 256
    crc = mavlink.x25crc(frame[1:-2])
    crc.accumulate(bytes([extra]))
    return frame[:-2] + crc.crc.to_bytes(2, "little")


def _mutated(rng: np.random.Generator, frame: bytes) -> bytes:
    data = bytearray(frame)
    for at in rng.choice(np.arange(mavlink.HEADER_LEN_V2, len(data)), int(rng.integers(1, 4)), replace=False):
        data[at] ^= int(rng.integers(1, 256))
    return bytes(data)


def _wild(rng: np.random.Generator, mav: mavlink.MAVLink, k: int) -> bytes:
    far = [math.nan, math.inf, 1e6][k % 3]
    return bytes(mavlink.MAVLink_local_position_ned_message(k, far, 0.0, -10.0, 0.0, 0.0, 0.0).pack(mav))


def pools(seed: int, sysids: list[int]) -> dict[str, list[bytes]]:
    """POOL datagrams of each kind but ``replayed``, in the name of the vehicles ``sysids``."""
    rng = np.random.default_rng(seed)
    frames = _frames(rng, sysids, POOL)
    mavs = [mavlink.MAVLink(None, srcSystem=s, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1) for s in sysids]
    return {"random": [_random(rng) for _ in range(POOL)],
            "truncated": [f[:int(rng.integers(1, len(f)))] for f in frames],
            "bad_crc": [_bad_crc(rng, f) for f in frames],
            "mutated": [_mutated(rng, f) for f in frames],
            "wild": [_wild(rng, mavs[k % len(mavs)], k) for k in range(POOL)]}


class Fuzzer:
    """Sends every kind in turn, ``rate`` datagrams a second in all, to the station's ports in turn, from a thread.

    ``ports``: the station's port for each vehicle (by sysid), where a replay of the vehicle's frame goes;
    ``listen``: the UDP port the station forwards its vehicles' frames to (the genuine frames replayed); without
    one, no replays are sent. ``sent`` counts what went, by kind."""

    def __init__(self, ports: dict[int, int], rate: float, seed: int, listen: int | None = None):
        self.vehicle_ports, self.ports, self.rate = ports, sorted(set(ports.values())), rate
        self.pools = pools(seed, sorted(ports))
        self.kinds = [*self.pools, "replayed"] if listen is not None else list(self.pools)
        self.sent: Counter[str] = Counter(dict.fromkeys(self.kinds, 0))
        self.source_ports = 0
        self._genuine: deque[bytes] = deque(maxlen=GENUINE)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._send, daemon=True)]
        if listen is not None:
            self._tap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._tap.bind(("127.0.0.1", listen))
            self._tap.settimeout(0.2)
            self._threads.append(threading.Thread(target=self._hear, daemon=True))

    def start(self) -> Fuzzer:
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join()

    def _hear(self) -> None:
        """Keep the latest frames the station forwards (a datagram holds one or more: the first is kept)."""
        while not self._stop.is_set():
            try:
                data = self._tap.recv(65536)
            except TimeoutError:
                continue
            if data[0] == mavlink.PROTOCOL_MARKER_V2 and len(data) >= data[1] + mavlink.HEADER_LEN_V2 + 2:
                self._genuine.append(data[:data[1] + mavlink.HEADER_LEN_V2 + 2])
        self._tap.close()

    def _send(self) -> None:
        sock, n, start = None, 0, time.monotonic()
        while not self._stop.is_set():
            due = int((time.monotonic() - start) * self.rate)
            while n < due:
                kind = self.kinds[n % len(self.kinds)]
                port = self.ports[n % len(self.ports)]
                if kind == "replayed":
                    data = self._genuine[-1] if self._genuine else None
                    port = None if data is None else self.vehicle_ports.get(data[5])  # the frame's sysid
                else:
                    pool = self.pools[kind]
                    data = pool[(n // len(self.kinds)) % len(pool)]
                if n % PORT_EVERY == 0:
                    if sock is not None:
                        sock.close()
                    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    self.source_ports += 1
                if data is not None and port is not None:
                    sock.sendto(data, ("127.0.0.1", port))
                    self.sent[kind] += 1
                n += 1
            time.sleep(TICK)
        if sock is not None:
            sock.close()


def kernel_drops(ports: list[int]) -> int:
    """Datagrams the kernel dropped at the local UDP ``ports`` for want of buffer (/proc/net/udp), 0 elsewhere."""
    try:
        lines = open("/proc/net/udp").read().splitlines()[1:]  # noqa: SIM115
    except OSError:
        return 0
    wanted = {f"{p:04X}" for p in ports}
    return sum(int(f[-1]) for f in (line.split() for line in lines) if f[1].split(":")[1] in wanted)
