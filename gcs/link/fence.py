"""The geofence on the vehicle: MAVLink's mission protocol for a fence (mission_type FENCE), both ways.

Upload: MISSION_COUNT, each MISSION_REQUEST_INT (or MISSION_REQUEST) answered with its MISSION_ITEM_INT, then the
vehicle's MISSION_ACK. Download: MISSION_REQUEST_LIST, MISSION_COUNT, a MISSION_REQUEST_INT per item answered with
its MISSION_ITEM_INT, then the station's MISSION_ACK. Every step is sent again on silence, timed and tried as the
vehicle's commands are (:meth:`gcs.link.station.Vehicle.ask`). An empty fence is a MISSION_COUNT of 0, which PX4
accepts and which clears its fence (docs/px4.md).

Nothing a vehicle answers is taken unchecked: a request or item out of range or of another mission type, an item
that is no fence item or is not in a global frame, or an acknowledgement before the last item, ends the transfer
with a :class:`FenceError` that says which vehicle, what was asked and what came.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from gcs.core.geofence import FenceItem
from gcs.core.px4 import GCS_SYSID, ParamError

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
FENCE_COMMANDS = frozenset({mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                            mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                            mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT})
# PX4 stores a fence item's latitude and longitude whatever the frame; it answers downloads in GLOBAL_INT
GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
MISSION_MESSAGES = frozenset({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT",
                              "MISSION_ITEM_INT"})
RESULT_NAMES = {k: v.name for k, v in mavlink.enums["MAV_MISSION_RESULT"].items()}
TYPE_NAMES = {k: v.name for k, v in mavlink.enums["MAV_MISSION_TYPE"].items()}
COMMAND_NAMES = {k: v.name for k, v in mavlink.enums["MAV_CMD"].items()}


class FenceError(RuntimeError):
    """A fence the vehicle refused, answered wrongly, never answered, or holds otherwise than it was given."""


def _to_station(msg) -> bool:
    """A mission-protocol message addressed to this station (or to every station)."""
    return msg.get_type() in MISSION_MESSAGES and getattr(msg, "target_system", 0) in (0, GCS_SYSID)


def _describe(msg) -> str:
    kind = msg.get_type()
    if kind == "MISSION_ACK":
        return f"MISSION_ACK {RESULT_NAMES.get(msg.type, msg.type)}"
    if kind == "MISSION_COUNT":
        return f"MISSION_COUNT {msg.count}"
    return f"{kind} {msg.seq}"


def describe_item(item: FenceItem) -> str:
    """An item as a person reads it: its command, param1, latitude and longitude in degrees."""
    return (f"{COMMAND_NAMES.get(item.command, item.command)} param1 {item.param1:g} at "
            f"{item.lat_e7 / 1e7:.7f}, {item.lon_e7 / 1e7:.7f}")


def _item_message(vehicle, seq: int, item: FenceItem):
    return vehicle.link.mav.mission_item_int_encode(
        vehicle.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, seq, mavlink.MAV_FRAME_GLOBAL, item.command, 0, 1,
        item.param1, 0.0, 0.0, 0.0, item.lat_e7, item.lon_e7, 0.0, FENCE)


def _check_type(vehicle, msg, doing: str) -> None:
    if msg.mission_type != FENCE:
        raise FenceError(f"vehicle {vehicle.sysid}: {doing}: answered {_describe(msg)} for mission type "
                         f"{TYPE_NAMES.get(msg.mission_type, msg.mission_type)}, not the fence's")


async def upload_fence(vehicle, items: list[FenceItem]) -> None:
    """Give ``vehicle`` (a :class:`gcs.link.station.Vehicle`) ``items`` as its fence, replacing the one it has;
    an empty list clears it. Raises :class:`FenceError` unless it acknowledges every item with ACCEPTED."""
    n, sysid = len(items), vehicle.sysid
    async with vehicle.transfers:
        msg = vehicle.link.mav.mission_count_encode(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, n, FENCE)
        asked, sent = f"MISSION_COUNT {n}", -1  # the last item sent
        while True:
            got = await vehicle.ask(msg, lambda m: _to_station(m) and m.get_type() in (
                "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
            doing = f"fence upload of {n} items, after {asked}"
            if got is None:
                raise FenceError(f"vehicle {sysid}: {doing}: no answer ({vehicle.command_retries} tries of "
                                 f"{vehicle.command_timeout:g} s)")
            _check_type(vehicle, got, doing)
            if got.get_type() == "MISSION_ACK":
                if got.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise FenceError(f"vehicle {sysid}: {doing}: refused: {_describe(got)}")
                if sent != n - 1:
                    raise FenceError(f"vehicle {sysid}: {doing}: acknowledged before item {n - 1} was sent")
                return
            if not 0 <= got.seq < n or got.seq > sent + 1:
                raise FenceError(f"vehicle {sysid}: {doing}: asked for item {got.seq} of {n}"
                                 + ("" if got.seq >= n else f" before item {sent + 1}"))
            sent = max(sent, got.seq)
            msg, asked = _item_message(vehicle, got.seq, items[got.seq]), f"item {got.seq}"


def _answered(vehicle, msg, doing: str, silence: str) -> None:
    """A download step's answer, checked: none after the retries, another mission type, or a refusal end it."""
    if msg is None:
        raise FenceError(f"vehicle {vehicle.sysid}: {doing}: {silence} ({vehicle.command_retries} tries of "
                         f"{vehicle.command_timeout:g} s)")
    _check_type(vehicle, msg, doing)
    if msg.get_type() == "MISSION_ACK":
        raise FenceError(f"vehicle {vehicle.sysid}: {doing}: refused: {_describe(msg)}")


