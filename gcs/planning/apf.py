"""Improved artificial potential field (SPEC.md section 4), vectorised over candidate parameter sets.

The virtual leader moves from q towards the target q_t one 1 ms step at a time:

    F_att  = k_att rho(q, q_t)                                   towards q_t
    F_rep1 = k_rep (1/rho_ob - 1/rho_0) rho_t^n / rho_ob^2        away from q_ob   (rho_ob <= rho_0)
    F_rep2 = (n/2) k_rep (1/rho_ob - 1/rho_0)^2 rho_t^(n-1)       towards q_t      (rho_ob <= rho_0)

and, at a local minimum (repulsion nearly opposite the attraction and about as strong),
the escape force F_d = F_perp + mu F_att with F_perp perpendicular to the repulsion, of
its magnitude, horizontal and to the left of it, so every candidate escapes the same way.

Braking: the point never closes on an obstacle faster than the formation could stop before
it (the planner passes its acceleration limit and the formation's radius plus safety
distance); motion along an obstacle is not slowed.

Step normalisation: each step moves the point Delta_r metres along the total force (the
force is a direction), never past the target; so Delta_r = 0.01 m per ms flies 10 m/s and
0.005 flies 5 m/s, the paper's speeds (SPEC.md section 4).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from gcs.planning.gridmap import GridMap, nearest_obstacle
from gcs.planning.scenario import ApfSettings

MIN_STEP = 1e-4  # m per ms (0.1 m/s): the slowest a braking leader creeps, so that it can still turn away


@njit(cache=True, inline="always")
def apf_force(qx, qy, qz, tx, ty, tz, k_rep, k_att, rho0, n, eps1, eps2, mu, escape, was_escaping,
              ox, oy, oz, found):
    """Total force at q for one parameter set, (o, found) its nearest obstacle cell; returns (fx, fy, fz, escaping).

    Once triggered, the escape holds while the obstacle still stands between the point and
    the target (within rho_0 and on the target's side): without this hysteresis the point
    slides along a wall to its end and stalls at the corner, where the trigger's angle
    condition no longer holds.
    """
    ax, ay, az = tx - qx, ty - qy, tz - qz
    rho_t = np.sqrt(ax * ax + ay * ay + az * az)
    if rho_t < 1e-9:
        return 0.0, 0.0, 0.0, False
    ux, uy, uz = ax / rho_t, ay / rho_t, az / rho_t
    fa = k_att * rho_t
    fx, fy, fz = fa * ux, fa * uy, fa * uz
    if not found:
        return fx, fy, fz, False
    bx, by, bz = qx - ox, qy - oy, qz - oz
    rho_ob = max(np.sqrt(bx * bx + by * by + bz * bz), 1e-3)
    if rho_ob > rho0:
        return fx, fy, fz, False
    inv = 1.0 / rho_ob - 1.0 / rho0
    f1 = k_rep * inv * rho_t ** n / (rho_ob * rho_ob)
    f2 = 0.5 * n * k_rep * inv * inv * rho_t ** (n - 1)
    rx, ry, rz = f1 * bx / rho_ob + f2 * ux, f1 * by / rho_ob + f2 * uy, f1 * bz / rho_ob + f2 * uz
    fx, fy, fz = fx + rx, fy + ry, fz + rz
    escaping = False
    if escape:
        fr = np.sqrt(rx * rx + ry * ry + rz * rz)
        cos0 = (rx * ux + ry * uy + rz * uz) / max(fr, 1e-12)
        theta0 = np.arccos(min(max(cos0, -1.0), 1.0))
        trapped = np.pi - theta0 <= eps1 and abs(fr - fa) <= eps2 * fa
        behind = (bx * ux + by * uy + bz * uz) < 0.0  # the obstacle lies towards the target
        if trapped or (was_escaping and behind):
            # horizontal perpendicular, to the left of the repulsion (z x F_rep)
            px, py = -ry, rx
            norm = np.hypot(px, py)
            if norm < 1e-12:
                px, py, norm = 1.0, 0.0, 1.0
            fx += fr * px / norm + mu * fa * ux
            fy += fr * py / norm + mu * fa * uy
            fz += mu * fa * uz
            escaping = True
    return fx, fy, fz, escaping


@njit(cache=True, parallel=True)
def _paths(start, target, steps, rps, horizon, k_att, rho0, n, eps1, eps2, mu, escape, start_escaping,
           stop_margin, brake, nearest, origin, res, out, escaped, end_escaping):
    for c in prange(steps.shape[0]):
        qx, qy, qz = start[0], start[1], start[2]
        count = 0
        esc = start_escaping
        for t in range(horizon):
            ox, oy, oz, found = nearest_obstacle(nearest, origin, res, qx, qy, qz)
            fx, fy, fz, esc = apf_force(qx, qy, qz, target[0], target[1], target[2], rps[c], k_att, rho0, n,
                                        eps1, eps2, mu, escape, esc, ox, oy, oz, found)
            count += esc
            f = np.sqrt(fx * fx + fy * fy + fz * fz)
            dx, dy, dz = target[0] - qx, target[1] - qy, target[2] - qz
            remaining = np.sqrt(dx * dx + dy * dy + dz * dz)
            if f > 1e-12:
                step = min(steps[c], remaining)
                ux, uy, uz = fx / f, fy / f, fz / f
                if brake > 0.0 and found:
                    # approach any obstacle no faster than the formation can stop before it
                    bx, by, bz = ox - qx, oy - qy, oz - qz
                    d = max(np.sqrt(bx * bx + by * by + bz * bz), 1e-9)
                    closing = (ux * bx + uy * by + uz * bz) / d
                    if closing > 0.0:
                        allowed = np.sqrt(2.0 * brake * max(d - stop_margin, 0.0)) * 1e-3  # m per ms
                        step = min(step, max(allowed, MIN_STEP) / closing)
                qx += step * ux
                qy += step * uy
                qz += step * uz
            out[c, t, 0], out[c, t, 1], out[c, t, 2] = qx, qy, qz
        escaped[c] = count
        end_escaping[c] = esc


def leader_paths(gridmap: GridMap, start, target, steps, rps, settings: ApfSettings, horizon: int = 100,
                 escape: bool = True, escaping: bool = False, stop_margin: float = 0.0,
                 brake: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader points (C, horizon, 3), one per 1 ms step, for C (Delta_r, k_rep) pairs; escape-step counts (C,);
    and whether each path ends escaping (C,), to pass as ``escaping`` to the path that continues it.

    ``escape=False`` is plain APF (no local-minimum force), for comparison. With ``brake``
    (m/s^2) > 0 the point closes on any obstacle no faster than sqrt(2 brake (d - stop_margin)):
    the formation, ``stop_margin`` wide plus its safety distance, can always stop before it.
    """
    steps = np.ascontiguousarray(steps, dtype=np.float64).reshape(-1)
    rps = np.ascontiguousarray(np.broadcast_to(rps, steps.shape), dtype=np.float64)
    out = np.empty((steps.shape[0], horizon, 3))
    escaped = np.zeros(steps.shape[0], dtype=np.int64)
    end = np.zeros(steps.shape[0], dtype=np.bool_)
    _paths(np.asarray(start, dtype=np.float64), np.asarray(target, dtype=np.float64), steps, rps, horizon,
           settings.k_att, settings.influence_distance, float(settings.exponent), settings.escape_angle,
           settings.escape_balance, settings.escape_gain, escape, bool(escaping), float(stop_margin), float(brake),
           gridmap.nearest, gridmap.origin,
           gridmap.resolution, out, escaped, end)
    return out, escaped, end
