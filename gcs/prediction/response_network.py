"""A network on top of a learned response: what the PX4-shaped response model misses, learned along the logs.

The response model (:mod:`gcs.prediction.response`) is the nominal model: eleven numbers in the shape of
PX4's cascade. What it cannot say (the tilt and thrust limits as the airframe meets them, drag that is not
linear, the controllers' integrators winding up on a climb) a network learns: one of the paper's
architectures, the streaming CNN-LSTM by default, sees the rollout's velocity and acceleration and the
setpoint it is flying to (position error, velocity error, acceleration feed-forward) each step and adds an
acceleration (m/s^2) to the response's for that step. Its output layer starts at zero, so before training it
*is* the response model; it is trained through whole rollouts along the logged flights (backpropagation through
time over the same ``window`` s the response was fitted on), since a one-step fit of the same data is no test
of where a rollout ends (see the response model). Every rollout starts from zero memory: the planner's
predictors know the states before a rollout but not the setpoints that were flown to them.
"""

from __future__ import annotations

import hashlib
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from gcs.core.progress import progress_bar
from gcs.logs.flight import Segment
from gcs.prediction.features import MinMax
from gcs.prediction.networks import SEQUENCE_MODELS, build
from gcs.prediction.response import WINDOW_EVERY, Loop, ResponseModel, ResponseModelError, Windows

FORMAT = "formation-gcs-response-network/1"
STATE_FEATURES = 6  # velocity, acceleration of the rollout
CONTROL_FEATURES = 9  # position error to the setpoint, velocity error to it, acceleration feed-forward
WINDOW_SAMPLES = 10  # the window models' history (the paper's 10)
COMPARED_EVERY = 0.1  # s along a training rollout: the response fit's spacing


def fingerprint(model: ResponseModel) -> str:
    """The response numbers a network was trained on: a network on other numbers corrects the wrong thing."""
    return hashlib.sha256(np.round(model.fitted, 9).tobytes()).hexdigest()[:16]


@dataclass(frozen=True)
class NetworkTraining:
    """One stage of a network's training: rollouts of ``window`` s along the logs, started every ``every`` s."""

    window: float
    epochs: int
    lr: float
    every: float  # s between the starts of training rollouts: overlapping, for steps enough per epoch
    patience: int  # epochs without a better held-out error before the stage stops
    batch: int = 32


# 1 s rollouts teach the network what the response misses within a second, but alone they leave it drifting at
# 10 s; 4 s rollouts from the start are too long to learn from in a few epochs. Fine-tuned on 4 s after 1 s it gains
# over the response at both horizons (docs/flight-logs.md gives the errors and the training's cost).
SCHEDULE = (NetworkTraining(window=1.0, epochs=20, lr=3e-3, every=0.25, patience=8),
            NetworkTraining(window=4.0, epochs=6, lr=1e-3, every=0.5, patience=6))


