"""Vehicle types as data: airframe, motors and every controller/observer gain.

A vehicle type is one YAML file (``gcs/core/data/vehicles/*.yaml``) validated by
:class:`VehicleType`. The numerical kernels never see these objects: they read a
packed ``(N, len(P))`` float matrix, one row per vehicle, so that any mix of types
can be stepped as one batch. :class:`P` names its columns.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gcs.configfile import load_model
from gcs.core.settings import settings

GRAVITY = 9.8  # m/s^2, the paper's value (paper section 2.1)

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3Positive = Annotated[list[Positive], Field(min_length=3, max_length=3)]
Vec3NonNegative = Annotated[list[NonNegative], Field(min_length=3, max_length=3)]


class VehicleConfigError(ValueError):
    """A vehicle-type file is missing a field or holds a non-physical value."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Airframe(_Strict):
    """Rigid-body parameters of paper section 2.1 (SI units)."""

    mass: Positive = Field(description="m, kg")
    arm_length: Positive = Field(description="l, rotor axis to centre of mass, m")
    inertia: Vec3Positive = Field(description="[Ix, Iy, Iz], kg m^2")
    rotor_inertia: NonNegative = Field(description="J, kg m^2 (gyroscopic term)")
    drag_translational: Vec3NonNegative = Field(description="[K1, K2, K3], N s/m")
    drag_rotational: Vec3NonNegative = Field(description="[K4, K5, K6]")
    lift_coefficient: Positive = Field(description="b, N s^2 (thrust = b w^2)")
    torque_coefficient: Positive = Field(description="C, N m s^2 (yaw torque = C w^2)")


class Motor(_Strict):
    """Linear throttle map w = speed_range * sigma + base_speed (paper eq. 6-7)."""

    base_speed: NonNegative = Field(description="w_b, rotor speed at zero throttle, rad/s")
    speed_range: Positive = Field(description="C_R, rotor speed added by full throttle, rad/s")


class PositionLoop(_Strict):
    """Sliding-mode position loop; limits are the paper's control-model limits."""

    surface_slope: Positive = Field(description="lambda, 1/s: s = e' + lambda e")
    reaching_gain: Positive = Field(description="k, 1/s: exponential part of the reaching law")
    switching_gain: NonNegative = Field(description="eta, m/s^2: tanh part of the reaching law")
    boundary_layer: Positive = Field(description="phi, m/s: tanh(s/phi) width")
    max_velocity: Positive = Field(description="per-axis velocity limit, m/s")
    max_acceleration: Positive = Field(description="per-axis commanded acceleration limit, m/s^2")
    braking_acceleration: Positive = Field(
        description="deceleration the approach profile plans with, m/s^2 (< max_acceleration)"
    )
    max_tilt_deg: Annotated[float, Field(gt=0, lt=80)] = Field(description="tilt limit, degrees")

    @model_validator(mode="after")
    def _braking_below_limit(self) -> PositionLoop:
        if self.braking_acceleration >= self.max_acceleration:
            raise ValueError("braking_acceleration must be below max_acceleration")
        return self


class AttitudeLoop(_Strict):
    """Sliding-mode attitude loop on (roll, pitch, yaw) with a command filter."""

    surface_slope: Positive = Field(description="lambda, 1/s")
    reaching_gain: Positive = Field(description="k, 1/s")
    switching_gain: NonNegative = Field(description="eta, rad/s^2")
    boundary_layer: Positive = Field(description="phi, rad/s")
    command_filter_bandwidth: Positive = Field(
        description="natural frequency of the critically damped filter that smooths the "
        "desired attitude and supplies its first two derivatives, rad/s"
    )


class RbfObserver(_Strict):
    """RBF-network disturbance observer on one loop (three channels)."""

    enabled: bool = True
    observer_gain: Positive = Field(description="L, 1/s: rate-estimate correction gain")
    adaptation_gain: Positive = Field(description="Gamma, 1/s^2: weight adaptation gain")
    leakage: NonNegative = Field(description="sigma, 1/s: weight leakage (bounds the weights)")
    centres: Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=1, max_length=16)] = Field(
        description="Gaussian node centres over the channel's rate (m/s or rad/s)"
    )
    width: Positive = Field(description="Gaussian node width, same unit as the centres")


