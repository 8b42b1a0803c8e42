"""The formation: which vehicles fly, of which type, at which offset from the virtual leader.

It is the ``formation`` section of a scenario document (``configs/scenarios/*.yaml``).
Offsets are in the ENU world frame, metres, relative to the virtual leader (paper section 4.2).
A formation is given either vehicle by vehicle (``vehicles``: sysid, type, offset) or as a shape
and a count (``shape``, :class:`Shape`: a line, column, wedge, grid, circle or sphere shell of
slots ``spacing`` apart, facing ``heading_deg``, and a type, a list of types or a mix such as
``{quad_a: 32, quad_b: 32}``). A shape's slots belong to no vehicle: which vehicle takes which is
the least total distance from where the vehicles stand (:func:`assign_slots`).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from scipy.optimize import linear_sum_assignment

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


class Shape(BaseModel):
    """A formation as a shape: ``count`` slots ``spacing`` apart around the leader, facing ``heading_deg``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: Literal["line", "column", "wedge", "grid", "circle", "sphere"]
    spacing: Annotated[float, Field(ge=MIN_SEPARATION, le=100, allow_inf_nan=False)] = 3.0  # m between neighbours
    # one type name (with count), a list of one name per vehicle, or a mix: name -> how many
    types: str | Annotated[list[Annotated[str, Field(min_length=1)]], Field(min_length=1, max_length=254)] | \
        dict[str, Annotated[int, Field(ge=1, le=254)]]
    count: Annotated[int, Field(ge=1, le=254)] | None = None  # vehicles; implied by a list or a mix
    # degrees, ENU (0 east, 90 north): where the shape's front faces; in a scenario, toward the target by default
    heading_deg: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)] = 0.0
    first_sysid: Annotated[int, Field(ge=1, le=254)] = 1  # the vehicles are first_sysid, first_sysid + 1, ...

    @model_validator(mode="after")
    def _count_agrees(self) -> Shape:
        implied = len(self.types) if isinstance(self.types, list) else sum(self.types.values()) \
            if isinstance(self.types, dict) else None
        if implied is None and self.count is None:
            raise ValueError(f"count: how many {self.types} vehicles (a single type needs a count)")
        if implied is not None and self.count is not None and self.count != implied:
            raise ValueError(f"count: {self.count}, but the types give {implied} vehicles")
        if self.first_sysid + self.size - 1 > 254:
            raise ValueError(f"first_sysid: {self.first_sysid} + {self.size} vehicles passes sysid 254")
        return self

    @property
    def size(self) -> int:
        if isinstance(self.types, list):
            return len(self.types)
        return sum(self.types.values()) if isinstance(self.types, dict) else self.count

    def type_names(self) -> list[str]:
        """One type name per vehicle; a mix interleaved, so that every type spreads over the shape."""
        if isinstance(self.types, str):
            return [self.types] * self.size
        if isinstance(self.types, list):
            return list(self.types)
        out, given = [], dict.fromkeys(self.types, 0)
        for k in range(self.size):  # next: the type furthest behind its share of the first k + 1
            name = max(self.types, key=lambda n: (self.types[n] * (k + 1) / self.size - given[n], -list(
                self.types).index(n)))
            given[name] += 1
            out.append(name)
        return out

    def offsets(self) -> np.ndarray:
        """(count, 3): every slot's offset from the leader, ENU, in the shape's order (the front first)."""
        n, d = self.size, self.spacing
        k = np.arange(n, dtype=np.float64)
        if self.kind == "line":  # abreast, centred on the leader
            local = np.column_stack([np.zeros(n), (k - (n - 1) / 2) * d, np.zeros(n)])
        elif self.kind == "column":  # one behind another, the leader's slot first
            local = np.column_stack([-k * d, np.zeros(n), np.zeros(n)])
        elif self.kind == "wedge":  # the leader's slot at the point, then a pair a row back, left and right
            row = np.ceil(k / 2)
            side = np.where(k % 2 == 1, 1.0, -1.0) * (k > 0)
            local = np.column_stack([-row * d, side * row * d, np.zeros(n)])
        elif self.kind == "grid":  # rows across the heading, as square as the count allows, centred
            cols = math.ceil(math.sqrt(n))
            rows = math.ceil(n / cols)
            r, c = k // cols, k % cols
            local = np.column_stack([((rows - 1) / 2 - r) * d, (c - (cols - 1) / 2) * d, np.zeros(n)])
        elif self.kind == "circle":  # neighbours a spacing apart on the ring
            radius = 0.0 if n == 1 else d / (2 * math.sin(math.pi / n))
            a = 2 * math.pi * k / n
            local = np.column_stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)])
        else:  # sphere shell: a Fibonacci lattice scaled so that the closest two are a spacing apart
            z = 1 - 2 * (k + 0.5) / n
            a = math.pi * (3 - math.sqrt(5)) * k
            unit = np.column_stack([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z])
            closest = min((float(np.linalg.norm(unit[i] - unit[j])) for i, j in itertools.combinations(range(n), 2)),
                          default=1.0)
            local = (unit - unit.mean(axis=0)) * d / closest  # centred on the leader: a small lattice is lopsided
        h = math.radians(self.heading_deg)  # the local x axis is the heading
        turn = np.array([[math.cos(h), -math.sin(h), 0.0], [math.sin(h), math.cos(h), 0.0], [0.0, 0.0, 1.0]])
        return np.round(local @ turn.T, 9)

    def vehicles(self) -> list[dict]:
        return [{"sysid": self.first_sysid + k, "type": name, "offset": offset}
                for k, (name, offset) in enumerate(zip(self.type_names(), self.offsets().tolist(), strict=True))]


