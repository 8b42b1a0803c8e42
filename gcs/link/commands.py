"""COMMAND_LONG with ACK tracking: retries on silence, clear errors for refusals and timeouts.

As MAVSDK does with PX4 (docs/px4.md): unused parameters are NaN, a silent command is resent
with ``confirmation`` counting up, and IN_PROGRESS keeps the wait open.

PX4 answers every DO_SET_MODE twice: ACCEPTED at once (1-4 ms on SITL), then its commander's
verdict 8 ms later, TEMPORARILY_REJECTED for a mode it cannot fly (the other commands the
station sends were answered once). So a DO_SET_MODE's ACCEPTED stands only if no refusal
follows within :data:`ACK_QUIET`. A COMMAND_ACK names its command, not which sending of it it
answers, so a command is sent only once the last one of its id can no longer be answered:
:data:`ACK_QUIET` after the latest ACK of that id, and, after a command tried more than once
or never answered (each try may still be answered), as long after its last try as its answer
took after its first (or its timeout) and :data:`ACK_QUIET` more. An ACK of another command
id never answers a command.
"""

from __future__ import annotations

import asyncio
import math

from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock

RESULT_NAMES = {k: v.name.removeprefix("MAV_RESULT_") for k, v in mavlink.enums["MAV_RESULT"].items()}
COMMAND_NAMES = {k: v.name.removeprefix("MAV_CMD_") for k, v in mavlink.enums["MAV_CMD"].items()}
ACCEPTED, IN_PROGRESS = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS
ACK_QUIET = 0.1  # s: how long a second ACK may follow the first (PX4's: 8 ms after it on SITL)
ANSWERED_TWICE = frozenset({mavlink.MAV_CMD_DO_SET_MODE})  # PX4 ACKs these at once, then with its verdict


class CommandError(RuntimeError):
    """A command the vehicle refused or never answered; ``result`` None means no ACK."""

    def __init__(self, sysid: int, command: int, result: int | None, detail: str = ""):
        self.sysid, self.command, self.result = sysid, command, result
        what = COMMAND_NAMES.get(command, str(command))
        outcome = "no COMMAND_ACK" if result is None else RESULT_NAMES.get(result, str(result))
        super().__init__(f"vehicle {sysid}: {what} failed: {outcome}{': ' + detail if detail else ''}")


class _Answers:
    """The final ACKs one command has had, and when the first came."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        self.results: list[int] = []
        self.first = loop.create_future()  # done at the first


class CommandTracker:
    """Pending commands of one vehicle, keyed by command id (one of each at a time, as MAVLink allows)."""

    def __init__(self):
        self._pending: dict[int, _Answers] = {}
        self._answerable_until: dict[int, float] = {}  # command id -> until when an ACK may still come for a past one

    def _answerable(self, command: int, until: float) -> None:
        self._answerable_until[command] = max(self._answerable_until.get(command, -math.inf), until)

    def on_ack(self, msg, now: float) -> None:
        """A COMMAND_ACK for this vehicle, arriving at ``now`` (the loop's clock)."""
        self._answerable(msg.command, now + ACK_QUIET)
        answers = self._pending.get(msg.command)
        if answers is None or msg.result == IN_PROGRESS:
            return
        answers.results.append(msg.result)
        if not answers.first.done():
            answers.first.set_result(now)

    async def run(self, send, sysid: int, command: int, params, timeout: float, retries: int) -> None:
        """``send(msg)`` sends; raises CommandError unless ACCEPTED within ``retries`` x ``timeout`` (and, for a
        command PX4 answers twice, refused by no ACK within :data:`ACK_QUIET` after)."""
        p = [math.nan if x is None else float(x) for x in params] + [math.nan] * (7 - len(params))
        while (wait := self._answerable_until.get(command, -math.inf) - clock.now()) > 0:
            await asyncio.sleep(wait)  # a late or second ACK of the last one of this id would be taken for this one's
        answers = self._pending[command] = _Answers(asyncio.get_running_loop())
        attempt, first = 0, clock.now()
        sent = first
        try:
            for attempt in range(retries):
                send(mavlink.MAVLink_command_long_message(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, command, attempt, *p))
                sent = clock.now()
                try:
                    await asyncio.wait_for(asyncio.shield(answers.first), timeout)
                except TimeoutError:
                    continue
                if command in ANSWERED_TWICE and answers.results[0] == ACCEPTED:
                    await asyncio.sleep(ACK_QUIET)  # for the verdict that may follow
                refused = [r for r in answers.results if r != ACCEPTED]
                if refused:
                    raise CommandError(sysid, command, refused[0])
                return
            raise CommandError(sysid, command, None, f"{retries} tries {timeout} s apart")
        finally:
            if attempt > 0 or not answers.first.done():  # another try, or this unanswered one, may be answered yet:
                # as long after its last try as the answer that came took after the first (or the timeout)
                slowest = answers.first.result() - first if answers.first.done() else timeout
                self._answerable(command, sent + max(timeout, slowest) + ACK_QUIET)
            if self._pending.get(command) is answers:
                del self._pending[command]