class VehicleType(_Strict):
    """One vehicle type: everything the model and controller need, nothing else."""

    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")]
    description: str = ""
    autostart: Annotated[int, Field(ge=1)] | None = Field(
        None, description="PX4 SYS_AUTOSTART of the airframes of this type; when set, the ground station flies "
        "a vehicle as this type only if its SYS_AUTOSTART says so")
    airframe: Airframe
    motor: Motor
    position: PositionLoop
    attitude: AttitudeLoop
    position_observer: RbfObserver
    attitude_observer: RbfObserver

    @property
    def hover_speed(self) -> float:
        """Rotor speed (rad/s) at which four rotors carry the weight."""
        a = self.airframe
        return math.sqrt(a.mass * GRAVITY / (4.0 * a.lift_coefficient))

    @property
    def hover_throttle(self) -> float:
        return (self.hover_speed - self.motor.base_speed) / self.motor.speed_range

    @property
    def max_thrust_to_weight(self) -> float:
        top = self.motor.base_speed + self.motor.speed_range
        return (top / self.hover_speed) ** 2

    @model_validator(mode="after")
    def _can_hover_and_manoeuvre(self) -> VehicleType:
        if not 0.1 <= self.hover_throttle <= 0.9:
            raise ValueError(
                f"motor: hover needs throttle {self.hover_throttle:.3f} (rotor speed "
                f"{self.hover_speed:.1f} rad/s); choose base_speed/speed_range so it lies in [0.1, 0.9]"
            )
        need = math.hypot(GRAVITY + self.position.max_acceleration, self.position.max_acceleration)
        if self.max_thrust_to_weight * GRAVITY < need:
            raise ValueError(
                f"motor: full throttle gives {self.max_thrust_to_weight:.2f} g, less than the "
                f"{need / GRAVITY:.2f} g that position.max_acceleration needs"
            )
        return self


def load_vehicle_type(path: str | Path) -> VehicleType:
    """Load and validate one vehicle-type file; errors name the file and the field."""
    return load_model(path, VehicleType, VehicleConfigError)


def load_vehicle_types(directory: str | Path | None = None) -> dict[str, VehicleType]:
    """Every ``*.yaml`` type keyed by its ``name``: of one folder, or of the settings' folders, where a user's
    type shadows a packaged one of the same name (within a folder a name must be unique)."""
    folders = [Path(directory)] if directory is not None else settings().vehicle_type_dirs
    types: dict[str, VehicleType] = {}
    for folder in folders:
        found: dict[str, VehicleType] = {}
        for path in sorted(folder.glob("*.yaml")):
            vtype = load_vehicle_type(path)
            if vtype.name in found:
                raise VehicleConfigError(f"{path}: name {vtype.name!r} is already used by another file")
            found[vtype.name] = vtype
        for name, vtype in found.items():
            types.setdefault(name, vtype)
    if not types:
        raise VehicleConfigError(f"{', '.join(map(str, folders))}: no vehicle-type files (*.yaml)")
    return types


class P(enum.IntEnum):
    """Columns of the packed parameter matrix (one row per vehicle)."""

    MASS = 0
    ARM = enum.auto()
    IXX = enum.auto()
    IYY = enum.auto()
    IZZ = enum.auto()
    JR = enum.auto()
    K1 = enum.auto()
    K2 = enum.auto()
    K3 = enum.auto()
    K4 = enum.auto()
    K5 = enum.auto()
    K6 = enum.auto()
    LIFT = enum.auto()
    TORQUE = enum.auto()
    W_BASE = enum.auto()
    C_R = enum.auto()
    POS_LAMBDA = enum.auto()
    POS_K = enum.auto()
    POS_ETA = enum.auto()
    POS_PHI = enum.auto()
    V_MAX = enum.auto()
    A_MAX = enum.auto()
    A_BRAKE = enum.auto()
    TAN_MAX_TILT = enum.auto()
    COS_MAX_TILT = enum.auto()
    ATT_LAMBDA = enum.auto()
    ATT_K = enum.auto()
    ATT_ETA = enum.auto()
    ATT_PHI = enum.auto()
    CMD_OMEGA = enum.auto()
    POBS_ON = enum.auto()
    POBS_L = enum.auto()
    POBS_GAMMA = enum.auto()
    POBS_SIGMA = enum.auto()
    POBS_WIDTH = enum.auto()
    AOBS_ON = enum.auto()
    AOBS_L = enum.auto()
    AOBS_GAMMA = enum.auto()
    AOBS_SIGMA = enum.auto()
    AOBS_WIDTH = enum.auto()


