"""The obstacle map as grids computed once per scenario, so that planning never searches.

- ``nearest``: for every cell, the flat index of the nearest obstacle cell (exact Euclidean
  distance transform), so the APF finds q_ob for any point with one lookup; ``distance``
  is the distance to it.
- ``risk``: the J3 obstacle-risk field, sum over obstacle cells c within d_0 of (d_0 - |x - c|)
  (paper section 3.4), one FFT convolution of the occupancy grid with that cone kernel,
  looked up by trilinear interpolation.

The paper computed obstacle distances by searching the grid at every evaluation; that was
its first bottleneck.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, signal

from gcs.core.jit import kernel
from gcs.core.scenario import Box, Cylinder, Scenario


@dataclass
class GridMap:
    origin: np.ndarray  # (3,) world position of cell (0, 0, 0)'s centre
    resolution: float
    occupied: np.ndarray  # (X, Y, Z) bool
    nearest: np.ndarray  # (X, Y, Z) int32 flat index of the nearest occupied cell, -1 if none
    distance: np.ndarray  # (X, Y, Z) float32 distance to it (m), inf if none
    risk: np.ndarray  # (X, Y, Z) float32
    safety_distance: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.occupied.shape

    def cell_centres(self, flat: np.ndarray) -> np.ndarray:
        return self.origin + self.resolution * np.stack(np.unravel_index(flat, self.shape), axis=-1)

    def risk_at(self, points: np.ndarray) -> np.ndarray:
        """J3 risk at world points (..., 3), trilinear; outside the map counts as the border."""
        flat = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return _trilinear(self.risk, self.origin, self.resolution, flat).reshape(points.shape[:-1])

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from world points (..., 3) to the nearest obstacle cell centre (inf without obstacles)."""
        flat = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return _clearance(self.nearest, self.origin, self.resolution, flat).reshape(points.shape[:-1])


def build_map(scenario: Scenario) -> GridMap:
    """Rasterise the obstacles and the region outside the geofence (a cell is occupied when its centre is in
    them) and precompute the fields."""
    m = scenario.map
    origin = np.asarray(m.min, dtype=np.float64)
    axes = [origin[k] + m.resolution * np.arange(n) for k, n in enumerate(m.shape)]
    occupied = np.zeros(m.shape, dtype=bool)
    for ob in scenario.obstacles:
        if isinstance(ob, Cylinder):
            inside_xy = ((axes[0][:, None] - ob.center[0]) ** 2 + (axes[1][None, :] - ob.center[1]) ** 2
                         <= ob.radius ** 2)
            inside_z = (axes[2] >= ob.bottom) & (axes[2] <= ob.top)
            occupied |= inside_xy[:, :, None] & inside_z[None, None, :]
        elif isinstance(ob, Box):
            masks = [(a >= lo) & (a <= hi) for a, lo, hi in zip(axes, ob.min, ob.max, strict=True)]
            occupied |= masks[0][:, None, None] & masks[1][None, :, None] & masks[2][None, None, :]
    if scenario.fence is not None:  # outside the fence is as solid as an obstacle: the planner never goes there
        walls = scenario.fence.horizontal(np.stack(np.meshgrid(axes[0], axes[1], indexing="ij"), axis=-1)) < 0.0
        above = scenario.fence.ceiling(np.stack([np.zeros_like(axes[2])] * 2 + [axes[2]], axis=-1)) < 0.0
        occupied |= walls[:, :, None] | above[None, None, :]
    if occupied.any():
        distance, index = ndimage.distance_transform_edt(~occupied, sampling=m.resolution, return_distances=True,
                                                         return_indices=True)
        nearest = np.ravel_multi_index(tuple(index), m.shape).astype(np.int32)
        distance = distance.astype(np.float32)
    else:
        nearest = np.full(m.shape, -1, dtype=np.int32)
        distance = np.full(m.shape, np.inf, dtype=np.float32)
    d0 = scenario.safety_distance
    reach = int(np.ceil(d0 / m.resolution))
    offsets = np.arange(-reach, reach + 1) * m.resolution
    r = np.sqrt(offsets[:, None, None] ** 2 + offsets[None, :, None] ** 2 + offsets[None, None, :] ** 2)
    kernel = np.maximum(0.0, d0 - r).astype(np.float32)
    risk = signal.fftconvolve(occupied.astype(np.float32), kernel, mode="same")
    risk = np.where(risk > 1e-4, risk, 0.0).astype(np.float32)  # FFT round-off far from obstacles
    return GridMap(origin, m.resolution, occupied, nearest, distance, risk, d0)


@kernel
def cell_of(origin, resolution, shape, x, y, z):
    """Nearest cell's indices of a world point, clamped to the grid."""
    i = min(max(int(np.floor((x - origin[0]) / resolution + 0.5)), 0), shape[0] - 1)
    j = min(max(int(np.floor((y - origin[1]) / resolution + 0.5)), 0), shape[1] - 1)
    k = min(max(int(np.floor((z - origin[2]) / resolution + 0.5)), 0), shape[2] - 1)
    return i, j, k


@kernel
def nearest_obstacle(nearest, origin, resolution, x, y, z):
    """World position of the obstacle cell nearest to (x, y, z), and whether there is one."""
    shape = nearest.shape
    i, j, k = cell_of(origin, resolution, shape, x, y, z)
    flat = nearest[i, j, k]
    if flat < 0:
        return 0.0, 0.0, 0.0, False
    plane = shape[1] * shape[2]
    oi, rest = flat // plane, flat % plane
    oj, ok = rest // shape[2], rest % shape[2]
    return origin[0] + resolution * oi, origin[1] + resolution * oj, origin[2] + resolution * ok, True


@kernel
def _clearance(nearest, origin, resolution, points):
    out = np.empty(points.shape[0])
    for p in range(points.shape[0]):
        ox, oy, oz, found = nearest_obstacle(nearest, origin, resolution, points[p, 0], points[p, 1], points[p, 2])
        out[p] = np.sqrt((points[p, 0] - ox) ** 2 + (points[p, 1] - oy) ** 2 + (points[p, 2] - oz) ** 2) \
            if found else np.inf
    return out


@kernel
def trilinear_sum(field, origin, resolution, x, y, z):
    """Trilinear weights times values at (x, y, z), clamped to the grid, over the corner cells with a finite
    value: (weighted sum, sum of those weights); the weights sum to 1 where every corner is finite."""
    nx, ny, nz = field.shape
    fx = min(max((x - origin[0]) / resolution, 0.0), nx - 1.0)
    fy = min(max((y - origin[1]) / resolution, 0.0), ny - 1.0)
    fz = min(max((z - origin[2]) / resolution, 0.0), nz - 1.0)
    i, j, k = min(int(fx), nx - 2), min(int(fy), ny - 2), min(int(fz), nz - 2)
    tx, ty, tz = fx - i, fy - j, fz - k
    acc, weight = 0.0, 0.0
    for di in range(2):
        wx = tx if di else 1.0 - tx
        for dj in range(2):
            wy = ty if dj else 1.0 - ty
            for dk in range(2):
                wz = tz if dk else 1.0 - tz
                value = field[i + di, j + dj, k + dk]
                if np.isfinite(value):
                    acc += wx * wy * wz * value
                    weight += wx * wy * wz
    return acc, weight


@kernel
def _trilinear(field, origin, resolution, points):
    out = np.empty(points.shape[0])
    for p in range(points.shape[0]):
        out[p] = trilinear_sum(field, origin, resolution, points[p, 0], points[p, 1], points[p, 2])[0]
    return out