@dataclass
class ResponseNetwork:
    """A network and what it needs: the response it corrects (by fingerprint), its normalisers, its record."""

    architecture: str
    vehicle_type: str
    response: str  # fingerprint of the response model underneath
    network: torch.nn.Module
    states: MinMax
    controls: MinMax
    record: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"format": FORMAT, "architecture": self.architecture, "vehicle_type": self.vehicle_type,
                    "response": self.response, "state_dict": self.network.state_dict(),
                    "states": self.states.to_dict(), "controls": self.controls.to_dict(), "record": self.record}, path)
        return path

    @classmethod
    def load(cls, path: str | Path, model: ResponseModel) -> ResponseNetwork:
        """Read a network file, refusing one for another type or trained on other response numbers."""
        path = Path(path)
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
        except (RuntimeError, OSError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
            raise ResponseModelError(f"{path}: not a readable response network ({exc})") from exc
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ResponseModelError(f"{path}: not a response network ({FORMAT})")
        if d["vehicle_type"] != model.vehicle_type:
            raise ResponseModelError(f"{path} corrects the response of {d['vehicle_type']!r}, "
                                     f"not {model.vehicle_type!r}")
        if d["response"] != fingerprint(model):
            raise ResponseModelError(f"{path} was trained on top of other response numbers than "
                                     f"{model.vehicle_type}'s model has now: train it again (gcs learn)")
        try:
            network = build(d["architecture"], WINDOW_SAMPLES, STATE_FEATURES, CONTROL_FEATURES, 3)
            network.load_state_dict(d["state_dict"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise ResponseModelError(f"{path}: weights do not fit {d.get('architecture')!r}: {exc}") from exc
        network.eval()
        return cls(d["architecture"], d["vehicle_type"], d["response"], network, MinMax.from_dict(d["states"]),
                   MinMax.from_dict(d["controls"]), d.get("record", {}))

    def _normalisers(self) -> tuple:
        return tuple(torch.as_tensor(x, dtype=torch.float32) for x in
                     (self.states.lo, self.states.span, self.controls.lo, self.controls.span))

    def paths(self, model: ResponseModel, p, v, a, ref_pos, ref_vel, ref_acc, plan=None,
              correction: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """What :meth:`ResponseModel.rollout` returns, with this network's correction."""
        with torch.no_grad():
            self.network.eval()
            positions, velocities = _rollout(self, model.loop(_tensor), *(_tensor(x) for x in (p, v, a)),
                                             *(_tensor(np.nan_to_num(x)) for x in (ref_pos, ref_vel, ref_acc)),
                                             None if plan is None else _tensor(plan), correction)
        return positions.double().numpy(), velocities.double().numpy()


@dataclass(frozen=True)
class LearnedResponse:
    """A vehicle type's response model and the network on top of it, where it has one: what the planner flies."""

    model: ResponseModel
    network: ResponseNetwork | None = None

    @property
    def vehicle_type(self) -> str:
        return self.model.vehicle_type

    @property
    def step(self) -> float:
        return self.model.step

    @property
    def record(self) -> dict:
        return self.model.record

    @property
    def name(self) -> str:
        return "response" if self.network is None else f"response+{self.network.architecture}"

    @classmethod
    def load(cls, path: str | Path) -> LearnedResponse:
        """A response model file and the network file it names."""
        model = ResponseModel.load(path)
        if model.network is None:
            return cls(model)
        network = Path(path).parent / model.network
        if not network.is_file():
            raise ResponseModelError(f"{path} names the network {network}, which does not exist: keep the two files "
                                     "together, or learn the type again (gcs learn)")
        return cls(model, ResponseNetwork.load(network, model))

    def rollout(self, p, v, a, ref_pos, ref_vel, ref_acc, plan=None, correction: tuple[float, float] = (0.0, 0.0)
                ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`ResponseModel.rollout`, with the network's correction where there is one."""
        if self.network is None:
            return self.model.rollout(p, v, a, ref_pos, ref_vel, ref_acc, plan, correction)
        return self.network.paths(self.model, p, v, a, ref_pos, ref_vel, ref_acc, plan, correction)


def _tensor(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32)


def _rollout(net: ResponseNetwork, loop: Loop, p, v, a, ref_pos, ref_vel, ref_acc, plan=None,
             correction: tuple[float, float] = (0.0, 0.0), compared_every: int = 1):
    """Positions and velocities (B, S / compared_every, 3) of the response with the network's correction, in torch
    (differentiable: the training runs through it)."""
    s_lo, s_span, c_lo, c_span = net._normalisers()

    def state(v, a):
        return (torch.cat([v, a], dim=1) - s_lo) / s_span

    memory = net.network.start(state(v, a)[:, None].expand(-1, WINDOW_SAMPLES - 1, -1).contiguous())
    positions, velocities = [], []
    for k in range(ref_pos.shape[1]):
        r_v = ref_vel[:, k] if plan is None else ref_vel[:, k] + loop.station(plan[:, k] - p, *correction)
        controls = torch.cat([ref_pos[:, k] - p, r_v - v, ref_acc[:, k]], dim=1)
        out, memory = net.network.step(memory, state(v, a), (controls - c_lo) / c_span)
        p, v, a = loop.step(p, v, a, ref_pos[:, k], r_v, ref_acc[:, k], out)
        if (k + 1) % compared_every == 0:
            positions.append(p)
            velocities.append(v)
    return torch.stack(positions, dim=1), torch.stack(velocities, dim=1)


def _normalisers_of(segments: list[Segment]) -> tuple[MinMax, MinMax]:
    """Min-max ranges of the network's inputs over the logged flights (paper eq. 29)."""
    states, controls = [], []
    for s in segments:
        acceleration = np.gradient(s.velocity, s.dt, axis=0)
        states.append(np.concatenate([s.velocity, acceleration], axis=1))
        controls.append(np.concatenate([s.ref_position - s.position, np.nan_to_num(s.ref_velocity) - s.velocity,
                                        np.nan_to_num(s.ref_acceleration)], axis=1))
    return MinMax.fit(np.concatenate(states)), MinMax.fit(np.concatenate(controls))


def train_network(model: ResponseModel, train: list[Segment], test: list[Segment],
                  architecture: str = "cnn_lstm_stream", stages: tuple[NetworkTraining, ...] = SCHEDULE,
                  prior: ResponseNetwork | None = None, seed: int = 0, progress: bool = True) -> ResponseNetwork:
    """A network on top of ``model`` trained stage by stage (:data:`SCHEDULE`), each on its rollouts along ``train``,
    keeping the epoch whose rollouts along ``test`` end nearest the logs; what the last stage's gains there over the
    response alone is recorded (``gain_m``, its standard error ``gain_se_m``). ``prior``: start from its weights
    (and normalisers)."""
    if prior is not None and prior.architecture != architecture:
        raise ResponseModelError(f"cannot fine-tune a {prior.architecture} network as {architecture}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    states, controls = (prior.states, prior.controls) if prior is not None else _normalisers_of(train)
    network = build(architecture, WINDOW_SAMPLES, STATE_FEATURES, CONTROL_FEATURES, 3, zero_start=True)
    if prior is not None:
        network.load_state_dict(prior.network.state_dict())
    net = ResponseNetwork(architecture, model.vehicle_type, fingerprint(model), network, states, controls)
    stage_records = [_train_stage(net, model, train, test, stage, rng, progress) for stage in stages]
    last = stage_records[-1]
    net.record = {"architecture": architecture, "parameters": sum(p.numel() for p in network.parameters()),
                  "sequence_model": architecture in SEQUENCE_MODELS, "window_s": last["window_s"],
                  "held_out_rollouts": last["held_out_rollouts"],
                  "response_only_held_out_m": last["response_only_held_out_m"], "held_out_m": last["held_out_m"],
                  "gain_m": last["gain_m"], "gain_se_m": last["gain_se_m"], "stages": stage_records}
    if prior is not None:
        net.record["fine_tuned_from"] = {k: prior.record.get(k) for k in ("stages", "held_out_m")}
    return net


def _train_stage(net: ResponseNetwork, model: ResponseModel, train: list[Segment], test: list[Segment],
                 settings: NetworkTraining, rng: np.random.Generator, progress: bool) -> dict:
    """One stage of :func:`train_network`: ``net``'s network ends at the stage's best epoch; the stage's record."""
    network, dt = net.network, model.step
    steps, every = round(settings.window / dt), max(1, round(COMPARED_EVERY / dt))
    fitting = Windows.cut(train, steps, max(1, round(settings.every / dt)))
    held_out = Windows.cut(test, steps, max(1, round(WINDOW_EVERY / dt)))
    loop = model.loop(_tensor)
    data = {name: _tensor(getattr(fitting, name)) for name in ("p", "v", "a", "ref_pos", "ref_vel", "ref_acc")}
    truth = _tensor(fitting.true_pos[:, every - 1::every])

    trained = LearnedResponse(model, net)  # flies the network as it is trained
    optimiser = torch.optim.Adam(network.parameters(), lr=settings.lr)
    alone = held_out.errors(model)  # the response model alone
    best_errors = held_out.errors(trained)
    history = [{"epoch": 0, "held_out_m": float(best_errors.mean())}]
    best, best_state, stale = history[0]["held_out_m"], {k: t.clone() for k, t in network.state_dict().items()}, 0
    batches = range(0, len(fitting.p), settings.batch)
    with progress_bar(total=settings.epochs * len(batches), unit=" batch", disable=not progress,
                      desc=f"training {net.architecture} on {settings.window:g} s rollouts") as bar:
        for epoch in range(1, settings.epochs + 1):
            network.train()
            order = torch.as_tensor(rng.permutation(len(fitting.p)))
            losses = []
            for start in batches:
                rows = order[start:start + settings.batch]
                positions, _ = _rollout(net, loop, *(data[n][rows] for n in ("p", "v", "a", "ref_pos", "ref_vel",
                                                                               "ref_acc")), compared_every=every)
                loss = ((positions - truth[rows]) ** 2).mean()
                optimiser.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(network.parameters(), 1.0)  # 400-800 steps of recurrence
                optimiser.step()
                losses.append(loss.item())
                bar.update()
                bar.set_postfix(epoch=epoch, loss=f"{loss.item():.4f}", best=f"{best:.3f} m")
            errors = held_out.errors(trained)
            history.append({"epoch": epoch, "loss_m2": float(np.mean(losses)), "held_out_m": float(errors.mean())})
            if errors.mean() < best:
                best, best_errors, stale = float(errors.mean()), errors, 0
                best_state = {k: t.clone() for k, t in network.state_dict().items()}
            else:
                stale += 1
                if stale >= settings.patience:
                    break
    network.load_state_dict(best_state)
    network.eval()
    difference = alone - best_errors  # the gain over the response alone, rollout by rollout
    return {"window_s": settings.window, "rollouts": len(fitting.p), "held_out_rollouts": len(held_out.p),
            "response_only_held_out_m": float(alone.mean()), "held_out_m": best, "gain_m": float(difference.mean()),
            "gain_se_m": float(difference.std(ddof=1) / np.sqrt(len(alone))) if len(alone) > 1 else float("inf"),
            "epochs": history}
