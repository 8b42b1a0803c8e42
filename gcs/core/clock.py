"""One clock for every schedule: the running event loop's time, real or virtual.

Every schedule in the station and the simulator reads :func:`now` and waits with
:func:`sleep_until`, so the same code runs on the wall clock (the default event loop, whose
time is ``time.monotonic()``) or on virtual time (:class:`VirtualTimeLoop`), where hours of
schedule pass in seconds and a test of a 30 s flight is decided by its events, not by how
busy the machine is. :func:`wall` is the Unix time that goes with :func:`now` (for .tlog
stamps and MAVLink signing), virtual too on a virtual loop. :class:`ScaledTimeLoop` runs a
fixed number of times faster than the wall clock, for a simulator that does (PX4 SIH's
speed factor): every timeout and rate of the station then keeps its meaning in the
simulator's time.
"""

from __future__ import annotations

import asyncio
import selectors
import time
import weakref
from collections.abc import Awaitable, Callable
from typing import TypeVar

T = TypeVar("T")
_wall_offsets: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # loop -> wall time at loop time 0


def now() -> float:
    """Seconds on the running loop's clock (monotonic: only differences mean anything)."""
    return asyncio.get_running_loop().time()


async def sleep_until(t: float) -> None:
    """Wait until :func:`now` reaches ``t`` (at once if it has)."""
    await asyncio.sleep(max(0.0, t - now()))


def wall() -> float:
    """Unix time on the running loop's clock: the wall clock as :func:`now` advances it."""
    loop = asyncio.get_running_loop()
    offset = _wall_offsets.get(loop)
    if offset is None:
        offset = _wall_offsets[loop] = time.time() - loop.time()
    return offset + loop.time()


class _JumpingSelector(selectors.DefaultSelector):
    """Polls for I/O without waiting; where the loop would wait for its next timer, time jumps there instead."""

    def __init__(self, advance: Callable[[float], None]):
        super().__init__()
        self._advance = advance

    def select(self, timeout: float | None = None):
        ready = super().select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:  # no timer at all: only I/O or another thread can wake the loop
            return super().select(None)
        self._advance(timeout)
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop on virtual time: whenever nothing is ready to run, its clock jumps to the next timer.

    Work done between two awaits takes no virtual time; code that must be charged for its
    compute time (the planner) sleeps for what it measured. Threads and sockets still work,
    but virtual time does not wait for them: keep them out of what is timed.
    """

    def __init__(self, start: float = 0.0):
        self._virtual_time = float(start)
        super().__init__(_JumpingSelector(self._jump))

    def time(self) -> float:
        return self._virtual_time

    def _jump(self, seconds: float) -> None:
        self._virtual_time += seconds


class _ScaledSelector(selectors.DefaultSelector):
    """Waits the loop's timeouts on the wall clock, ``speed`` times shorter."""

    def __init__(self, speed: float):
        super().__init__()
        self._speed = speed

    def select(self, timeout: float | None = None):
        return super().select(None if timeout is None else timeout / self._speed)


class ScaledTimeLoop(asyncio.SelectorEventLoop):
    """An event loop whose clock runs ``speed`` times as fast as the wall clock (from 0 at its start)."""

    def __init__(self, speed: float):
        if not speed > 0:
            raise ValueError(f"a clock's speed must be positive, not {speed}")
        self._speed, self._started = float(speed), time.monotonic()
        super().__init__(_ScaledSelector(self._speed))

    def time(self) -> float:
        return (time.monotonic() - self._started) * self._speed


def run_scaled(main: Callable[[], Awaitable[T]], speed: float) -> T:
    """Run the coroutine ``main()`` to its end on a fresh :class:`ScaledTimeLoop` (on the usual loop at speed 1)."""
    return asyncio.run(main()) if speed == 1 else _run_on(ScaledTimeLoop(speed), main)


def run_virtual(main: Callable[[], Awaitable[T]], start: float = 0.0) -> T:
    """Run the coroutine ``main()`` to its end on a fresh :class:`VirtualTimeLoop`."""
    return _run_on(VirtualTimeLoop(start), main)


def _run_on(loop: asyncio.AbstractEventLoop, main: Callable[[], Awaitable[T]]) -> T:
    try:
        return loop.run_until_complete(main())
    finally:
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()
