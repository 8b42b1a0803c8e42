"""`gcs serve`: the links, the store, the mission manager and the API on one event loop.

The server binds to 127.0.0.1 unless told otherwise, and refuses any other address
without a strong GCS_API_TOKEN; requests must name it (or ``api.allowed_hosts``) as their Host.
Ctrl-C / SIGTERM tell every flying vehicle to hold and record the
missions as interrupted; a hard kill leaves that to PX4's failsafes and to the next start (the
planner's process and the request worker die with this one: gcs.core.processes.die_with_parent).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import os
import sys
import threading
import time
from pathlib import Path

import uvicorn

from gcs.core.settings import LogLevel, settings
from gcs.link.station import GroundStation
from gcs.station import oplog
from gcs.station.api.app import create_app
from gcs.station.api.auth import check_token
from gcs.station.config import ServeConfig, is_loopback, load_config
from gcs.station.manager import MissionManager
from gcs.station.store import Store, StoreError

GIL_SWITCH = 0.001  # s


def check_bind(host: str, token: str | None) -> None:
    if not is_loopback(host) and not token:
        raise SystemExit(f"refusing to serve on {host} without GCS_API_TOKEN (set it, or bind to 127.0.0.1)")
    check_token(token, public=not is_loopback(host))


class Server:
    """Everything `gcs serve` runs; ``started`` is set once the API answers."""

    def __init__(self, config: ServeConfig, token: str | None = None, log_level: LogLevel | None = None):
        """``log_level``: the operational log's (default: the settings' ``log_level``)."""
        self.config = config
        self.token = (token if token is not None else os.environ.get("GCS_API_TOKEN")) or None  # "": no token
        check_bind(config.api.host, self.token)
        oplog.configure(log_level or settings().log_level)
        m = config.mission
        self.station = GroundStation(config.urls, m.command_timeout, m.command_retries, config.keys(),
                                     config.pins(), m.setpoint_rate, config.forwards())
        self.manager = MissionManager(self.station, Store(config.database), m, config.runs)
        self.app = create_app(self.manager, self.token, config.api.hosts(), config.api.max_websockets)
        self.uvicorn = uvicorn.Server(uvicorn.Config(self.app, host=config.api.host, port=config.api.port,
                                                     log_level="warning", lifespan="off"))

    @property
    def started(self) -> bool:
        return self.uvicorn.started

    def start_thread(self, timeout: float = 30.0) -> Server:
        """Serve on a thread of its own (the demo and the tests); returns once the API answers."""
        self._thread = threading.Thread(target=asyncio.run, args=(self.run(),), name="gcs-serve", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self.started:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError(f"the API did not start on {self.config.api.host}:{self.config.api.port}")
            time.sleep(0.05)
        return self

    def stop_thread(self) -> None:
        self.uvicorn.should_exit = True
        self._thread.join(timeout=60)

    @property
    def url(self) -> str:
        return f"http://{self.config.api.host}:{self.config.api.port}/api/v1"

    async def run(self) -> None:
        # the GIL back to the event loop (the setpoint streams) within 1 ms of the store's thread taking it, not 5
        sys.setswitchinterval(GIL_SWITCH)
        # what is loaded now (numpy, torch, pydantic: hundreds of thousands of objects) stays: the collector never walks
        # it again, where a full collection of it would stop the loop for a long pause, now and then, under the API's
        # allocations
        gc.freeze()
        await self.station.start()
        lost_timeout = self.config.mission.lost_timeout
        watch = asyncio.get_running_loop().create_task(oplog.watch_vehicles(self.station, lost_timeout))
        try:
            await self.uvicorn.serve()
        finally:
            watch.cancel()
            await self.manager.shutdown()
            await self.station.stop()


def serve(config_path: Path, host: str | None = None, log_level: LogLevel | None = None) -> int:
    config = load_config(config_path)
    if host:
        config.api.host = host
    try:
        server = Server(config, log_level=log_level)
    except StoreError as exc:
        raise SystemExit(f"gcs serve: {exc}") from None
    base = f"http://{server.config.api.host}:{server.config.api.port}"
    print(f"gcs serve: console at {base}/, API at {base}/api/v1 (docs at {base}/api/v1/docs), "
          f"links {', '.join(server.config.urls) or 'none'}"
          + (f", MAVLink 2 signing on {len(server.config.keys())}" if server.config.keys() else "")
          + (f", forwarding to {', '.join(server.config.forwards())}" if server.config.forward else ""), flush=True)
    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C: uvicorn has stopped and the missions are recorded
        asyncio.run(server.run())
    return 0
