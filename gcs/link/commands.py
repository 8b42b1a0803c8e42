"""COMMAND_LONG with ACK tracking: retries on silence, clear errors for refusals and timeouts.

As MAVSDK does with PX4: unused parameters are NaN, a silent command is resent
with ``confirmation`` counting up, and IN_PROGRESS keeps the wait open.
"""

from __future__ import annotations

import asyncio
import math

from pymavlink.dialects.v20 import common as mavlink

RESULT_NAMES = {k: v.name.removeprefix("MAV_RESULT_") for k, v in mavlink.enums["MAV_RESULT"].items()}
COMMAND_NAMES = {k: v.name.removeprefix("MAV_CMD_") for k, v in mavlink.enums["MAV_CMD"].items()}
ACCEPTED, IN_PROGRESS = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS


class CommandError(RuntimeError):
    """A command the vehicle refused or never answered; ``result`` None means no ACK."""

    def __init__(self, sysid: int, command: int, result: int | None, detail: str = ""):
        self.sysid, self.command, self.result = sysid, command, result
        what = COMMAND_NAMES.get(command, str(command))
        outcome = "no COMMAND_ACK" if result is None else RESULT_NAMES.get(result, str(result))
        super().__init__(f"vehicle {sysid}: {what} failed: {outcome}{': ' + detail if detail else ''}")


class CommandTracker:
    """Pending commands of one vehicle, keyed by command id (one of each at a time, as MAVLink allows)."""

    def __init__(self):
        self._pending: dict[int, asyncio.Future] = {}

    def on_ack(self, msg) -> None:
        fut = self._pending.get(msg.command)
        if fut is not None and not fut.done():
            if msg.result == IN_PROGRESS:
                return
            fut.set_result(msg.result)

    async def run(self, send, sysid: int, command: int, params, timeout: float, retries: int) -> None:
        """``send(msg)`` sends; raises CommandError unless ACCEPTED within ``retries`` x ``timeout``."""
        p = [math.nan if x is None else float(x) for x in params] + [math.nan] * (7 - len(params))
        loop = asyncio.get_running_loop()
        fut = self._pending[command] = loop.create_future()
        try:
            for attempt in range(retries):
                send(mavlink.MAVLink_command_long_message(sysid, 1, command, attempt, *p))
                try:
                    result = await asyncio.wait_for(asyncio.shield(fut), timeout)
                except TimeoutError:
                    continue
                if result != ACCEPTED:
                    raise CommandError(sysid, command, result)
                return
            raise CommandError(sysid, command, None, f"{retries} tries {timeout} s apart")
        finally:
            if self._pending.get(command) is fut:
                del self._pending[command]
