"""The mission/scenario document: map, obstacles, geodetic origin, formation, target, planner settings.

One schema for the offline planner and the REST mission upload. Parsing is two passes:
pydantic checks types, ranges and finiteness field by field; then :func:`semantic_errors`
checks what needs several fields at once (starts and target inside the map and clear of
every obstacle, known vehicle types, memory limits). Every problem comes back as
(field path, message), so the API can answer 422 with the path.
"""

from __future__ import annotations

import math
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from gcs.core.configfile import DocumentError, read_document
from gcs.core.fields import Finite, Positive, Strict, Vec2, Vec3
from gcs.core.formation import Formation
from gcs.core.geofence import FenceGeometry, Geofence
from gcs.core.methods import LEARNED, METHOD_NAMES, PREDICTORS, model_file, predictor_of
from gcs.core.settings import settings
from gcs.core.vehicle_types import VehicleType, load_vehicle_types

MAX_CELLS = 20_000_000  # grid cells: each field is 4 bytes a cell, and a map has four of them
MAX_OBSTACLES = 2_000


class ScenarioError(DocumentError):
    """An invalid scenario: ``errors`` lists (field path, message) pairs."""


class GeodeticOrigin(Strict):
    """Where the world frame's origin (the virtual leader's start) is on the Earth (WGS-84)."""

    latitude: Annotated[float, Field(ge=-90, le=90, allow_inf_nan=False)] = 47.397742  # PX4 SITL's default home
    longitude: Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)] = 8.545594
    altitude: Annotated[float, Field(ge=-500, le=9000, allow_inf_nan=False)] = 488.0  # m AMSL


class _Corners(Strict):
    """An axis-aligned volume between corners ``min`` and ``max`` (world ENU, m)."""

    min: Vec3
    max: Vec3

    @model_validator(mode="after")
    def _ordered(self):
        for k, (lo, hi) in enumerate(zip(self.min, self.max, strict=True)):
            if hi <= lo:
                raise ValueError(f"max[{k}] = {hi} must exceed min[{k}] = {lo}")
        return self


class MapBounds(_Corners):
    """The planning volume (world ENU, m) and the grid resolution of its obstacle fields."""

    resolution: Annotated[float, Field(gt=0.05, le=50, allow_inf_nan=False)] = 1.0


    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(np.ceil((hi - lo) / self.resolution)) + 1 for lo, hi in zip(self.min, self.max, strict=True))

    def contains(self, p) -> bool:
        return all(lo <= x <= hi for lo, x, hi in zip(self.min, p, self.max, strict=True))


class Cylinder(Strict):
    """A vertical cylinder standing from ``bottom`` to ``top`` (m)."""

    kind: Literal["cylinder"] = "cylinder"
    center: Vec2
    radius: Positive
    bottom: Finite = 0.0
    top: Finite

    @model_validator(mode="after")
    def _tall(self) -> Cylinder:
        if self.top <= self.bottom:
            raise ValueError(f"top = {self.top} must exceed bottom = {self.bottom}")
        return self

    def distance(self, p) -> np.ndarray:
        """Distance from points ``p`` (..., 3) to the solid (0 inside)."""
        p = np.asarray(p, dtype=np.float64)
        radial = np.maximum(0.0, np.hypot(p[..., 0] - self.center[0], p[..., 1] - self.center[1]) - self.radius)
        vertical = np.maximum(0.0, np.maximum(self.bottom - p[..., 2], p[..., 2] - self.top))
        return np.hypot(radial, vertical)


class Box(_Corners):
    """An axis-aligned box from corner ``min`` to corner ``max`` (m)."""

    kind: Literal["box"] = "box"


    def distance(self, p) -> np.ndarray:
        """Distance from points ``p`` (..., 3) to the solid (0 inside)."""
        p = np.asarray(p, dtype=np.float64)
        gap = np.maximum(0.0, np.maximum(np.asarray(self.min) - p, p - np.asarray(self.max)))
        return np.linalg.norm(gap, axis=-1)


Obstacle = Annotated[Cylinder | Box, Field(discriminator="kind")]


