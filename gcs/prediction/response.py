"""A vehicle's closed-loop response to its setpoints, learned from its own flight logs.

For a vehicle whose controller the station does not model (PX4's cascade on an airframe it
does not know) the predictor must not assume our sliding-mode vehicle: it learns how the
vehicle answers the setpoints it is sent. The model has PX4's shape, one set of numbers for
the horizontal axes and one for the vertical, integrated every ``step``:

    v_cmd = r_v + k_p (r_p - p)                     the position loop, with the velocity feed-forward
    a_cmd = k_a r_a + k_v (v_cmd - v) + b           the velocity loop, with the acceleration feed-forward
                                                    (horizontally at most a_max: the tilt limit)
    da/dt = (a_cmd - c_d v - a) / tau               the attitude's lag, less the airframe's drag

Fitted by least squares on the positions of many short rollouts from the logged flights
(:func:`fit`): what the planner asks of it. A one-step fit of the same data (each step's
acceleration from the step before) is a better fit of one step but diverges by metres in 10 s (docs/flight-logs.md).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from gcs.core import px4
from gcs.logs.flight import Segment
from gcs.vehicle.dynamics import DT

FORMAT = "formation-gcs-response/1"
WINDOW = 2.0  # s per fitting rollout: long enough for the lag and the drag to show, short enough to stay on track
WINDOW_EVERY = 0.25  # s between the starts of fitting rollouts
ACCELERATION_SPAN = 0.1  # s: a rollout starts at the mean acceleration over this long (one step's is noise live)
PARAMETERS = ("k_p", "k_v", "k_a", "tau", "drag", "bias")
# (lower, upper, start) per parameter; gains in 1/s, tau in s, drag in 1/s, bias in m/s^2
BOUNDS = {"k_p": (0.0, 10.0, 1.0), "k_v": (0.0, 20.0, 3.0), "k_a": (0.0, 2.0, 0.5), "tau": (0.0, 2.0, 0.1),
          "drag": (0.0, 2.0, 0.1), "bias": (-3.0, 3.0, 0.0)}
A_MAX = (1.0, 20.0, 6.0)  # m/s^2: the horizontal acceleration limit's bounds and start
FITTED = len(PARAMETERS) * 2  # the horizontal numbers but its bias, the vertical ones, a_max
# the fit stops once an iteration improves the cost by less than this share: at least_squares' default of 1e-8 a
# calibration's fit runs on for many iterations that together change its cost by a negligible share of itself
COST_TOLERANCE = 1e-5


class ResponseModelError(ValueError):
    """A response model file that cannot be read, or flight data too short to fit one."""


@dataclass(frozen=True)
class AxisResponse:
    k_p: float
    k_v: float
    k_a: float
    tau: float
    drag: float
    bias: float


@dataclass(frozen=True)
class ResponseModel:
    vehicle_type: str
    step: float
    horizontal: AxisResponse
    vertical: AxisResponse
    a_max: float  # m/s^2, horizontal
    record: dict = field(default_factory=dict)  # what it was fitted on and how well
    # J^T J of the fit at its numbers (FITTED order): what its flights said about each, for fine-tuning (fit)
    information: list[list[float]] | None = None
    network: str | None = None  # the file, beside this one, of a network trained on top (response_network)

    @property
    def fitted(self) -> np.ndarray:
        """The numbers a fit searches, in FITTED order."""
        return np.array([getattr(self.horizontal, p) for p in PARAMETERS[:-1]]
                        + [getattr(self.vertical, p) for p in PARAMETERS] + [self.a_max])

    def save(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps({"format": FORMAT, **asdict(self)}, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> ResponseModel:
        try:
            doc = json.loads(Path(path).read_text())
            if doc.get("format") != FORMAT:
                raise ResponseModelError(f"{path}: not a response model ({FORMAT})")
            return cls(doc["vehicle_type"], float(doc["step"]), AxisResponse(**doc["horizontal"]),
                       AxisResponse(**doc["vertical"]), float(doc["a_max"]), doc.get("record", {}),
                       doc.get("information"), doc.get("network"))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            if isinstance(exc, ResponseModelError):
                raise
            raise ResponseModelError(f"{path}: not a readable response model ({exc})") from exc

    def loop(self, tensor=np.asarray) -> Loop:
        """Its numbers as per-axis vectors made by ``tensor`` (numpy's, or torch's to train a network on top)."""
        c = {name: np.array([getattr(self.horizontal, name)] * 2 + [getattr(self.vertical, name)])
             for name in PARAMETERS}
        return Loop(*(tensor(x) for x in (c["k_p"], c["k_v"], c["k_a"], self.step / np.maximum(c["tau"], self.step),
                                          c["drag"], np.array([0.0, 0.0, 1.0]) * c["bias"], np.array([1.0, 1.0, 0.0]))),
                    self.a_max, self.step)

    def rollout(self, p, v, a, ref_pos, ref_vel, ref_acc, plan=None, correction: tuple[float, float] = (0.0, 0.0)
                ) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (B, S, 3) after each of S steps from (B, 3) p, v, a under per-step setpoints
        (B, S, 3); a NaN feed-forward counts as none. ``plan`` (B, S, 3) and ``correction`` (gain 1/s, limit m/s):
        the velocity setpoint also carries the station's own loop on the distance from the plan, as sent."""
        loop = self.loop()
        p, v, a = (np.array(x, dtype=np.float64) for x in (p, v, a))
        ref_vel, ref_acc = np.nan_to_num(ref_vel), np.nan_to_num(ref_acc)
        positions, velocities = np.empty(ref_pos.shape), np.empty(ref_pos.shape)
        for k in range(ref_pos.shape[1]):
            r_v = ref_vel[:, k] if plan is None else ref_vel[:, k] + loop.station(plan[:, k] - p, *correction)
            p, v, a = loop.step(p, v, a, ref_pos[:, k], r_v, ref_acc[:, k])
            positions[:, k], velocities[:, k] = p, v
        return positions, velocities


