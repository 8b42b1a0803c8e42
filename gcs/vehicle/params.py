"""The packed per-vehicle parameter matrix that the numerical kernels read.

The kernels never see :class:`~gcs.core.vehicle_types.VehicleType` objects: they read a
packed ``(N, len(P))`` float matrix, one row per vehicle, so that any mix of types can be
stepped as one batch. :class:`P` names its columns.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

import numpy as np

from gcs.core.vehicle_types import VehicleType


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