class ApfSettings(Strict):
    """Improved APF constants (paper section 3.2); the step size and k_rep are MOPSO's to choose."""

    k_att: Positive = 1.0
    # rho_0, m: obstacles farther than this do not repel; it must cover the formation's radius plus the
    # vehicles' lag in turns, or the vehicles graze what the leader passes
    influence_distance: Positive = 8.0
    exponent: Annotated[int, Field(ge=1, le=5)] = 2  # n
    escape_angle: Annotated[float, Field(gt=0, lt=np.pi, allow_inf_nan=False)] = 0.35  # eps_1, rad
    escape_balance: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.5  # eps_2, share of |F_att|
    escape_gain: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 0.5  # mu


class MopsoSettings(Strict):
    particles: Annotated[int, Field(ge=2, le=500)] = 16
    iterations: Annotated[int, Field(ge=1, le=200)] = 2
    archive: Annotated[int, Field(ge=2, le=500)] = 30
    inertia: Annotated[float, Field(ge=0, le=1.5)] = 0.5
    cognitive: Annotated[float, Field(ge=0, le=4)] = 1.5
    social: Annotated[float, Field(ge=0, le=4)] = 1.5
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0


class Range(Strict):
    low: Positive
    high: Positive

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.high < self.low:
            raise ValueError(f"high = {self.high} is below low = {self.low}")
        return self


class PlannerSettings(Strict):
    method: Literal[METHOD_NAMES] = "proposed"
    predictor: Literal[PREDICTORS] = "cnn_lstm_stream"
    step_range: Range = Range(low=0.001, high=0.01)  # Delta_r, m per 1 ms (paper section 3.5)
    rp_range: Range = Range(low=10.0, high=100.0)  # k_rep
    fixed_step: Positive = 0.01  # apf-fixed: paper methods 1 (0.01) and 2 (0.005)
    fixed_rp: Positive = 20.0
    apf: ApfSettings = ApfSettings()
    mopso: MopsoSettings = MopsoSettings()
    # m/s^2: the leader's velocity (speed and direction) changes by at most this, below the vehicles' 5 m/s^2 per
    # axis, so that the formation can follow every plan (on the paper scenario 4 leaves formation stability short of
    # the 100 % that 3.5 gives: docs/planning.md)
    max_acceleration: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = 3.5
    time_limit: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = 120.0  # s of flight
    arrival_tolerance: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = 1.0  # m, leader to target
    # a larger fleet's candidates are scored on this many of its vehicles (gcs.planning.scoring); no more: all of them
    scoring_vehicles: Annotated[int, Field(ge=2, le=255)] = 8


class Scenario(Strict):
    name: Annotated[str, Field(min_length=1, max_length=100)]
    description: Annotated[str, Field(max_length=2000)] = ""
    origin: GeodeticOrigin = GeodeticOrigin()
    map: MapBounds
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_OBSTACLES, default_factory=list)]
    safety_distance: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = 2.0  # d_0, m
    # m beyond the larger vehicle's size that two vehicles keep apart (gcs.planning.separation); a fleet flying on
    # GPS outdoors wants more (the MRS group flies with 3 m)
    separation_margin: Annotated[float, Field(ge=0, le=50, allow_inf_nan=False)] = 0.5
    formation: Formation
    target: Vec3
    planner: PlannerSettings = PlannerSettings()
    geofence: Geofence | None = None

    @model_validator(mode="before")
    @classmethod
    def _shape_faces_the_target(cls, data):
        """A formation given as a shape with no heading faces from the leader's start toward the target. Anything
        malformed is left as it came, for the validation proper to name."""
        formation = data.get("formation") if isinstance(data, dict) else None
        shape = formation.get("shape") if isinstance(formation, dict) else None
        if not isinstance(shape, dict) or "heading_deg" in shape:
            return data
        try:
            start, target = formation.get("leader_start", [0, 0, 0]), data["target"]
            heading = math.degrees(math.atan2(float(target[1]) - float(start[1]), float(target[0]) - float(start[0])))
        except (KeyError, TypeError, ValueError, IndexError):
            return data
        if not math.isfinite(heading):
            return data
        return {**data, "formation": {**formation, "shape": {**shape, "heading_deg": round(heading, 6)}}}

    def starts(self) -> np.ndarray:
        """Nominal start of every vehicle: leader start plus its offset (N, 3)."""
        return np.asarray(self.formation.leader_start) + self.formation.offsets

    @cached_property
    def fence(self) -> FenceGeometry | None:
        """The geofence in local metres, measured (None without one)."""
        return None if self.geofence is None else FenceGeometry(self.geofence.local(self.origin))

    def clearance(self, points) -> np.ndarray:
        """Distance from points (..., 3) to what the fleet keeps its safety distance from: the nearest obstacle
        surface or the geofence's walls and ceiling, exact (0 inside an obstacle or outside the fence; inf without
        either)."""
        out = self.obstacle_clearance(points)
        return out if self.fence is None else np.minimum(out, self.fence.distance(points))

    def obstacle_clearance(self, points) -> np.ndarray:
        """Distance from points (..., 3) to the nearest obstacle surface, exact (0 inside; inf without obstacles)."""
        points = np.asarray(points, dtype=np.float64)
        out = np.full(points.shape[:-1], np.inf)
        for ob in self.obstacles:
            out = np.minimum(out, ob.distance(points))
        return out


