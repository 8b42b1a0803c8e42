"""The formation: which vehicles fly, of which type, at which offset from the virtual leader.

It is the ``formation`` section of a scenario document (``configs/scenarios/*.yaml``).
Offsets are in the ENU world frame, metres, relative to the virtual leader (paper section 4.2).
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gcs.core.configfile import load_model
from gcs.core.vehicle_types import VehicleType, load_vehicle_types

Vec3 = Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1e4, le=1e4)]],
                 Field(min_length=3, max_length=3)]
MIN_SEPARATION = 1.0  # m between any two nominal positions: two arm spans plus margin


class FormationError(ValueError):
    """A formation that cannot be flown, with the file and field that say why."""


class FormationVehicle(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    sysid: Annotated[int, Field(ge=1, le=255)]  # MAVLink system id
    type: Annotated[str, Field(min_length=1)]
    offset: Vec3


class Formation(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    leader_start: Vec3 = [0.0, 0.0, 0.0]
    vehicles: Annotated[list[FormationVehicle], Field(min_length=1, max_length=255)]

    @model_validator(mode="after")
    def _distinct_and_separated(self) -> Formation:
        seen: dict[int, int] = {}
        for k, v in enumerate(self.vehicles):
            if v.sysid in seen:
                raise ValueError(f"vehicles.{k}.sysid: {v.sysid} is already used by vehicles.{seen[v.sysid]}")
            seen[v.sysid] = k
        offsets = self.offsets
        for a, b in itertools.combinations(range(len(offsets)), 2):
            gap = float(np.linalg.norm(offsets[a] - offsets[b]))
            if gap < MIN_SEPARATION:
                raise ValueError(f"vehicles.{b}.offset: {gap:.2f} m from vehicles.{a}, "
                                 f"closer than the {MIN_SEPARATION} m minimum separation")
        return self

    @property
    def offsets(self) -> np.ndarray:
        return np.array([v.offset for v in self.vehicles], dtype=np.float64)

    def vehicle_types(self, known: dict[str, VehicleType] | None = None) -> list[VehicleType]:
        """The type of each vehicle, in order; unknown names are an error naming the vehicle."""
        known = load_vehicle_types() if known is None else known
        for k, v in enumerate(self.vehicles):
            if v.type not in known:
                raise FormationError(f"formation.vehicles.{k}.type: unknown vehicle type {v.type!r} "
                                     f"(known: {', '.join(sorted(known))})")
        return [known[v.type] for v in self.vehicles]


def load_formation(path: str | Path) -> Formation:
    """The ``formation`` section of a scenario file."""
    return load_model(path, Formation, FormationError, section="formation")
