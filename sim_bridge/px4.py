"""PX4's commander as a pure, clock-driven object: modes, arming, parameters, failsafes, setpoints.

No sockets and no wall clock: every input carries the simulated time ``now`` (s), so the
behaviour is testable step by step. One :class:`Autopilot` per vehicle. Its outputs are the
ACK result of each command, STATUSTEXTs (``outbox``), the HEARTBEAT fields and, from
:meth:`Autopilot.update`, the reference the position controller flies (local NED).

What PX4 does and this follows (docs/px4.md, PX4-Autopilot's commander and failsafe sources):
the user's mode intention and a failsafe override that clears on a mode command or disarm;
mode changes always allowed while disarmed, OFFBOARD refused while armed without a live
setpoint stream; arming refused before the pre-arm checks pass and in OFFBOARD without a
stream, unless forced; disarming in the air only when forced; auto-disarm after landing
(COM_DISARM_LAND) and when idle on the ground after arming (COM_DISARM_PRFLT); offboard loss
(COM_OF_LOSS_T -> COM_OBL_RC_ACT) and ground-station link loss (COM_DL_LOSS_T -> NAV_DLL_ACT); a geofence
breach (the uploaded fence's walls, GF_MAX_VER_DIST above home) -> GF_ACTION.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.geofence import FenceGeometry
from gcs.core.px4 import (
    FORCE_MAGIC,
    HOLD,
    LAND,
    OFFBOARD_MODE,
    POSITION,
    POSITION_IGNORE,
    RETURN,
    TAKEOFF,
    MainMode,
    encode_mode,
    mode_name,
)
from gcs.core.vehicle_types import GRAVITY

FLOWN_MODES = {POSITION, TAKEOFF, HOLD, RETURN, LAND, OFFBOARD_MODE}  # no RC and no mission: the others are refused
EVENT_END = "\t"  # PX4 ends the texts it also reports as events with a tab
DENIED = "Arming denied: Resolve system health failures first"
PREARM_TEXTS_AFTER = 1.3  # s after an arm before pre-arm that SITL tells why (once its checks have run again)
LAND_DETECT = 3.0  # s of ground contact before the land detector says "Landing detected" (SITL: 6.7 s after
# NAV_LAND from 2.5 m, 3.6 s of it the descent at MPC_LAND_SPEED)
TAKEOFF_DONE = 0.1  # m from the takeoff altitude at which PX4-like takeoff hands over to hold
RTL_START, RTL_CLIMB, RTL_HOME, RTL_LAND = range(4)  # the phases of a return
RTL_ARRIVED = 0.5  # m from home (horizontal) at which the return starts its descent
LAND_PUSH = 0.3  # m below the ground that the landing reference reaches, so contact is certain

# (default, is_int) of every parameter a ground station or a test may read or set. The SIM_*
# ones are the simulator's own (like PX4 SITL's SIH_* parameters): fault injection at run time.
PARAMETERS: dict[str, tuple[float, bool]] = {
    "COM_OF_LOSS_T": (1.0, False),  # s without setpoints before the offboard-loss failsafe
    "COM_OBL_RC_ACT": (0, True),  # 0-2 position/altitude/manual (no RC here: return), 3 return, 4 land, 5 hold,
    # 6 terminate, 7 disarm
    "COM_DISARM_LAND": (2.0, False),  # s on the ground after landing before disarming (<= 0: never)
    "COM_DISARM_PRFLT": (10.0, False),  # s armed on the ground without taking off before disarming (<= 0: never)
    "COM_DL_LOSS_T": (10, True),  # s without a ground-station heartbeat before NAV_DLL_ACT
    "NAV_DLL_ACT": (0, True),  # 0 disabled, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm
    "MAV_SYS_ID": (1, True),
    "SYS_AUTOSTART": (0, True),  # the airframe: the vehicle type's ``autostart``
    "MIS_TAKEOFF_ALT": (2.5, False),  # m above home
    "MPC_TKO_SPEED": (1.5, False),  # m/s climb in takeoff
    "MPC_TKO_RAMP_T": (3.0, False),  # s over which the take-off's climb speed ramps up from 0
    "MPC_LAND_SPEED": (0.7, False),  # m/s descent in land
    "MPC_XY_CRUISE": (5.0, False),  # m/s horizontal in return
    # PX4's multicopter position controller (response.py), stock values: P on position, PID on velocity
    "MPC_XY_P": (0.95, False),
    "MPC_XY_VEL_P_ACC": (1.8, False),
    "MPC_XY_VEL_I_ACC": (0.4, False),
    "MPC_XY_VEL_D_ACC": (0.2, False),
    "MPC_Z_P": (1.0, False),
    "MPC_Z_VEL_P_ACC": (4.0, False),
    "MPC_Z_VEL_I_ACC": (2.0, False),
    "MPC_Z_VEL_D_ACC": (0.0, False),
    "MPC_XY_VEL_MAX": (12.0, False),  # m/s
    "MPC_Z_VEL_MAX_UP": (3.0, False),  # m/s, also the climb in return
    "MPC_Z_VEL_MAX_DN": (1.5, False),  # m/s
    "MPC_TILTMAX_AIR": (45.0, False),  # deg
    "MPC_THR_HOVER": (0.5, False),  # the thrust PX4 takes to carry the vehicle's weight
    "MPC_THR_MIN": (0.12, False),
    "MPC_THR_MAX": (1.0, False),
    "RTL_MIN_DIST": (10.0, False),  # m from home within which the return lands where it is, without climbing
    "RTL_RETURN_ALT": (30.0, False),  # m above home the return climbs to first
    # the geofence (an uploaded fence mission and the ceiling): 0 none, 1 warning, 2 hold, 3 return, 4 terminate,
    # 5 land; GF_PREDICT 1 would act on a predicted breach, which PX4's default (0) and this simulator do not
    "GF_ACTION": (2, True),
    "GF_MAX_VER_DIST": (0.0, False),  # m above home (0: no ceiling)
    "GF_PREDICT": (0, True),
    "COM_FAIL_ACT_T": (5.0, False),  # s a geofence failsafe holds before its action (return, land)
    "SIM_LOSS_PCT": (0.0, False),  # % of datagrams lost each way
    "SIM_LAT_MS": (0.0, False),  # ms added latency each way
    "SIM_JITTER_MS": (0.0, False),  # ms uniform jitter on top of the latency
    "SIM_CUT_S": (0.0, False),  # setting it cuts the link for this many seconds from now
    "SIM_HANG_S": (0.0, False),  # setting it makes the vehicle stop responding for this many seconds
}
PARAM_NAMES = list(PARAMETERS)
FAILSAFE_ACTIONS = {"offboard": {3: RETURN, 4: LAND, 5: HOLD}, "datalink": {1: HOLD, 2: RETURN, 3: LAND},
                    "geofence": {2: HOLD, 3: RETURN, 5: LAND}}
DISARM_ACTIONS = {"offboard": (6, 7), "datalink": (5, 6), "geofence": (4,)}
GF_NONE, GF_WARN = 0, 1  # GF_ACTION values that change no mode
# PX4's texts for a breach (not events: no tab), then "Failsafe activated"
OUTSIDE, ABOVE = "Geofence: approaching or outside geofence", "Geofence: exceeding maximum altitude above Home"


@dataclass
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED in local NED; NaN marks what it leaves to the vehicle."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float
    yaw_rate: float
    type_mask: int


@dataclass
class Reference:
    """What the position controller flies this chunk (local NED, SI), and whether the motors run."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float
    motors: bool


