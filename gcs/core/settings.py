"""Where vehicle types, scenarios and trained models are found (the user's folders first, then the packaged ones),
and the level of the station's operational log (``log_level``, ``FORMATION_GCS_LOG_LEVEL``).

One settings object read from, highest priority first, the command line (``gcs --models DIR ...``),
the environment (``FORMATION_GCS_VEHICLE_TYPES``, ``FORMATION_GCS_SCENARIOS``,
``FORMATION_GCS_MODELS``: folders separated by ``os.pathsep``) and a YAML settings file
(``FORMATION_GCS_SETTINGS``, default ``$XDG_CONFIG_HOME/formation-gcs/settings.yaml``). The
packaged defaults, the configuration files of ``configs/`` (the package ``gcs.configs``) and the
trained models of ``gcs/core/data/models/``, come through ``importlib.resources``, so a wheel install
finds them as a checkout does. docs/settings.md describes every source.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Literal

from pydantic import DirectoryPath, field_validator
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    YamlConfigSettingsSource,
)

ENV_PREFIX = "FORMATION_GCS_"
SETTINGS_FILE_ENV = ENV_PREFIX + "SETTINGS"
# pip unpacks wheels, so the package data is a real folder; an editable install maps gcs.configs to configs/
CONFIGS = Path(str(files("gcs.configs")))
MODELS = Path(str(files("gcs.core.data"))) / "models"
PAPER_SCENARIO = CONFIGS / "scenarios" / "paper.yaml"
PAPER_FLEET = CONFIGS / "fleets" / "paper4.yaml"
GUSTY_WIND = CONFIGS / "wind" / "gusty.yaml"
STATION_CONFIG = CONFIGS / "gcs.yaml"

LogLevel = Literal["debug", "info", "warning", "error"]  # of the station's operational log (gcs.station.oplog)
Folders = Annotated[list[DirectoryPath], NoDecode]  # the environment gives them as a PATH-like string


def settings_file() -> Path:
    """The YAML settings file: $FORMATION_GCS_SETTINGS (which must exist), else the user's config folder's (which
    may not)."""
    if os.environ.get(SETTINGS_FILE_ENV):
        path = Path(os.environ[SETTINGS_FILE_ENV])
        if not path.is_file():
            raise FileNotFoundError(f"settings file {path} ({SETTINGS_FILE_ENV}) does not exist")
        return path
    config_home = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return config_home / "formation-gcs" / "settings.yaml"


class Settings(BaseSettings):
    """The user's folders, each searched before the packaged defaults (a missing folder is an error), and the level
    of the station's log."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid", frozen=True)

    vehicle_types: Folders = []  # folders of vehicle-type files (*.yaml); a type shadows a packaged one by name
    scenarios: Folders = []  # folders of scenario files, found by file name without .yaml
    models: Folders = []  # folders of trained predictors (<type>_<architecture>.pt); `gcs train` writes to the first
    log_level: LogLevel = "info"

    @field_validator("vehicle_types", "scenarios", "models", mode="before")
    @classmethod
    def _split(cls, value):
        if isinstance(value, str):
            return [part for part in value.split(os.pathsep) if part]
        return value

    @classmethod
    def settings_customise_sources(cls, settings_cls: type[BaseSettings], init_settings: PydanticBaseSettingsSource,
                                   env_settings: PydanticBaseSettingsSource, **_: PydanticBaseSettingsSource):
        """The command line (init), the environment, the settings file: no .env or secrets directory."""
        return init_settings, env_settings, YamlConfigSettingsSource(settings_cls, yaml_file=settings_file())

    @property
    def vehicle_type_dirs(self) -> list[Path]:
        return [*self.vehicle_types, CONFIGS / "vehicles"]

    @property
    def scenario_dirs(self) -> list[Path]:
        return [*self.scenarios, CONFIGS / "scenarios"]

    @property
    def model_dirs(self) -> list[Path]:
        return [*self.models, MODELS]

    @property
    def model_output(self) -> Path:
        """Where `gcs train` writes: the user's first model folder, else the packaged one (a checkout's)."""
        return self.model_dirs[0]

    def find_scenario(self, name: str | Path) -> Path:
        """A scenario file by path, or by name (``paper``) in the scenario folders."""
        path = Path(name)
        if path.is_file():
            return path
        if path.parent == Path("."):
            for folder in self.scenario_dirs:
                for candidate in (folder / path, folder / f"{path}.yaml"):
                    if candidate.is_file():
                        return candidate
        raise FileNotFoundError(f"scenario {str(name)!r}: no such file, nor in "
                                f"{', '.join(map(str, self.scenario_dirs))}")

    def find_model(self, file_name: str) -> Path:
        """The first model folder's ``file_name``; where none has it, the last candidate (for its error)."""
        candidates = [folder / file_name for folder in self.model_dirs]
        return next((c for c in candidates if c.is_file()), candidates[-1])


def settings() -> Settings:
    """The settings now: read afresh, so that a changed environment (or the CLI's, below) always applies."""
    return Settings()


def find_scenario(name: str | Path) -> Path:
    """A scenario file by path or by name in the scenario folders of the settings now."""
    return settings().find_scenario(name)


def configure(vehicle_types: list[Path] | None = None, scenarios: list[Path] | None = None,
              models: list[Path] | None = None, settings_path: Path | None = None) -> Settings:
    """Apply command-line overrides: validated as the file and environment are, then put into this process's
    environment, which the planner's process and every sim-bridge child inherit."""
    if settings_path is not None:
        os.environ[SETTINGS_FILE_ENV] = str(settings_path)
    overrides = {k: v for k, v in (("vehicle_types", vehicle_types), ("scenarios", scenarios), ("models", models))
                 if v is not None}
    result = Settings(**overrides)
    for name in overrides:
        os.environ[ENV_PREFIX + name.upper()] = os.pathsep.join(str(p) for p in getattr(result, name))
    return result
