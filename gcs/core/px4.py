"""PX4 and MAVLink protocol facts that the station and the simulator must agree on, written once.

Everything MAVLink's common dialect defines comes from pymavlink; what is PX4's own (the
custom modes of ``px4_custom_mode.h``, the force-arm magic number) is here. Both sides read
these, so a wrong belief about the protocol shows up against pymavlink's encoder and parser
in the tests instead of being shared silently by both ends.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import enum
import hashlib
import struct
import time
from datetime import UTC, datetime

from pymavlink.dialects.v20 import common as mavlink

# QGroundControl's ids: what PX4 expects of a ground station
GCS_SYSID, GCS_COMPID = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER


# ---------------------------------------------------------------------------------------------- custom modes
class MainMode(enum.IntEnum):
    """PX4's main modes (HEARTBEAT.custom_mode bits 16-23)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoMode(enum.IntEnum):
    """PX4's sub-modes of AUTO (HEARTBEAT.custom_mode bits 24-31)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


Mode = tuple[int, int]  # (main, sub); sub is 0 outside AUTO
POSITION: Mode = (MainMode.POSCTL, 0)
OFFBOARD_MODE: Mode = (MainMode.OFFBOARD, 0)
TAKEOFF: Mode = (MainMode.AUTO, AutoMode.TAKEOFF)
HOLD: Mode = (MainMode.AUTO, AutoMode.LOITER)
RETURN: Mode = (MainMode.AUTO, AutoMode.RTL)
LAND: Mode = (MainMode.AUTO, AutoMode.LAND)

MAIN_NAMES = {MainMode.MANUAL: "Manual", MainMode.ALTCTL: "Altitude", MainMode.POSCTL: "Position",
              MainMode.AUTO: "Auto", MainMode.ACRO: "Acro", MainMode.OFFBOARD: "Offboard",
              MainMode.STABILIZED: "Stabilized", MainMode.RATTITUDE: "Rattitude"}
AUTO_NAMES = {AutoMode.READY: "Ready", AutoMode.TAKEOFF: "Takeoff", AutoMode.LOITER: "Hold",
              AutoMode.MISSION: "Mission", AutoMode.RTL: "Return", AutoMode.LAND: "Land",
              AutoMode.FOLLOW_TARGET: "Follow", AutoMode.PRECLAND: "Precland"}  # as QGroundControl shows them


def encode_mode(mode: Mode) -> int:
    """HEARTBEAT.custom_mode of (main, sub): main << 16 | sub << 24."""
    main, sub = mode
    return int(main) << 16 | int(sub) << 24


def decode_mode(custom_mode: int) -> Mode:
    """(main, sub) from HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(mode: Mode) -> str:
    """The mode's name as PX4's messages and ground stations spell it."""
    main, sub = mode
    if main == MainMode.AUTO:
        return AUTO_NAMES.get(sub, f"Auto.{sub}")
    return MAIN_NAMES.get(main, f"Mode {main}")


FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: PX4 arms or disarms without its checks
# PX4's limits on what its position controller flies, read from each vehicle and checked against its type's plan:
# horizontal speed (m/s), climb and descent rates (m/s), tilt (degrees)
LIMIT_PARAMS = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TILTMAX_AIR")
# PX4's position-controller gains (1/s): the position loop and the velocity loop's P, horizontal then vertical; in a
# log they give a learned response its feedback, which smooth references hardly show (gcs.prediction.response)
GAIN_PARAMS = ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_Z_P", "MPC_Z_VEL_P_ACC")
SIH_QUADX = 10040  # SYS_AUTOSTART of PX4's SIH quadrotor airframe (sihsim_quadx)

# SET_POSITION_TARGET_LOCAL_NED type_mask: each of position, velocity, acceleration ignored as a whole
POSITION_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VELOCITY_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
ACCELERATION_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)


