"""The .tlog, MAVProxy's and QGroundControl's MAVLink telemetry log: written, read back with its damage, and where
its flight is.

Each record is a message's wire bytes after a big-endian uint64 timestamp in microseconds since the Unix epoch;
pymavlink's mavlogdump reads it, and so does :func:`read_tlog` (``.tlog.gz`` too). The station's links hand every
message in both directions to :meth:`TlogRecorder.write`, stamped with :func:`gcs.core.clock.wall` (virtual on a
virtual-time loop), and a mission's result JSON is written beside it. A truncated or corrupt log is read up to
its first damage (a frame cut short, a byte that starts no frame, a bad checksum, a timestamp that jumps), and
:class:`Damage` says where (byte offset and log time).
"""

from __future__ import annotations

import contextlib
import json
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4

MAX_BACKWARDS = 1.0  # s a timestamp may go back (two links' taps interleave by microseconds, never by seconds)
MAX_GAP = 3600.0  # s: a larger jump forwards is a corrupt timestamp, not a pause in the log
BUFFER = 1 << 13  # bytes of records written at once, as a buffered file would (what a hard kill may lose)
POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


class TlogRecorder:
    """A mission's .tlog and its result JSON in ``folder``, records buffered and written BUFFER bytes at a time.

    A write that fails (a full disk, a read-only folder) stops the recording and never the flight: ``error`` says
    why, ``on_error`` hears it once, and the file is cut back to its last whole record where the disk lets it, so
    that what was written reads to its end (:func:`read_tlog`)."""

    def __init__(self, folder: Path, on_error: Callable[[str], None] | None = None):
        self.folder, self.path, self.on_error = folder, folder / "flight.tlog", on_error
        self.messages, self.error = 0, None
        self._buffer, self._written, self._file = bytearray(), 0, None
        try:
            folder.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("wb", buffering=0)
        except OSError as exc:
            self._failed(f"{self.path} cannot be written", exc)

    def write(self, buf: bytes, wall_time: float) -> None:
        if self._file is not None:
            self._buffer += struct.pack(">Q", int(wall_time * 1e6)) + buf
            self.messages += 1
            if len(self._buffer) >= BUFFER:
                self._flush()

    def _flush(self) -> None:
        view = memoryview(self._buffer)
        try:
            while view:  # a raw write may take part of it
                view = view[self._file.write(view):]
        except OSError as exc:
            view.release()
            with contextlib.suppress(OSError):  # a read-only disk keeps the cut record: the reader stops before it
                self._file.truncate(self._written)
            self._close_file()
            self._failed(f"recording stopped after {self._written} bytes of {self.path}", exc)
            return
        view.release()
        self._written += len(self._buffer)
        self._buffer.clear()

    def _close_file(self) -> None:
        with contextlib.suppress(OSError):
            self._file.close()
        self._file = None

    def _failed(self, what: str, exc: OSError) -> None:
        if self.error is None:
            self.error = f"{what}: {exc.strerror or exc}"
            if self.on_error is not None:
                self.on_error(self.error)

    def close(self, result: dict | None) -> None:
        if self._file is not None:
            self._flush()
        if self._file is not None:
            self._close_file()
        try:
            (self.folder / "result.json").write_text(json.dumps(result, indent=2))
        except OSError as exc:
            self._failed(f"{self.folder / 'result.json'} cannot be written", exc)


@dataclass
class Damage:
    """Where a log stops being readable."""

    offset: int  # byte offset of the first unreadable record
    time: float | None  # s: log time of the last good record, from the log's start (None: nothing read)
    what: str
    unread_bytes: int

    def __str__(self) -> str:
        at = "before any good record" if self.time is None else f"{self.time:.3f} s into the log"
        return f"damaged at byte {self.offset} ({at}): {self.what}; {self.unread_bytes} bytes not read"


@dataclass
class Tlog:
    records: list  # (wall time s, pymavlink message), in log order
    size: int
    damage: Damage | None = None
    unknown: int = 0  # frames of message ids the common dialect does not know (skipped, not damage)
    offsets: list = field(default_factory=list)  # byte offset of each record in ``records``


class TlogTooLargeError(ValueError):
    """A compressed log that unpacks to more than its reader takes."""


def _unpack(raw: bytes, limit: int | None) -> tuple[bytes, str | None]:
    """The log's bytes (gunzipped if gzip, at most ``limit`` of them), and what is wrong with its compression if
    anything."""
    if raw[:2] != b"\x1f\x8b":
        return raw, None
    # gzip: what decompresses is the log, up to the cut when the .gz itself is truncated or damaged
    d = zlib.decompressobj(16 + zlib.MAX_WBITS)
    try:
        data = d.decompress(raw, limit or 0)
    except zlib.error as exc:
        return b"", f"the .gz does not decompress ({exc})"
    if limit is not None and len(data) >= limit and not d.eof:
        raise TlogTooLargeError(f"the .gz holds more than {limit} bytes of log")
    return data, None if d.eof else "the .gz ends before its compressed stream does (truncated)"


def read_tlog(path: str | Path) -> Tlog:
    """Every frame of a .tlog up to its first damage."""
    return parse_tlog(Path(path).read_bytes())


