"""Fit a predictor network on recorded flights: Adam, min-max normalised MSE, early stopping.

Samples are taken every ``step`` s from the 1 kHz recording, starting at any millisecond,
so one recording yields ``step / dt`` interleaved sample grids. A window model learns from
(W samples, throttle) -> change to the next sample; the streaming model from sequences of
W - 1 warm-up samples followed by ``SEQUENCE_TARGETS`` predictions, with the loss on those.
Every 1 / ``VALIDATION_SHARE``-th trajectory is held out for early stopping.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from gcs.core.progress import progress_bar
from gcs.core.vehicle_types import VehicleType
from gcs.prediction.datagen import FlightData
from gcs.prediction.features import MinMax, from_layout, inputs_and_targets, nominal_change, to_layout
from gcs.prediction.modelfile import PredictorModel, type_fingerprint
from gcs.prediction.networks import SEQUENCE_MODELS, build
from gcs.vehicle.dynamics import DT
from gcs.vehicle.params import pack_parameters

VALIDATION_SHARE = 0.1
POSE_COLUMNS = [0, 1, 2, 6, 7, 8]  # x, y, z, roll, pitch, yaw in a simulator state
SEQUENCE_TARGETS = 20  # predictions per training sequence of the streaming model
VALIDATION_EXAMPLES = 10_000
NORMALISER_SAMPLES = 200_000


@dataclass
class TrainingSettings:
    """Defaults fit a 2-core CPU (see README); the paper's are epochs=200, batch=64, all 1.8 M samples per epoch."""

    step: float = 0.01  # s between samples
    window: int = 10  # samples of history (paper: 10)
    epochs: int = 30
    batch: int = 64  # paper: 64
    lr: float = 1e-3  # paper: Adam, 1e-3
    samples_per_epoch: int = 50_000  # windows drawn afresh each epoch (window models)
    sequences_per_epoch: int = 10_000  # sequences of SEQUENCE_TARGETS predictions (streaming model)
    patience: int = 5  # epochs without a better validation loss before stopping
    seed: int = 0
    residual: bool = True  # predict what the nominal vehicle model misses (see gcs.prediction.features)


def validation_trajectories(count: int) -> np.ndarray:
    """Mask of the held-out trajectories: every k-th one, so that every wind level is represented."""
    every = round(1 / VALIDATION_SHARE)
    mask = np.arange(count) % every == every - 1
    if not mask.any():
        mask[-1] = True
    return mask


def _stride(data: FlightData, step: float) -> int:
    stride = round(step / data.dt)
    if stride < 1 or abs(stride * data.dt - step) > 1e-9:
        raise ValueError(f"prediction step {step} s is not a multiple of the data's {data.dt} s")
    return stride


def gather(data: FlightData, trajectory: np.ndarray, start: np.ndarray, stride: int, length: int):
    """States (S, length, 12) in feature layout and throttles (S, length, 4) every ``stride`` steps."""
    t = start[:, None] + stride * np.arange(length)
    states = to_layout(data.state[trajectory[:, None], t].astype(np.float64))
    return states, interval_throttle(data, trajectory[:, None], t, stride)


def interval_throttle(data: FlightData, trajectory, t, stride: int) -> np.ndarray:
    """Mean throttle over the ``stride`` steps from ``t`` on: what moved the vehicle to the next sample.

    The rollout holds the controller's throttle for a whole step; the network must learn
    the state change that throttle causes, not the change after the 1 kHz controller has
    already corrected it within the step.
    """
    t = np.minimum(t[..., None] + np.arange(stride), data.steps - 1)
    return data.throttle[np.asarray(trajectory)[..., None], t].astype(np.float64).mean(axis=-2)


def draw(data: FlightData, rng: np.random.Generator, count: int, stride: int, length: int):
    """``count`` random (trajectory, start) pairs whose ``length`` samples lie in the recording."""
    last = data.steps - stride * (length - 1)
    if last <= 0:
        raise ValueError(f"trajectories of {data.steps} steps are too short for {length} samples "
                         f"every {stride} steps")
    return rng.integers(0, data.trajectories, count), rng.integers(0, last, count)


class Examples:
    """Normalised tensors of one batch of examples, for window or sequence models."""

    def __init__(self, model: PredictorModel, vehicle_type: VehicleType, states: np.ndarray, throttle: np.ndarray,
                 sequence: bool):
        inputs, targets = inputs_and_targets(states)
        inputs, throttle = inputs[:, :-1], throttle[:, 1:-1]
        if not sequence:  # the window's last sample is the one predicted from
            targets, throttle = targets[:, -1], throttle[:, -1]
        if model.residual:
            targets = targets - residual_base(states[:, 1:-1] if sequence else states[:, -2], throttle,
                                              vehicle_type, model.step)
        self.x = torch.as_tensor(model.inputs.apply(inputs), dtype=torch.float32)
        self.sigma = torch.as_tensor(model.throttle.apply(throttle), dtype=torch.float32)
        self.y = torch.as_tensor(model.targets.apply(targets), dtype=torch.float32)
        self.warmup = model.window - 1 if sequence else 0

    def __len__(self):
        return self.x.shape[0]

    def loss(self, network, index=slice(None)) -> torch.Tensor:
        pred = network(self.x[index], self.sigma[index])
        if self.warmup:
            return torch.mean((pred[:, self.warmup:] - self.y[index][:, self.warmup:]) ** 2)
        return torch.mean((pred - self.y[index]) ** 2)


