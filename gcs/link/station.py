"""The ground station's side of MAVLink: links, a state cache and commands per vehicle, its heartbeat.

A vehicle appears with the first HEARTBEAT of its autopilot (component 1, not a ground
station, sysid 1-254: 0 is the broadcast address and 255 the station's own), on whichever link
it came, and its address there is pinned (see :mod:`gcs.link.connection`); until then nothing
from that sysid is kept, so no message (PX4's undecodable ones come from "sysid 0") can make a
vehicle up. The 1 Hz
ground-station HEARTBEAT keeps PX4's data-link-loss failsafe (COM_DL_LOSS_T) quiet while
this process lives; when it dies, the vehicles' own failsafes take over.

With each heartbeat the station looks at every link's traffic (:mod:`gcs.link.traffic`): its bytes per
second each way go into its vehicles' LinkQuality, and where the link has a capacity, it warns (a log
line when the condition starts, ``link_warning`` on each vehicle while it holds) that the link cannot
carry its vehicles' setpoint streams, or that it sends more than it carries.

Each forward (:mod:`gcs.link.forward`) hears what every link accepts, and what it may send a vehicle goes over
that vehicle's link.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4
from gcs.core.frames import VehicleFrame
from gcs.core.geofence import FenceItem
from gcs.core.px4 import GCS_SYSID, ParamError, read_params
from gcs.core.setpoints import AS_PLANNED, SETPOINT_RATE, FormationErrors, Shaping, Source
from gcs.link import fence
from gcs.link.commands import CommandError, CommandTracker
from gcs.link.connection import Link, Tap, make_link
from gcs.link.forward import Forward
from gcs.link.state import LinkQuality, VehicleState
from gcs.link.streamer import SetpointStreamer
from gcs.link.traffic import setpoint_need

HEARTBEAT_PERIOD = 1.0
# reads of SYS_AUTOSTART (each itself retried) and requests of GPS_GLOBAL_ORIGIN until both are in, s between them
INTRODUCTION_TRIES, INTRODUCTION_RETRY = 12, 5.0
# what a PX4 API link does not send unasked, or sends too rarely to wait for
REQUESTED_MESSAGES = (mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
# Hz: PX4's onboard link sends about 260 messages a second a vehicle, most of them unused here; these rates
# (SET_MESSAGE_INTERVAL) halve the parsing a fleet costs the ground station and the encoding it costs the vehicles
STREAM_RATES = {mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0,
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 1.0}
log = logging.getLogger(__name__)


def announces_vehicle(msg) -> bool:
    """Whether ``msg`` is the HEARTBEAT of a vehicle's autopilot: component 1, an autopilot and a vehicle type
    other than none and a ground station's, from a sysid a vehicle may have (0 is MAVLink's broadcast address, 255
    this station's)."""
    return (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            and 0 < msg.get_srcSystem() < GCS_SYSID and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and msg.type != mavlink.MAV_TYPE_GCS)


