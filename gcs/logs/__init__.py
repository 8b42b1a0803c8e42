"""Real flights read from their logs, for learning how a vehicle flies: PX4's ULog and MAVLink's .tlog.

:func:`read_log` gives one :class:`~gcs.logs.flight.Streams` per vehicle in the file; its
``segments(dt)`` are the offboard flying on the predictor's grid.
"""

from __future__ import annotations

from pathlib import Path

from gcs.logs.flight import LogError, Segment, Streams

__all__ = ["LOG_SUFFIXES", "LogError", "Segment", "Streams", "is_log", "read_log"]

LOG_SUFFIXES = (".ulg", ".tlog", ".tlog.gz")


def is_log(path: str | Path) -> bool:
    """Whether ``path`` names a flight log :func:`read_log` reads, by its suffix."""
    return Path(path).name.endswith(LOG_SUFFIXES)


def read_log(path: str | Path) -> list[Streams]:
    """Each vehicle of a .ulg (one) or a .tlog / .tlog.gz (every vehicle that sent a heartbeat)."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    if path.suffix == ".ulg":
        from gcs.logs.ulog import read_ulog

        return [read_ulog(path)]
    if is_log(path):  # a .tlog or .tlog.gz
        from gcs.logs.tlog_vehicles import read_tlog_vehicles

        return read_tlog_vehicles(path)
    raise LogError(f"{path}: not a flight log this reads (.ulg, .tlog or .tlog.gz)")
