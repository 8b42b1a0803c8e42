"""One vehicle's telemetry cache, updated message by message, in the project's frames where it matters.

Positions stay in the vehicle's local NED as received; the world-frame view needs the
vehicle's frame (its local origin against the mission origin), see :mod:`gcs.core.frames`.

Telemetry is checked before it is believed, as a forged or broken message must not move a
vehicle in the station's eyes: non-finite values, positions out of order (time_boot_ms going
back without a reboot) and positions further from the last than the vehicle can fly are
rejected and counted (``rejected`` in GET /vehicles). A jump that the next reports confirm
(an estimator reset, or a vehicle that did fly there) is believed after JUMP_CONFIRM of them.
A heartbeat's mode and state count as evidence once repeated (``alike``): one forged or
corrupt heartbeat must not be taken for a failsafe.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4
from gcs.core.frames import MIN_COS_PITCH, VehicleFrame, vector_ned_to_enu

STATUSTEXT_HISTORY = 50
LINK_EVENT_HISTORY = 20
# m/s a vehicle is taken to fly at most until a mission tells its type's: past the packaged types' 17.3 (10 per axis)
DEFAULT_SPEED_LIMIT = 30.0
# a position report further from the last than SPEED_MARGIN * the speed limit * the time between them, + LINK_JITTER
# of that time and JUMP_SLACK, is a jump: PX4's velocity limits are its controller's targets, which gusts and the
# estimator's velocity error overshoot by far less than double; a link delivers a report up to 0.2 s late (a burst
# after a stall); an estimator correction (GPS fusion) steps the position by well under a metre
SPEED_MARGIN, LINK_JITTER, JUMP_SLACK = 2.0, 0.2, 1.0
JUMP_CONFIRM = 5  # reports in a row, each consistent with the one before, that make a jump believed (0.1 s at 50 Hz)
REBOOT_BACK_MS = 10_000  # time_boot_ms this far back is a reboot (it restarts at 0); less is a report out of order
LOSS_WINDOW = 10  # s the recent loss is measured over, in whole seconds: at PX4's 100+ messages/s, 1000 or more
# a sequence number less than this behind the last is a late message (reordered), not a gap of 128 or more lost
SEQ_BEHIND = 128


def _rounded(x: float | None) -> float | None:
    return None if x is None else round(x, 4)


@dataclass
class LinkQuality:
    received: int = 0
    dropped: int = 0  # sequence gaps (less the messages that filled them late)
    reordered: int = 0  # messages that arrived after a later one of their component (network jitter)
    corrupt: int = 0  # datagrams and frames not decodable on the vehicle's link (shared by every vehicle on it)
    bad: dict = field(default_factory=dict)  # the link's undecodable and replayed input by kind (connection.BAD_KINDS)
    unknown: int = 0  # frames of messages pymavlink's dialect lacks on that link (PX4 sends ids 8, 380, 410, ...)
    spoofed: int = 0  # messages with this sysid from an address other than the one it was pinned to, dropped
    spoofed_from: str | None = None  # the last such address
    unsigned: int = 0  # messages with this sysid dropped as unsigned on a link with a signing key
    bad_signature: int = 0  # ... dropped as signed with another key (or replayed)
    # the vehicle's link (shared by every vehicle on it), once a second: bytes/s received and sent over the last
    # few seconds (gcs.link.traffic), what it carries (None: no limit known), why it cannot carry the setpoints
    received_bytes_s: float = 0.0
    sent_bytes_s: float = 0.0
    capacity: float | None = None
    link_warning: str | None = None
    _recent: deque = field(default_factory=deque)  # [second, received, dropped] of the last LOSS_WINDOW s

    def count(self, now: float, dropped: int) -> None:
        """One message received, after ``dropped`` (-1: it filled a gap counted before), at ``now``."""
        self.received += 1
        self.dropped += dropped
        second = math.floor(now)
        if not self._recent or self._recent[-1][0] != second:
            self._recent.append([second, 0, 0])
            while self._recent[0][0] <= second - LOSS_WINDOW:
                self._recent.popleft()
        self._recent[-1][1] += 1
        self._recent[-1][2] += dropped

    def recent_loss(self, now: float) -> float | None:
        """The share of the messages sent in the last LOSS_WINDOW s that never arrived (None: none arrived)."""
        bins = [b for b in self._recent if b[0] > math.floor(now) - LOSS_WINDOW]
        received, dropped = sum(b[1] for b in bins), sum(b[2] for b in bins)
        return None if received == 0 else max(dropped, 0) / (received + max(dropped, 0))


@dataclass
class VehicleState:
    sysid: int
    last_heartbeat: float | None = None  # the ``now`` it arrived at (the station's clock)
    autopilot: int | None = None
    vehicle_type: int | None = None
    armed: bool = False
    mode: tuple[int, int] = (0, 0)
    system_status: int = 0
    booted: bool = False  # it has reported a state past UNINIT and BOOT (PX4 is UNINIT for ~5 s after boot)
    changed_after: float = 0.0  # wall time of the last HEARTBEAT before its latest change of mode or system status
    landed_state: int = 0
    prearm_ok: bool = False
    position_ned: np.ndarray | None = None  # local NED, m
    velocity_ned: np.ndarray | None = None
    position_at: float = 0.0  # the ``now`` it arrived at
    attitude: tuple[float, float, float, float, float, float] | None = None  # NED/FRD roll pitch yaw, p q r
    global_position: tuple[float, float, float] | None = None  # lat, lon (deg), alt AMSL (m)
    home: tuple[float, float, float, float, float, float] | None = None  # lat, lon, alt, local x, y, z
    local_origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN lat, lon, alt
    battery_remaining: int | None = None  # %
    battery_voltage: float | None = None  # V
    statustexts: deque = field(default_factory=lambda: deque(maxlen=STATUSTEXT_HISTORY))  # (wall, severity, text)
    link_events: deque = field(default_factory=lambda: deque(maxlen=LINK_EVENT_HISTORY))  # (wall, text)
    params: dict = field(default_factory=dict)  # name -> (value, the ``now`` it arrived at), as PARAM_VALUE told
    quality: LinkQuality = field(default_factory=LinkQuality)
    alike: int = 0  # heartbeats in a row with the latest one's mode and system status
    speed_limit: float = DEFAULT_SPEED_LIMIT  # m/s, 3D: faster than this it cannot fly (the mission sets its type's)
    rejected: dict = field(default_factory=dict)  # reason (non_finite, out_of_order, jump) -> messages not believed
    _position_ms: int | None = None  # time_boot_ms of the position believed
    _jump: tuple | None = None  # a jumped report not yet confirmed: (position, ``now``, time_boot_ms, reports so far)
    _seq: dict = field(default_factory=dict)
    _texts: dict = field(default_factory=dict)  # component -> its px4.StatustextJoiner
    _heartbeat_wall: float | None = None

    def heartbeat_age(self, now: float) -> float:
        if self.last_heartbeat is None:
            return math.inf
        return now - self.last_heartbeat

    def position_age(self, now: float) -> float:
        """s since the position believed arrived (inf before the first)."""
        return math.inf if self.position_ned is None else now - self.position_at

    def link_loss(self, now: float) -> float | None:
        """The share of its messages lost on the way over the last LOSS_WINDOW s (None: none heard)."""
        return self.quality.recent_loss(now)

    @property
    def mode_name(self) -> str:
        return px4.mode_name(self.mode)

    def update(self, msg, now: float) -> None:
        """Fold one message from this vehicle (any component) into the cache; ``now`` is the station's clock.

        A STATUSTEXT keeps the wall time it arrived, the message's ``_timestamp`` (set by the
        station's link, or by a .tlog reader from the log)."""
        q = self.quality
        key, seq = msg.get_srcComponent(), msg.get_seq()
        last = self._seq.get(key)
        if last is not None and 0 < (last - seq) % 256 < SEQ_BEHIND:  # late: counted dropped when a later one came
            q.reordered += 1
            q.count(now, -1)
        else:
            q.count(now, 0 if last is None else (seq - last - 1) % 256)
            self._seq[key] = seq
        for joiner in self._texts.values():  # a text that filled its last chunk is complete after a wait
            for tag, text in joiner.flush(now):
                self._keep_text(tag, text)
        handler = getattr(self, "_on_" + msg.get_type().lower(), None)
        if handler is not None:
            handler(msg, now)

    def _on_heartbeat(self, m, now):
        if m.type == mavlink.MAV_TYPE_GCS or m.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return
        mode = px4.decode_mode(m.custom_mode)
        if self._heartbeat_wall is not None and (mode, m.system_status) != (self.mode, self.system_status):
            self.changed_after = self._heartbeat_wall
            self.alike = 0
        self.alike += 1
        self.last_heartbeat, self._heartbeat_wall = now, m._timestamp
        self.autopilot, self.vehicle_type = m.autopilot, m.type
        self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode, self.system_status = mode, m.system_status
        self.booted = self.booted or m.system_status not in (mavlink.MAV_STATE_UNINIT, mavlink.MAV_STATE_BOOT)

    def _on_sys_status(self, m, now):
        self.prearm_ok = bool(m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        self.battery_remaining = None if m.battery_remaining < 0 else m.battery_remaining
        self.battery_voltage = None if m.voltage_battery == 0xFFFF else m.voltage_battery / 1e3

    def _on_param_value(self, m, now):
        if m.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        if self._finite(m.param_value):  # an integer's bytes never make a NaN of PARAM_VALUE's float: PX4's do not
            self.params[name] = (px4.decode_param(m.param_value, m.param_type in px4.INT_PARAM_TYPES), now)

    def _on_extended_sys_state(self, m, now):
        self.landed_state = m.landed_state

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _finite(self, *values: float) -> bool:
        """Whether every value is a number (NaN compares False with everything: it would pass every check)."""
        if all(map(math.isfinite, values)):
            return True
        self._reject("non_finite")
        return False

    def _on_local_position_ned(self, m, now):
        if not self._finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
            return
        position = np.array([m.x, m.y, m.z])
        if self.position_ned is not None:
            back = self._position_ms - m.time_boot_ms
            if 0 < back <= REBOOT_BACK_MS:
                self._reject("out_of_order")
                return
            if back <= 0 and not self._believable(position, now, m.time_boot_ms):
                return
        self.position_ned, self.velocity_ned = position, np.array([m.vx, m.vy, m.vz])
        self.position_at, self._position_ms, self._jump = now, m.time_boot_ms, None

    def _reach(self, elapsed: float) -> float:
        """m a vehicle may have moved in ``elapsed`` s of the station's clock (see SPEED_MARGIN)."""
        return SPEED_MARGIN * self.speed_limit * (elapsed + LINK_JITTER) + JUMP_SLACK

    def _believable(self, position: np.ndarray, now: float, ms: int) -> bool:
        """Whether a report is within reach of the position believed, or confirms a jump JUMP_CONFIRM times over."""
        if np.linalg.norm(position - self.position_ned) <= self._reach(now - self.position_at):
            return True
        seen = self._jump
        count = 1
        if seen is not None and ms >= seen[2] and np.linalg.norm(position - seen[0]) <= self._reach(now - seen[1]):
            count = seen[3] + 1
        if count >= JUMP_CONFIRM:
            return True
        self._jump = (position, now, ms, count)
        self._reject("jump")
        return False

    def _on_attitude(self, m, now):
        if self._finite(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed):
            self.attitude = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)

    def _on_global_position_int(self, m, now):
        self.global_position = (m.lat / 1e7, m.lon / 1e7, m.alt / 1e3)

    def _on_home_position(self, m, now):
        if self._finite(m.x, m.y, m.z):
            self.home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3, m.x, m.y, m.z)

    def _on_gps_global_origin(self, m, now):
        self.local_origin = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)

    def _on_statustext(self, m, now):
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        joiner = self._texts.setdefault(m.get_srcComponent(), px4.StatustextJoiner())
        for tag, whole in joiner.add(text, m.id, m.chunk_seq, now, (m._timestamp, m.severity)):
            self._keep_text(tag, whole)

    def _keep_text(self, tag: tuple[float, int], text: str) -> None:
        """A whole text, with the wall time its first chunk arrived and its severity: the link's events apart."""
        wall, severity = tag
        if px4.is_link_text(text):
            self.link_events.append((wall, text))
        else:
            self.statustexts.append((wall, severity, text))

    def frame(self, world_origin) -> VehicleFrame | None:
        """The local frame in the world: from GPS_GLOBAL_ORIGIN, else from HOME_POSITION less its local xyz."""
        if self.local_origin is not None:
            return VehicleFrame.from_geodetic(*self.local_origin, world_origin)
        if self.home is None:
            return None
        lat, lon, alt, x, y, z = self.home
        home = VehicleFrame.from_geodetic(lat, lon, alt, world_origin)
        return VehicleFrame(home.origin_enu - vector_ned_to_enu([x, y, z]))

    def position_now_ned(self, now: float) -> np.ndarray:
        """The local NED position carried on at its velocity from its report to ``now``."""
        return (np.asarray(self.position_ned, dtype=np.float64)
                + np.asarray(self.velocity_ned, dtype=np.float64) * max(0.0, now - self.position_at))

    def world_state(self, frame: VehicleFrame, now: float) -> np.ndarray | None:
        """The 12-state row (world ENU position, velocity, Euler angles, Euler rates), position extrapolated to now."""
        if self.position_ned is None or self.attitude is None:
            return None
        # in plain floats: a fleet's executor asks for every vehicle's row a hundred times a second, and numpy's call
        # overhead on 3-vectors is ten times the arithmetic (gcs.core.frames' conversions: tests/test_frames.py holds
        # them equal)
        (n, e, d), (vn, ve, vd) = self.position_ned, self.velocity_ned
        ahead = max(0.0, now - self.position_at)
        ox, oy, oz = frame.origin_enu
        roll, pitch, yaw, p, q, r = self.attitude
        pitch_enu = -pitch
        yaw_enu = math.pi - (math.pi - (math.pi / 2 - yaw)) % (2.0 * math.pi)
        cr, sr = math.cos(roll), math.sin(roll)
        turn = -q * sr - r * cr  # FRD -> FLU: q and r change sign
        return np.array([e + ve * ahead + ox, n + vn * ahead + oy, -(d + vd * ahead) + oz, ve, vn, -vd,
                         roll, pitch_enu, yaw_enu, p + turn * math.tan(pitch_enu), -q * cr + r * sr,
                         turn / max(math.cos(pitch_enu), MIN_COS_PITCH)])

    def summary(self, now: float) -> dict:
        """What the API shows (whether the vehicle is lost is the station's to say: gcs.mission.watch.lost)."""
        return {
            "sysid": self.sysid,
            "heartbeat_age_s": None if self.last_heartbeat is None else round(self.heartbeat_age(now), 3),
            "armed": self.armed, "mode": self.mode_name, "system_status": px4.STATE_NAMES.get(self.system_status, "?"),
            "landed_state": px4.LANDED_NAMES.get(self.landed_state, "?"), "prearm_ok": self.prearm_ok,
            "airframe": self.params.get("SYS_AUTOSTART", (None,))[0],
            "position_ned": None if self.position_ned is None else self.position_ned.round(3).tolist(),
            "velocity_ned": None if self.velocity_ned is None else self.velocity_ned.round(3).tolist(),
            "attitude_rpy": None if self.attitude is None else [round(a, 4) for a in self.attitude[:3]],
            "global_position": self.global_position, "home": self.home,
            "battery": {"remaining_pct": self.battery_remaining, "voltage_v": self.battery_voltage},
            "statustexts": [{"time": t, "severity": s, "text": x} for t, s, x in list(self.statustexts)[-10:]],
            "link_events": [{"time": t, "text": x} for t, x in list(self.link_events)[-10:]],
            "link": {"received": self.quality.received, "dropped": self.quality.dropped,
                     "reordered": self.quality.reordered, "recent_loss": _rounded(self.link_loss(now)),
                     "corrupt": self.quality.corrupt, "unknown": self.quality.unknown, "bad": dict(self.quality.bad),
                     "unsigned": self.quality.unsigned, "bad_signature": self.quality.bad_signature,
                     "received_bytes_s": self.quality.received_bytes_s, "sent_bytes_s": self.quality.sent_bytes_s,
                     "capacity_bytes_s": self.quality.capacity, "warning": self.quality.link_warning},
            "spoofed_messages": self.quality.spoofed, "spoofed_from": self.quality.spoofed_from,
            "rejected": dict(self.rejected),
        }