class Vehicle:
    """A vehicle seen on a link: its cache, and what we can tell it."""

    def __init__(self, sysid: int, link: Link, command_timeout: float, command_retries: int):
        self.sysid, self.link = sysid, link
        self.state = VehicleState(sysid)
        self.commands = CommandTracker()
        self.command_timeout, self.command_retries = command_timeout, command_retries
        self.transfers = asyncio.Lock()  # one mission-protocol transfer at a time: PX4 serves one, refusing others
        self._awaited: list[tuple[Callable[[object], bool], asyncio.Future]] = []  # what ask() waits for

    def on_message(self, msg) -> None:
        """A message from this vehicle: the answer of each :meth:`ask` that takes it."""
        for accept, answer in self._awaited:
            if not answer.done() and accept(msg):
                answer.set_result(msg)

    async def ask(self, msg, accept: Callable[[object], bool], timeout: float | None = None,
                  retries: int | None = None):
        """Send ``msg`` and return the first message from this vehicle that ``accept`` takes, sending it again on
        silence, timed and tried as commands are; None when every try went unanswered."""
        answer = asyncio.get_running_loop().create_future()
        waiting = (accept, answer)
        self._awaited.append(waiting)
        try:
            for _ in range(retries or self.command_retries):
                self.send(msg)
                with contextlib.suppress(TimeoutError):
                    return await asyncio.wait_for(asyncio.shield(answer), timeout or self.command_timeout)
            return None
        finally:
            self._awaited.remove(waiting)

    def send(self, msg) -> None:
        self.link.send(self.sysid, msg)

    def stream(self, frame: VehicleFrame, source: Source, rate: float, yaw_enu: float,
               acceleration: bool, shaping: Shaping = AS_PLANNED,
               formation: FormationErrors | None = None) -> SetpointStreamer:
        """An offboard setpoint stream to this vehicle (not yet started), one of ``formation``'s."""
        return SetpointStreamer(self, frame, source, rate, yaw_enu, acceleration, shaping, formation)

    async def command(self, command: int, *params, timeout: float | None = None) -> None:
        await self.commands.run(self.send, self.sysid, command, params, timeout or self.command_timeout,
                                self.command_retries)

    async def set_mode(self, mode: tuple[int, int]) -> None:
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.state.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        await self.command(mavlink.MAV_CMD_DO_SET_MODE, flags, mode[0], mode[1])

    async def arm(self, arm: bool = True, force: bool = False) -> None:
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1 if arm else 0, 21196 if force else None)

    async def takeoff(self, altitude_amsl: float) -> None:
        await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, None, None, None, None, None, None, altitude_amsl)

    async def land(self) -> None:
        await self.command(mavlink.MAV_CMD_NAV_LAND)

    async def request_message(self, message_id: int) -> None:
        await self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, message_id)

    async def set_param(self, name: str, value: float, is_int: bool = False) -> None:
        """Set a parameter by PARAM_SET, retried as commands are until PX4's PARAM_VALUE reports the value;
        ``is_int``: one of PX4's INT32 parameters, which PARAM_SET carries byte-wise."""
        for _ in range(self.command_retries):
            asked = clock.now()
            self.send(self.link.mav.param_set_encode(self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, name.encode(),
                                                     px4.encode_param(value, is_int), px4.param_type(is_int)))
            while clock.now() < asked + self.command_timeout:
                got = self.state.params.get(name)
                if got is not None and got[1] >= asked and abs(got[0] - value) <= 1e-3 * max(1.0, abs(value)):
                    return
                await asyncio.sleep(0.01)
        raise ParamError(f"vehicle {self.sysid} did not confirm parameter {name} = {value:g} "
                         f"({self.command_retries} tries of {self.command_timeout:g} s)")

    async def load_fence(self, items: list[FenceItem], params: dict[str, float]) -> None:
        """Give the vehicle a geofence to enforce itself, confirmed by reading it back (raises FenceError)."""
        await fence.load_fence(self, items, params)

    async def held_fence(self) -> list[FenceItem]:
        """The fence the vehicle holds now (raises FenceError)."""
        return await fence.download_fence(self)

    async def read_param(self, name: str) -> float:
        """A parameter's value by PARAM_REQUEST_READ, retried as commands are (PX4 ignores unknown names)."""
        for _ in range(self.command_retries):
            asked = clock.now()
            self.send(self.link.mav.param_request_read_encode(self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1,
                                                              name.encode(), -1))
            while clock.now() < asked + self.command_timeout:
                got = self.state.params.get(name)
                if got is not None and got[1] >= asked:
                    return got[0]
                await asyncio.sleep(0.01)
        raise ParamError(f"vehicle {self.sysid} did not report parameter {name} "
                         f"({self.command_retries} tries of {self.command_timeout:g} s)")