def limited(x, limit):
    """Rows of ``x`` (B, 3) scaled down to a norm of at most ``limit`` (numpy or torch)."""
    norm = ((x ** 2).sum(-1) ** 0.5)[:, None]
    return x * (limit / norm.clip(min=1e-9)).clip(max=1.0)


@dataclass(frozen=True)
class Loop:
    """A response model's step, written once for numpy (the fit, the planner) and torch (a network trained on top,
    :mod:`gcs.prediction.response_network`): per-axis vectors (x, y, z) of either."""

    k_p: object
    k_v: object
    k_a: object
    gain: object  # step / tau: a lag shorter than a step is no lag
    drag: object
    bias: object  # vertical only
    horizontal: object  # (1, 1, 0)
    a_max: float
    dt: float

    def station(self, off_plan, gain: float, limit: float):
        """The velocity the station's own loop adds to a setpoint ``off_plan`` (B, 3) from its plan."""
        return limited(gain * off_plan, limit) if gain > 0 else 0.0 * off_plan

    def command(self, p, v, ref_pos, ref_vel, ref_acc):
        """The acceleration the cascade asks for, horizontally at most a_max."""
        command = self.k_a * ref_acc + self.k_v * (ref_vel + self.k_p * (ref_pos - p) - v) + self.bias
        return command - self.horizontal * command + limited(self.horizontal * command, self.a_max)

    def step(self, p, v, a, ref_pos, ref_vel, ref_acc, correction=0.0):
        """Position, velocity and the lag's acceleration one step later; ``correction`` (m/s^2): flown on top of that
        acceleration for the step."""
        a = a + self.gain * (self.command(p, v, ref_pos, ref_vel, ref_acc) - self.drag * v - a)
        flown = a + correction
        return p + self.dt * v + 0.5 * self.dt * self.dt * flown, v + self.dt * flown, a


