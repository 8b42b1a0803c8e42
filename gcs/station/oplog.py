"""The station's operational log: Python logging under ``gcs``, each line with its mission and its vehicle.

Every module logs to ``logging.getLogger(__name__)``; :func:`configure` (``gcs serve``) sets the
level of the whole ``gcs`` tree (``log_level`` in the settings, ``gcs serve --log-level``) and
writes it to stderr. A record carries the mission of the task that logged it (the mission's task
and every task it starts run in :func:`mission_context`), or ``extra={"mission": id}``, and a
vehicle given as ``extra={"sysid": n}``; ``-`` where there is none. Each mission's lines, and those
about its vehicles while it runs, also go to ``runs/<id>/mission.log`` (:class:`MissionLog`).
:func:`watch_vehicles` logs each vehicle found, lost and back (`gcs serve` runs it; testbed's virtual rig
does not: its wake-ups change the order of events on virtual time, and recorded flights must repeat).
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import logging
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from gcs.core import clock
from gcs.core.settings import LogLevel
from gcs.mission.watch import lost

NONE = "-"  # a record's mission or vehicle where it has none
FORMAT = "%(asctime)s.%(msecs)03dZ %(levelname)s %(name)s mission=%(mission)s sysid=%(sysid)s %(message)s"
WATCH_PERIOD = 0.5  # s between looks at the vehicles: a loss is logged within this of the lost timeout
ROOT = logging.getLogger("gcs")
_mission = contextvars.ContextVar("mission", default=NONE)
log = logging.getLogger(__name__)


class _Context(logging.Filter):
    """Gives every record its ``mission`` and ``sysid`` (on handlers: records of child loggers skip ROOT's filters)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not hasattr(record, "mission"):
            record.mission = _mission.get()
        if not hasattr(record, "sysid"):
            record.sysid = NONE
        return True


def _formatter() -> logging.Formatter:
    formatter = logging.Formatter(FORMAT, "%Y-%m-%dT%H:%M:%S")
    formatter.converter = time.gmtime
    return formatter


class _Stderr(logging.StreamHandler):
    """The station-wide handler (one: :func:`configure` replaces it)."""


def configure(level: LogLevel) -> None:
    """The ``gcs`` tree at ``level``, to stderr."""
    ROOT.setLevel(level.upper())
    for old in [h for h in ROOT.handlers if isinstance(h, _Stderr)]:
        ROOT.removeHandler(old)
    handler = _Stderr(sys.stderr)
    handler.addFilter(_Context())
    handler.setFormatter(_formatter())
    ROOT.addHandler(handler)


def console_level(level: LogLevel) -> None:
    """Only records at ``level`` or above to stderr; the mission logs keep the tree's level."""
    for handler in ROOT.handlers:
        if isinstance(handler, _Stderr):
            handler.setLevel(level.upper())


@contextlib.contextmanager
def mission_context(mission_id: str) -> Iterator[None]:
    """Tasks created inside belong to the mission: their records (and their own tasks') carry its id."""
    token = _mission.set(mission_id)
    try:
        yield
    finally:
        _mission.reset(token)


class MissionLog(logging.FileHandler):
    """``path`` gets, from now until :meth:`close`, the mission's records and those about its vehicles that belong to
    no mission (a vehicle found or lost, a link's alert about it)."""

    def __init__(self, path: Path, mission_id: str, sysids: Iterable[int]):
        super().__init__(path, encoding="utf-8", delay=True)  # opened at the first record: an error then is handled
        self.mission_id, self.sysids = mission_id, set(sysids)
        self.error: str | None = None
        self.addFilter(_Context())
        self.setFormatter(_formatter())
        ROOT.addHandler(self)

    def filter(self, record: logging.LogRecord) -> bool:
        return bool(super().filter(record)) and (record.mission == self.mission_id
                                                 or (record.mission == NONE and record.sysid in self.sysids))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            super().emit(record)
        except OSError:  # the file's opening (the write's errors come to handleError already)
            self.handleError(record)

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 (logging.Handler's name)
        """A write that fails (a full disk, a read-only folder) ends this file, said once on stderr with ``error``;
        the mission flies on and its records still go to stderr."""
        exc = sys.exc_info()[1]
        if not isinstance(exc, OSError):
            super().handleError(record)
            return
        ROOT.removeHandler(self)
        if self.stream is not None:
            with contextlib.suppress(OSError):
                self.stream.close()
            self.stream = None
        if self.error is None:
            self.error = f"{self.baseFilename} cannot be written: {exc.strerror or exc}"
            log.error("mission log stopped: %s", self.error, extra={"mission": self.mission_id})

    def close(self) -> None:
        ROOT.removeHandler(self)
        with contextlib.suppress(OSError):  # its last lines on a full disk: handleError has said so
            super().close()


async def watch_vehicles(station, lost_timeout: float) -> None:
    """Log every vehicle of ``station`` when first heard, when lost (:func:`gcs.mission.watch.lost`, after
    ``lost_timeout`` s: as the missions and the console judge it) and when heard again; runs until cancelled."""
    gone: dict[int, bool] = {}
    while True:
        now = clock.now()
        for sysid, vehicle in list(station.vehicles.items()):
            why = lost(vehicle.state, now, lost_timeout)
            if sysid not in gone:
                log.info("vehicle %d found on %s", sysid, vehicle.link.url, extra={"sysid": sysid})
            elif why is not None and not gone[sysid]:
                log.warning("vehicle %d lost: %s", sysid, why, extra={"sysid": sysid})
            elif gone[sysid] and why is None:
                log.info("vehicle %d heard again", sysid, extra={"sysid": sysid})
            gone[sysid] = why is not None
        await asyncio.sleep(WATCH_PERIOD)