async def download_fence(vehicle) -> list[FenceItem]:
    """The fence ``vehicle`` holds, item by item; raises :class:`FenceError` where it does not answer each step
    with what was asked for."""
    sysid, mav = vehicle.sysid, vehicle.link.mav
    async with vehicle.transfers:
        counted = await vehicle.ask(mav.mission_request_list_encode(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, FENCE),
                                    lambda m: _to_station(m) and m.get_type() in ("MISSION_COUNT", "MISSION_ACK"))
        doing = "fence download, after MISSION_REQUEST_LIST"
        _answered(vehicle, counted, doing, "no MISSION_COUNT")
        items = []
        for seq in range(counted.count):
            doing = f"fence download of {counted.count} items, after MISSION_REQUEST_INT {seq}"
            got = await vehicle.ask(
                mav.mission_request_int_encode(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, seq, FENCE),
                lambda m, seq=seq: _to_station(m) and (m.get_type() == "MISSION_ACK" or (
                    m.get_type() == "MISSION_ITEM_INT" and m.seq == seq)))
            _answered(vehicle, got, doing, "no answer")
            if got.command not in FENCE_COMMANDS or got.frame not in GLOBAL_FRAMES:
                raise FenceError(f"vehicle {sysid}: {doing}: item {seq} is no fence item in a global frame "
                                 f"(command {COMMAND_NAMES.get(got.command, got.command)}, frame {got.frame})")
            items.append(FenceItem(got.command, float(got.param1), got.x, got.y))
        # PX4 ends a download, an empty one too, at the station's acknowledgement; until then it refuses an upload
        vehicle.send(mav.mission_ack_encode(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_MISSION_ACCEPTED, FENCE))
        return items


def differences(given: list[FenceItem], held: list[FenceItem]) -> list[str]:
    """How the fence a vehicle holds differs from the one it was given, item by item, as a vehicle stores them
    (:meth:`FenceItem.same`); empty where they are equal."""
    out = [] if len(given) == len(held) else [f"it holds {len(held)} items, not {len(given)}"]
    out += [f"item {k}: {describe_item(b)}, not {describe_item(a)}"
            for k, (a, b) in enumerate(zip(given, held, strict=False)) if not a.same(b)]
    return out


async def load_fence(vehicle, items: list[FenceItem], params: dict[str, float]) -> None:
    """What a preflight needs: upload ``items``, set ``params`` (the ``GF_*`` of
    :meth:`gcs.core.geofence.Geofence.parameters`; an int is one of PX4's INT32 parameters), each confirmed by the
    vehicle, and read the fence back. Raises :class:`FenceError` naming the vehicle and the first difference."""
    await upload_fence(vehicle, items)
    for name, value in params.items():
        try:
            await vehicle.set_param(name, value, is_int=isinstance(value, int))
        except ParamError as exc:
            raise FenceError(str(exc)) from exc
    found = differences(items, await download_fence(vehicle))
    if found:
        raise FenceError(f"vehicle {vehicle.sysid}: the fence read back differs from the one uploaded: {found[0]}"
                         + (f" (and {len(found) - 1} more differences)" if len(found) > 1 else ""))
