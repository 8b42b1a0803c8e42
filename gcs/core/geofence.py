"""A scenario's geofence: where the fleet may fly, in the form PX4 keeps one.

An inclusion polygon, exclusion polygons and circles, and a floor and a ceiling, written in the scenario's local
metres (east, north from its origin) or, with ``frame: geodetic``, as (latitude, longitude) in degrees. The planner
treats everything outside it as solid (:mod:`gcs.planning.gridmap`), the station watches it in flight
(:mod:`gcs.mission.watch`), and every vehicle is given it as a MAVLink fence mission (:meth:`Geofence.items`) with
the ``GF_*`` parameters (:meth:`Geofence.parameters`), as PX4 enforces it itself.

PX4 has no floor in its fence: ``min_altitude`` is the station's alone, and it counts only once a vehicle has
climbed above it, since every vehicle takes off from below.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from matplotlib.path import Path as PolygonPath
from pydantic import Field, model_validator
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.fields import Finite, Positive, Strict, Vec2
from gcs.core.frames import enu_to_geodetic, geodetic_to_enu

# PX4's fence store (dataman) holds 64 items: one per polygon vertex, one per circle
PX4_FENCE_POINTS = 64
# GF_ACTION's values (PX4's geofence_result: 2 Loiter, 3 Return, 5 Land), by the scenario's names
GF_ACTIONS = {"hold": 2, "return": 3, "land": 5}

Polygon = Annotated[list[Vec2], Field(min_length=3, max_length=PX4_FENCE_POINTS * 4)]


class FencePolygon(Strict):
    """A polygon, by its vertices in order (either way round), closed between the last and the first."""

    polygon: Polygon


class FenceCircle(Strict):
    center: Vec2
    radius: Positive


Zone = FencePolygon | FenceCircle


@dataclass(frozen=True)
class FenceItem:
    """One item of a MAVLink fence mission as MISSION_ITEM_INT carries it: ``param1`` is a polygon vertex's
    vertex count or a circle's radius (m); latitude and longitude in 1e-7 degrees."""

    command: int
    param1: float
    lat_e7: int
    lon_e7: int

    def same(self, other: FenceItem) -> bool:
        """Equal as a vehicle stores it: the radius is a float32 there, the coordinates integers."""
        return (self.command, self.lat_e7, self.lon_e7) == (other.command, other.lat_e7, other.lon_e7) \
            and abs(self.param1 - other.param1) <= 1e-6 * max(1.0, abs(self.param1))


