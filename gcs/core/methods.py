"""The planner's methods, as data: what each predicts the vehicles with and how it picks its APF parameters.

The scenario schema's ``planner.method`` and ``planner.predictor`` choices and the CLI's ``--method`` come from
:data:`METHODS` and :data:`PREDICTORS`, so a new method is one entry here and, if it picks its parameters in a new
way, one branch where the planner reads ``picks``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class PlannerMethod:
    name: str
    picks: Literal["mopso", "fixed"]  # MOPSO over (Delta_r, k_rep) each cycle, or the scenario's fixed pair
    predictor: str | None  # the predictor it always uses; None: the scenario's ``planner.predictor``
    summary: str


METHODS: dict[str, PlannerMethod] = {m.name: m for m in (
    PlannerMethod("proposed", "mopso", None, "the paper's method: learned prediction, improved APF, MOPSO"),
    PlannerMethod("apf-fixed", "fixed", None, "improved APF with a fixed (Delta_r, k_rep): the paper's methods 1-2"),
    PlannerMethod("mass-point", "mopso", "mass_point", "MOPSO over a point-mass model: the paper's method 3"),
)}
METHOD_NAMES = tuple(METHODS)
# the predictors by name (gcs.prediction.predictors builds them): here, so that the scenario schema refuses an unknown
# one at upload, without importing torch
NETWORKS = ("cnn_lstm", "cnn_lstm_stream", "lstm", "cnn", "fc")  # trained on simulated flights (gcs train)
LEARNED = (*NETWORKS, "response")  # one model file per vehicle type; response: fitted to its logs (gcs learn)
PREDICTORS = ("physics", "mass_point", *LEARNED)


def model_file(predictor: str, vehicle_type: str) -> str:
    """The name of a learned predictor's model file for a vehicle type."""
    return f"{vehicle_type}_{predictor}.{'json' if predictor == 'response' else 'pt'}"


def predictor_of(method: str, predictor: str) -> str:
    """The predictor a mission flies with: the method's own, else the scenario's choice."""
    return METHODS[method].predictor or predictor
