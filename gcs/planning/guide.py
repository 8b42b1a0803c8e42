"""The global guide: distance to the target through free space, once per mission.

Plain and improved APF attract the leader straight at the target, so a concave pocket of
obstacles facing the target (an L or a U of cylinders) holds it in a local minimum that
the escape force only slides around inside. The guide is a navigation function: the
length of the shortest path to the target on a grid that keeps clear of every obstacle by
the formation's margin (Dijkstra over 26 neighbours, travel inside the margin costing more
the deeper it goes). Following it has no local minimum but the target, so the leader's
attraction points at a carrot ``LOOKAHEAD`` metres down the shortest path from its cell
instead of straight at the target; repulsion, braking and the escape force act as before.
The carrot follows each cell's predecessor on its shortest path, not the gradient of the
path length: on the ridge between two equally long ways round (a pocket facing the target
head on) the gradient points along the ridge, and the leader would pace it; the
predecessors always take one side. It is computed on a grid of at most
``MAX_GUIDE_CELLS`` cells, coarser than the obstacle map where the map is large: a guide
only has to know the way, the obstacle fields keep the precision.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from gcs.core.jit import kernel
from gcs.planning.gridmap import GridMap, trilinear_sum

MAX_GUIDE_CELLS = 1_000_000
MARGIN_PENALTY = 20.0  # extra cost per metre travelled at zero clearance, falling linearly to 0 at the margin
LOOKAHEAD = 8.0  # m along the shortest path: long enough to smooth its 26 directions into the way it bends


@dataclass
class Guide:
    origin: np.ndarray  # (3,) world position of cell (0, 0, 0)'s centre
    resolution: float
    distance: np.ndarray  # (X, Y, Z) float64 path length to the target (m), inf inside obstacles
    parent: np.ndarray  # (X, Y, Z) int64 flat index of the next cell on the shortest path, -1 at the target or none
    target: np.ndarray  # (3,) world

    def distance_at(self, points: np.ndarray) -> np.ndarray:
        """Path length to the target from world points (..., 3), trilinear over the cells that have one."""
        flat = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return _distances(self.distance, self.origin, self.resolution, flat).reshape(points.shape[:-1])

    def path_from(self, point, length: float, every: float) -> np.ndarray:
        """Points (P, 3) ``every`` m apart along the shortest path from ``point`` for ``length`` m (or to its end)."""
        shape = np.array(self.distance.shape)
        cell = np.clip(np.floor((np.asarray(point) - self.origin) / self.resolution + 0.5).astype(np.int64), 0,
                       shape - 1)
        points = [np.asarray(point, dtype=np.float64)]
        flat = int(np.ravel_multi_index(tuple(cell), self.distance.shape))
        walked = 0.0
        while walked < length and np.isfinite(self.distance.flat[flat]) and self.parent.flat[flat] >= 0:
            flat = int(self.parent.flat[flat])
            points.append(self.origin + self.resolution * np.array(np.unravel_index(flat, self.distance.shape)))
            walked += float(np.linalg.norm(points[-1] - points[-2]))
        points = np.array(points)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        at = np.arange(0.0, min(length, arc[-1]) + 1e-9, every)
        return np.stack([np.interp(at, arc, points[:, k]) for k in range(3)], axis=-1)


def build_guide(gridmap: GridMap, target, margin: float, inset=0.0) -> Guide:
    """The navigation function to ``target`` for a formation that keeps ``margin`` (m) from obstacles and whose
    leader stays ``inset`` (m, one for all axes or one per axis) inside the map: a way along the map's edge that the
    leader cannot fly is no way."""
    inset = np.broadcast_to(np.asarray(inset, dtype=np.float64), (3,))
    stride = max(1, int(np.ceil((np.prod(gridmap.shape) / MAX_GUIDE_CELLS) ** (1 / 3))))
    clearance = gridmap.distance[::stride, ::stride, ::stride].astype(np.float64)
    resolution = gridmap.resolution * stride
    blocked = clearance < 0.5 * resolution  # the cell's centre is (about) inside an obstacle
    cost = 1.0 + MARGIN_PENALTY * np.clip(1.0 - clearance / max(margin, 1e-9), 0.0, None)
    origin = gridmap.origin
    target = np.asarray(target, dtype=np.float64)
    corner = np.clip(np.floor((target - origin) / resolution).astype(np.int64), 0, np.array(clearance.shape) - 2)
    edge = np.zeros_like(blocked)
    top = origin + gridmap.resolution * (np.array(gridmap.shape) - 1)
    for axis, n in enumerate(blocked.shape):
        centres = origin[axis] + resolution * np.arange(n)
        outside = (centres < origin[axis] + inset[axis] - 1e-9) | (centres > top[axis] - inset[axis] + 1e-9)
        edge[(slice(None),) * axis + (outside,)] = True
    edge[tuple(slice(c, c + 2) for c in corner)] = False  # a target near the edge is still reached
    blocked |= edge
    distance, parent = _dijkstra(cost, blocked, corner, target - origin, resolution)
    return Guide(origin, resolution, distance, parent, target)


@kernel
def _dijkstra(cost, blocked, corner, target, resolution):
    """Path lengths from the 8 cells around the target (seeded with their straight distance) outwards."""
    nx, ny, nz = cost.shape
    distance = np.full(cost.shape, np.inf)
    parent = np.full(cost.shape, -1, dtype=np.int64)
    heap = [(0.0, corner[0], corner[1], corner[2])]
    heap.pop()
    for di in range(2):
        for dj in range(2):
            for dk in range(2):
                i, j, k = corner[0] + di, corner[1] + dj, corner[2] + dk
                if not blocked[i, j, k]:
                    d = np.sqrt((i * resolution - target[0]) ** 2 + (j * resolution - target[1]) ** 2
                                + (k * resolution - target[2]) ** 2)
                    distance[i, j, k] = d
                    heapq.heappush(heap, (d, i, j, k))
    while heap:
        d, i, j, k = heapq.heappop(heap)
        if d > distance[i, j, k]:
            continue
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    a, b, c = i + di, j + dj, k + dk
                    if (di == 0 and dj == 0 and dk == 0) or a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz:
                        continue
                    if blocked[a, b, c]:
                        continue
                    step = resolution * np.sqrt(di * di + dj * dj + dk * dk) * 0.5 * (cost[i, j, k] + cost[a, b, c])
                    if d + step < distance[a, b, c]:
                        distance[a, b, c] = d + step
                        parent[a, b, c] = (i * ny + j) * nz + k
                        heapq.heappush(heap, (d + step, a, b, c))
    return distance, parent


@kernel
def _distances(distance, origin, resolution, points):
    """Trilinear path lengths at points (P, 3) over the corner cells that have one (inf where none has)."""
    out = np.empty(points.shape[0])
    for p in range(points.shape[0]):
        acc, weight = trilinear_sum(distance, origin, resolution, points[p, 0], points[p, 1], points[p, 2])
        out[p] = acc / weight if weight > 1e-9 else np.inf
    return out


@kernel
def guide_direction(distance, parent, origin, resolution, target, hops, x, y, z):
    """Unit direction from (x, y, z) to the carrot ``hops`` cells down the shortest path, and whether there is one."""
    nx, ny, nz = distance.shape
    i = min(max(int(np.floor((x - origin[0]) / resolution + 0.5)), 0), nx - 1)
    j = min(max(int(np.floor((y - origin[1]) / resolution + 0.5)), 0), ny - 1)
    k = min(max(int(np.floor((z - origin[2]) / resolution + 0.5)), 0), nz - 1)
    if not np.isfinite(distance[i, j, k]):
        return 0.0, 0.0, 0.0, False
    cx, cy, cz = target[0], target[1], target[2]
    flat = i * ny * nz + j * nz + k
    for _ in range(hops):
        nxt = parent.flat[flat]
        if nxt < 0:
            break
        flat = nxt
    else:
        a, rest = flat // (ny * nz), flat % (ny * nz)
        cx = origin[0] + resolution * a
        cy, cz = origin[1] + resolution * (rest // nz), origin[2] + resolution * (rest % nz)
    dx, dy, dz = cx - x, cy - y, cz - z
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    if norm < 1e-9:
        return 0.0, 0.0, 0.0, False
    return dx / norm, dy / norm, dz / norm, True