def parse_tlog(raw: bytes, limit: int | None = None) -> Tlog:
    """Every frame of a .tlog's bytes (or a .tlog.gz's, unpacked to at most ``limit`` bytes: else TlogTooLargeError) up
    to its first damage."""
    data, packing = _unpack(raw, limit)
    codec = mavlink.MAVLink(None)
    records, offsets, unknown, offset, n = [], [], 0, 0, len(data)
    first = last = None
    damage = None

    def stop(what: str) -> Damage:
        return Damage(offset, None if last is None else last - first, what, n - offset)

    while offset < n:
        if n - offset < 8 + 3:
            damage = stop("the log ends inside a record (truncated)")
            break
        (stamp,) = struct.unpack_from(">Q", data, offset)
        t = stamp / 1e6
        magic, length = data[offset + 8], data[offset + 9]
        if magic == mavlink.PROTOCOL_MARKER_V2:
            frame_len = 12 + length + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if data[offset + 10] & 1 else 0)
            header = 10
        elif magic == mavlink.PROTOCOL_MARKER_V1:
            frame_len, header = 8 + length, 6
        else:
            damage = stop(f"byte 0x{magic:02x} after the timestamp starts no MAVLink frame")
            break
        if offset + 8 + frame_len > n:
            damage = stop("the log ends inside a frame (truncated)")
            break
        if last is not None and not (last - MAX_BACKWARDS <= t <= last + MAX_GAP):
            damage = stop(f"timestamp {t:.6f} s jumps {t - last:+.3f} s from the previous record")
            break
        frame = bytearray(data[offset + 8:offset + 8 + frame_len])
        if magic == mavlink.PROTOCOL_MARKER_V2 and len(frame) >= header:
            msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        else:
            msg_id = frame[5]
        if msg_id not in mavlink.mavlink_map:
            unknown += 1  # another dialect's message: its checksum cannot be checked here, so it is skipped
        else:
            try:
                msg = codec.decode(frame)
            except Exception as exc:  # pymavlink raises MAVError, struct.error, ... on a bad frame
                damage = stop(f"frame does not decode ({exc})")
                break
            msg._timestamp = t
            records.append((t, msg))
            offsets.append(offset)
        if first is None:
            first = t
        last = t
        offset += 8 + frame_len
    if damage is None and packing is not None:  # the decompressed part ended on a record boundary
        damage = stop(packing + "; offsets count the decompressed log")
    elif damage is not None and packing is not None:
        damage.what += f"; {packing}, offsets count the decompressed log"
    return Tlog(records, len(data), damage, unknown, offsets)


def flight_window(records: list, sysids: list[int]) -> tuple[str, float, float]:
    """(how, start, end) in log time: the offboard flight if there is one (from the plan's first setpoint after the
    heartbeat that shows every vehicle in OFFBOARD, which holds before it, maybe at the formation's start points,
    to the station's next command to one of them, or to the first heartbeat out of OFFBOARD; from that heartbeat
    in a log without a moving setpoint), else while any vehicle is armed, else the whole log."""
    modes = dict.fromkeys(sysids)
    armed = dict.fromkeys(sysids, False)
    offboard_start = armed_start = armed_end = None
    setpoints: dict[int, tuple] = {}  # per vehicle after OFFBOARD: its last setpoint's position, when it moved there
    plan_start = None
    for t, m in records:
        src = m.get_srcSystem()
        kind = m.get_type()
        if (offboard_start is not None and plan_start is None and m.get_msgId() == POSITION_TARGET_LOCAL_NED
                and m.target_system in modes):
            here = (m.x, m.y, m.z)
            before, moved_at = setpoints.get(m.target_system, (here, None))
            if here != before and moved_at is not None:  # moving twice in a row: the plan (a hold moves once)
                plan_start = moved_at
            setpoints[m.target_system] = (here, t if here != before else None)
        if (kind == "HEARTBEAT" and src in modes and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                and m.type != mavlink.MAV_TYPE_GCS):
            modes[src] = px4.decode_mode(m.custom_mode)
            armed[src] = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if offboard_start is None and all(md == px4.OFFBOARD_MODE for md in modes.values()):
                offboard_start = t
            elif offboard_start is not None and modes[src] != px4.OFFBOARD_MODE:
                return "offboard", plan_start or offboard_start, t  # a vehicle left OFFBOARD (no station command)
            if any(armed.values()):
                armed_start = t if armed_start is None else armed_start
                armed_end = None
            elif armed_start is not None and armed_end is None:
                armed_end = t
        elif (offboard_start is not None and kind == "COMMAND_LONG" and src == px4.GCS_SYSID
              and m.target_system in modes and _ends_flight(m)):
            return "offboard", plan_start or offboard_start, t  # the station's first command after OFFBOARD ends it
    last = records[-1][0] if records else 0.0
    if offboard_start is not None:
        return "offboard", plan_start or offboard_start, last
    if armed_start is not None:
        return "armed", armed_start, armed_end if armed_end is not None else last
    return "whole log", records[0][0] if records else 0.0, last


ENDING_COMMANDS = {mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                   mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_NAV_TAKEOFF}


def _ends_flight(m) -> bool:
    """A command that ends an offboard flight: a mode other than OFFBOARD, land, return, disarm, ... (a retried
    OFFBOARD request, or a stream-rate or message request, does not)."""
    if m.command == mavlink.MAV_CMD_DO_SET_MODE:
        return int(m.param2) != px4.MainMode.OFFBOARD
    return m.command in ENDING_COMMANDS


def median_setpoint_period(records: list, sysids: list[int]) -> float:
    """The median gap between one vehicle's setpoints (0 without setpoints)."""
    times: dict[int, list[float]] = {}
    for t, m in records:
        if m.get_msgId() == POSITION_TARGET_LOCAL_NED and m.get_srcSystem() == px4.GCS_SYSID:
            times.setdefault(m.target_system, []).append(t)
    gaps = [np.diff(v) for s, v in times.items() if s in sysids and len(v) > 1]
    return float(np.median(np.concatenate(gaps))) if gaps else 0.0
