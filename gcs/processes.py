"""The child processes the ground station's tools start: a `sim-bridge run` fleet, and how to stop one.

A child is stopped as a user stops it, with SIGINT (Ctrl-C), so that it shuts down in order
(the fleet writes its statistics, the ground station marks its missions); one that does not
end within the timeout is killed.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path


def sim_bridge_command() -> list[str]:
    """`sim-bridge` of this environment, found beside this Python when it is not on PATH."""
    return [shutil.which("sim-bridge") or str(Path(sys.executable).with_name("sim-bridge"))]


def stop(process: subprocess.Popen | None, timeout: float = 20.0) -> None:
    if process is None or process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
