import numpy as np
import pytest

from gcs.core.formation import load_formation
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from tests.console_rig import browser  # noqa: F401  (the browser tests' fixture)
from tests.px4 import px4_fleet  # noqa: F401  (the PX4 SITL tier's fixture)


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    """Compile the kernels once, before any test: in the controller, not in each xdist worker (which then all
    load what it wrote), and outside every test's timeout."""
    if not hasattr(session.config, "workerinput"):
        from gcs.planning.warmup import compile_kernels

        compile_kernels()


@pytest.fixture(scope="session")
def types():
    return load_vehicle_types()


@pytest.fixture(scope="session")
def mixed(types):
    """Both paper types, alternating, as the paper's formation has them."""
    return [types["quad_a"], types["quad_b"], types["quad_a"], types["quad_b"]]


@pytest.fixture(scope="session")
def paper_formation():
    return load_formation(PAPER_SCENARIO)


def hold(points: np.ndarray, steps: int) -> np.ndarray:
    """(steps, N, 3) references that stay at ``points`` (N, 3)."""
    return np.repeat(np.asarray(points, dtype=np.float64)[None], steps, axis=0)


# ---------------------------------------------------------------- sim_bridge: a MAVLink ground station for tests
import contextlib  # noqa: E402
import itertools  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import socket  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.core.px4 import StatustextJoiner, signing_timestamp  # noqa: E402
from sim_bridge.endpoint import RECEIVE_BUFFER  # noqa: E402

# a per-process range, clear of PX4's 14540-14550 and below Linux's ephemeral ports (32768-60999), which any TCP
# client may be given: an API test once found its port taken by one (CI, 2026-12-22)
_ports = itertools.count(20000 + 120 * (os.getpid() % 100))


def until(ready, timeout: float, failure: str):
    """``ready()``'s first true value, polled on the wall clock; fails saying what did not happen in time."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = ready()
        if value:
            return value
        time.sleep(0.25)
    raise AssertionError(f"{failure} within {timeout} s")


def free_port_block(size: int = 8) -> int:
    """First of ``size`` consecutive ports no one here holds, for UDP and TCP (tests never use 14540-14550)."""
    while True:
        base = next(_ports)
        for _ in range(size - 1):
            next(_ports)
        socks = []
        try:
            for p in range(base, base + size):
                for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    s = socket.socket(socket.AF_INET, kind)
                    socks.append(s)
                    s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()


class _Station:
    """What both test ground stations share: pymavlink's codec (signed with ``key``), a log of every message with
    the time it arrived on the subclass's clock, and the messages they send; ``_to(peer, data)`` delivers."""

    def __init__(self, sysid: int, key: bytes | None):
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp(time.time())
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.peers: dict[int, tuple] = {}  # sysid -> the vehicle's address
        self.log: list[tuple[float, object]] = []
        self._target: int | None = None

    def write(self, buf: bytes) -> None:  # pymavlink's file: to the vehicle being addressed
        self._to(self.peers[self._target], buf)

    def raw(self, sysid: int, data: bytes) -> None:
        self._to(self.peers[sysid], data)

    def send(self, sysid: int, msg) -> None:
        self._target = sysid
        self.mav.send(msg)

    def _record(self, data: bytes, addr, at: float) -> None:
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                self.peers.setdefault(m.get_srcSystem(), addr)
                self.log.append((at, m))

    def every(self, kind: str, sysid: int | None = None, since: float = 0.0) -> list:
        return [m for t, m in list(self.log) if t >= since and m.get_type() == kind
                and (sysid is None or m.get_srcSystem() == sysid)]

    def statustexts(self, sysid: int, since: float = 0.0) -> list[str]:
        """Texts in the order they were completed, MAVLink 2 chunks joined (gcs.core.px4.StatustextJoiner)."""
        joiner = StatustextJoiner()
        texts = [t for m in self.every("STATUSTEXT", sysid, since)
                 for _, t in joiner.add(m.text, m.id, m.chunk_seq, 0.0)]
        return texts + [t for _, t in joiner.flush()]

    def _command(self, sysid: int, command: int, params) -> None:
        """COMMAND_LONG with unused params NaN (as MAVSDK sends to PX4)."""
        p = list(params) + [math.nan] * (7 - len(params))
        self.send(sysid, self.mav.command_long_encode(sysid, 1, command, 0, *p))

    def _heartbeat(self):
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def _setpoint(self, sysid: int, s: dict) -> None:
        self.send(sysid, self.mav.set_position_target_local_ned_encode(
            0, s.get("target", sysid), 1, s.get("frame", 1), s["mask"], *s.get("pos", (0, 0, 0)),
            *s.get("vel", (0, 0, 0)), *s.get("acc", (0, 0, 0)), s.get("yaw", 0.0), 0.0))


