"""One clock for every schedule: the running event loop's time, real or virtual.

Every schedule in the station and the simulator reads :func:`now` and waits with
:func:`sleep_until`, so the same code runs on the wall clock (the default event loop, whose
time is ``time.monotonic()``) or on virtual time (:class:`VirtualTimeLoop`), where hours of
schedule pass in seconds and a test of a 30 s flight is decided by its events, not by how
busy the machine is. :func:`wall` is the Unix time that goes with :func:`now` (for .tlog
stamps and MAVLink signing), virtual too on a virtual loop.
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


def run_virtual(main: Callable[[], Awaitable[T]], start: float = 0.0) -> T:
    """Run the coroutine ``main()`` to its end on a fresh :class:`VirtualTimeLoop`."""
    loop = VirtualTimeLoop(start)
    try:
        return loop.run_until_complete(main())
    finally:
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()