class Geofence(Strict):
    frame: Literal["local", "geodetic"] = "local"  # local: [east, north] m from the origin; geodetic: [lat, lon]
    inclusion: Polygon | None = None
    exclusions: Annotated[list[Zone], Field(max_length=PX4_FENCE_POINTS)] = Field(default_factory=list)
    min_altitude: Finite = 0.0  # m above the origin
    max_altitude: Positive | None = None  # m above the origin; None: no ceiling
    action: Literal["hold", "return", "land"] = "hold"  # what a vehicle does when it breaches (GF_ACTION)

    @model_validator(mode="after")
    def _sound(self) -> Geofence:
        if self.inclusion is None and not self.exclusions and self.max_altitude is None:
            raise ValueError("a geofence needs an inclusion polygon, an exclusion or a max_altitude")
        if self.max_altitude is not None and self.max_altitude <= self.min_altitude:
            raise ValueError(f"max_altitude = {self.max_altitude} must exceed min_altitude = {self.min_altitude}")
        polygons = [("inclusion", self.inclusion)] if self.inclusion is not None else []
        polygons += [(f"exclusions.{k}.polygon", z.polygon) for k, z in enumerate(self.exclusions)
                     if isinstance(z, FencePolygon)]
        for where, polygon in polygons:
            problem = _polygon_problem(np.asarray(polygon, dtype=np.float64))
            if problem:
                raise ValueError(f"{where}: {problem}")
        if self.frame == "geodetic":
            points = [p for _, poly in polygons for p in poly]
            points += [z.center for z in self.exclusions if isinstance(z, FenceCircle)]
            for lat, lon in points:
                if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                    raise ValueError(f"({lat:g}, {lon:g}) is no latitude and longitude in degrees")
        return self

    def points(self) -> int:
        """How many items the fence takes on a vehicle: one per polygon vertex, one per circle."""
        own = len(self.inclusion or [])
        return own + sum(len(z.polygon) if isinstance(z, FencePolygon) else 1 for z in self.exclusions)

    def local(self, origin) -> Geofence:
        """This fence in local metres from ``origin`` (a GeodeticOrigin)."""
        if self.frame == "local":
            return self

        def east_north(points):
            lat, lon = np.asarray(points, dtype=np.float64).T
            enu = geodetic_to_enu(lat, lon, np.full_like(lat, origin.altitude), origin.latitude, origin.longitude,
                                  origin.altitude)
            return np.round(enu[:, :2], 3).tolist()

        zones = [FencePolygon(polygon=east_north(z.polygon)) if isinstance(z, FencePolygon)
                 else FenceCircle(center=east_north([z.center])[0], radius=z.radius) for z in self.exclusions]
        return self.model_copy(update={"frame": "local", "exclusions": zones,
                                       "inclusion": None if self.inclusion is None else east_north(self.inclusion)})

    def items(self, origin) -> list[FenceItem]:
        """The fence as a MAVLink fence mission about ``origin``: inclusion vertices, then each exclusion."""
        fence = self.local(origin)

        def located(east_north) -> tuple[int, int]:
            lat, lon, _ = enu_to_geodetic([*east_north, 0.0], origin.latitude, origin.longitude, origin.altitude)
            return round(float(lat) * 1e7), round(float(lon) * 1e7)

        def polygon(vertices, command) -> list[FenceItem]:
            return [FenceItem(command, float(len(vertices)), *located(p)) for p in vertices]

        out = [] if fence.inclusion is None else polygon(fence.inclusion,
                                                         mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION)
        for z in fence.exclusions:
            if isinstance(z, FencePolygon):
                out += polygon(z.polygon, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
            else:
                out.append(FenceItem(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, float(z.radius), *located(z.center)))
        return out

    @classmethod
    def from_items(cls, items: list[FenceItem], origin, max_altitude: float | None = None,
                   action: str = "hold") -> Geofence:
        """The local fence (metres about ``origin``) that a MAVLink fence mission describes: the inverse of
        :meth:`items`, for a vehicle to enforce what it was given. The mission holds no ceiling and no action:
        they come as arguments (a vehicle's are its ``GF_*`` parameters). ValueError for a mission no Geofence
        holds: a polygon whose items disagree with its vertex count, a second inclusion polygon, an inclusion
        circle or a return point."""
        def east_north(item: FenceItem) -> list[float]:
            lat, lon = np.array([item.lat_e7 / 1e7]), np.array([item.lon_e7 / 1e7])
            enu = geodetic_to_enu(lat, lon, np.full(1, origin.altitude), origin.latitude, origin.longitude,
                                  origin.altitude)
            return np.round(enu[0, :2], 3).tolist()

        polygons = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
        inclusion, zones, k = None, [], 0
        while k < len(items):
            item = items[k]
            if item.command in polygons:
                n = int(item.param1)
                group = items[k:k + n]
                if n < 3 or len(group) < n or any((g.command, g.param1) != (item.command, item.param1) for g in group):
                    raise ValueError(f"items {k}..{k + n - 1}: no polygon of {item.param1:g} vertices")
                vertices = [east_north(g) for g in group]
                if item.command == polygons[1]:
                    zones.append(FencePolygon(polygon=vertices))
                elif inclusion is not None:
                    raise ValueError(f"item {k}: a second inclusion polygon")
                else:
                    inclusion = vertices
                k += n
            elif item.command == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
                zones.append(FenceCircle(center=east_north(item), radius=item.param1))
                k += 1
            else:
                raise ValueError(f"item {k}: command {item.command} has no place in a geofence of this kind")
        return cls(inclusion=inclusion, exclusions=zones, max_altitude=max_altitude, action=action)

    def parameters(self, home_height: float) -> dict[str, float]:
        """The ``GF_*`` parameters that make a PX4 vehicle whose home is ``home_height`` m above the origin enforce
        this fence: its action, and the ceiling as PX4 measures it (above home; 0 is none)."""
        ceiling = 0.0 if self.max_altitude is None else max(0.1, self.max_altitude - home_height)
        return {"GF_ACTION": GF_ACTIONS[self.action], "GF_MAX_VER_DIST": ceiling}


class FenceGeometry:
    """A local-frame fence's distances, vectorised over points: what the planner and the station measure."""

    def __init__(self, fence: Geofence):
        assert fence.frame == "local", "a fence is measured in local metres (Geofence.local)"
        self.fence = fence
        self.inclusion = None if fence.inclusion is None else np.asarray(fence.inclusion, dtype=np.float64)
        self.polygons = [np.asarray(z.polygon, dtype=np.float64) for z in fence.exclusions
                         if isinstance(z, FencePolygon)]
        self.circles = [(np.asarray(z.center, dtype=np.float64), z.radius) for z in fence.exclusions
                        if isinstance(z, FenceCircle)]

    def parts(self, points) -> list[tuple[str, str, np.ndarray]]:
        """Each part of the fence with how far points (..., 3) keep inside it (negative: on its wrong side):
        (field path, what it is, margins), for the errors that name the part a point violates."""
        p = np.asarray(points, dtype=np.float64)
        out = [] if self.inclusion is None else [("geofence.inclusion", "the inclusion polygon",
                                                  _signed_inside(self.inclusion, p[..., :2]))]
        polygons, circles = iter(self.polygons), iter(self.circles)
        for k, z in enumerate(self.fence.exclusions):
            if isinstance(z, FencePolygon):
                out.append((f"geofence.exclusions.{k}", "an exclusion polygon", -_signed_inside(next(polygons),
                                                                                            p[..., :2])))
            else:
                center, radius = next(circles)
                out.append((f"geofence.exclusions.{k}", "an exclusion circle",
                            np.linalg.norm(p[..., :2] - center, axis=-1) - radius))
        if self.fence.max_altitude is not None:
            out.append(("geofence.max_altitude", "the ceiling", self.ceiling(p)))
        return out

    def horizontal(self, points) -> np.ndarray:
        """Distance (m) from points (..., >=2) to the fence's walls, positive inside where a vehicle may fly and
        negative outside (the inclusion polygon and every exclusion; no ceiling)."""
        xy = np.asarray(points, dtype=np.float64)[..., :2]
        out = np.full(xy.shape[:-1], np.inf)
        if self.inclusion is not None:
            out = np.minimum(out, _signed_inside(self.inclusion, xy))
        for polygon in self.polygons:
            out = np.minimum(out, -_signed_inside(polygon, xy))
        for center, radius in self.circles:
            out = np.minimum(out, np.linalg.norm(xy - center, axis=-1) - radius)
        return out

    def ceiling(self, points) -> np.ndarray:
        """Height (m) below the ceiling, negative above it (inf without one)."""
        z = np.asarray(points, dtype=np.float64)[..., 2]
        return np.full(z.shape, np.inf) if self.fence.max_altitude is None else self.fence.max_altitude - z

    def margin(self, points) -> np.ndarray:
        """How far (m) points (..., 3) are inside the fence's walls and ceiling; negative outside. The floor is
        not in it (module docstring)."""
        return np.minimum(self.horizontal(points), self.ceiling(points))

    def distance(self, points) -> np.ndarray:
        """Distance (m) from points (..., 3) to the region outside the fence, as an obstacle's distance is (0 in
        it), so that the planner keeps its safety distance from the fence as from an obstacle."""
        return np.maximum(0.0, self.margin(points))


def _signed_inside(polygon: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Distance from points ``xy`` (..., 2) to the polygon's edges, positive inside it and negative outside."""
    flat = xy.reshape(-1, 2)
    a, b = polygon, np.roll(polygon, -1, axis=0)
    edge = b - a
    t = np.clip(np.einsum("pek,ek->pe", flat[:, None, :] - a, edge) / np.einsum("ek,ek->e", edge, edge), 0.0, 1.0)
    nearest = a + t[..., None] * edge
    gap = np.linalg.norm(flat[:, None, :] - nearest, axis=-1).min(axis=1)
    inside = PolygonPath(polygon).contains_points(flat)
    return np.where(inside, gap, -gap).reshape(xy.shape[:-1])


def _polygon_problem(polygon: np.ndarray) -> str | None:
    """Why a polygon cannot be a fence (repeated vertices, no area, edges that cross), or None."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    if (np.linalg.norm(b - a, axis=1) < 1e-9).any():
        return "two consecutive vertices are the same point"
    n = len(polygon)
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # neighbours through the closing edge
            if _cross(a[i], b[i], a[j], b[j]):
                return f"edges {i} and {j} cross: the polygon is not simple"
    if abs(float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))) < 1e-12:
        return "the polygon encloses no area"
    return None


def _cross(p1, p2, q1, q2) -> bool:
    """Whether segments p1-p2 and q1-q2 properly intersect."""
    def side(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
    return side(p1, p2, q1) * side(p1, p2, q2) < 0 and side(q1, q2, p1) * side(q1, q2, p2) < 0
