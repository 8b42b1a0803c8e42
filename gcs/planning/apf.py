"""Improved artificial potential field (paper section 3.2), vectorised over candidate parameter sets.

The virtual leader moves from q towards the target q_t one 1 ms step at a time:

    F_att  = k_att rho(q, q_t)                                   towards q_t
    F_rep1 = k_rep (1/rho_ob - 1/rho_0) rho_t^n / rho_ob^2        away from q_ob   (rho_ob <= rho_0)
    F_rep2 = (n/2) k_rep (1/rho_ob - 1/rho_0)^2 rho_t^(n-1)       towards q_t      (rho_ob <= rho_0)

and, at a local minimum (repulsion nearly opposite the attraction and about as strong),
the escape force F_d = F_perp + mu F_att with F_perp perpendicular to the repulsion, of
its magnitude, horizontal and to the left of it, so every candidate escapes the same way.

Step normalisation: the force is a direction, Delta_r the distance a step moves along it;
so Delta_r = 0.01 m per ms flies 10 m/s and 0.005 flies 5 m/s, the paper's speeds
(paper section 3.2).

The leader as a vehicle would fly it: the paper's point jumps to the new direction of the
force at every step, so it turns corners at full speed, which no quadrotor follows. Given
an acceleration limit, the point's velocity instead moves towards Delta_r along the force
by at most that limit per step, and the desired velocity never closes on an obstacle (or
runs at the target) faster than the formation could stop before it: sqrt(2 a (d - margin))
with margin the formation's radius plus its safety distance. Motion along an obstacle is
not slowed. And where the way it flies now (its velocity, which it cannot turn at once)
comes nearer an obstacle than that margin within its stopping distance, it brakes at its
limit before it turns with what the limit leaves: following the guide round one tree at
8 m/s, the point would otherwise fly into the next. Within its stopping distance of the target it brakes
so as to stop on it, the whole velocity and not only the part towards the target, whatever its
Delta_r (braking only that part, the paper mission's point would overshoot by 1.7 m and come back).
Without a limit (the default) the point moves as the paper's does.

The flight envelope (:class:`Envelope`) bounds the point by what the slowest vehicle of the
formation can fly: its climb and descent rates, and the horizontal thrust its tilt limit
leaves once the drag of its speed is met (|a + drag v| <= g tan(tilt)). A PX4 SIH quadrotor
meets 1 m/s^2 of drag per m/s: at 8 m/s its 45 degrees leave 1.8 m/s^2 to speed up with, so
a plan that ignores drag asks for accelerations the vehicle cannot give and it falls behind.
Where a wind is known (:mod:`gcs.planning.wind`) the envelope also holds each vehicle's disturbance
and budget: the point's every change stays within what each vehicle has beside its wind, braking
before turning, and its stops are planned with the deceleration the strongest of its recent gusts leaves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.core.jit import kernel
from gcs.core.scenario import ApfSettings
from gcs.planning.gridmap import GridMap, nearest_obstacle
from gcs.planning.guide import LOOKAHEAD, Guide, guide_direction


@kernel
def apf_force(qx, qy, qz, ux, uy, uz, rho_t, k_rep, k_att, rho0, n, eps1, eps2, mu, escape, was_escaping,
              ox, oy, oz, found):
    """Total force at q for one parameter set; returns (fx, fy, fz, escaping).

    u is the unit direction of attraction (straight at the target, or down the guide),
    rho_t the distance to the target and (o, found) the nearest obstacle cell.

    Once triggered, the escape holds while the obstacle still stands between the point and
    the target (within rho_0 and on the target's side): without this hysteresis the point
    slides along a wall to its end and stalls at the corner, where the trigger's angle
    condition no longer holds.
    """
    if rho_t < 1e-9:
        return 0.0, 0.0, 0.0, False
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


# share of the acceleration limit the point plans to brake for the target with: braking at the whole limit leaves
# nothing for the turns the guide still asks for on the way in, and the point would then overshoot the target by metres
TARGET_BRAKING = 0.8
MAX_TRACE_STEPS = 16  # of the look along the way ahead: each advances by the clearance, at least half a cell
CREEP = 0.5e-3  # m per ms (0.5 m/s): how fast the point may still close on an obstacle inside the margin, so that
# it can pass a narrow gap the guide leads through instead of stopping at its mouth


# of the horizontal thrust a vehicle's tilt limit gives, the share a plan may use: the rest is its controller's
# to correct with. On PX4 SIH the whole of it tracks the paper mission worse, and less flies it slower
# (bench/px4_paper.py; docs/px4.md gives the figures)
THRUST_SHARE = 0.95


@dataclass(frozen=True)
class Envelope:
    """What every vehicle of a formation can fly: drag (1/s), horizontal thrust (m/s^2), climb and descent (m/s);
    and where a wind is known (gcs.planning.wind), each vehicle's horizontal disturbance (N, 2) and the horizontal
    acceleration budget its controller holds against it with (N, 2): what its tilt allows in any direction and its
    per-axis limit (inf where it has none), m/s^2; and the recent gusts (G, N, 2) its
    stops are planned against (none given: the wind of now)."""

    drag: float = 0.0
    thrust: float = math.inf
    climb: float = math.inf
    descent: float = math.inf
    wind: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    budget: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    gusts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))

    @classmethod
    def of(cls, types) -> Envelope:
        """The formation's envelope: the most drag, the least thrust and vertical speed of its vehicle types."""
        return cls(max(max(t.drag[:2]) for t in types),
                   THRUST_SHARE * min(t.horizontal_thrust for t in types), min(t.position.climb_rate for t in types),
                   min(t.position.descent_rate for t in types))

    def cruise(self, turn: float) -> float:
        """The fastest speed (m/s) that still leaves ``turn`` m/s^2 to turn with (inf without drag)."""
        if self.drag <= 0.0 or not math.isfinite(turn):
            return math.inf
        return math.sqrt(max(self.thrust * self.thrust - turn * turn, 0.0)) / self.drag


@kernel
def _disc_share(ex, ey, ux, uy, radius):
    """The largest s >= 0 with |e + s u| <= radius (horizontal; inf where u is zero, 0 where e alone is too much)."""
    uu = ux * ux + uy * uy
    if uu <= 0.0:
        return np.inf
    ue = ux * ex + uy * ey
    disc = ue * ue - uu * (ex * ex + ey * ey - radius * radius)
    if disc < 0.0:
        return 0.0
    return max(0.0, (-ue + np.sqrt(disc)) / uu)


@kernel
def _thrust_share(ax, ay, dx, dy, limit):
    """The largest share s in [0, 1] of the horizontal change (ax, ay) with |s a + d| <= limit (d: the drag)."""
    return min(1.0, _disc_share(dx, dy, ax, ay, limit))


@kernel
def _within(ox, oy, ux, uy, wind, budget):
    """The largest s >= 0 with o + s u - d_k inside vehicle k's budget for every k (horizontal; inf where u has no
    horizontal part, 0 where o alone is too much): how much of u the vehicles give on top of o beside the wind d_k
    they hold against. ``budget`` (K, 2): the radius its tilt allows and the half-width of the box its per-axis
    limit allows (inf: none)."""
    s = np.inf
    uu = ux * ux + uy * uy
    if uu <= 0.0:
        return s
    for k in range(wind.shape[0]):
        ex, ey = ox - wind[k, 0], oy - wind[k, 1]
        s = min(s, _disc_share(ex, ey, ux, uy, budget[k, 0]))
        half = budget[k, 1]
        for e, v in ((ex, ux), (ey, uy)):
            if abs(e) > half:
                return 0.0
            if v > 0.0:
                s = min(s, (half - e) / v)
            elif v < 0.0:
                s = min(s, (-half - e) / v)
    return s


@kernel
def _capped(speed, accel, distance):
    """The speed from which ``accel`` stops within ``distance``, if below ``speed`` (m per ms)."""
    if distance <= 0.0:
        return 0.0
    return min(speed, np.sqrt(2.0 * accel * distance)) if np.isfinite(accel) else speed


@kernel
def _free_ahead(nearest, origin, res, qx, qy, qz, ux, uy, uz, keep, reach):
    """How far (m, up to ``reach``) the point can fly along u before it comes nearer than ``keep`` to an obstacle
    (sphere tracing on the distance to the nearest obstacle cell)."""
    s = 0.0
    for _ in range(MAX_TRACE_STEPS):
        if s >= reach:
            return reach
        ox, oy, oz, found = nearest_obstacle(nearest, origin, res, qx + s * ux, qy + s * uy, qz + s * uz)
        if not found:
            return reach
        d = np.sqrt((qx + s * ux - ox) ** 2 + (qy + s * uy - oy) ** 2 + (qz + s * uz - oz) ** 2)
        if d < keep:
            return s
        s += max(d - keep, 0.5 * res)
    return min(s, reach)


@kernel
def _paths(start, start_velocity, target, steps, rps, horizon, k_att, rho0, n, eps1, eps2, mu, escape,
           start_escaping, limit, drag, thrust, cruise, climb, descent, wind, budget, gusts, gust_budget, stop_margin,
           low, high, nearest,
           origin, res,
           guide, parent, guide_origin, guide_res,
           hops, out, out_velocity, escaped, end_escaping):
    use_guide = guide.shape[0] > 1
    for c in range(steps.shape[0]):
        qx, qy, qz = start[0], start[1], start[2]
        vx, vy, vz = start_velocity[0], start_velocity[1], start_velocity[2]
        count = 0
        esc = start_escaping
        for t in range(horizon):
            dx, dy, dz = target[0] - qx, target[1] - qy, target[2] - qz
            remaining = np.sqrt(dx * dx + dy * dy + dz * dz)
            ux, uy, uz = dx / max(remaining, 1e-12), dy / max(remaining, 1e-12), dz / max(remaining, 1e-12)
            if use_guide:
                gx, gy, gz, ok = guide_direction(guide, parent, guide_origin, guide_res, target, hops, qx, qy, qz)
                if ok:
                    ux, uy, uz = gx, gy, gz
            ox, oy, oz, found = nearest_obstacle(nearest, origin, res, qx, qy, qz)
            fx, fy, fz, esc = apf_force(qx, qy, qz, ux, uy, uz, remaining, rps[c], k_att, rho0, n,
                                        eps1, eps2, mu, escape, esc, ox, oy, oz, found)
            count += esc
            f = np.sqrt(fx * fx + fy * fy + fz * fz)
            u = np.sqrt(vx * vx + vy * vy + vz * vz)
            # what the strongest of the recent gusts leaves to brake with: every stop below is planned with it. Planned
            # with the wind of now, a stop begun as a gust eases is one the next gust may leave no room for: the leader
            # would fly on into a door's jamb and a heavy vehicle 2 m past its point towards a tree
            accel = min(limit, _within(0.0, 0.0, -vx / u, -vy / u, gusts, gust_budget)) if u > 0.0 else limit
            wx, wy, wz = 0.0, 0.0, 0.0  # desired velocity, m per ms
            need, hx, hy, hz = 0.0, 0.0, 0.0, 0.0  # braking an obstacle on the way demands (m per ms^2), along h
            if f > 1e-12:
                stopping = np.isfinite(accel) and u * u >= 2.0 * TARGET_BRAKING * accel * remaining
                # within its stopping distance of the target the point follows the braking profile whatever its
                # step: there J4 favours the slowest step (a faster end overshoots the look-ahead point), and the
                # point would crawl the last 1.5 m at 1 m/s
                speed = _capped(min(np.inf if stopping else steps[c], remaining, cruise), TARGET_BRAKING * accel,
                                remaining)
                wx, wy, wz = speed * fx / f, speed * fy / f, min(max(speed * fz / f, -descent), climb)
                if found and np.isfinite(accel):
                    bx, by, bz = ox - qx, oy - qy, oz - qz
                    d = max(np.sqrt(bx * bx + by * by + bz * bz), 1e-9)
                    bx, by, bz = bx / d, by / d, bz / d
                    closing = wx * bx + wy * by + wz * bz
                    excess = closing - max(_capped(closing, accel, d - stop_margin), min(closing, CREEP))
                    if excess > 0.0:  # remove only the part of the velocity that closes too fast
                        wx, wy, wz = wx - excess * bx, wy - excess * by, wz - excess * bz
                    # an obstacle on the way it flies now within its stopping distance (not the nearest one: that
                    # one is passed by) demands braking before anything else: at speed it cannot turn at once the
                    # way it wants, and in a forest it would turn into the next tree
                    if u > CREEP:
                        hx, hy, hz = vx / u, vy / u, vz / u
                        reach = u * u / (2.0 * accel) + res
                        free = _free_ahead(nearest, origin, res, qx, qy, qz, hx, hy, hz, min(stop_margin, d - res),
                                           reach)
                        if free < reach:
                            need = min(u * u / (2.0 * max(free, 1e-6)), accel)
                # the same for the target: braking only the speed towards it leaves the rest of the velocity
                # to the turn, and the point would overshoot the target by 1.7 m (the paper mission)
                if stopping and u > CREEP:
                    along = (dx * vx + dy * vy + dz * vz) / u
                    if along > 0.0 and need < u * u / (2.0 * along):
                        need, hx, hy, hz = min(u * u / (2.0 * along), accel), vx / u, vy / u, vz / u
                # and stop before the edges of the map
                wx = min(wx, _capped(wx, accel, high[0] - qx)) if wx > 0 else max(wx, -_capped(-wx, accel, qx - low[0]))
                wy = min(wy, _capped(wy, accel, high[1] - qy)) if wy > 0 else max(wy, -_capped(-wy, accel, qy - low[1]))
                wz = min(wz, _capped(wz, accel, high[2] - qz)) if wz > 0 else max(wz, -_capped(-wz, accel, qz - low[2]))
            if np.isfinite(limit):
                ax, ay, az = wx - vx, wy - vy, wz - vz
                if need > 0.0:  # brake by at least ``need``, turn with what the limit leaves
                    along = ax * hx + ay * hy + az * hz
                    lx, ly, lz = ax - along * hx, ay - along * hy, az - along * hz
                    along = max(min(along, -need), -limit)
                    lateral = np.sqrt(lx * lx + ly * ly + lz * lz)
                    keep = min(1.0, np.sqrt(max(limit * limit - along * along, 0.0)) / lateral) if lateral > 0 else 1.0
                    keep = min(keep, _within(along * hx, along * hy, lx, ly, wind, budget))
                    ax, ay, az = along * hx + keep * lx, along * hy + keep * ly, along * hz + keep * lz
                change = np.sqrt(ax * ax + ay * ay + az * az)
                scale = min(1.0, limit / change) if change > 0.0 else 1.0
                ax, ay, az = scale * ax, scale * ay, scale * az
                scale = min(1.0, _within(0.0, 0.0, ax, ay, wind, budget))
                along = (ax * vx + ay * vy + az * vz) / u if u > 0.0 else 0.0
                if scale < 1.0 and along < 0.0:  # where the wind leaves too little it takes from the turn, not the stop
                    hx, hy, hz = vx / u, vy / u, vz / u
                    lx, ly, lz = ax - along * hx, ay - along * hy, az - along * hz
                    along = max(along, -min(limit, _within(0.0, 0.0, -hx, -hy, wind, budget)))
                    keep = min(1.0, _within(along * hx, along * hy, lx, ly, wind, budget))
                    ax, ay, az, scale = along * hx + keep * lx, along * hy + keep * ly, along * hz + keep * lz, 1.0
                if np.isfinite(thrust):
                    scale = min(scale, _thrust_share(ax, ay, drag * vx, drag * vy, thrust))
                vx, vy, vz = vx + scale * ax, vy + scale * ay, vz + scale * az
            else:
                vx, vy, vz = wx, wy, wz
            qx = min(max(qx + vx, low[0]), high[0])
            qy = min(max(qy + vy, low[1]), high[1])
            qz = min(max(qz + vz, low[2]), high[2])
            out[c, t, 0], out[c, t, 1], out[c, t, 2] = qx, qy, qz
            out_velocity[c, t, 0], out_velocity[c, t, 1], out_velocity[c, t, 2] = vx, vy, vz
        escaped[c] = count
        end_escaping[c] = esc


@dataclass
class LeaderPaths:
    """C candidate leader paths over one horizon of 1 ms steps."""

    position: np.ndarray  # (C, H, 3) m
    velocity: np.ndarray  # (C, H, 3) m/s
    escaped: np.ndarray  # (C,) steps on which the escape force acted
    end_escaping: np.ndarray  # (C,) whether the path ends escaping: pass as ``escaping`` to the path that continues it

    def take(self, k: int) -> LeaderPaths:
        """Candidate ``k`` alone (a batch of one)."""
        return LeaderPaths(self.position[k:k + 1], self.velocity[k:k + 1], self.escaped[k:k + 1],
                           self.end_escaping[k:k + 1])


NO_GUIDE = Guide(np.zeros(3), 1.0, np.full((1, 1, 1), np.inf), np.full((1, 1, 1), -1), np.zeros(3))


def leader_paths(gridmap: GridMap, start, target, steps, rps, settings: ApfSettings, horizon: int = 100,
                 escape: bool = True, escaping: bool = False, velocity=(0.0, 0.0, 0.0),
                 max_acceleration: float = np.inf, stop_margin: float = 0.0, guide: Guide | None = None,
                 inset=0.0, envelope: Envelope = Envelope(), lookahead: float = LOOKAHEAD,
                 max_speed: float = np.inf) -> LeaderPaths:
    """Leader paths for C (Delta_r, k_rep) pairs from ``start`` flying at ``velocity`` (m/s).

    ``escape=False`` is plain APF (no local-minimum force), for comparison. With a finite
    ``max_acceleration`` (m/s^2) the point flies as a vehicle would (module docstring),
    ``stop_margin`` (m) away from obstacles, inside the formation's ``envelope``; with a
    ``guide`` it is attracted along it, at a carrot ``lookahead`` (m) down its shortest path; it flies no faster
    than ``max_speed`` (m/s).
    The point stays ``inset`` (m, one for all axes or one per axis) inside the map (or at its start, if that
    is closer).
    """
    steps = np.ascontiguousarray(steps, dtype=np.float64).reshape(-1)
    # a copy: a read-only view of a broadcast would compile the kernel for a second signature
    rps = np.array(np.broadcast_to(rps, steps.shape), dtype=np.float64)
    out = np.empty((steps.shape[0], horizon, 3))
    out_velocity = np.empty((steps.shape[0], horizon, 3))
    escaped = np.zeros(steps.shape[0], dtype=np.int64)
    end = np.zeros(steps.shape[0], dtype=np.bool_)
    g = guide or NO_GUIDE
    start = np.asarray(start, dtype=np.float64)
    gusts = envelope.gusts if envelope.gusts.size else np.asarray(envelope.wind)[None]
    gust_budget = np.tile(np.asarray(envelope.budget, dtype=np.float64), (gusts.shape[0], 1))
    gusts = np.ascontiguousarray(gusts.reshape(-1, 2), dtype=np.float64)
    low = np.minimum(gridmap.origin + inset, start)
    high = np.maximum(gridmap.origin + gridmap.resolution * (np.array(gridmap.shape) - 1) - inset, start)
    _paths(start, np.asarray(velocity, dtype=np.float64) * 1e-3,
           np.asarray(target, dtype=np.float64), steps, rps, horizon,
           settings.k_att, settings.influence_distance, float(settings.exponent), settings.escape_angle,
           settings.escape_balance, settings.escape_gain, escape, bool(escaping), float(max_acceleration) * 1e-6,
           envelope.drag * 1e-3, envelope.thrust * 1e-6, min(envelope.cruise(max_acceleration), max_speed) * 1e-3,
           envelope.climb * 1e-3, envelope.descent * 1e-3, np.ascontiguousarray(envelope.wind) * 1e-6,
           np.ascontiguousarray(envelope.budget, dtype=np.float64) * 1e-6, gusts * 1e-6, gust_budget * 1e-6,
           float(stop_margin), low, high,
           gridmap.nearest, gridmap.origin, gridmap.resolution, g.distance, g.parent,
           g.origin, g.resolution, max(1, round(lookahead / g.resolution)), out, out_velocity, escaped, end)
    return LeaderPaths(out, out_velocity * 1e3, escaped, end)
