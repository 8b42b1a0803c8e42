"""A mission's MAVLink telemetry log (.tlog) and its result JSON, under the runs folder.

The .tlog format is MAVProxy's and QGroundControl's: each message's wire bytes after a
big-endian uint64 timestamp in microseconds since the Unix epoch; pymavlink's mavlogdump
reads it. The station's links hand every message in both directions to :meth:`write`, stamped
with :func:`gcs.core.clock.wall` (virtual on a virtual-time loop).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path


class TlogRecorder:
    def __init__(self, folder: Path):
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.path = folder / "flight.tlog"
        self._file = self.path.open("wb")
        self.messages = 0

    def write(self, buf: bytes, wall_time: float) -> None:
        if self._file is not None:
            self._file.write(struct.pack(">Q", int(wall_time * 1e6)) + buf)
            self.messages += 1

    def close(self, result: dict | None) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        (self.folder / "result.json").write_text(json.dumps(result, indent=2))