@dataclass
class Windows:
    """Rollouts cut from logged segments: start states (B, 3), the ``history`` s of states before each as the
    planner's predictors take them (B, H, 12: p, v, roll, pitch, yaw, Euler rates, oldest first), and references
    and true positions (B, S, 3)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    ref_pos: np.ndarray
    ref_vel: np.ndarray
    ref_acc: np.ndarray
    true_pos: np.ndarray
    history: np.ndarray

    @classmethod
    def cut(cls, segments: list[Segment], steps: int, every: int, history: int = 1,
            at_most: int | None = None, seed: int = 0) -> Windows:
        """Every ``every`` steps a rollout of ``steps`` with ``history`` states before it; ``at_most`` of them
        (a seeded sample) where there are more."""
        rows = [(s, k) for s in segments
                for k in range(max(round(ACCELERATION_SPAN / s.dt), history - 1), len(s.t) - steps, every)]
        if not rows:
            raise ResponseModelError(f"no segment is longer than {steps} steps: too little flight to fit or test")
        if at_most is not None and len(rows) > at_most:
            rows = [rows[i] for i in sorted(np.random.default_rng(seed).choice(len(rows), at_most, replace=False))]
        states = {id(s): np.concatenate([s.position, s.velocity, s.attitude, np.gradient(s.attitude, s.dt, axis=0)],
                                        axis=1) for s in segments}

        def take(name: str, offset: int = 0) -> np.ndarray:
            return np.array([getattr(s, name)[k + offset:k + offset + steps] for s, k in rows])

        return cls(np.array([s.position[k] for s, k in rows]), np.array([s.velocity[k] for s, k in rows]),
                   np.array([(s.velocity[k] - s.velocity[k - round(ACCELERATION_SPAN / s.dt)]) / ACCELERATION_SPAN
                             for s, k in rows]),
                   take("ref_position"), np.nan_to_num(take("ref_velocity")), np.nan_to_num(take("ref_acceleration")),
                   take("position", 1), np.array([states[id(s)][k + 1 - history:k + 1] for s, k in rows]))

    def paths(self, model) -> np.ndarray:
        """The positions (B, S, 3) along each rollout of a response model (or a LearnedResponse)."""
        return model.rollout(self.p, self.v, self.a, self.ref_pos, self.ref_vel, self.ref_acc)[0]

    def errors(self, model) -> np.ndarray:
        """Distance (B,) between each rollout's last position and the logged one."""
        return np.linalg.norm(self.paths(model)[:, -1] - self.true_pos[:, -1], axis=1)

    def predictor_paths(self, predictor, vehicle_type, step: float) -> np.ndarray:
        """The positions (B, S, 3) of one of the planner's predictors (gcs.prediction.predictors) flying this type
        from each logged history (cut at least as long as the predictor's) under the same references, held per
        millisecond."""
        ref_pos, ref_vel, ref_acc = (np.repeat(r, round(step / DT), axis=1)
                                     for r in (self.ref_pos, self.ref_vel, self.ref_acc))
        return predictor.rollout(self.history, [vehicle_type] * len(self.p), ref_pos, ref_vel, None, ref_acc)[..., :3]

    def predictor_errors(self, predictor, vehicle_type, step: float) -> np.ndarray:
        """The same distances as :meth:`errors` for one of the planner's predictors."""
        return np.linalg.norm(self.predictor_paths(predictor, vehicle_type, step)[:, -1] - self.true_pos[:, -1],
                              axis=1)


def split(segments: list[Segment], held_out: float) -> tuple[list[Segment], list[Segment]]:
    """Each segment's first part to fit and its last ``held_out`` share to test on."""
    first, last = [], []
    for s in segments:
        cut = round(len(s.t) * (1 - held_out))
        parts = [{f: getattr(s, f)[part] for f in ("t", "position", "velocity", "attitude", "ref_position",
                                                     "ref_velocity", "ref_acceleration")}
                 for part in (slice(0, cut), slice(cut, None))]
        first.append(dataclasses.replace(s, **parts[0]))
        last.append(dataclasses.replace(s, **parts[1]))
    return first, last


def logged_gains(segments: list[Segment]) -> dict[str, float] | None:
    """PX4's position and velocity gains (GAIN_PARAMS) where every segment's log gives them all, and the same."""
    found = {tuple(sorted(s.gains.items())) for s in segments}
    if len(found) != 1:
        return None
    gains = dict(found.pop())
    return gains if set(gains) == set(px4.GAIN_PARAMS) else None


