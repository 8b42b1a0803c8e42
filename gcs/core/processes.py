"""The child processes the ground station's tools start: a `sim-bridge run` fleet, how to stop one, and how a
worker of the ground station's own dies with it.

A fleet says when it serves (:data:`SERVING` on its standard output, after any first-run compile), so that a
readiness timeout counts from there and never the compile before it.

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
import threading
from pathlib import Path

SERVING = "sim-bridge: serving"  # how the line starts that `sim-bridge run` prints once its vehicles answer


def sim_bridge_command() -> list[str]:
    """`sim-bridge` of this environment, found beside this Python when it is not on PATH."""
    return [shutil.which("sim-bridge") or str(Path(sys.executable).with_name("sim-bridge"))]


class SimBridge:
    """A `sim-bridge run` child with ``arguments``: its standard error (a first run's compile progress) goes to
    ours, its standard output is read for the line that says it serves."""

    def __init__(self, arguments: list[str]):
        self.process = subprocess.Popen([*sim_bridge_command(), "run", *arguments], stdout=subprocess.PIPE,
                                        text=True)
        self.serving = threading.Event()
        threading.Thread(target=self._read, name="sim-bridge-stdout", daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            if line.startswith(SERVING):
                self.serving.set()

    def wait_serving(self) -> None:
        """Block until the fleet serves, however long its compile takes; SystemExit if it exits first."""
        while not self.serving.wait(0.2):
            if self.process.poll() is not None:
                raise SystemExit(f"sim-bridge exited with {self.process.returncode} before it served its vehicles")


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