class GroundStation(_Station):
    """A pymavlink ground station on one UDP port: records every message with its arrival time (monotonic)."""

    def __init__(self, port: int, sysid: int = 255, key: bytes | None = None):
        super().__init__(sysid, key)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._receive, daemon=True)]
        self._threads[0].start()

    def _to(self, peer, data: bytes) -> None:
        self.sock.sendto(data, peer)

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self._record(data, addr, time.monotonic())

    def wait(self, kind: str, sysid: int | None = None, timeout: float = 10.0, since: float = 0.0,
             where=lambda m: True):
        """The first message of ``kind`` (from ``sysid``) arrived after ``since`` that satisfies ``where``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.every(kind, sysid, since):
                if where(m):
                    return m
            time.sleep(0.01)
        raise AssertionError(f"no {kind} from {sysid} within {timeout} s")

    def command(self, sysid: int, command: int, *params: float, timeout: float = 5.0):
        """COMMAND_LONG (see _Station); return its COMMAND_ACK."""
        since = time.monotonic()
        self._command(sysid, command, params)
        return self.wait("COMMAND_ACK", sysid, timeout, since, lambda m: m.command == command)

    def start_heartbeat(self, sysid: int, rate: float = 1.0) -> threading.Event:
        """GCS heartbeats to ``sysid`` until the event is set."""
        stop, beat = threading.Event(), self._heartbeat()
        self._loop(rate, lambda: stop.is_set() or self.send(sysid, beat))
        return stop

    def stream_setpoints(self, sysid: int, setpoint: dict, rate: float = 20.0) -> threading.Event:
        """Send ``setpoint`` (mutable: change it to move the vehicle) at ``rate`` until the event is set."""
        stop = threading.Event()
        self._loop(rate, lambda: stop.is_set() or self._setpoint(sysid, setpoint))
        return stop

    def _loop(self, rate: float, fn) -> None:
        def loop():
            while not self._stop.wait(1.0 / rate):
                fn()
        t = threading.Thread(target=loop, daemon=True)
        t.start()
        self._threads.append(t)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join()
        self.sock.close()


def start_fleet(vehicles: int = 1, speed: float = 1.0, types=("quad_a", "quad_b"), spawns=None, scenario=None,
                vehicle_faults=None, **config):
    """A fleet of ``vehicles`` (sysids 1..n, 3 m apart unless ``spawns``, pre-arm passed at once) on a thread,
    every vehicle sending to one free port (as to one MAVSDK instance); returns (runner, that port).
    ``vehicle_faults``: per-vehicle fault overrides, by sysid."""
    from sim_bridge.fleet import FleetConfig, SimFleet
    from sim_bridge.run import Runner

    port = free_port_block(1)
    spawns = spawns or [[3.0 * k, 0.0, 0.0] for k in range(vehicles)]
    spec = [{"sysid": k + 1, "type": types[k % len(types)], "spawn": spawns[k], "gcs_port": port}
            | ({"faults": vehicle_faults[k + 1]} if vehicle_faults and k + 1 in vehicle_faults else {})
            for k in range(vehicles)]
    cfg = FleetConfig.model_validate({"name": "test", "prearm_delay": 0.0, "vehicles": spec} | config)
    return Runner(SimFleet(cfg, scenario), speed).start(), port


@pytest.fixture
def sim():
    """Factory: ``sim(vehicles, speed, key=None, **fleet fields)`` -> (fleet, ground station); stops every
    fleet and closes every socket afterwards."""
    made = []

    def make(vehicles: int = 1, speed: float = 1.0, key: bytes | None = None, **config):
        runner, port = start_fleet(vehicles, speed, **config)
        gs = GroundStation(port, key=key)
        made.append((runner, gs))
        for k in range(vehicles):
            gs.wait("HEARTBEAT", k + 1, timeout=60)  # the first run compiles the vehicle kernels (about 25 s)
        return runner.fleet, gs

    yield make
    for runner, gs in made:
        try:
            runner.stop()
        finally:
            runner.fleet.close()
            gs.close()


class StreamRelay:
    """A telemetry radio or serial bridge: the fleet's UDP datagrams onto one byte stream and back.

    ``kind`` "tcp": a TCP server the ground station connects to (``url``); "serial": a pseudo-terminal
    whose device the ground station opens as a serial port. What comes down the stream is cut into
    MAVLink frames and sent to every vehicle heard, as a radio broadcasts; each vehicle takes its own.
    ``drop()`` breaks the stream once (a radio that browns out), to see the ground station reconnect.
    """

    def __init__(self, kind: str, udp_port: int):
        import pty
        import termios
        import tty

        self.kind = kind
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # the default buffer holds ~200 small datagrams, a second of two vehicles' telemetry: a relay thread that waits
        # that long for the GIL (the station's loop is in this process) on a loaded machine lost one in a run
        self.udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        self.udp.bind(("127.0.0.1", udp_port))
        self.vehicles: set[tuple] = set()
        self.bytes_down = self.bytes_up = 0
        self._stop = threading.Event()
        self._drop = threading.Event()
        if kind == "tcp":
            self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.server.bind(("127.0.0.1", 0))
            self.server.listen(1)
            self.url = f"tcp:127.0.0.1:{self.server.getsockname()[1]}"
        else:
            self.master, slave = pty.openpty()
            tty.setraw(self.master, termios.TCSANOW)
            os.set_blocking(self.master, False)  # a full pty buffer drops datagrams, as a radio's does
            self.url = f"serial:{os.ttyname(slave)}:921600"
            self._slave = slave  # held open so the pty stays up while the ground station reopens it
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def drop(self) -> None:
        self._drop.set()

    def _run(self) -> None:
        import select

        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            stream = self._connect()
            if stream is None:
                continue
            while not self._stop.is_set() and not self._drop.is_set():
                ready, _, _ = select.select([self.udp, stream], [], [], 0.05)
                if self.udp in ready:
                    data, addr = self.udp.recvfrom(65535)
                    self.vehicles.add(addr)
                    if not self._write(stream, data):
                        break  # the ground station closed its end
                    self.bytes_up += len(data)
                if stream in ready:
                    data = self._read(stream)
                    if not data:
                        break
                    self.bytes_down += len(data)
                    for msg in parser.parse_buffer(data) or []:
                        if msg.get_type() != "BAD_DATA":
                            for addr in self.vehicles:
                                self.udp.sendto(msg.get_msgbuf(), addr)
            if self.kind == "tcp":
                stream.close()
            self._drop.clear()

    def _connect(self):
        if self.kind == "serial":
            return self.master
        self.server.settimeout(0.2)
        try:
            conn, _ = self.server.accept()
        except TimeoutError:
            return None
        conn.settimeout(None)
        return conn

    def _write(self, stream, data: bytes) -> bool:
        """Forward to the stream; False when its other end has gone."""
        if self.kind == "serial":
            with contextlib.suppress(BlockingIOError):
                os.write(stream, data)
            return True
        try:
            stream.sendall(data)
        except OSError:
            return False
        return True

    def _read(self, stream) -> bytes:
        try:
            return stream.recv(65535) if self.kind == "tcp" else os.read(stream, 65535)
        except OSError:
            return b""

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.udp.close()
        if self.kind == "tcp":
            self.server.close()
        else:
            os.close(self.master)
            os.close(self._slave)


# ---------------------------------------------------------------- sim_bridge over in-memory MAVLink, on virtual time
import asyncio  # noqa: E402

from gcs.core import clock, wire  # noqa: E402

_memory_hubs = itertools.count()


async def on_clock_until(condition, timeout: float, step: float = 0.05) -> float:
    """Seconds of the running loop's clock (virtual or wall) until ``condition()`` holds; fails after ``timeout``,
    naming the condition by its docstring."""
    start = clock.now()
    while not condition():
        if clock.now() - start > timeout:
            raise AssertionError(f"{condition.__doc__ or 'condition'} not within {timeout} s")
        await asyncio.sleep(step)
    return clock.now() - start


class MemoryStation(_Station):
    """A pymavlink ground station on an in-memory hub, on virtual time: records every message with the
    loop time it arrived (:func:`gcs.core.clock.now`, the fleet's simulated time)."""

    def __init__(self, name: str, sysid: int = 255, key: bytes | None = None):
        super().__init__(sysid, key)
        self.hub = wire.hub(name)
        self.hub.attach_station(lambda data, addr: self._record(data, addr, clock.now()))
        self._tasks: list[asyncio.Task] = []

    def _to(self, peer, data: bytes) -> None:
        self.hub.to_vehicles(data, peer)

    async def wait(self, kind: str, sysid: int | None = None, timeout: float = 10.0, since: float = 0.0,
                   where=lambda m: True):
        """The first message of ``kind`` (from ``sysid``) arrived after ``since`` that satisfies ``where``."""
        deadline = clock.now() + timeout
        while clock.now() < deadline:
            for m in self.every(kind, sysid, since):
                if where(m):
                    return m
            await asyncio.sleep(0.01)
        raise AssertionError(f"no {kind} from {sysid} within {timeout} s")

    async def command(self, sysid: int, command: int, *params: float, timeout: float = 5.0):
        """COMMAND_LONG (see _Station); return its COMMAND_ACK."""
        since = clock.now()
        self._command(sysid, command, params)
        return await self.wait("COMMAND_ACK", sysid, timeout, since, lambda m: m.command == command)

    def start_heartbeat(self, sysid: int, rate: float = 1.0) -> asyncio.Task:
        """GCS heartbeats to ``sysid`` until the task is cancelled."""
        beat = self._heartbeat()
        return self._every(rate, lambda: self.send(sysid, beat))

    def stream_setpoints(self, sysid: int, setpoint: dict, rate: float = 20.0) -> asyncio.Task:
        """Send ``setpoint`` (mutable: change it to move the vehicle) at ``rate`` until the task is cancelled."""
        return self._every(rate, lambda: self._setpoint(sysid, setpoint))

    def _every(self, rate: float, fn) -> asyncio.Task:
        async def loop():
            start, k = clock.now(), 0
            while True:
                k += 1
                await clock.sleep_until(start + k / rate)
                fn()
        task = asyncio.get_running_loop().create_task(loop())
        self._tasks.append(task)
        return task

    def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        self.hub.detach_station()


def on_virtual(body, vehicles: int = 1, key: bytes | None = None, types=("quad_a", "quad_b"), spawns=None,
               scenario=None, vehicle_faults=None, wait: bool = True, **config):
    """``await body(fleet, station)`` on virtual time: a fleet of ``vehicles`` (sysids 1..n, 3 m apart unless
    ``spawns``, pre-arm passed at once) on in-memory transports, a :class:`MemoryStation` on the same hub,
    the fleet stepped by :func:`sim_bridge.run.run_on_clock`; after every vehicle's first heartbeat unless
    ``wait`` is false (faults may eat them). ``vehicle_faults``: per-vehicle fault overrides, by sysid."""
    from sim_bridge.fleet import FleetConfig, SimFleet
    from sim_bridge.run import run_on_clock

    spawns = spawns or [[3.0 * k, 0.0, 0.0] for k in range(vehicles)]
    spec = [{"sysid": k + 1, "type": types[k % len(types)], "spawn": spawns[k]}
            | ({"faults": vehicle_faults[k + 1]} if vehicle_faults and k + 1 in vehicle_faults else {})
            for k in range(vehicles)]
    cfg = FleetConfig.model_validate({"name": "test", "prearm_delay": 0.0, "vehicles": spec} | config)
    name = f"sim-{next(_memory_hubs)}"
    fleet = SimFleet(cfg, scenario, memory=name)

    async def main():
        gs = MemoryStation(name, key=key)
        sim = asyncio.create_task(run_on_clock(fleet))
        try:
            for k in range(vehicles if wait else 0):
                await gs.wait("HEARTBEAT", k + 1, timeout=2.0)  # the first comes with the first chunk
            return await body(fleet, gs)
        finally:
            sim.cancel()
            gs.close()
            fleet.close()

    return clock.run_virtual(main)