def residual_base(states, throttle, vehicle_type: VehicleType, step: float) -> np.ndarray:
    """The nominal model's change over ``step`` s for states (..., 12) in feature layout and throttles (..., 4)."""
    shape = states.shape
    flat = from_layout(states.reshape(-1, 12))
    params = np.repeat(pack_parameters([vehicle_type]), len(flat), axis=0)
    return nominal_change(flat, throttle.reshape(-1, 4), params, step).reshape(shape)


def _length(model: PredictorModel, sequence: bool) -> int:
    """States per example: one before the first input (for its position change), inputs, one target."""
    return model.window + (SEQUENCE_TARGETS - 1 if sequence else 0) + 2


def fit_normalisers(model: PredictorModel, vehicle_type: VehicleType, data: FlightData, rng) -> None:
    """Min-max ranges of inputs, throttle and targets, from a large sample of single-step examples."""
    stride = round(model.step / DT)
    states, throttle = gather(data, *draw(data, rng, NORMALISER_SAMPLES, stride, 3), stride, 3)
    inputs, targets = inputs_and_targets(states)
    sigma = throttle[:, 1]
    targets = targets[:, 0]
    if model.residual:
        targets = targets - residual_base(states[:, 1], sigma, vehicle_type, model.step)
    model.inputs, model.throttle, model.targets = MinMax.fit(inputs), MinMax.fit(sigma), MinMax.fit(targets)


def train(architecture: str, data: FlightData, vehicle_type: VehicleType, settings: TrainingSettings,
          progress: bool = True, log=print) -> PredictorModel:
    """Train one network on ``data`` (flights of ``vehicle_type``) and return it with its record."""
    if data.vehicle_type != vehicle_type.name:
        raise ValueError(f"the data are flights of {data.vehicle_type!r}, not {vehicle_type.name!r}")
    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    stride = _stride(data, settings.step)
    if data.trajectories < 2:
        raise ValueError("need at least two trajectories: one to train on and one to validate with")
    held_out = validation_trajectories(data.trajectories)
    train_data, val_data = data.subset(~held_out), data.subset(held_out)
    sequence = architecture in SEQUENCE_MODELS
    network = build(architecture, settings.window)
    model = PredictorModel(architecture, vehicle_type.name, type_fingerprint(vehicle_type), settings.step,
                           settings.window, network, residual=settings.residual)
    fit_normalisers(model, vehicle_type, train_data, rng)
    length = _length(model, sequence)

    def examples(d, count):
        states, throttle = gather(d, *draw(d, rng, count, stride, length), stride, length)
        return Examples(model, vehicle_type, states, throttle, sequence)

    per_epoch = settings.sequences_per_epoch if sequence else settings.samples_per_epoch
    validation = examples(val_data, min(per_epoch, VALIDATION_EXAMPLES // (5 if sequence else 1)))
    optimiser = torch.optim.Adam(network.parameters(), lr=settings.lr)
    history, best, best_state, stale = [], np.inf, None, 0
    started = time.perf_counter()
    for epoch in range(1, settings.epochs + 1):
        batch = examples(train_data, per_epoch)
        order = torch.randperm(len(batch))
        network.train()
        total = 0.0
        with progress_bar(iterable=range(0, len(batch), settings.batch),
                          desc=f"{architecture} epoch {epoch}/{settings.epochs}",
                          disable=not progress, leave=False, unit="batch") as bar:
            for k, i in enumerate(bar):
                loss = batch.loss(network, order[i:i + settings.batch])
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                total += loss.item()
                if k % 50 == 0:
                    bar.set_postfix(loss=f"{total / (k + 1):.3e}")
        network.eval()
        with torch.no_grad():
            val = validation.loss(network).item()
        train_loss = total / len(bar)
        history.append({"epoch": epoch, "train_loss": train_loss, "validation_loss": val})
        improved = val < best
        if improved:
            best, stale = val, 0
            best_state = {k: v.clone() for k, v in network.state_dict().items()}
        else:
            stale += 1
        log(f"{architecture} epoch {epoch:3d}: train {train_loss:.3e}  validation {val:.3e}"
            f"{'  *' if improved else ''}  ({time.perf_counter() - started:.0f} s)")
        if stale >= settings.patience:
            log(f"{architecture}: no better validation loss for {settings.patience} epochs, stopping")
            break
    network.load_state_dict(best_state)
    network.eval()
    model.training = {
        "settings": vars(settings) | {"sequence_targets": SEQUENCE_TARGETS if sequence else 1},
        "data": {"trajectories": data.trajectories, "steps": data.steps, **{
            k: v for k, v in data.meta.items() if k in ("seed", "duration_s")}},
        "epochs_run": len(history), "best_validation_loss": best, "history": history,
        "seconds": time.perf_counter() - started, "parameters": model.parameter_count(),
        "torch": str(torch.__version__),
        # the paper normalises absolute states (eq. 29): its Table 3-4 metrics need these ranges
        "pose_range": [data.state[..., POSE_COLUMNS].min(axis=(0, 1)).tolist(),
                       data.state[..., POSE_COLUMNS].max(axis=(0, 1)).tolist()],
    }
    return model