class GroundStation:
    """Every link and every vehicle heard on them."""

    def __init__(self, urls: list[str], command_timeout: float = 0.5, command_retries: int = 4,
                 keys: dict[str, bytes] | None = None, pins: dict[str, dict[int, tuple]] | None = None,
                 setpoint_rate: float = SETPOINT_RATE, forwards: dict[str, bool] | None = None):
        """``keys``: the MAVLink 2 signing key of each link (by URL) that has one; ``pins``: the address of each
        vehicle (by sysid) that a link (by URL) knows beforehand, pinned before anyone is heard; ``setpoint_rate``:
        the missions' (Hz), what each link's capacity is held against; ``forwards``: the other ground stations
        every vehicle's MAVLink goes to (by URL), each with whether it may send the vehicles commands."""
        self.taps: list[Tap] = []
        self.links = [make_link(u, self._on_message, self.taps, (keys or {}).get(u)) for u in urls]
        self.forwards = [Forward(url, allow, self._route) for url, allow in (forwards or {}).items()]
        for link in self.links:
            link.relays.extend(forward.relay for forward in self.forwards)
        self._configured: dict[int, LinkQuality] = {}  # sysid -> its counts, for the vehicle once heard
        for link in self.links:
            for sysid, peer in (pins or {}).get(link.url, {}).items():
                self._pin(link, sysid, peer, self._configured.setdefault(sysid, LinkQuality()))
        self.vehicles: dict[int, Vehicle] = {}
        self.command_timeout, self.command_retries = command_timeout, command_retries
        self.setpoint_rate = setpoint_rate
        self._warned: dict[str, set[str]] = {link.url: set() for link in self.links}  # url -> conditions warned of
        self._tasks: list[asyncio.Task] = []

    async def start(self) -> GroundStation:
        for link in self.links:
            await link.open()
        for forward in self.forwards:
            await forward.open()
        self._tasks.append(asyncio.create_task(self._heartbeat()))
        return self

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for link in self.links:
            link.close()
        for forward in self.forwards:
            forward.close()

    def _on_message(self, link: Link, msg, now: float, peer) -> None:
        sysid = msg.get_srcSystem()
        if msg.get_type() == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS:
            return  # another ground station
        vehicle = self.vehicles.get(sysid)
        if vehicle is None:
            if not announces_vehicle(msg):
                return
            vehicle = self.vehicles[sysid] = Vehicle(sysid, link, self.command_timeout, self.command_retries)
            if sysid in self._configured:  # pinned already: it came from its configured address
                vehicle.state.quality = self._configured[sysid]
            else:
                self._pin(link, sysid, peer, vehicle.state.quality)
            log.info("vehicle %d found on %s", sysid, link.url)
            asyncio.get_running_loop().create_task(self._introduce(vehicle))
        vehicle.state.update(msg, now)
        vehicle.on_message(msg)
        vehicle.state.quality.corrupt, vehicle.state.quality.unknown = link.corrupt, link.unknown
        vehicle.state.quality.bad = link.bad
        if msg.get_type() == "COMMAND_ACK" and msg.target_system in (0, 255):
            vehicle.commands.on_ack(msg, now)

    def _route(self, sysid: int, frame: bytes) -> bool:
        """Send a forward's ``frame`` to vehicle ``sysid`` over its link; whether it is heard and the frame went."""
        vehicle = self.vehicles.get(sysid)
        return vehicle is not None and vehicle.link.send_frame(sysid, frame)

    def _pin(self, link: Link, sysid: int, peer, quality: LinkQuality) -> None:
        link.pin(sysid, peer, quality)
        for other in self.links:  # nor may another link speak for it
            if other is not link:
                other.pin_elsewhere(sysid, link.url, quality)

    async def _introduce(self, vehicle: Vehicle) -> None:
        """Ask a new vehicle for its home and local origin (needed for the frame mapping), set its stream rates,
        read its airframe; ask again for the origin and the airframe until both are in."""
        for mid in REQUESTED_MESSAGES:
            with contextlib.suppress(CommandError):  # without a GPS origin yet: DENIED; HOME_POSITION streams too
                await vehicle.request_message(mid)
        for mid, rate in STREAM_RATES.items():
            with contextlib.suppress(CommandError):  # a vehicle that refuses keeps its rates: more to parse
                await vehicle.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / rate)
        state = vehicle.state
        for _ in range(INTRODUCTION_TRIES):
            if "SYS_AUTOSTART" not in state.params:  # the airframe, to check the vehicle is of the type a mission says
                await read_params(vehicle, ["SYS_AUTOSTART"])  # a lossy link: asked again later
                if "SYS_AUTOSTART" in state.params and state.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                    # what its position controller flies, and the height its return climbs to (RTL_RETURN_ALT), both
                    # checked before a mission
                    await read_params(vehicle, (*px4.LIMIT_PARAMS, "RTL_RETURN_ALT"))
            if state.local_origin is None:  # PX4 sends its EKF origin only when asked, or when it sets one
                with contextlib.suppress(CommandError):
                    await vehicle.request_message(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            if "SYS_AUTOSTART" in state.params and state.local_origin is not None:
                return
            await asyncio.sleep(INTRODUCTION_RETRY)

    async def _heartbeat(self) -> None:
        while True:
            for link in self.links:
                link.send(None, link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                          0, 0, mavlink.MAV_STATE_ACTIVE))
            self.check_links(clock.now())
            await asyncio.sleep(HEARTBEAT_PERIOD)

    def check_links(self, now: float) -> None:
        """Each link's byte rates into its vehicles' LinkQuality, and its warnings, each logged once while it holds:
        its vehicles' setpoint streams need more than its capacity, or it sends more than that."""
        for link in self.links:
            vehicles = [v for v in self.vehicles.values() if v.link is link]
            received, sent = link.received.rate(now), link.sent.rate(now)
            found: dict[str, str] = {}
            if link.capacity is not None and vehicles:
                need = setpoint_need(len(vehicles), self.setpoint_rate, link.key, HEARTBEAT_PERIOD)
                if need > link.capacity:
                    found["need"] = (f"its {len(vehicles)} vehicles' setpoints at {self.setpoint_rate:g} Hz need "
                                     f"{need:.0f} B/s, more than its capacity of {link.capacity:.0f} B/s")
                if sent > link.capacity:
                    found["sent"] = f"it sends {sent:.0f} B/s, more than its capacity of {link.capacity:.0f} B/s"
            warned = self._warned[link.url]
            for kind in found.keys() - warned:
                log.warning("link %s cannot carry its vehicles' setpoints: %s", link.url, found[kind])
            self._warned[link.url] = set(found)
            for vehicle in vehicles:
                q = vehicle.state.quality
                q.received_bytes_s, q.sent_bytes_s, q.capacity = round(received, 1), round(sent, 1), link.capacity
                q.corrupt, q.bad = link.corrupt, link.bad  # a flood goes on being counted while the vehicle is silent
                q.link_warning = "; ".join(found.values()) or None

    async def until_ready(self, sysids: list[int], timeout: float) -> None:
        """Until every vehicle of ``sysids`` is heard, has told its airframe and passes its pre-arm checks, as
        SYS_STATUS says and then its heartbeat (past PX4's UNINIT: 1 a second, which loss may delay past the other)."""
        deadline = clock.now() + timeout
        while not all(s in self.vehicles and "SYS_AUTOSTART" in self.vehicles[s].state.params
                      and self.vehicles[s].state.prearm_ok and self.vehicles[s].state.booted for s in sysids):
            if clock.now() > deadline:
                raise TimeoutError(f"the vehicles were not ready within {timeout:g} s: heard {sorted(self.vehicles)} "
                                   f"of {sysids}")
            await asyncio.sleep(0.1)

    def signing(self, sysid: int) -> dict | None:
        """Vehicle ``sysid``'s signing as :meth:`gcs.link.connection.Link.signing` shows it, on the link it is heard
        on, else on the first that dropped messages as ``sysid``; None where neither is."""
        vehicle = self.vehicles.get(sysid)
        link = vehicle.link if vehicle is not None else next(
            (link for link in self.links if sysid in link.signing_rejects), None)
        return None if link is None else link.signing(sysid)

    def rejected_unheard(self) -> list[int]:
        """The sysids a vehicle may have (1-254) that a link dropped messages of for their signing and the station
        never heard: a vehicle with another key, or none, is seen nowhere else."""
        rejected = {sysid for link in self.links for sysid in link.signing_rejects if 0 < sysid < GCS_SYSID}
        return sorted(rejected - self.vehicles.keys())

    def signing_problem(self, sysid: int, heard: bool) -> str | None:
        """Why vehicle ``sysid`` and the station cannot talk, where MAVLink 2 signing is why (None where it is not).

        ``heard``: the vehicle's heartbeats arrive; then what a keyed link drops as sysid ``sysid`` is a forgery's
        (or a glitch's), not a mismatch of keys, and only a vehicle that signs on a link without a key is one."""
        for link in self.links:
            if link.key is None and sysid in link.signed_by:
                return (f"vehicle {sysid} signs its messages (MAVLink 2 signing) but link {link.url} has no signing "
                        "key, so it ignores the station's unsigned commands: give the link the vehicle's key")
            rejects = link.signing_rejects.get(sysid)
            if link.key is not None and rejects and not heard:
                if rejects["bad_signature"] >= rejects["unsigned"]:
                    return (f"vehicle {sysid}'s signatures do not match the signing key of link {link.url} "
                            f"({rejects['bad_signature']} messages dropped): give both the same key")
                return (f"vehicle {sysid} sends unsigned messages but link {link.url} has a signing key "
                        f"({rejects['unsigned']} messages dropped): set the vehicle's key (PX4: MAV_SIGN_CFG and "
                        "SETUP_SIGNING) or take the key off the link")
        return None