# ---------------------------------------------------------------------------------------------- enum names
def enum_names(enum_name: str) -> dict[int, str]:
    """Value -> short lower-case name of a MAVLink enum (MAV_STATE_STANDBY -> 'standby'), from pymavlink."""
    prefix = enum_name + "_"
    return {value: entry.name.removeprefix(prefix).lower()
            for value, entry in mavlink.enums[enum_name].items() if not entry.name.endswith("_ENUM_END")}


STATE_NAMES = enum_names("MAV_STATE")
LANDED_NAMES = enum_names("MAV_LANDED_STATE")


# ---------------------------------------------------------------------------------------------- parameters
class ParamError(RuntimeError):
    """A parameter the vehicle did not report."""


async def read_params(vehicle, names) -> None:
    """Ask ``vehicle`` (anything with an async ``read_param(name)``) for each of ``names``, one after another, into
    its state; one it does not report (a lossy link, a vehicle without it: :class:`ParamError`) is left out."""
    for name in names:
        with contextlib.suppress(ParamError):
            await vehicle.read_param(name)


INT_PARAM_TYPES = frozenset({mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT16,
                             mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT32,
                             mavlink.MAV_PARAM_TYPE_INT32})  # sent byte-wise in PARAM_VALUE's float


def param_type(is_int: bool) -> int:
    """The MAV_PARAM_TYPE PX4 gives its parameters: int32 or float."""
    return mavlink.MAV_PARAM_TYPE_INT32 if is_int else mavlink.MAV_PARAM_TYPE_REAL32


def encode_param(value: float, is_int: bool) -> float:
    """PARAM_VALUE/PARAM_SET's float field as PX4 fills it: integers byte-wise (PARAM_ENCODE_BYTEWISE)."""
    if is_int:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param(raw: float, is_int: bool) -> int | float:
    """The value a PARAM_VALUE/PARAM_SET float field carries (see :func:`encode_param`): an int for an integer."""
    if is_int:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return float(raw)


# ---------------------------------------------------------------------------------------------- signing
SIGNING_EPOCH = datetime(2015, 1, 1, tzinfo=UTC).timestamp()  # MAVLink 2 signing timestamps count from here
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})  # PX4's MAV_SIGN_CFG: a radio's own, unsigned


def signing_key(secret: str) -> bytes:
    """32-byte key: 64 hex digits or 32 bytes in base64 as given, anything else hashed (MAVProxy's 'signing setup'
    passphrase)."""
    for decode in (bytes.fromhex, lambda text: base64.b64decode(text, validate=True)):
        try:
            key = decode(secret)
        except (ValueError, binascii.Error):
            continue
        if len(key) == 32:
            return key
    return hashlib.sha256(secret.encode()).digest()


def key_id(key: bytes) -> str:
    """A key's name that may be shown: the first 8 hex digits of its SHA-256, which tell keys apart but give no
    part of the key away."""
    return hashlib.sha256(key).hexdigest()[:8]


def signing_timestamp(unix_time: float) -> int:
    """The signing timestamp (10 us units since :data:`SIGNING_EPOCH`) a link starts from at ``unix_time``."""
    return int((unix_time - SIGNING_EPOCH) * 1e5)


def enable_signing(mav: mavlink.MAVLink, key: bytes) -> None:
    """Sign what ``mav`` sends with ``key`` and accept only what is signed with it (but UNSIGNED_ALLOWED), the
    timestamps starting from the wall clock's: a peer takes a new stream only within a minute of its own time."""
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp(time.time())
    mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in UNSIGNED_ALLOWED
    timestamp_check = mav.check_signature

    def check_signature(msgbuf: bytearray, sysid: int, compid: int) -> bool:
        """The signature first, then pymavlink's check of the timestamp, which records it as the stream's before it
        verifies anything: a forged frame with a late timestamp would lock the stream's real sender out, and forged
        streams (link id, sysid, component) would fill its table."""
        return (hashlib.sha256(key + msgbuf[:-6]).digest()[:6] == msgbuf[-6:]
                and timestamp_check(msgbuf, sysid, compid))

    mav.check_signature = check_signature


