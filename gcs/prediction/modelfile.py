"""A trained predictor on disk: architecture, weights, normalisers, vehicle type, step, training record.

One file, one call to load. The file names the vehicle type it was trained for and a
fingerprint of that type's parameters, so a model is never used for another type, or for
a type whose airframe, motors or gains changed since training, without a clear error.
"""

from __future__ import annotations

import hashlib
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from gcs.core.vehicle_types import VehicleType
from gcs.prediction.features import MinMax
from gcs.prediction.networks import build
from gcs.vehicle.params import pack_parameters

FORMAT = "formation-gcs-predictor/1"


class ModelFileError(ValueError):
    """A model file that cannot be read or does not fit the vehicle type asked for."""


def type_fingerprint(vehicle_type: VehicleType) -> str:
    """Hash of the packed parameters: what the closed-loop behaviour depends on."""
    return hashlib.sha256(pack_parameters([vehicle_type]).tobytes()).hexdigest()[:16]


@dataclass
class PredictorModel:
    """A network with everything needed to use it."""

    architecture: str
    vehicle_type: str
    fingerprint: str
    step: float  # s between samples
    window: int  # samples of history the network sees
    network: nn.Module
    residual: bool = True  # the network predicts the change beyond the nominal model's
    inputs: MinMax | None = None
    throttle: MinMax | None = None
    targets: MinMax | None = None
    training: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({
            "format": FORMAT, "architecture": self.architecture, "vehicle_type": self.vehicle_type,
            "fingerprint": self.fingerprint, "step": self.step, "window": self.window, "residual": self.residual,
            "state_dict": self.network.state_dict(), "inputs": self.inputs.to_dict(),
            "throttle": self.throttle.to_dict(), "targets": self.targets.to_dict(), "training": self.training,
        }, path)
        return path

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.network.parameters())


def load_model(path: str | Path, vehicle_type: VehicleType | None = None) -> PredictorModel:
    """Read a model file; with ``vehicle_type``, refuse a model trained for anything else."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file {path} does not exist (train one with `gcs train`)")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
        raise ModelFileError(f"{path} is not a readable model file: {exc}") from exc
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        found = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise ModelFileError(f"{path} is not a predictor model (format {found!r}, want {FORMAT!r})")
    if vehicle_type is not None:
        if d["vehicle_type"] != vehicle_type.name:
            raise ModelFileError(f"{path} was trained for vehicle type {d['vehicle_type']!r}, "
                                 f"not {vehicle_type.name!r}")
        if d["fingerprint"] != type_fingerprint(vehicle_type):
            raise ModelFileError(f"{path} was trained for an earlier version of vehicle type {vehicle_type.name!r} "
                                 "(its parameters changed since): retrain it with `gcs train`")
    try:
        network = build(d["architecture"], d["window"])
        network.load_state_dict(d["state_dict"])
    except (RuntimeError, ValueError, KeyError) as exc:
        raise ModelFileError(f"{path}: weights do not fit architecture {d.get('architecture')!r}: {exc}") from exc
    network.eval()
    return PredictorModel(d["architecture"], d["vehicle_type"], d["fingerprint"], float(d["step"]), int(d["window"]),
                          network, bool(d["residual"]), MinMax.from_dict(d["inputs"]),
                          MinMax.from_dict(d["throttle"]), MinMax.from_dict(d["targets"]), d.get("training", {}))
