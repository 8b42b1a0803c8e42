"""The child processes the ground station's tools start: a `sim-bridge run` fleet, how to stop one, and how a
worker of the ground station's own dies with it.

A child is stopped as a user stops it, with SIGINT (Ctrl-C), so that it shuts down in order
(the fleet writes its statistics, the ground station marks its missions); one that does not
end within the timeout is killed. A worker (the planner's process) asks Linux for a SIGKILL
when its parent dies (:func:`die_with_parent`), so that not even a SIGKILLed `gcs serve`
leaves one behind, nor multiprocessing's resource tracker, which exits when the last holder of
its pipe (the worker inherits one end) is gone.
"""

from __future__ import annotations

import ctypes
import os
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


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent: int) -> None:
    """In a child: be SIGKILLed when ``parent`` dies; exit now if it already has (it died before the request).

    Linux sends the signal when the *thread* that started the child ends: the planner's worker is started from
    the thread of the ground station's event loop, which lives as long as the ground station."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent:
        os._exit(1)