# ---------------------------------------------------------------------------------------------- STATUSTEXT
STATUSTEXT_LENGTH = 50  # bytes of text in one STATUSTEXT


def split_statustext(text: str, chunk_id: int) -> list[tuple[bytes, int, int]]:
    """(text, id, chunk_seq) of each STATUSTEXT a text needs: one with id 0 when it fits, else 50-byte chunks
    sharing ``chunk_id`` (1-65535), the last shorter than 50 bytes (an empty one when the text fills them)."""
    data = text.encode()
    if len(data) <= STATUSTEXT_LENGTH:
        return [(data, 0, 0)]
    chunks = [data[k:k + STATUSTEXT_LENGTH] for k in range(0, len(data), STATUSTEXT_LENGTH)]
    if len(chunks[-1]) == STATUSTEXT_LENGTH:
        chunks.append(b"")
    return [(c, chunk_id, seq) for seq, c in enumerate(chunks)]


# what PX4 says of its link to the ground station (its commander's words; the simulator's "Data link regained"):
# events of the link, not failures. PX4 only sends texts while it hears a ground station, so "...lost" arrives
# once the link is back, just before "...regained"
GCS_LINK_TEXTS = ("Connection to ground station lost", "GCS connection regained", "Data link lost",
                  "Data link regained")


def is_link_text(text: str) -> bool:
    """Whether ``text`` (joined, event mark off) reports the ground-station link lost or regained."""
    return text.startswith(GCS_LINK_TEXTS)


EVENT_MARK = "\t"  # PX4 ends a text it also sends as an event (libevents) with a tab: a ground station shows one
CHUNK_WAIT = 0.5  # s a full chunk waits for the next of its text before it counts as the text's end


class StatustextJoiner:
    """Joins STATUSTEXT chunks back into texts, as PX4 and :func:`split_statustext` send them.

    PX4's mavlink module numbers every text it sends on a link, from 0 and wrapping at
    65536 (so ``id`` 0 is not always a one-chunk text), and sends a long text's chunks back
    to back, every one 50 bytes but the last; a text that fills its chunks exactly gets no
    empty chunk after them (``split_statustext`` adds one, as the MAVLink definition asks).
    So a chunk shorter than 50 bytes ends its text; a full one is held until the next chunk:
    the next ``chunk_seq`` of the same ``id`` continues it, anything else (another text, or
    :data:`CHUNK_WAIT` of silence, see :meth:`flush`) ends it. PX4's trailing event mark
    (:data:`EVENT_MARK`) is taken off the whole text.
    """

    def __init__(self):
        self._held: tuple[int, int, str, float, object] | None = None  # id, chunk_seq, text so far, when, tag

    def add(self, text: str, chunk_id: int, chunk_seq: int, now: float, tag=None) -> list[tuple[object, str]]:
        """One STATUSTEXT (its text as pymavlink decodes it, one character a byte) arriving at ``now``; ``tag`` is
        kept with the text (its first chunk's). The texts this completes, oldest first, each with its tag."""
        chunk = text.split("\x00", 1)[0]
        text, done = chunk, []
        held, self._held = self._held, None
        if held is not None:
            held_id, held_seq, so_far, at, held_tag = held
            if chunk_id == held_id and chunk_seq == held_seq + 1:
                text, tag, now = so_far + chunk, held_tag, at
            else:
                done.append((held_tag, so_far.removesuffix(EVENT_MARK)))
        if len(chunk) == STATUSTEXT_LENGTH:  # a full chunk: more may follow
            self._held = (chunk_id, chunk_seq, text, now, tag)
        else:
            done.append((tag, text.removesuffix(EVENT_MARK)))
        return done

    def flush(self, now: float | None = None) -> list[tuple[object, str]]:
        """The held text, if it has waited :data:`CHUNK_WAIT` by ``now`` (None: at once, the end of a log)."""
        held = self._held
        if held is None or (now is not None and now - held[3] < CHUNK_WAIT):
            return []
        self._held = None
        return [(held[4], held[2].removesuffix(EVENT_MARK))]