def semantic_errors(s: Scenario, known_types: dict[str, VehicleType]) -> list[tuple[str, str]]:
    """Problems that need several fields: memory limits, map containment, clearances, vehicle types."""
    errors = []
    cells = int(np.prod(s.map.shape))
    if cells > MAX_CELLS:
        errors.append(("map.resolution", f"{s.map.shape} = {cells:,} grid cells exceeds the {MAX_CELLS:,} limit; "
                       "use a coarser resolution or a smaller map"))
    points = [("target", s.target), ("formation.leader_start", s.formation.leader_start)]
    shape = s.formation.shape  # a shape's vehicles are named by their slot in it, not by a field never written
    points += [(f"formation.shape (slot {k}, sysid {v.sysid})" if shape else f"formation.vehicles.{k}.offset", p)
               for k, (v, p) in enumerate(zip(s.formation.vehicles, s.starts().tolist(), strict=True))]
    for loc, p in points:
        if not s.map.contains(p):
            errors.append((loc, f"{_fmt(p)} lies outside the map {_fmt(s.map.min)}..{_fmt(s.map.max)}"))
        for k, ob in enumerate(s.obstacles):
            gap = float(ob.distance(p))
            if gap < s.safety_distance:
                where = "inside" if gap == 0 else f"{gap:.2f} m from"
                errors.append((loc, f"{_fmt(p)} is {where} obstacles.{k}, within the safety distance "
                               f"{s.safety_distance} m"))
    if s.fence is not None:
        errors += _outside_fence(s, points, known_types)
    unknown = {}  # where a type was given -> its name: each vehicle's field, or the shape's types once a name
    for k, v in enumerate(s.formation.vehicles):
        if v.type not in known_types:
            where = ("formation.shape.types", v.type) if shape else (f"formation.vehicles.{k}.type",)
            unknown.setdefault(where, v.type)
    errors += [(where[0], f"unknown vehicle type {name!r} (known: {', '.join(sorted(known_types))})")
               for where, name in unknown.items()]
    if not unknown:
        errors += too_close(s, known_types)
    errors += _missing_models(s)
    return errors


def _outside_fence(s: Scenario, points: list[tuple[str, list[float]]],
                   known_types: dict[str, VehicleType]) -> list[tuple[str, str]]:
    """A fence that does not hold the start and the target with the safety distance, or that a vehicle cannot
    store. The starts are on the ground, below any floor, which only the target is judged by; the formation is
    judged at the target, every slot."""
    fence = s.geofence
    at_target = [(f"the target's slot {k} (sysid {v.sysid})", p) for k, (v, p) in enumerate(zip(
        s.formation.vehicles, (np.asarray(s.target) + s.formation.offsets).tolist(), strict=True))]
    judged = [(loc, p) for loc, p in points if loc != "target"] + at_target
    errors = []
    for where, what, margins in s.fence.parts(np.array([p for _, p in judged])):
        for (loc, p), margin in zip(judged, margins.tolist(), strict=True):
            if margin >= s.safety_distance:
                continue
            side = (f"{margin:.2f} m inside" if margin >= 0.005 else "on" if margin > -0.005
                    else f"{-margin:.2f} m on the wrong side of")
            errors.append((where, f"{loc.replace('formation.', '')} at {_fmt(p)} is {side} {what}, within the "
                           f"safety distance {s.safety_distance:g} m: the fence must hold it"))
            break  # the first point each part fails says what is wrong
    floor = fence.min_altitude + s.safety_distance
    if s.target[2] < floor:
        errors.append(("geofence.min_altitude", f"the target's height {s.target[2]:g} m is below the floor "
                       f"{fence.min_altitude:g} m and the safety distance {s.safety_distance:g} m"))
    short = sorted((known_types[name].fence_points, name) for name in {v.type for v in s.formation.vehicles}
                   if name in known_types and known_types[name].fence_points < fence.points())
    if short:
        errors.append(("geofence", f"{fence.points()} fence items (one per polygon vertex, one per circle) exceed "
                       f"what {', '.join(f'vehicle type {name} stores ({limit})' for limit, name in short)}"))
    return errors


