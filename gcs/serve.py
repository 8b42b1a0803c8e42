"""`gcs serve`: the links, the store, the mission manager and the API on one event loop.

The server binds to 127.0.0.1 unless told otherwise, and refuses any other address
without a strong GCS_API_TOKEN; requests must name it (or ``api.allowed_hosts``) as their Host.
Ctrl-C / SIGTERM tell every flying vehicle to hold and record the
missions as interrupted; a hard kill leaves that to PX4's failsafes and to the next start (the
planner's process and the request worker die with this one: gcs.processes.die_with_parent).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import ipaddress
import os
import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import uvicorn
from pydantic import BaseModel, ConfigDict, Field, FilePath, SecretStr, field_validator, model_validator

from gcs import oplog
from gcs.api.app import create_app
from gcs.api.auth import check_token
from gcs.core import px4
from gcs.core.configfile import load_model
from gcs.core.settings import LogLevel, settings
from gcs.link.connection import GCS_SYSID, LinkError, host_port, parse_url
from gcs.link.station import GroundStation
from gcs.mission.manager import MissionManager
from gcs.mission.settings import MissionSettings
from gcs.store import Store, StoreError

GIL_SWITCH = 0.001  # s


class ApiSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65535)] = 8600
    # Host names clients reach the station by, beyond the bind address (and localhost on loopback); a wildcard
    # bind (0.0.0.0, ::) without any takes every Host (DNS rebinding needs a browser on loopback: docs/api.md)
    allowed_hosts: list[str] = []
    max_websockets: Annotated[int, Field(ge=1, le=1000)] = 16  # telemetry clients at once; more are refused

    def hosts(self) -> list[str] | None:
        """What the Host header may name (None: anything)."""
        if _is_loopback(self.host):
            return [self.host, "localhost", "127.0.0.1", "::1", *self.allowed_hosts]
        if self.host in ("0.0.0.0", "::", "") and not self.allowed_hosts:
            return None
        return [self.host, *self.allowed_hosts]


class Signing(BaseModel):
    """A MAVLink 2 signing key: ``signing_key`` (64 hex digits, 32 bytes in base64, or a passphrase, hashed) or
    ``signing_key_file`` (a text file holding one); a secret, never shown (pydantic prints it as ``****``)."""

    model_config = ConfigDict(extra="forbid")
    signing_key: SecretStr | None = None
    signing_key_file: FilePath | None = None

    @model_validator(mode="after")
    def _one(self):
        if self.signing_key is not None and self.signing_key_file is not None:
            raise ValueError("signing_key and signing_key_file: give one of them")
        self.key()  # a key file that cannot be read, or an empty key, is an error of the config
        return self

    def key(self) -> bytes | None:
        if self.signing_key_file is not None:
            try:
                secret = self.signing_key_file.read_text().strip()
            except (OSError, UnicodeDecodeError) as exc:
                raise ValueError(f"signing_key_file {self.signing_key_file}: cannot read a key from it ({exc})") \
                    from None
            where = f"signing_key_file {self.signing_key_file}"
        elif self.signing_key is not None:
            secret, where = self.signing_key.get_secret_value().strip(), "signing_key"
        else:
            return None
        if not secret:
            raise ValueError(f"{where}: empty")
        return px4.signing_key(secret)


class LinkConfig(Signing):
    """A link (its URL, see gcs.link.connection) with its own signing key, if any (else the station's), and the
    addresses its vehicles send from where they are known (``vehicles``: sysid -> HOST:PORT, NAME:N on a memory
    hub), pinned before anyone is heard, so that no one can be heard as them first."""

    url: str
    vehicles: dict[Annotated[int, Field(ge=1, lt=GCS_SYSID)], str] = {}

    @model_validator(mode="after")
    def _checked(self):
        try:
            scheme = parse_url(self.url)[0]
        except LinkError as exc:
            raise ValueError(str(exc)) from None
        for sysid, address in self.vehicles.items():
            try:
                host_port(self.url, address)
            except LinkError:
                raise ValueError(f"vehicles.{sysid}: {address!r} is not HOST:PORT (the address it sends from)") \
                    from None
        if self.vehicles and scheme not in ("udpin", "memory"):
            raise ValueError(f"vehicles: link {self.url!r} has one peer (it is {scheme}): nothing to pin")
        return self

    def pins(self) -> dict[int, tuple[str, int]]:
        return {sysid: host_port(self.url, address) for sysid, address in self.vehicles.items()}


class ServeConfig(Signing):
    """gcs.yaml: ``signing_key`` or ``signing_key_file`` here signs every link that has none of its own."""

    links: list[LinkConfig] = []
    api: ApiSettings = ApiSettings()
    database: Path = Path("runs/gcs.sqlite")
    runs: Path = Path("runs")
    mission: MissionSettings = MissionSettings()

    @field_validator("links", mode="before")
    @classmethod
    def _urls(cls, links):
        """A link is its URL, or a mapping with its URL and its key."""
        return [{"url": link} if isinstance(link, str) else link for link in links] if isinstance(links, list) \
            else links

    @property
    def urls(self) -> list[str]:
        return [link.url for link in self.links]

    def pins(self) -> dict[str, dict[int, tuple[str, int]]]:
        """The configured vehicle addresses of each link that has any, by URL."""
        return {link.url: link.pins() for link in self.links if link.vehicles}

    def keys(self) -> dict[str, bytes]:
        """The signing key of each link that has one, by URL."""
        default = self.key()
        keys = {link.url: link.key() or default for link in self.links}
        return {url: key for url, key in keys.items() if key is not None}


def load_config(path: str | Path) -> ServeConfig:
    """Relative paths in the file are taken from the working directory, as on the command line."""
    return load_model(Path(path), ServeConfig)


def _is_loopback(host: str) -> bool:
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str, token: str | None) -> None:
    if not _is_loopback(host) and not token:
        raise SystemExit(f"refusing to serve on {host} without GCS_API_TOKEN (set it, or bind to 127.0.0.1)")
    check_token(token, public=not _is_loopback(host))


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
                                     config.pins())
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
        watch = asyncio.get_running_loop().create_task(oplog.watch_vehicles(self.station))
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
          + (f", MAVLink 2 signing on {len(server.config.keys())}" if server.config.keys() else ""), flush=True)
    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C: uvicorn has stopped and the missions are recorded
        asyncio.run(server.run())
    return 0
