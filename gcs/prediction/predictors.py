"""Batched closed-loop rollout: controller -> throttle -> model -> next state, for a whole batch.

Every predictor answers the same question for B vehicles of any mix of types: from each
vehicle's recent states and the target points it will be given every millisecond of the
horizon, where will it be every ``step`` seconds? The planner calls this for every
candidate parameter set of every cycle, so each predictor runs its whole batch at once.

- ``NetworkPredictor``: the learned per-type model. The SMC controller (observers off:
  the ground station cannot know a vehicle's observer memory) computes the throttle from
  the predicted state once per prediction step, the type's network predicts the state one
  step later from its history and that throttle.
- ``PhysicsPredictor``: the vehicle model itself at 1 kHz, without wind.
- ``MassPointPredictor``: the paper's method 3, a point mass with |a| <= 5, |v| <= 10 per
  axis driven by the position loop of the controller.
- ``ResponsePredictor``: each type's closed-loop response to its setpoints, learned from its
  flight logs (:mod:`gcs.prediction.response`, with the network trained on top of it where the
  type has one: :mod:`gcs.prediction.response_network`): for vehicles the station does not model.

States are simulator states (..., 12) = [p, v, roll, pitch, yaw, Euler rates], world ENU.
``history`` is (B, ``history_length``, 12), oldest first, spaced ``step``; its last row is
the current state. References (position, and optional velocity and acceleration
feed-forward) are (B, S, 3) per 1 ms step starting now (yaw (B, S)); the result is
(B, S // (step / 1 ms), 12), the states at step, 2 step, ...
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from gcs.core.jit import kernel
from gcs.core.methods import NETWORKS, PREDICTORS, model_file
from gcs.core.setpoints import CORRECTION_LIMIT, SETPOINT_RATE, Shaping
from gcs.core.settings import settings
from gcs.core.vehicle_types import VehicleType
from gcs.prediction.features import from_layout, inputs_and_targets, nominal_change, to_layout, wrap
from gcs.prediction.modelfile import PredictorModel, load_model
from gcs.prediction.response import ACCELERATION_SPAN, ResponseModelError
from gcs.prediction.response_network import LearnedResponse
from gcs.vehicle.controller import ControllerState, _position_axis, control
from gcs.vehicle.dynamics import DT
from gcs.vehicle.params import P, pack_parameters, pack_rbf_centres
from gcs.vehicle.simulation import Fleet

DEFAULT_STEP = 0.01  # s: the shipped networks' prediction step
ENGINES = ("torchscript", "eager")


class References:
    """Validated per-millisecond references of a rollout."""

    def __init__(self, batch: int, ref_pos, ref_vel=None, ref_yaw=None, ref_acc=None):
        self.pos = np.ascontiguousarray(ref_pos, dtype=np.float64)
        if self.pos.ndim != 3 or self.pos.shape[0] != batch or self.pos.shape[2] != 3:
            raise ValueError(f"ref_pos must be (B={batch}, S, 3), got {self.pos.shape}")
        steps = self.pos.shape[1]

        def like_pos(a):
            return (np.zeros_like(self.pos) if a is None
                    else np.ascontiguousarray(np.broadcast_to(a, self.pos.shape), dtype=np.float64))

        self.vel, self.acc = like_pos(ref_vel), like_pos(ref_acc)
        self.yaw = (np.zeros((batch, steps)) if ref_yaw is None
                    else np.ascontiguousarray(np.broadcast_to(ref_yaw, (batch, steps)), dtype=np.float64))

    @property
    def steps(self) -> int:
        return self.pos.shape[1]


class Predictor:
    """Common checks; subclasses implement ``_rollout``."""

    name: str
    step: float
    history_length: int

    @property
    def stride(self) -> int:
        return round(self.step / DT)

    def rollout(self, history, types: Sequence[VehicleType], ref_pos, ref_vel=None, ref_yaw=None,
                ref_acc=None) -> np.ndarray:
        history = np.asarray(history, dtype=np.float64)
        b = len(types)
        if history.ndim != 3 or history.shape[0] != b or history.shape[2] != 12 \
                or history.shape[1] < self.history_length:
            raise ValueError(f"history must be (B={b}, >= {self.history_length}, 12), got {history.shape}")
        refs = References(b, ref_pos, ref_vel, ref_yaw, ref_acc)
        if refs.steps % self.stride:
            raise ValueError(f"the horizon ({refs.steps} ms) must be a multiple of the step ({self.stride} ms)")
        return self._rollout(history[:, -self.history_length:], list(types), refs)

    def _rollout(self, history, types, refs) -> np.ndarray:
        raise NotImplementedError


class _ModelPredictor(Predictor):
    """A predictor that needs only the current state and returns states every ``step`` s."""

    history_length = 1

    def __init__(self, step: float = DEFAULT_STEP):
        self.step = step


class PhysicsPredictor(_ModelPredictor):
    """The simulator's own model, controller and observers, in calm air."""

    name = "physics"

    def _rollout(self, history, types, refs):
        fleet = Fleet(types, history[:, -1])
        chunk = fleet.run(refs.pos.swapaxes(0, 1), refs.vel.swapaxes(0, 1), refs.acc.swapaxes(0, 1), refs.yaw.T)
        states = np.concatenate([chunk.state[1:], fleet.state[None]])  # after steps 1..S
        return states[self.stride - 1::self.stride].swapaxes(0, 1).copy()


