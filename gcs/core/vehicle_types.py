"""Vehicle types as data: airframe, motors and every controller/observer gain.

A vehicle type is one YAML file (``configs/vehicles/*.yaml``) validated by
:class:`VehicleType`. It is part of the mission schema that the station and the simulator
share; the numerical kernels read it packed (:mod:`gcs.vehicle.params`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gcs.core.configfile import load_model
from gcs.core.energy import Energy
from gcs.core.geofence import PX4_FENCE_POINTS
from gcs.core.settings import settings

GRAVITY = 9.8  # m/s^2, the paper's value

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3Positive = Annotated[list[Positive], Field(min_length=3, max_length=3)]
Vec3NonNegative = Annotated[list[NonNegative], Field(min_length=3, max_length=3)]


class VehicleConfigError(ValueError):
    """A vehicle-type file is missing a field or holds a non-physical value."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Airframe(_Strict):
    """Rigid-body parameters of the paper's model (SI units)."""

    mass: Positive = Field(description="m, kg")
    arm_length: Positive = Field(description="l, rotor axis to centre of mass, m")
    propeller_radius: Positive | None = Field(
        None, description="m; by default the most an X frame leaves between neighbouring rotors sqrt(2) l apart: "
        "l / sqrt(2)")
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
    max_climb_rate: Positive | None = Field(None, description="m/s up (PX4: MPC_Z_VEL_MAX_UP); default max_velocity")
    max_descent_rate: Positive | None = Field(None, description="m/s down (PX4: MPC_Z_VEL_MAX_DN); default "
                                              "max_velocity")

    @property
    def climb_rate(self) -> float:
        return self.max_climb_rate or self.max_velocity

    @property
    def descent_rate(self) -> float:
        return self.max_descent_rate or self.max_velocity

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


class Px4Setpoints(_Strict):
    """How the station shapes offboard setpoints for a vehicle flown by PX4's multicopter position controller.

    PX4 knows no drag: its velocity integrator learns it while the vehicle falls behind, and
    then carries it past a stop. The plan's acceleration changes every millisecond, which
    PX4's attitude loop cannot follow, and PX4's position gain is soft. Each field below
    brings PX4 SIH flying the paper mission's planned leader path closer to the plan
    (bench/px4_response.py measures it; docs/px4.md gives its figures).
    """

    drag_compensation: bool = Field(True, description="add the airframe's drag (drag_translational / mass "
                                    "times velocity) to the acceleration feed-forward")
    acceleration_window: Annotated[float, Field(ge=0, le=1)] = Field(
        0.2, description="s: the acceleration feed-forward is the plan's mean over this window, centred")
    position_gain: Annotated[float, Field(ge=0, le=2)] = Field(
        0.0, description="1/s: the station adds this times the vehicle's distance from the plan to the velocity "
        "it sends (in OFFBOARD), on top of PX4's own position gain")
    integral_gain: Annotated[float, Field(ge=0, le=2)] = Field(
        0.0, description="1/s^2: ... and this times that distance integrated over time")
    formation_gain: Annotated[float, Field(ge=0, le=2)] = Field(
        0.0, description="1/s: ... and this times the part of that distance beyond the formation's mean (what the "
        "formation's shape suffers from)")
    lead: Annotated[float, Field(ge=0, le=0.5)] = Field(0.0, description="s: each setpoint is the plan this far "
                                                        "ahead, for a link with latency (a telemetry radio)")


class BatteryUse(_Strict):
    """The type's default battery use (gcs.core.energy), for a vehicle without logs of its own to learn it from.

    In % of a full battery, the unit PX4 reports the charge in. The defaults are sim_bridge's drain model: a full
    battery holds 20 minutes of hover (sim_bridge.fleet.BATTERY_HOVER_MINUTES), 100 / 1200 = 0.083 % a second
    at hover throttle; in forward flight the throttle stays near hover's (the types' drag is small), so a metre
    flown on at the 8 m/s a formation of these types flies costs 0.083 / 8 = 0.0104 %.
    """

    per_metre_pct: Positive = Field(0.0104, description="% of a full battery per metre flown horizontally at "
                                    "mission speed")
    per_second_pct: Positive = Field(0.0833, description="% per second aloft without flying on (hover, climb, "
                                     "descent)")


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
    fence_points: Annotated[int, Field(ge=0, le=10_000)] = Field(
        PX4_FENCE_POINTS, description="fence items (polygon vertices and circles) the autopilot stores")
    px4: Px4Setpoints | None = Field(None, description="set for a type PX4's own controllers fly: setpoints are "
                                     "shaped for them and PX4's limits are checked before a flight")
    battery: BatteryUse = Field(BatteryUse(), description="battery use of a vehicle of this type whose logs have "
                                "not taught its own")

    @property
    def energy(self) -> Energy:
        """The type's default battery use."""
        return Energy(self.battery.per_metre_pct, self.battery.per_second_pct, f"the {self.name} default")

    @property
    def drag(self) -> list[float]:
        """Drag acceleration per m/s on each axis (1/s)."""
        return [k / self.airframe.mass for k in self.airframe.drag_translational]

    @property
    def reach(self) -> float:
        """m from the centre of mass to the farthest propeller tip: two vehicles nearer than their reaches touch."""
        a = self.airframe
        return a.arm_length + (a.arm_length / math.sqrt(2.0) if a.propeller_radius is None else a.propeller_radius)

    @property
    def hover_speed(self) -> float:
        """Rotor speed (rad/s) at which four rotors carry the weight."""
        a = self.airframe
        return math.sqrt(a.mass * GRAVITY / (4.0 * a.lift_coefficient))

    @property
    def horizontal_thrust(self) -> float:
        """m/s^2 of horizontal acceleration the tilt limit allows at constant height."""
        return GRAVITY * math.tan(math.radians(self.position.max_tilt_deg))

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
