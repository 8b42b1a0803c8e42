"""Where a campaign's tasks run: Ray, on a local instance it starts or on a cluster, or this machine's processes.

Both engines take the same tasks and yield ``(task, result)`` as each finishes, in whatever order
they finish: the driver stores every result as it comes. Each task asks for one CPU, so a
worker is a core. A task whose worker dies with it (a process killed, a node stopped) is run again
elsewhere, up to ``RETRIES`` times; past that it comes back as ``lost``, which a rerun tries again.

Ray is the engine (``pip install formation-gcs[campaign]``). Without Ray installed, and with
``--engine processes``, a pool of this machine's processes (``concurrent.futures``, spawned, one a
worker) runs the same tasks through the same interface.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from gcs.campaign.document import Task
from gcs.campaign.tasks import run_task

RETRIES = 3  # runs more of a task whose worker died: a node stopped mid-campaign loses one attempt of each task on it
AHEAD = 2  # tasks queued per worker beyond the one it runs: a freed worker starts the next at once


def lost(why: str) -> dict:
    return {"status": "lost", "reason": why, "passed": False, "metrics": {}, "files": {}, "seconds": 0.0,
            "host": "", "node": ""}


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


class RayEngine:
    """Ray: a local instance of ``workers`` CPUs (default: every core) or the cluster at ``address``."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        import ray

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # "local": a new instance of our own, never a cluster that happens to run on this machine (or did: Ray
            # remembers the last one's address)
            ray.init(address="local", num_cpus=workers or os.cpu_count(), include_dashboard=False,
                     log_to_driver=False)
        self.ray, self.workers, self.address = ray, workers, address

    def slots(self) -> int:
        """How many tasks run at once: ``workers``, else every CPU the cluster has now (nodes come and go)."""
        return self.workers or max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    def nodes(self) -> list[str]:
        return [n["NodeID"] for n in self.ray.nodes() if n["Alive"]]

    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict]]:
        ray = self.ray
        remote = ray.remote(num_cpus=1, max_retries=RETRIES)(run_task)
        queue, pending = list(reversed(tasks)), {}
        try:
            while queue or pending:
                while queue and len(pending) < self.slots() * (1 + AHEAD):
                    t = queue.pop()
                    pending[remote.remote(t.params)] = t
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    t = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                            ray.exceptions.ObjectLostError, ray.exceptions.TaskUnschedulableError) as exc:
                        result = lost(f"{type(exc).__name__} after {RETRIES} retries: {exc}")
                    yield t, result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        self.ray.shutdown()


class ProcessEngine:
    """A pool of ``workers`` spawned processes on this machine (default: every core), restarted when one dies."""

    name = "processes"

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1

    def slots(self) -> int:
        return self.workers

    def nodes(self) -> list[str]:
        return []

    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict]]:
        queue, attempts = list(reversed(tasks)), dict.fromkeys((t.key for t in tasks), 0)
        context = multiprocessing.get_context("spawn")  # never fork a process that may hold threads
        while queue:
            with ProcessPoolExecutor(self.workers, mp_context=context) as pool:
                pending = {}
                try:
                    while queue or pending:
                        while queue and len(pending) < self.workers * (1 + AHEAD):
                            t = queue.pop()
                            pending[pool.submit(run_task, t.params)] = t
                        done, _ = wait(pending, return_when=FIRST_COMPLETED)
                        for future in done:
                            result = future.result()  # BrokenProcessPool: a worker died
                            yield pending.pop(future), result
                except BrokenProcessPool as exc:
                    for t in pending.values():  # which task killed it is unknown: each loses an attempt
                        attempts[t.key] += 1
                        if attempts[t.key] > RETRIES:
                            yield t, lost(f"its worker process died {attempts[t.key]} times: {exc}")
                        else:
                            queue.append(t)
                finally:
                    for future in pending:
                        future.cancel()

    def close(self) -> None:
        pass


def engine(name: str | None, address: str | None, workers: int | None) -> RayEngine | ProcessEngine:
    """The engine by name; by default Ray where it is installed, else this machine's processes."""
    if name is None:
        name = "ray" if ray_available() or address else "processes"
    if name == "processes":
        if address:
            raise ValueError("--address names a Ray cluster: it needs the ray engine")
        return ProcessEngine(workers)
    if not ray_available():
        raise ValueError("Ray is not installed: pip install 'formation-gcs[campaign]' (or --engine processes)")
    return RayEngine(address, workers)