@kernel
def _mass_points(params, pos, vel, ref_pos, ref_vel, ref_acc, dt, stride, out):
    n, steps = ref_pos.shape[0], ref_pos.shape[1]
    for i in range(n):
        p, v = pos[i].copy(), vel[i].copy()
        for t in range(steps):
            for ax in range(3):
                a = _position_axis(params, i, p[ax], v[ax], ref_pos[i, t, ax], ref_vel[i, t, ax],
                                   ref_acc[i, t, ax], 0.0)
                v[ax] = min(max(v[ax] + dt * a, -params[i, P.V_MAX]), params[i, P.V_MAX])
                p[ax] += dt * v[ax]
            if (t + 1) % stride == 0:
                k = (t + 1) // stride - 1
                out[i, k, :3] = p
                out[i, k, 3:6] = v


class MassPointPredictor(_ModelPredictor):
    """Paper method 3: each vehicle a point mass under the position loop's limits."""

    name = "mass_point"

    def _rollout(self, history, types, refs):
        params = pack_parameters(types)
        out = np.zeros((len(types), refs.steps // self.stride, 12))
        now = history[:, -1]
        _mass_points(params, np.ascontiguousarray(now[:, :3]), np.ascontiguousarray(now[:, 3:6]),
                     refs.pos, refs.vel, refs.acc, DT, self.stride, out)
        out[:, :, 8] = now[:, None, 8]  # heading held
        return out


class ResponsePredictor(Predictor):
    """Each vehicle type's learned response to the setpoints it is sent; the heading held.

    A response is learned from the setpoints a vehicle was sent, so the plan is shaped here as the
    station's stream shapes it for the type (:class:`gcs.link.streamer.Shaping`): each setpoint
    the plan half a setpoint period (and the type's lead) ahead, the airframe's drag added to the
    acceleration, the station's own position loop added to the velocity. The stream's acceleration
    is the plan's mean over a window longer than the horizon; the plan's own stands in for it.
    """

    name = "response"

    def __init__(self, models: dict[str, LearnedResponse], step: float = DEFAULT_STEP):
        for name, m in models.items():
            if m.vehicle_type != name:
                raise ResponseModelError(f"the response model for {m.vehicle_type!r} cannot predict {name!r}")
            if not math.isclose(m.step, step):
                raise ResponseModelError(f"the response model for {name!r} steps {m.step * 1e3:g} ms, "
                                         f"the planner predicts every {step * 1e3:g} ms")
        self.models, self.step = models, step
        self.history_length = round(ACCELERATION_SPAN / step) + 1

    def _rollout(self, history, types, refs):
        now = history[:, -1]
        acceleration = (now[:, 3:6] - history[:, 0, 3:6]) / ACCELERATION_SPAN
        out = np.zeros((len(types), refs.steps // self.stride, 12))
        starts = np.arange(0, refs.steps, self.stride)
        for name in {t.name for t in types}:
            rows = np.array([k for k, t in enumerate(types) if t.name == name])
            shaping = Shaping.of(types[rows[0]])
            at = np.minimum(starts + round((0.5 / SETPOINT_RATE + shaping.lead) / DT), refs.steps - 1)
            plan = refs.pos[rows]
            ref_vel = refs.vel[rows][:, at]
            ref_acc = refs.acc[rows][:, at] + np.asarray(shaping.drag) * ref_vel
            p, v = self.models[name].rollout(now[rows, :3], now[rows, 3:6], acceleration[rows], plan[:, at],
                                             ref_vel, ref_acc, plan=plan[:, starts],
                                             correction=(shaping.position_gain, CORRECTION_LIMIT))
            out[rows, :, :3], out[rows, :, 3:6] = p, v
        out[:, :, 8] = now[:, None, 8]  # heading held
        return out


class NetworkPredictor(Predictor):
    """The learned per-type models closed through the SMC controller."""

    def __init__(self, models: dict[str, PredictorModel], engine: str = "torchscript"):
        if engine not in ENGINES:
            raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
        if not models:
            raise ValueError("a network predictor needs at least one model")
        first = next(iter(models.values()))
        for m in models.values():
            if (m.architecture, m.step, m.window) != (first.architecture, first.step, first.window):
                raise ValueError("all models of a predictor must share architecture, step and window")
        self.models = models
        self.name = first.architecture
        self.step = first.step
        self.window = first.window
        self.history_length = first.window + 1
        self.engine = engine
        self._steppers: dict[str, torch.nn.Module] = {}
        self._digested: dict[str, tuple[bytes, object]] = {}  # per type: the last histories and their memory

    def warm_up(self, name: str, history: np.ndarray):
        """Type ``name``'s network memory after each row's history (B, W, 12 features).

        Rows with the same history (the candidates of one vehicle in a planning cycle) are
        digested once and the memory shared; and the last histories' memory is kept, since
        every swarm iteration of a planning cycle starts from the same histories.
        """
        first: dict[bytes, int] = {}
        inverse = np.array([first.setdefault(row.tobytes(), len(first)) for row in history])
        unique = history[np.unique(inverse, return_index=True)[1]]
        key = unique.tobytes()
        if name not in self._digested or self._digested[name][0] != key:
            model = self.models[name]
            self._digested[name] = (key, model.network.start(_normalised(model.inputs, unique)))
        return self.models[name].network.select(self._digested[name][1], torch.as_tensor(inverse))

    def stepper(self, name: str, memory, x: torch.Tensor, sigma: torch.Tensor):
        """The callable (memory, x, sigma) -> (change, memory) of type ``name``'s network.

        With the ``torchscript`` engine the network's step is traced once (on the first
        inputs it sees; the graph does not depend on the batch size) and frozen, which
        removes most of the per-operator overhead of eager mode at planner batch sizes.
        """
        if name not in self._steppers:
            step = _Step(self.models[name].network).eval()
            if self.engine == "torchscript":
                with torch.no_grad(), warnings.catch_warnings():
                    # torch 2.13 marks tracing deprecated; it still is the fastest engine here (bench/)
                    warnings.simplefilter("ignore", DeprecationWarning)
                    step = torch.jit.freeze(torch.jit.trace(step, (memory, x, sigma), check_trace=False))
            self._steppers[name] = step
        return self._steppers[name]

    def _model_for(self, vehicle_type: VehicleType) -> PredictorModel:
        try:
            return self.models[vehicle_type.name]
        except KeyError:
            raise ValueError(f"no {self.name} model for vehicle type {vehicle_type.name!r} "
                             f"(have {', '.join(self.models)})") from None

    def start(self, history, types: Sequence[VehicleType]) -> _NetworkRollout:
        """A rollout in progress from ``history`` (B, W + 1, 12); advance it with throttles."""
        return _NetworkRollout(self, np.asarray(history, dtype=np.float64)[:, -self.history_length:], list(types))

    @torch.no_grad()
    def _rollout(self, history, types, refs):
        run = self.start(history, types)
        params = run.params.copy()
        params[:, P.POBS_ON] = params[:, P.AOBS_ON] = 0.0
        centres = pack_rbf_centres(types)
        memory = ControllerState.at_rest(run.state, params, centres)
        memory.command_filter[:, :, 1] = run.state[:, 9:12]  # the attitude follows its filtered command
        out = np.empty((len(types), refs.steps // self.stride, 12))
        for k in range(out.shape[1]):
            t = k * self.stride
            sigma = control(run.state, refs.pos[:, t], refs.vel[:, t], refs.acc[:, t], refs.yaw[:, t], params, centres,
                            memory.observer_rate, memory.observer_weights, memory.command_filter,
                            memory.applied_speed, self.step)
            out[:, k] = run.advance(sigma)
        return out


class _NetworkRollout:
    """The networks' memories and the current state of a batch, advanced one step per throttle."""

    def __init__(self, predictor: NetworkPredictor, history: np.ndarray, types: list[VehicleType]):
        self.predictor = predictor
        groups: dict[str, list[int]] = {}
        for k, t in enumerate(types):
            groups.setdefault(t.name, []).append(k)
        self.groups = {name: np.array(idx) for name, idx in groups.items()}
        self.models = {name: predictor._model_for(types[idx[0]]) for name, idx in self.groups.items()}
        layout = to_layout(history)
        inputs, _ = inputs_and_targets(layout)  # (B, W, 12) features of samples 1..W
        with torch.no_grad():
            self.memory = {name: predictor.warm_up(name, inputs[idx, :-1]) for name, idx in self.groups.items()}
        self.current = layout[:, -1].copy()
        self.features = inputs[:, -1]
        self.state = history[:, -1].copy()
        self.params = pack_parameters(types)
        self.step = predictor.step

    @torch.no_grad()
    def advance(self, sigma: np.ndarray) -> np.ndarray:
        """Apply throttles (B, 4) for one step; returns the predicted states (B, 12)."""
        change = np.empty_like(self.current)
        nominal = None
        for name, idx in self.groups.items():
            m = self.models[name]
            x, s = _normalised(m.inputs, self.features[idx]), _normalised(m.throttle, sigma[idx])
            y, self.memory[name] = self.predictor.stepper(name, self.memory[name], x, s)(self.memory[name], x, s)
            change[idx] = m.targets.invert(y.double().numpy())
            if m.residual:
                if nominal is None:
                    nominal = nominal_change(self.state, sigma, self.params, self.step)
                change[idx] += nominal[idx]
        self.current = self.current + change
        self.current[:, 3:6] = wrap(self.current[:, 3:6])
        self.features = self.current.copy()
        self.features[:, :3] = change[:, :3]
        self.state = from_layout(self.current)
        return self.state


class _Step(torch.nn.Module):
    """A network's ``step`` as a module's forward, so that it can be traced."""

    def __init__(self, network: torch.nn.Module):
        super().__init__()
        self.network = network

    def forward(self, memory, x, sigma):
        return self.network.step(memory, x, sigma)


def _normalised(scaler, x) -> torch.Tensor:
    return torch.as_tensor(scaler.apply(x), dtype=torch.float32)


def model_path(models_dir: Path | None, vehicle_type: str, predictor: str) -> Path:
    """``models_dir``/<type>_<predictor>.pt (.json for a response), or that file in the settings' model folders."""
    name = model_file(predictor, vehicle_type)
    return Path(models_dir) / name if models_dir is not None else settings().find_model(name)


def load_predictor(name: str, types: Sequence[VehicleType], models_dir: Path | None = None,
                   step: float = DEFAULT_STEP, engine: str = "torchscript") -> Predictor:
    """A predictor by name for these vehicle types (networks from ``models_dir``, else the settings' folders)."""
    if name == "physics":
        return PhysicsPredictor(step)
    if name == "mass_point":
        return MassPointPredictor(step)
    unique = {t.name: t for t in types}
    if name == "response":
        models = {n: LearnedResponse.load(model_path(models_dir, n, name)) for n in unique}
        for n, m in models.items():
            airframe = m.record.get("airframe")
            if None not in (airframe, unique[n].autostart) and airframe != unique[n].autostart:
                raise ResponseModelError(f"{model_path(models_dir, n, name)} was learned from the logs of airframe "
                                         f"{airframe} (SYS_AUTOSTART), but vehicle type {n} is airframe "
                                         f"{unique[n].autostart}: learn its response from its own logs (gcs learn)")
        return ResponsePredictor(models, step)
    if name not in NETWORKS:
        raise ValueError(f"unknown predictor {name!r}; choose one of {', '.join(PREDICTORS)}")
    return NetworkPredictor({n: load_model(model_path(models_dir, n, name), t) for n, t in unique.items()}, engine)
