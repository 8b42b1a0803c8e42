"""The project's numba kernels: how they are compiled and where the machine code is kept.

Every kernel is compiled with :func:`kernel`, never with ``numba.njit`` directly, so that one place decides:

- **The cache folder.** Numba checks only the source file of the function it caches, not the files that
  function calls into, so the cache lives in a folder named after a hash of every kernel module's source:
  editing any of them can never run stale machine code. The hash covers where the package lies too, because
  numba files its cache by the source's path: a second install (a wheel in another venv) gets a folder, and a
  first compile, of its own. The folder is under ``$NUMBA_CACHE_DIR``, else ``$XDG_CACHE_HOME``
  (``~/.cache``), and shared by every process of the same install.
- **The options.** Plain ``cache=True``. ``parallel=True`` is left out because every caller runs its kernels on
  one thread (the planner and the simulator share two cores with the rest of the station) and the parallel
  pass is the costliest part of a compile. ``inline=True`` marks the few small helpers of the vehicle model
  that are called every simulated millisecond, where inlining pays for its compile time
  (bench/cold_start.py measures both sides).

:func:`compile_once` runs a package's compile jobs once per cache folder, with progress and under a file lock,
before anything waits on its kernels (``gcs warmup`` runs them all).
"""

from __future__ import annotations

import hashlib
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numba
from filelock import FileLock, Timeout

from gcs.core.progress import progress_bar

PACKAGE = Path(__file__).resolve().parent.parent  # gcs/
MARKER = b"\n@kernel"  # how a kernel module is recognised among the package's sources: a decorated function


def cache_dir() -> Path:
    """The folder named after numba's version, the package's location and this module and every kernel module as
    they are (each source read once, at import)."""
    digest = hashlib.sha256(f"{numba.__version__} {PACKAGE}".encode())
    this = Path(__file__).resolve()
    for path in sorted(PACKAGE.rglob("*.py")):
        source = path.read_bytes()
        if path == this or MARKER in source:
            digest.update(path.relative_to(PACKAGE).as_posix().encode() + source)
    base = os.environ.get("NUMBA_CACHE_DIR") or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return Path(base) / "formation-gcs" / f"numba-{digest.hexdigest()[:16]}"


CACHE_DIR = cache_dir()
numba.config.CACHE_DIR = str(CACHE_DIR)


def kernel(function=None, *, inline: bool = False):
    """Compile ``function`` with numba in nopython mode, cached in :data:`CACHE_DIR`; ``inline`` inlines it into
    its callers (``@kernel(inline=True)``)."""
    decorate = numba.njit(cache=True, **({"inline": "always"} if inline else {}))
    return decorate if function is None else decorate(function)


@dataclass(frozen=True)
class CompileJob:
    """One piece of real work whose first run compiles some kernels: ``run()`` is called once per cache."""

    name: str
    run: Callable[[], object]


@contextmanager
def _ticking(bar, interval: float = 1.0):
    """Redraw ``bar`` every ``interval`` seconds while a job runs, so that its clock shows the compile is alive."""
    stop = threading.Event()
    def tick() -> None:
        while not stop.wait(interval):
            bar.refresh()
    thread = threading.Thread(target=tick, name="compile-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def compiled(group: str) -> bool:
    """Whether ``group``'s kernels are in :data:`CACHE_DIR` (its jobs ran there to the end)."""
    return (CACHE_DIR / f"{group}.compiled").is_file()


def compile_once(group: str, jobs: Sequence[CompileJob], about_s: float, file: IO[str] | None = None) -> float:
    """Compile ``group``'s kernels into :data:`CACHE_DIR` unless they are there; the seconds it took (0 if cached).

    Says so with progress on ``file`` (default standard error), since it is minutes of a first run that would
    otherwise look like a hang. A file lock per group makes every other process that asks for the group meanwhile
    wait for this one rather than compile the same kernels beside it; numba then loads what it wrote.
    """
    if compiled(group):
        return 0.0
    file = sys.stderr if file is None else file
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    lock = FileLock(CACHE_DIR / f"{group}.lock")
    try:
        lock.acquire(timeout=0)
    except Timeout:
        print(f"another process is compiling the kernels into {CACHE_DIR}; waiting for it", file=file, flush=True)
        lock.acquire()
    try:
        if compiled(group):
            return 0.0
        print(f"compiling the {group} kernels (first run only, about {about_s:.0f} s) into {CACHE_DIR}",
              file=file, flush=True)
        started = time.perf_counter()
        with progress_bar(file, total=len(jobs), desc=f"compiling {group}", unit="job", postfix=jobs[0].name,
                          bar_format="{desc}: {n}/{total} {bar:20} {elapsed} of about " + f"{about_s:.0f} s"
                          + "{postfix}") as bar, _ticking(bar):
            for job in jobs:
                bar.set_postfix_str(job.name)
                job.run()
                bar.update()
        seconds = time.perf_counter() - started
        (CACHE_DIR / f"{group}.compiled").write_text(f"{seconds:.1f}\n")
        print(f"compiled the {group} kernels in {seconds:.0f} s", file=file, flush=True)
        return seconds
    finally:
        lock.release()