def too_close(s: Scenario, known_types: dict[str, VehicleType]) -> list[tuple[str, str]]:
    """Two slots nearer each other than the pair's separation minimum (the larger vehicle's size, twice its reach,
    plus ``separation_margin``): a formation that could not keep its own vehicles apart."""
    vehicles = s.formation.vehicles
    offsets = s.formation.offsets
    size = np.array([2.0 * known_types[v.type].reach for v in vehicles])
    i, j = np.triu_indices(len(vehicles), 1)
    gap = np.linalg.norm(offsets[i] - offsets[j], axis=-1)
    need = np.maximum(size[i], size[j]) + s.separation_margin
    errors = []
    for k in np.flatnonzero(gap < need)[:5]:  # the first few say what is wrong
        a, b = int(i[k]), int(j[k])
        where = (f"formation.shape (slots {a} and {b}, sysids {vehicles[a].sysid} and {vehicles[b].sysid})"
                 if s.formation.shape else f"formation.vehicles.{b}.offset")
        errors.append((where, f"{gap[k]:.2f} m from vehicles.{a}, nearer than their separation minimum "
                       f"{need[k]:.2f} m (the larger vehicle's size {max(size[a], size[b]):.2f} m plus "
                       f"separation_margin {s.separation_margin:g} m)"))
    return errors


def _missing_models(s: Scenario) -> list[tuple[str, str]]:
    """A trained predictor needs a model file for every vehicle type it flies: missing, the planner could only fail
    at start."""
    predictor = predictor_of(s.planner.method, s.planner.predictor)
    if predictor not in LEARNED:
        return []
    found = settings()
    missing = sorted({v.type for v in s.formation.vehicles
                      if not found.find_model(model_file(predictor, v.type)).is_file()})
    if not missing:
        return []
    how = "learn one from its logs (gcs learn)" if predictor == "response" else "train one (gcs train)"
    return [("planner.predictor", f"no trained {predictor} model for vehicle type{'s' if len(missing) > 1 else ''} "
             f"{', '.join(missing)} ({', '.join(model_file(predictor, t) for t in missing)} in none of "
             f"{', '.join(map(str, found.model_dirs))}): {how}, or choose another of {', '.join(PREDICTORS)}")]


def _fmt(p) -> str:
    return "(" + ", ".join(f"{x:g}" for x in p) + ")"


def parse_scenario(doc, known_types: dict[str, VehicleType] | None = None, source: str = "") -> Scenario:
    """Validate a scenario document (a mapping, as from YAML or JSON); raises ScenarioError."""
    if not isinstance(doc, dict):
        raise ScenarioError([("", f"expected a mapping of fields, got {type(doc).__name__}")], source)
    try:
        scenario = Scenario.model_validate(doc)
    except ValidationError as exc:
        raise ScenarioError([(".".join(map(str, e["loc"])), e["msg"]) for e in exc.errors()], source) from exc
    errors = semantic_errors(scenario, load_vehicle_types() if known_types is None else known_types)
    if errors:
        raise ScenarioError(errors, source)
    return scenario


def load_scenario(path: str | Path, known_types: dict[str, VehicleType] | None = None) -> Scenario:
    """Read a scenario from a YAML or JSON file (JSON is YAML)."""
    path = Path(path)
    return parse_scenario(read_document(path, ScenarioError), known_types, str(path))
