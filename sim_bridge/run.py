"""Pacing a :class:`~sim_bridge.fleet.SimFleet`: against the wall clock in a thread or in the foreground
(:class:`Runner`), or on the event loop's clock (:func:`run_on_clock`).

One chunk at a time: step the fleet, then sleep until the wall clock has caught up with
simulated time divided by the speed factor. A run that falls behind does not sprint to
catch up (the vehicles would see bursts of telemetry time); it records the lag and goes on.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from gcs.core import clock
from sim_bridge.fleet import SimFleet

MAX_LAG = 0.2  # s of wall clock behind schedule after which the schedule restarts from now


@dataclass
class RunStats:
    chunks: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0  # process CPU time while running (all threads)
    late_chunks: int = 0  # chunks that finished after their wall-clock deadline
    max_lag_s: float = 0.0  # the furthest behind its wall-clock deadline a chunk finished (within MAX_LAG)
    resyncs: int = 0  # times the lag passed MAX_LAG and the schedule restarted


class Runner:
    """Run ``fleet`` at ``speed`` x real time until :meth:`stop` (or ``duration`` simulated seconds)."""

    def __init__(self, fleet: SimFleet, speed: float = 1.0):
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.fleet = fleet
        self.speed = speed
        self.stats = RunStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def run(self, duration: float | None = None) -> RunStats:
        fleet, stats = self.fleet, self.stats
        start = wall0 = time.perf_counter()
        cpu0, first = time.process_time(), fleet.now
        sim0 = first  # the pacing origin; a resync moves it, the duration still counts from ``first``
        while not self._stop.is_set() and (duration is None or fleet.now - first < duration - 1e-9):
            fleet.step()
            stats.chunks += 1
            ahead = (fleet.now - sim0) / self.speed - (time.perf_counter() - wall0)
            if ahead > 0:
                self._stop.wait(ahead)
            elif ahead < -MAX_LAG:
                stats.resyncs += 1
                wall0, sim0 = time.perf_counter(), fleet.now
            elif ahead < 0:
                stats.late_chunks += 1
                stats.max_lag_s = max(stats.max_lag_s, -ahead)
        stats.wall_s += time.perf_counter() - start
        stats.cpu_s += time.process_time() - cpu0
        return stats

    def request_stop(self) -> None:
        """Ask the loop to end after its current chunk (safe from a signal handler)."""
        self._stop.set()

    def _guarded(self, duration):
        try:
            self.run(duration)
        except BaseException as exc:  # surfaced to the thread's owner by stop()
            self.error = exc

    def start(self, duration: float | None = None) -> Runner:
        """Run in a background thread."""
        self._thread = threading.Thread(target=self._guarded, args=(duration,), name="sim-bridge", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.request_stop()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self.error is not None:
            raise self.error

    def __enter__(self) -> Runner:
        return self.start()

    def __exit__(self, *exc) -> None:
        try:
            self.stop()
        finally:
            self.fleet.close()


async def run_on_clock(fleet: SimFleet) -> None:
    """Step ``fleet`` on the running loop's clock, one chunk per ``chunk_ms``, until cancelled.

    For a fleet in the ground station's process on :class:`~gcs.core.clock.VirtualTimeLoop`
    (its endpoints on in-memory transports): each chunk is due at ``start + k * chunk`` on
    :func:`~gcs.core.clock.now`, so simulated time and the loop's time advance together. On a
    busy real loop a late chunk is flown when it can, never skipped.
    """
    chunk = fleet.config.chunk_ms / 1e3
    start = clock.now()
    k = 0
    while True:
        fleet.step()
        k += 1
        await clock.sleep_until(start + k * chunk)