class Formation(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    leader_start: Vec3 = [0.0, 0.0, 0.0]
    vehicles: Annotated[list[FormationVehicle], Field(min_length=1, max_length=255)]
    # what the vehicles were made of, when given as a shape: its slots are assignable. Left out of a dump, which
    # names every vehicle (and reads back as a formation given vehicle by vehicle, its slots as they were given)
    shape: Shape | None = Field(default=None, exclude=True)

    @model_validator(mode="before")
    @classmethod
    def _from_shape(cls, data):
        """A shape becomes the vehicles it stands for; its own errors name their field under ``shape``."""
        if not isinstance(data, dict) or "shape" not in data or data["shape"] is None:
            return data
        if "vehicles" in data:
            raise ValueError("give the formation's vehicles or its shape, not both")
        try:
            shape = Shape.model_validate(data["shape"])
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(map(str, ("shape", *first["loc"])))
            raise ValueError(f"{where}: {first['msg']}") from None
        return {**data, "vehicles": shape.vehicles()}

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

    def with_slots(self, slots: np.ndarray) -> Formation:
        """The same vehicles, vehicle k at this formation's offset ``slots[k]`` (a permutation of its slots)."""
        offsets = self.offsets[np.asarray(slots)]
        return self.model_copy(update={"vehicles": [v.model_copy(update={"offset": o.tolist()})
                                                    for v, o in zip(self.vehicles, offsets, strict=True)]})

    def vehicle_types(self, known: dict[str, VehicleType] | None = None) -> list[VehicleType]:
        """The type of each vehicle, in order; unknown names are an error naming the vehicle."""
        known = load_vehicle_types() if known is None else known
        for k, v in enumerate(self.vehicles):
            if v.type not in known:
                raise FormationError(f"formation.vehicles.{k}.type: unknown vehicle type {v.type!r} "
                                     f"(known: {', '.join(sorted(known))})")
        return [known[v.type] for v in self.vehicles]


def assign_slots(positions: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Which slot each vehicle takes, (N,) indices into ``slots``: the least total distance from ``positions``
    (N, 3) to the slots (M >= N, 3), so that no two vehicles' straight ways to their slots cross."""
    cost = np.linalg.norm(np.asarray(positions)[:, None, :] - np.asarray(slots)[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    return cols[np.argsort(rows)]


def load_formation(path: str | Path) -> Formation:
    """The ``formation`` section of a scenario file."""
    return load_model(path, Formation, FormationError, section="formation")