def fit(segments: list[Segment], vehicle_type: str, progress=None, prior: ResponseModel | None = None,
        window: float = WINDOW, fit_gains: bool = False) -> ResponseModel:
    """The response model whose ``window`` s rollouts from the segments' states land nearest their logged positions;
    ``progress(iteration, cost)`` after each iteration of the least-squares search. Longer windows weigh the
    position loop, which a vehicle that tracks well shows only slowly (a calibration flown without the station's
    loop: 8 s rollouts learn PX4 SIH far better at 10 s on held-out missions than 2 s rollouts, docs/calibration.md).

    ``prior``: fine-tune that model. Its flights count as in its own fit, to second order, but never more
    than the new ones (scaled by the ratio of rollouts): the residuals gain R (theta - theta_prior) with
    R^T R its fit's J^T J so scaled. The new flights are the truth about the vehicle; the old fill in what
    they do not say.

    Where the logs give PX4's position-controller gains (:func:`logged_gains`), k_p and k_v are those, and the rest is
    fitted, unless ``fit_gains``. Smooth references that a vehicle tracks well hardly show its feedback: fitted from
    calibration flights the gains are poorly determined and the 10 s rollouts on missions drift by metres, where
    PX4's own gains keep them near half a metre on the same flights (docs/calibration.md)."""
    if not segments:
        raise ResponseModelError("no flight to fit a response model to")
    if prior is not None and prior.information is None:
        raise ResponseModelError(f"the {prior.vehicle_type} response model has no fitting information to "
                                 "fine-tune from: fit it again from its logs")
    airframes = {s.airframe: s.source for s in segments if s.airframe is not None}
    if len(airframes) > 1:
        raise ResponseModelError("the logs are of different airframes (" + ", ".join(
            f"SYS_AUTOSTART {a} in {src}" for a, src in sorted(airframes.items())) + "): learn each type from its own "
            "vehicles' logs (gcs learn --sysid)")
    dt = segments[0].dt
    windows = Windows.cut(segments, round(window / dt), max(1, round(WINDOW_EVERY / dt)))
    every = max(1, round(0.1 / dt))  # compared every 100 ms along each rollout

    n = len(PARAMETERS) - 1  # the horizontal axes have no bias

    lower, upper, start = (np.array([BOUNDS[p][i] for p in PARAMETERS[:n]] + [BOUNDS[p][i] for p in PARAMETERS]
                                    + [A_MAX[i]]) for i in range(3))
    if prior is not None:
        start = np.clip(prior.fitted, lower, upper)
    gains = None if fit_gains else logged_gains(segments)
    free = np.ones(FITTED, dtype=bool)
    if gains is not None:  # FITTED order: horizontal k_p, k_v first, the vertical's after the horizontal's five
        fixed = dict(zip((0, 1, n, n + 1), (gains[name] for name in px4.GAIN_PARAMS), strict=True))
        start[list(fixed)] = list(fixed.values())
        free[list(fixed)] = False

    def model(searched: np.ndarray) -> ResponseModel:
        theta = start.copy()
        theta[free] = searched
        theta = [float(x) for x in theta]
        return ResponseModel(vehicle_type, dt, AxisResponse(*theta[:n], 0.0), AxisResponse(*theta[n:-1]), theta[-1])

    pull = None
    if prior is not None:
        information = np.array(prior.information)[np.ix_(free, free)]
        information *= min(1.0, len(windows.p) / max(1, prior.record.get("rollouts", 1)))
        pull = np.linalg.cholesky(information + 1e-9 * np.trace(information) * np.eye(free.sum())).T

    def residuals(searched: np.ndarray) -> np.ndarray:
        m = model(searched)
        positions, _ = m.rollout(windows.p, windows.v, windows.a, windows.ref_pos, windows.ref_vel, windows.ref_acc)
        flown = (positions - windows.true_pos)[:, every - 1::every].ravel()
        return flown if pull is None else np.concatenate([flown, pull @ (searched - start[free])])
    iterations = 0

    def report(intermediate_result) -> None:
        nonlocal iterations
        iterations += 1
        if progress is not None:
            progress(iterations, float(intermediate_result.cost))

    result = least_squares(residuals, start[free], bounds=(lower[free], upper[free]), x_scale="jac", callback=report,
                           ftol=COST_TOLERANCE)
    fitted = model(result.x)
    flown = result.fun[:windows.true_pos[:, every - 1::every].size]
    record = {"segments": len(segments), "seconds": round(sum(s.duration for s in segments), 1),
              "sources": sorted({s.source for s in segments}), "rollouts": len(windows.p),
              "airframe": next(iter(airframes), None), "window_s": window,
              "rms_position_error_m": round(float(np.sqrt(np.mean(flown ** 2))), 4)}
    if gains is not None:
        record["gains_from_logs"] = gains
    if prior is not None:
        record["fine_tuned_from"] = {k: prior.record.get(k) for k in ("seconds", "rollouts", "sources")}
    information = np.zeros((FITTED, FITTED))  # what these flights said of the fixed gains: nothing
    information[np.ix_(free, free)] = result.jac.T @ result.jac
    return ResponseModel(fitted.vehicle_type, dt, fitted.horizontal, fitted.vertical, fitted.a_max, record,
                         information.tolist())
