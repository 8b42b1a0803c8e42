"""One script that flies a vehicle over MAVLink and writes down what a ground station sees: a transcript.

The same coroutine drives sim_bridge (on virtual time, :class:`tests.conftest.MemoryStation`) and a real
PX4 SITL (on the wall clock, :class:`UdpStation`), so the conformance test compares like with like:
boot to ready, mode changes and their ACKs, arm refusals and arm, take-off, OFFBOARD with a short
setpoint stream (a 5 m climb, an out-and-back leg), offboard loss and its failsafe, ground-station link
loss, NAV_LAND and the disarm by landing, return to launch, message-interval and request results, and
parameter reads. Times in a transcript are seconds from the event named beside them; texts are PX4's
STATUSTEXTs with the MAVLink 2 chunks joined, as sent (a trailing tab kept).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as ma

from gcs.core import clock
from gcs.core import px4 as protocol
from gcs.core.px4 import HOLD, OFFBOARD_MODE, decode_mode, mode_name
from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from gcs.link.px4_sitl import API_PORT, Px4Fleet

from .conftest import MemoryStation, _Station
from .conftest import on_clock_until as until

SYSID = 1
ANSWER_WINDOW = 0.5  # s after a command in which its ACKs and texts count as its answer (PX4's double ACK
# comes within ~20 ms; MAVSDK retries after 0.5 s, so a station never waits longer for one)
TIMELINE_HZ = 2  # samples a second of the height in a timeline (landings take 7-20 s)
TRACE_HZ = 10  # samples a second of the flown position in a transcript: enough to see lag and overshoot
CLIMB = 5.0  # m: the OFFBOARD climb whose times docs/px4.md compares between PX4 and the simulator
LEG = 6.0  # m north and back at LEG_SPEED: a straight-line setpoint ramp
LEG_SPEED = 2.0  # m/s
SETTLE = 3.0  # s the setpoint holds still after each ramp
SETPOINT_HZ = 20  # MAVSDK's resend rate
POS_VEL_YAW = 2496  # type_mask: position, velocity (feed-forward) and yaw; acceleration and yaw rate ignored
PARAMS = ("SYS_AUTOSTART", "COM_OF_LOSS_T", "COM_DL_LOSS_T", "NAV_DLL_ACT", "COM_DISARM_LAND", "MIS_TAKEOFF_ALT",
          "MPC_TKO_SPEED", "MPC_LAND_SPEED", "MPC_Z_VEL_MAX_UP", "MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_Z_P",
          "MPC_Z_VEL_P_ACC", "MPC_THR_HOVER", "MPC_TILTMAX_AIR")
UNKNOWN_PARAM = "NO_SUCH_PARAM"
UNKNOWN_MESSAGE = 9999  # no MAVLink message has this id
PX4_INSTANCE = 9  # the one PX4 SITL instance the script flies: its API link on UDP 14549
SCENARIO = PAPER_SCENARIO  # the origin


class UdpStation(MemoryStation):
    """The same station on a UDP port, for a real PX4 on the wall clock (its own event loop's time)."""

    def __init__(self, port: int, sysid: int = 255):
        _Station.__init__(self, sysid, None)
        self._tasks: list[asyncio.Task] = []
        self.port = port
        self.transport = None

    async def open(self) -> UdpStation:
        station = self

        class Receiver(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                station._record(data, addr, clock.now())

        self.transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            Receiver, local_addr=("127.0.0.1", self.port))
        return self

    def _to(self, peer, data: bytes) -> None:
        self.transport.sendto(data, peer)

    def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        if self.transport is not None:
            self.transport.close()


class Script:
    """The script's steps against one station; :meth:`run` returns the transcript (plain JSON types)."""

    def __init__(self, gs: MemoryStation, sysid: int = SYSID):
        self.gs, self.sysid = gs, sysid
        self.out: dict = {"steps": {}}

    # ---------------------------------------------------------------- what the vehicle says
    def _beats(self, since: float = 0.0) -> list[tuple[float, object]]:
        return [(t, m) for t, m in list(self.gs.log) if t >= since and m.get_type() == "HEARTBEAT"
                and m.get_srcSystem() == self.sysid and m.type != ma.MAV_TYPE_GCS]

    def mode(self) -> str:
        return mode_name(decode_mode(self._beats()[-1][1].custom_mode))

    def _texts(self, since: float, until: float) -> list[tuple[float, str]]:
        """Joined texts (as the station joins them: the tab of PX4's event texts off) whose first chunk came in
        [since, until), with when it came."""
        joiner, done = protocol.StatustextJoiner(), []
        for t, m in list(self.gs.log):
            if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == self.sysid and t >= since:
                done += joiner.add(m.text, m.id, m.chunk_seq, t, tag=t)
        return [(t, whole) for t, whole in done + joiner.flush() if t < until]

    def _chunks(self, since: float) -> list[list]:
        return [[m.text.split("\x00", 1)[0], m.id, m.chunk_seq] for t, m in list(self.gs.log)
                if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == self.sysid and t >= since]

    def _position(self) -> np.ndarray:
        m = self.gs.every("LOCAL_POSITION_NED", self.sysid)[-1]
        return np.array([m.x, m.y, m.z])

    def _track(self, t0: float, hz: float) -> np.ndarray:
        """(K, 3) local NED positions as they arrived from ``t0`` on, the first at or after each 1/``hz`` s."""
        out, next_t = [], t0
        for t, m in list(self.gs.log):
            if t >= next_t and m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == self.sysid:
                out.append((m.x, m.y, m.z))
                next_t += 1 / hz
        return np.array(out)

    # ---------------------------------------------------------------- commands
    async def command(self, name: str, command: int, *params: float) -> dict:
        """Send a COMMAND_LONG; record every ACK of it and every text within the answer window."""
        t0 = clock.now()
        self.gs._command(self.sysid, command, params)
        await asyncio.sleep(ANSWER_WINDOW)
        acks = [m.result for t, m in list(self.gs.log) if t >= t0 and m.get_type() == "COMMAND_ACK"
                and m.get_srcSystem() == self.sysid and m.command == command]
        # the mode it is in after the command: the first heartbeat after the answer window
        await self.gs.wait("HEARTBEAT", self.sysid, timeout=2.0, since=clock.now(),
                           where=lambda m: m.type != ma.MAV_TYPE_GCS)
        step = {"acks": acks, "texts": [s for _, s in self._texts(t0, math.inf)], "mode": self.mode()}
        self.out["steps"][name] = step
        return step

    async def set_mode(self, name: str, mode: tuple[int, int]) -> dict:
        return await self.command(name, ma.MAV_CMD_DO_SET_MODE, ma.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *mode)

    async def arm(self, name: str, arm: bool = True) -> dict:
        return await self.command(name, ma.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    async def read_param(self, name: str, timeout: float = 1.0, tries: int = 3) -> dict | None:
        """A parameter's value, asked up to `tries` times: a UDP request or answer may be lost on a
        busy machine, as a ground station's retries allow for; a name PX4 ignores stays None."""
        t0 = clock.now()
        for _ in range(tries):
            self.gs.send(self.sysid, self.gs.mav.param_request_read_encode(self.sysid, 1, name.encode(), -1))
            await asyncio.sleep(timeout)
            got = [m for t, m in list(self.gs.log) if t >= t0 and m.get_type() == "PARAM_VALUE"
                   and m.get_srcSystem() == self.sysid and m.param_id == name]
            if got:
                break
        else:
            return None
        is_int = got[0].param_type in protocol.INT_PARAM_TYPES
        value = protocol.decode_param(got[0].param_value, is_int)
        return {"value": value if is_int else float(np.float32(value).round(4)), "int": is_int}

    # ---------------------------------------------------------------- the script
    async def run(self) -> dict:
        gs, out = self.gs, self.out
        self._heartbeat = gs.start_heartbeat(self.sysid)
        await self._boot()
        await self._requests()
        await self._refusals()
        await self._offboard()
        await self._datalink_and_land()
        await self._return()
        out["chunks"] = self._chunks(0.0)
        modes: dict[str, set] = {}
        for _, m in self._beats():
            modes.setdefault(mode_name(decode_mode(m.custom_mode)), set()).add(m.base_mode)
        out["base_modes"] = {name: sorted(flags) for name, flags in modes.items()}
        return out

    async def _boot(self) -> None:
        gs = self.gs
        await gs.wait("HEARTBEAT", self.sysid, timeout=60)
        first_t, first = self._beats()[0]
        # the first command PX4 hears: arming before its pre-arm checks pass
        early = await self.arm("arm_before_prearm")
        early["texts"] = early["texts"][:1]

        def ready():
            """pre-arm checks passed and STANDBY"""
            sys_status = gs.every("SYS_STATUS", self.sysid)
            return (bool(sys_status) and sys_status[-1].onboard_control_sensors_health & ma.MAV_SYS_STATUS_PREARM_CHECK
                    and self._beats()[-1][1].system_status == ma.MAV_STATE_STANDBY)

        await until(ready, 30)
        standby = next(t for t, m in self._beats() if m.system_status == ma.MAV_STATE_STANDBY)
        prearm = next(t for t, m in list(gs.log) if m.get_type() == "SYS_STATUS" and m.get_srcSystem() == self.sysid
                      and m.onboard_control_sensors_health & ma.MAV_SYS_STATUS_PREARM_CHECK)
        await asyncio.sleep(1.0)
        self.out["boot"] = {"base_mode": first.base_mode, "system_status": first.system_status,
                            "standby_s": round(standby - first_t, 2), "prearm_s": round(prearm - first_t, 2),
                            "mode": self.mode(), "autopilot": first.autopilot, "type": first.type,
                            "texts": [[s, round(t - first_t, 2)] for t, s in self._texts(first_t, math.inf)]}

    async def _requests(self) -> None:
        steps = self.out["steps"]
        await self.command("interval_unknown", ma.MAV_CMD_SET_MESSAGE_INTERVAL, UNKNOWN_MESSAGE, 100_000)
        await self.command("interval_local_position", ma.MAV_CMD_SET_MESSAGE_INTERVAL,
                           ma.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000)
        await self.command("request_unknown", ma.MAV_CMD_REQUEST_MESSAGE, UNKNOWN_MESSAGE)
        await self.command("request_autopilot_version", ma.MAV_CMD_REQUEST_MESSAGE,
                           ma.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        for s in steps.values():
            s.pop("mode")
        t0 = clock.now()
        self.out["params"] = {name: await self.read_param(name) for name in PARAMS}
        self.out["unknown_param"] = {"value": await self.read_param(UNKNOWN_PARAM, tries=1),
                                     "texts": [s for _, s in self._texts(t0, math.inf)]}

    async def _refusals(self) -> None:
        await self.set_mode("offboard_disarmed", OFFBOARD_MODE)
        await self.arm("arm_offboard_no_stream")
        await self.command("unsupported_command", ma.MAV_CMD_DO_SET_SERVO, 1, 1500)
        await self._fly_up("first")
        await self.arm("disarm_in_air", False)

    async def _takeoff(self, name: str) -> None:
        """NAV_TAKEOFF with every parameter NaN; its timeline until it has held for 2 s."""
        t0 = clock.now()
        await self.command(name, ma.MAV_CMD_NAV_TAKEOFF)

        def held():
            """take-off finished"""
            return self.mode() == "Hold"

        await until(held, 30)
        await asyncio.sleep(2.0)
        self.out[name] = self._timeline(t0)

    async def _offboard(self) -> None:
        gs, out = self.gs, self.out
        start = self._position()
        sp = {"mask": POS_VEL_YAW, "pos": tuple(start), "vel": (0.0, 0.0, 0.0), "yaw": 0.0}
        stream = gs.stream_setpoints(self.sysid, sp, SETPOINT_HZ)
        await asyncio.sleep(1.0)
        await self.set_mode("offboard", OFFBOARD_MODE)
        await asyncio.sleep(1.0)
        # a 5 m climb: a step of the position setpoint
        z0 = self._position()[2]
        sp["pos"] = (start[0], start[1], z0 - CLIMB)
        t0 = clock.now()
        await asyncio.sleep(6.0)
        z = self._track(t0, TRACE_HZ)[:6 * TRACE_HZ, 2]
        reached = np.flatnonzero(np.abs(z - (z0 - CLIMB)) < 0.05 * CLIMB)
        out["climb"] = {"s_to_95pct": round(reached[0] / TRACE_HZ, 2) if reached.size else None,
                        "overshoot_m": round(float(max(0.0, (z0 - CLIMB) - z.min())), 2),
                        "z": [round(float(v - z0), 2) for v in z]}
        # out and back at LEG_SPEED: a straight-line ramp of the setpoint with velocity feed-forward
        legs = []
        for direction in (1.0, -1.0):
            base = np.array(sp["pos"])
            t0 = clock.now()
            while (elapsed := clock.now() - t0) < LEG / LEG_SPEED + SETTLE:
                moving = elapsed < LEG / LEG_SPEED
                along = min(elapsed * LEG_SPEED, LEG)
                sp["pos"] = (base[0] + direction * along, base[1], base[2])
                sp["vel"] = (direction * LEG_SPEED if moving else 0.0, 0.0, 0.0)
                await asyncio.sleep(1 / SETPOINT_HZ)
            sp["vel"] = (0.0, 0.0, 0.0)
            x = direction * (self._track(t0, TRACE_HZ)[:, 0] - base[0])
            t = np.arange(len(x)) / TRACE_HZ
            ramp = t < LEG / LEG_SPEED
            lag = t[ramp] * LEG_SPEED - x[ramp]
            legs.append({"lag_end_m": round(float(lag[-1]), 2),
                         "lag_mean_m": round(float(lag[len(lag) // 2:].mean()), 2),  # its second half: steady
                         "overshoot_m": round(float(max(0.0, x.max() - LEG)), 2),
                         "error_end_m": round(float(abs(x[-1] - LEG)), 2), "x": [round(float(v), 2) for v in x]})
        out["legs"] = legs
        # the stream stops: the offboard-loss failsafe
        stream.cancel()
        t0 = clock.now()
        await self._until_disarmed()
        out["offboard_loss"] = self._timeline(t0)

    def _timeline(self, t0: float) -> dict:
        """Texts and mode changes from ``t0``, each with its time from ``t0``, and the height above where it was."""
        modes = []
        for t, m in self._beats(t0):
            name = mode_name(decode_mode(m.custom_mode))
            if not modes or modes[-1][0] != name:
                modes.append([name, round(t - t0, 2)])
        heights = -self._track(t0, TIMELINE_HZ)[:, 2]
        return {"texts": [[s, round(t - t0, 2)] for t, s in self._texts(t0, math.inf)], "modes": modes,
                "height": [round(h - heights[0], 2) for h in heights]}

    async def _until_disarmed(self) -> None:
        """Until the heartbeat shows it disarmed (by landing), and half a second more for the texts after it."""
        def disarmed():
            """disarmed by landing"""
            return not self._beats()[-1][1].base_mode & ma.MAV_MODE_FLAG_SAFETY_ARMED

        await until(disarmed, 60)
        await asyncio.sleep(0.5)

    async def _fly_up(self, name: str) -> None:
        await self.set_mode(f"{name}_hold", HOLD)
        await self.arm(f"{name}_arm")
        await self._takeoff(f"{name}_takeoff")

    async def _datalink_and_land(self) -> None:
        gs, out = self.gs, self.out
        await self._fly_up("second")
        # the ground-station link: no heartbeat for 12 s (COM_DL_LOSS_T 10 s), then back
        self._heartbeat.cancel()
        t0 = clock.now()
        await asyncio.sleep(12.0)
        back = clock.now()
        self._heartbeat = gs.start_heartbeat(self.sysid)
        await asyncio.sleep(3.0)
        out["datalink"] = self._timeline(t0) | {"back_s": round(back - t0, 2)}
        # NAV_LAND from the take-off height
        t0 = clock.now()
        await self.command("land", ma.MAV_CMD_NAV_LAND)
        await self._until_disarmed()
        out["land"] = self._timeline(t0)

    async def _return(self) -> None:
        await self._fly_up("third")
        t0 = clock.now()
        await self.command("rtl", ma.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        await self._until_disarmed()
        self.out["rtl"] = self._timeline(t0)


def record_px4(root: Path, work: Path) -> dict:
    """One run of the script against a fresh PX4 SITL instance (landed at the scenario's origin) on the wall clock."""
    scenario = load_scenario(SCENARIO, load_vehicle_types())
    fleet = Px4Fleet(root, work, scenario, np.zeros((1, 3)), first_instance=PX4_INSTANCE, sysids=[SYSID])

    async def fly() -> dict:
        gs = await UdpStation(API_PORT + PX4_INSTANCE).open()
        try:
            return await Script(gs).run()
        finally:
            gs.close()

    fleet.start()
    try:
        return {"source": "PX4 SITL SIH quadx (airframe 10040), stock parameters"} | asyncio.run(fly())
    finally:
        fleet.stop()
