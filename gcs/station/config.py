"""The station's configuration file (configs/gcs.yaml): its API, its MAVLink links and their signing, the other
ground stations it forwards them to, its database and runs folder, and how its missions are flown
(:class:`gcs.mission.settings.MissionSettings`).

Every field is checked when the file is read, so a wrong value stops `gcs serve` with the field's name before
anything binds or flies.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, FilePath, SecretStr, field_validator, model_validator

from gcs.core import px4
from gcs.core.configfile import load_model
from gcs.core.px4 import GCS_SYSID
from gcs.link.connection import LinkError, host_port, parse_url
from gcs.link.forward import parse_forward
from gcs.mission.settings import MissionSettings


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
        if is_loopback(self.host):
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


class ForwardConfig(BaseModel):
    """Another ground station (``url``: udpout:HOST:PORT) that hears every vehicle; ``allow_commands``: what it sends
    a vehicle goes there (else it is dropped, read-only)."""

    model_config = ConfigDict(extra="forbid")
    url: str
    allow_commands: bool = False

    @field_validator("url")
    @classmethod
    def _address(cls, url: str) -> str:
        try:
            parse_forward(url)
        except LinkError as exc:
            raise ValueError(str(exc)) from None
        return url


class ServeConfig(Signing):
    """gcs.yaml: ``signing_key`` or ``signing_key_file`` here signs every link that has none of its own."""

    links: list[LinkConfig] = []
    forward: list[ForwardConfig] = []
    api: ApiSettings = ApiSettings()
    database: Path = Path("runs/gcs.sqlite")
    runs: Path = Path("runs")
    mission: MissionSettings = MissionSettings()

    @field_validator("links", "forward", mode="before")
    @classmethod
    def _urls(cls, entries):
        """A link or a forward is its URL, or a mapping with its URL and more."""
        return [{"url": e} if isinstance(e, str) else e for e in entries] if isinstance(entries, list) else entries

    @field_validator("forward")
    @classmethod
    def _once(cls, forwards: list[ForwardConfig]) -> list[ForwardConfig]:
        urls = [f.url for f in forwards]
        for k, url in enumerate(urls):
            if url in urls[:k]:
                raise ValueError(f"forward.{k}.url: {url!r} is forward.{urls.index(url)} already")
        return forwards

    def forwards(self) -> dict[str, bool]:
        """Each forward's URL, and whether it may send the vehicles commands."""
        return {f.url: f.allow_commands for f in self.forward}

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


def is_loopback(host: str) -> bool:
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