N_PARAMS = len(P)


class Obs(enum.IntEnum):
    """Offsets inside an observer's block of P: the position loop's starts at P.POBS_ON,
    the attitude loop's at P.AOBS_ON."""

    ON = 0
    GAIN = 1
    ADAPTATION = 2
    LEAKAGE = 3
    WIDTH = 4


assert P.POBS_WIDTH - P.POBS_ON == P.AOBS_WIDTH - P.AOBS_ON == Obs.WIDTH


def _row(v: VehicleType) -> list[float]:
    a, mo, po, at = v.airframe, v.motor, v.position, v.attitude
    pob, aob = v.position_observer, v.attitude_observer
    values = {
        P.MASS: a.mass, P.ARM: a.arm_length,
        P.IXX: a.inertia[0], P.IYY: a.inertia[1], P.IZZ: a.inertia[2], P.JR: a.rotor_inertia,
        P.K1: a.drag_translational[0], P.K2: a.drag_translational[1], P.K3: a.drag_translational[2],
        P.K4: a.drag_rotational[0], P.K5: a.drag_rotational[1], P.K6: a.drag_rotational[2],
        P.LIFT: a.lift_coefficient, P.TORQUE: a.torque_coefficient,
        P.W_BASE: mo.base_speed, P.C_R: mo.speed_range,
        P.POS_LAMBDA: po.surface_slope, P.POS_K: po.reaching_gain, P.POS_ETA: po.switching_gain,
        P.POS_PHI: po.boundary_layer, P.V_MAX: po.max_velocity, P.A_MAX: po.max_acceleration,
        P.A_BRAKE: po.braking_acceleration, P.TAN_MAX_TILT: math.tan(math.radians(po.max_tilt_deg)),
        P.COS_MAX_TILT: math.cos(math.radians(po.max_tilt_deg)),
        P.ATT_LAMBDA: at.surface_slope, P.ATT_K: at.reaching_gain, P.ATT_ETA: at.switching_gain,
        P.ATT_PHI: at.boundary_layer, P.CMD_OMEGA: at.command_filter_bandwidth,
        P.POBS_ON: float(pob.enabled), P.POBS_L: pob.observer_gain, P.POBS_GAMMA: pob.adaptation_gain,
        P.POBS_SIGMA: pob.leakage, P.POBS_WIDTH: pob.width,
        P.AOBS_ON: float(aob.enabled), P.AOBS_L: aob.observer_gain, P.AOBS_GAMMA: aob.adaptation_gain,
        P.AOBS_SIGMA: aob.leakage, P.AOBS_WIDTH: aob.width,
    }
    return [values[col] for col in P]


def pack_parameters(types: Sequence[VehicleType]) -> np.ndarray:
    """The ``(N, N_PARAMS)`` parameter matrix for a batch of vehicles (each distinct type packed once)."""
    rows: dict[int, list[float]] = {}
    for v in types:
        if id(v) not in rows:
            rows[id(v)] = _row(v)
    return np.array([rows[id(v)] for v in types], dtype=np.float64).reshape(len(types), N_PARAMS)


def pack_rbf_centres(types: Sequence[VehicleType]) -> np.ndarray:
    """``(N, 2, M)`` node centres, loop 0 = position, 1 = attitude; NaN pads unused nodes."""
    width = max(max(len(v.position_observer.centres), len(v.attitude_observer.centres)) for v in types)
    centres = np.full((len(types), 2, width), np.nan)
    for k, v in enumerate(types):
        centres[k, 0, : len(v.position_observer.centres)] = v.position_observer.centres
        centres[k, 1, : len(v.attitude_observer.centres)] = v.attitude_observer.centres
    return centres