@dataclass
class Autopilot:
    """One PX4 vehicle's commander. ``prearm_delay``: s after boot until the pre-arm checks pass."""

    sysid: int
    prearm_delay: float = 5.0
    home_alt: float = 0.0  # m AMSL of home (the spawn point): NAV_TAKEOFF's altitude is AMSL
    params: dict[str, float] = field(default_factory=dict)
    armed: bool = False
    user_mode: tuple[int, int] = HOLD  # a landed SITL vehicle idles in AUTO.LOITER (docs/px4.md)
    failsafe_mode: tuple[int, int] | None = None
    landed: bool = True
    outbox: list[tuple[int, str]] = field(default_factory=list)
    setpoint: Setpoint | None = None
    last_setpoint: float = -math.inf
    last_gcs_heartbeat: float | None = None
    datalink_lost: bool = False
    hold_setpoints: bool = False  # fly an offboard position as received (PX4) instead of moving it along its velocity
    fence: FenceGeometry | None = None  # the uploaded fence's walls, in local ENU metres about ``fence_origin``
    fence_origin: np.ndarray = field(default_factory=lambda: np.zeros(3))  # this vehicle's local origin there, ENU

    def __post_init__(self):
        self.params = {name: float(d) for name, (d, _) in PARAMETERS.items()} | self.params
        self.params["MAV_SYS_ID"] = float(self.sysid)
        self._arm_time = 0.0
        self._flown = False
        self._ground_since = 0.0
        self._target: np.ndarray | None = None  # the reference point the automatic modes move
        self._yaw: float = math.nan
        self._rtl_phase = RTL_START
        self._takeoff_alt: float | None = None  # m AMSL from NAV_TAKEOFF param 7; None: MIS_TAKEOFF_ALT
        self._contact_since: float | None = None  # when the airframe last touched the ground
        self._entered = 0.0  # when the current mode's reference started
        self._later: list[tuple[float, int, str]] = []  # texts due at a time: (due, severity, text with its end)
        self._outside = False  # outside the fence or above the ceiling at the last update
        self._fence_action: tuple[float, tuple[int, int]] | None = None  # a geofence failsafe's mode after its hold

    # ---------------------------------------------------------------- state seen from outside
    @property
    def mode(self) -> tuple[int, int]:
        return self.failsafe_mode or self.user_mode

    @property
    def custom_mode(self) -> int:
        return encode_mode(self.mode)

    def base_mode(self, now: float) -> int:
        """PX4's flags: custom mode, plus stabilised, guided and auto in the automatic modes (29 in all), plus
        stabilised only in OFFBOARD while a setpoint stream runs (SITL: 1 without, 17 with)."""
        m = mavlink
        flags = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        if self.mode == OFFBOARD_MODE:
            return flags | (m.MAV_MODE_FLAG_STABILIZE_ENABLED if self.stream_alive(now) else 0)
        flags |= m.MAV_MODE_FLAG_STABILIZE_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
        return flags | (m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED if self.mode == POSITION else m.MAV_MODE_FLAG_AUTO_ENABLED)

    def system_status(self, now: float) -> int:
        """UNINIT until the estimator has converged and the pre-arm checks pass (SITL: both at once), then PX4's."""
        if not self.prearm_ok(now):
            return mavlink.MAV_STATE_UNINIT
        if self.failsafe_mode is not None:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def prearm_ok(self, now: float) -> bool:
        return now >= self.prearm_delay

    def stream_alive(self, now: float) -> bool:
        return now - self.last_setpoint <= self.params["COM_OF_LOSS_T"]

    def landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == LAND or (self.mode == RETURN and self._rtl_phase == RTL_LAND):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def say(self, severity: int, text: str, event: bool = True) -> None:
        """Queue a STATUSTEXT; ``event``: one of PX4's texts that are also events, which end in a tab."""
        self.outbox.append((severity, text + EVENT_END if event else text))

    # ---------------------------------------------------------------- inputs
    def command(self, command: int, p: tuple[float, ...], now: float) -> int:
        """Act on a COMMAND_LONG/COMMAND_INT addressed to this vehicle; return the MAV_RESULT."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0], p[1], now)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:  # only custom modes carry a PX4 mode
                return mavlink.MAV_RESULT_DENIED
            key = (int(p[1]), int(p[2]) if int(p[1]) == MainMode.AUTO else 0)
            return self.set_mode(key, now) if key in FLOWN_MODES else self._reject_mode(key)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            self._takeoff_alt = None if math.isnan(p[6]) else p[6]
            if self._takeoff_alt is None:
                alt = self.params["MIS_TAKEOFF_ALT"]
                self.say(mavlink.MAV_SEVERITY_INFO, f"Using default takeoff altitude: {alt:.1f} m")
            return self.set_mode(TAKEOFF, now)
        if command == mavlink.MAV_CMD_NAV_LAND:
            self.say(mavlink.MAV_SEVERITY_INFO, "Landing at current position")
            return self.set_mode(LAND, now)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.say(mavlink.MAV_SEVERITY_INFO, "Returning to launch")
            return self.set_mode(RETURN, now)
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _reject_mode(self, key: tuple[int, int]) -> int:
        self.say(mavlink.MAV_SEVERITY_CRITICAL, f"Switching to {mode_name(key)} is currently not available")
        return mavlink.MAV_RESULT_TEMPORARILY_REJECTED

    def set_mode(self, key: tuple[int, int], now: float) -> int:
        """A user mode change: always allowed disarmed; OFFBOARD needs a live stream when armed."""
        if key == OFFBOARD_MODE and self.armed and not self.stream_alive(now):
            return self._reject_mode(key)
        self.user_mode = key
        self.failsafe_mode = None
        self._enter(key)
        return mavlink.MAV_RESULT_ACCEPTED

    def _arm_disarm(self, arm: float, force: float, now: float) -> int:
        forced = force == FORCE_MAGIC
        if arm == 1.0:
            if self.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not forced and not self.prearm_ok(now):
                self._later.append((now + PREARM_TEXTS_AFTER, mavlink.MAV_SEVERITY_CRITICAL, DENIED + EVENT_END))
                self._later.append((now + PREARM_TEXTS_AFTER, mavlink.MAV_SEVERITY_CRITICAL,
                                    "Preflight Fail: heading estimate not stable"))  # not an event: no tab
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            if not forced and self.mode == OFFBOARD_MODE and not self.stream_alive(now):
                self.say(mavlink.MAV_SEVERITY_CRITICAL, DENIED)
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed, self._arm_time, self._flown = True, now, False
            self._ground_since = now
            self._enter(self.mode)
            self.say(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
            return mavlink.MAV_RESULT_ACCEPTED
        if arm == 0.0:
            if not self.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not self.landed and not forced:
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self.disarm("external command")
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_DENIED

    def disarm(self, reason: str) -> None:
        self.armed = False
        self.failsafe_mode = None  # after disarming the heartbeat shows the user's mode again ...
        if self.user_mode in (LAND, RETURN, TAKEOFF):
            self.user_mode = HOLD  # ... or hold, where the user's mode was an automatic one that has ended
        self.say(mavlink.MAV_SEVERITY_INFO, f"Disarmed by {reason}")

    def offer_setpoint(self, sp: Setpoint, now: float) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED for this vehicle; valid ones are proof of offboard life."""
        if sp.type_mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
            return False
        if self.setpoint is not None and self.setpoint.type_mask & POSITION_IGNORE != sp.type_mask & POSITION_IGNORE:
            self._target = None  # a switch between position and velocity control starts from where it is
        self.setpoint, self.last_setpoint = sp, now
        return True

    def gcs_heartbeat(self, now: float) -> None:
        """A ground-station heartbeat; after a loss, both texts: PX4's "lost" was sent into the dead link."""
        if self.datalink_lost:
            self.datalink_lost = False
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Connection to ground station lost")
            self.say(mavlink.MAV_SEVERITY_INFO, "GCS connection regained")
        self.last_gcs_heartbeat = now

    # ---------------------------------------------------------------- the clock
    def update(self, now: float, dt: float, pos: np.ndarray, vel: np.ndarray, yaw: float, on_ground: bool
               ) -> Reference:
        """Advance failsafes and auto-disarm to ``now``; the reference for the next ``dt`` seconds."""
        due = [x for x in self._later if x[0] <= now]
        self._later = [x for x in self._later if x[0] > now]
        self.outbox.extend((severity, text) for _, severity, text in due)
        self._ground_contact(now, on_ground)
        self._datalink(now)
        if self.armed:
            self._failsafes(now)
            self._geofence(now, pos)
        if math.isnan(self._yaw):
            self._yaw = yaw
        if not self.armed:
            self._target, self._yaw = None, yaw
            return Reference(pos.copy(), np.zeros(3), np.zeros(3), yaw, False)
        if self._target is None:
            self._target, self._entered = pos.copy(), now
        mode = self.mode
        if mode == OFFBOARD_MODE:
            return self._offboard(now, dt)
        if mode == TAKEOFF:
            return self._climb(now, pos, dt)
        if mode == LAND:
            return self._descend(dt)
        if mode == RETURN:
            return self._return(pos, dt)
        return Reference(self._target.copy(), np.zeros(3), np.zeros(3), self._yaw, True)

    def _ground_contact(self, now: float, on_ground: bool) -> None:
        """PX4's land detector: a landing counts after LAND_DETECT s of contact, a take-off at once."""
        if not on_ground:
            self._contact_since = None
        elif self._contact_since is None:
            self._contact_since = now
        landed = on_ground and (not (self.armed and self._flown) or now - self._contact_since >= LAND_DETECT)
        if landed and not self.landed:
            self._ground_since = now
            if self._flown and self.armed:
                self.say(mavlink.MAV_SEVERITY_INFO, "Landing detected")
        elif not on_ground and self.landed and self.armed:
            self.say(mavlink.MAV_SEVERITY_INFO, "Takeoff detected")
        self.landed = landed
        if not on_ground and self.armed:
            self._flown = True
        if not (self.armed and landed):
            return
        grounded = now - self._ground_since
        if self._flown and 0 < self.params["COM_DISARM_LAND"] <= grounded:
            self.disarm("landing")
        elif not self._flown and 0 < self.params["COM_DISARM_PRFLT"] <= now - self._arm_time:
            self.disarm("auto preflight disarming")

    def _datalink(self, now: float) -> None:
        timeout = self.params["COM_DL_LOSS_T"]
        if self.last_gcs_heartbeat is not None and not self.datalink_lost and now - self.last_gcs_heartbeat > timeout:
            self.datalink_lost = True  # its text goes out when the link is back (gcs_heartbeat)
            if self.armed and self.params["NAV_DLL_ACT"] != 0:
                self._failsafe("datalink", int(self.params["NAV_DLL_ACT"]))

    def _failsafes(self, now: float) -> None:
        """The offboard-loss failsafe (SITL says "Failsafe activated" and the action's texts, no cause)."""
        if self.failsafe_mode is None and self.mode == OFFBOARD_MODE and not self.stream_alive(now):
            self._failsafe("offboard", int(self.params["COM_OBL_RC_ACT"]))

    def breach(self, pos: np.ndarray) -> str | None:
        """PX4's text for where local NED ``pos`` breaches the fence (its walls, then the ceiling above home), or
        None inside."""
        if self.fence is not None:
            enu = self.fence_origin + np.array([pos[1], pos[0], -pos[2]])
            if float(self.fence.horizontal(enu)) < 0:
                return OUTSIDE
        ceiling = self.params["GF_MAX_VER_DIST"]
        return ABOVE if 0 < ceiling < -pos[2] else None

    def _geofence(self, now: float, pos: np.ndarray) -> None:
        """PX4's geofence in the air: on crossing out, its text and GF_ACTION, as SITL does it: hold at once, or
        hold for COM_FAIL_ACT_T s and then return or land (a mode command meanwhile ends the failsafe); none
        again until the vehicle is back inside. No prediction (GF_PREDICT 0)."""
        if self._fence_action is not None:
            due, mode = self._fence_action
            if self.failsafe_mode != HOLD:
                self._fence_action = None
            elif now >= due:
                self._fence_action = None
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated")
                self.failsafe_mode = mode
                self._enter(mode)
        text = None if self.landed else self.breach(pos)
        crossed, self._outside = text is not None and not self._outside, text is not None
        action = int(self.params["GF_ACTION"])
        if not crossed or action == GF_NONE:
            return
        self.say(mavlink.MAV_SEVERITY_CRITICAL, text, event=False)
        mode = FAILSAFE_ACTIONS["geofence"].get(action)
        if action == GF_WARN or (mode is None and action not in DISARM_ACTIONS["geofence"]):
            return
        hold = self.params["COM_FAIL_ACT_T"]
        if mode in (RETURN, LAND) and hold > 0:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe activated: entering Hold for {hold:g} seconds")
            self._fence_action = (now + hold, mode)
            if self.mode != HOLD:
                self._enter(HOLD)
            self.failsafe_mode = HOLD
            return
        self._failsafe("geofence", action)

    def _failsafe(self, kind: str, action: int) -> None:
        if action in DISARM_ACTIONS[kind]:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated")
            self.disarm("failsafe")
            return
        mode = FAILSAFE_ACTIONS[kind].get(action, RETURN)  # position/altitude/manual need RC: PX4 returns
        self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        if mode != self.mode:
            self.failsafe_mode = mode
            self._enter(mode)

    # ---------------------------------------------------------------- references per mode
    def _enter(self, mode: tuple[int, int]) -> None:
        """A new mode starts from the current position (taken on the next update)."""
        self._target = None
        self._rtl_phase = RTL_START

    def _offboard(self, now: float, dt: float) -> Reference:
        sp = self.setpoint
        if sp is None:
            return Reference(self._target.copy(), np.zeros(3), np.zeros(3), self._yaw, True)
        vel = np.nan_to_num(sp.vel)
        acc = np.nan_to_num(sp.acc)
        if sp.type_mask & POSITION_IGNORE == POSITION_IGNORE:
            self._target = self._target + vel * dt  # velocity control: the reference moves with the setpoint
        else:
            # a position with a velocity feed-forward is a point on a moving track: until the next setpoint the
            # reference moves on along it. Held still, the stiff sliding-mode loop chases the sawtooth of a 10 m/s
            # track streamed at 50 Hz (0.2 m a setpoint), and a quad_b saturates its rotors and overshoots a climb
            ahead = 0.0 if self.hold_setpoints else vel * max(now - self.last_setpoint, 0.0)
            self._target = np.where(np.isnan(sp.pos), self._target, sp.pos + ahead)
        if not math.isnan(sp.yaw):
            self._yaw = sp.yaw
        elif not math.isnan(sp.yaw_rate):
            self._yaw = self._yaw + sp.yaw_rate * dt
        return Reference(self._target.copy(), vel, acc, self._yaw, True)

    def _approach(self, goal: np.ndarray, speed: float, dt: float) -> Reference:
        """Move the reference toward ``goal`` at ``speed`` with velocity feed-forward."""
        gap = goal - self._target
        dist = float(np.linalg.norm(gap))
        if dist <= speed * dt:
            self._target = goal.copy()
            return Reference(self._target.copy(), np.zeros(3), np.zeros(3), self._yaw, True)
        direction = gap / dist
        self._target = self._target + direction * speed * dt
        return Reference(self._target.copy(), direction * speed, np.zeros(3), self._yaw, True)

    def _climb(self, now: float, pos: np.ndarray, dt: float) -> Reference:
        """Up to the take-off altitude at MPC_TKO_SPEED, as PX4's smooth take-off: its climb-rate setpoint starts
        below zero, at the sink rate its velocity loop turns into idle thrust, and ramps up to MPC_TKO_SPEED over
        MPC_TKO_RAMP_T; the vehicle lifts off once it is positive."""
        alt = self.params["MIS_TAKEOFF_ALT"] if self._takeoff_alt is None else self._takeoff_alt - self.home_alt
        goal = np.array([self._target[0], self._target[1], -alt])
        if abs(pos[2] - goal[2]) < TAKEOFF_DONE:
            self.user_mode, self._takeoff_alt = HOLD, None  # PX4 hands a finished takeoff to hold
            self._target = goal
            return Reference(goal.copy(), np.zeros(3), np.zeros(3), self._yaw, True)
        prm, ramp_t = self.params, self.params["MPC_TKO_RAMP_T"]
        idle = (prm["MPC_THR_HOVER"] - prm["MPC_THR_MIN"]) / prm["MPC_THR_HOVER"] * GRAVITY  # m/s^2 below hover
        idle_sink = idle / prm["MPC_Z_VEL_P_ACC"]
        ramp = min(1.0, (now - self._entered) / ramp_t) if ramp_t > 0 else 1.0
        speed = -idle_sink + (idle_sink + prm["MPC_TKO_SPEED"]) * ramp
        return self._approach(goal, max(speed, 0.0), dt)

    def _descend(self, dt: float) -> Reference:
        goal = np.array([self._target[0], self._target[1], LAND_PUSH])
        return self._approach(goal, self.params["MPC_LAND_SPEED"], dt)

    def _return(self, pos: np.ndarray, dt: float) -> Reference:
        """Within RTL_MIN_DIST of home land where it is; else climb to RTL_RETURN_ALT (if below), fly home at
        MPC_XY_CRUISE and land. PX4's texts: where the return starts, and when it lands."""
        if self._rtl_phase == RTL_START:
            self.say(mavlink.MAV_SEVERITY_INFO, f"RTL: start return at {self.home_alt - pos[2]:.0f} m "
                                                f"({-pos[2]:.0f} m above destination)")
            self._rtl_phase = RTL_CLIMB
            if np.hypot(pos[0], pos[1]) < self.params["RTL_MIN_DIST"]:
                self._land_at_destination()
        if self._rtl_phase == RTL_CLIMB:
            z_return = min(self._target[2], -self.params["RTL_RETURN_ALT"])
            ref = self._approach(np.array([self._target[0], self._target[1], z_return]),
                                 self.params["MPC_Z_VEL_MAX_UP"], dt)
            if np.all(ref.vel == 0):
                self._rtl_phase = RTL_HOME
            return ref
        if self._rtl_phase == RTL_HOME:
            ref = self._approach(np.array([0.0, 0.0, self._target[2]]), self.params["MPC_XY_CRUISE"], dt)
            if np.hypot(pos[0], pos[1]) < RTL_ARRIVED and np.all(ref.vel == 0):
                self._land_at_destination()
            return ref
        return self._descend(dt)

    def _land_at_destination(self) -> None:
        self._rtl_phase = RTL_LAND
        self.say(mavlink.MAV_SEVERITY_INFO, "RTL: land at destination")
