"""What the networks see and predict, and the min-max normaliser (paper eq. 29).

A sample of the state sequence, taken every prediction step h, becomes the 12 input
features [dx, dy, dz, roll, pitch, yaw, vx, vy, vz, roll/pitch/yaw rates], where d* is
the position change since the previous sample: the dynamics do not depend on where the
vehicle is, and the millimetre changes that matter would drown in a min-max range of
hundreds of metres (float32 resolves 1e-7 of it). The target is the change of all 12
states to the next sample; the next state is the current one plus that change, with
angles wrapped. Velocities and rates are part of the state because the controller that
closes the rollout needs them.

A residual model predicts that change minus the change the nominal vehicle model (no wind)
makes in one step with the throttle held: the physics supplies the throttle's large,
exact effect on attitude and thrust, the network what the model misses (wind, and the
1 kHz controller's corrections within the step). A pure network at a 10 ms step has to
learn the rotor torques to a precision its closed loop through the controller cannot do
without (see the evaluation notes in README).
"""

from __future__ import annotations

import numpy as np
import torch

from gcs.vehicle.dynamics import integrate, rotor_speed_from_throttle

FEATURES = 12
NOMINAL_SUBSTEPS = 2
ANGLES = slice(3, 6)  # roll, pitch, yaw within the feature/target layout


def wrap(a):
    """Wrap angles to [-pi, pi) (numpy or torch)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def to_layout(state):
    """Simulator states (..., 12) [p, v, angles, rates] -> the feature/target order [p, angles, v, rates]."""
    state = np.asarray(state)
    return np.concatenate([state[..., 0:3], state[..., 6:9], state[..., 3:6], state[..., 9:12]], axis=-1)


from_layout = to_layout  # swapping the two middle blocks is its own inverse


def inputs_and_targets(states):
    """Features of samples 1..L-1 and their targets (changes to the next sample).

    ``states`` (..., L + 1, 12) in feature layout, float64. Returns inputs (..., L, 12)
    for samples 1..L and targets (..., L - 1, 12) for samples 1..L-1.
    """
    inputs = states[..., 1:, :].copy()
    inputs[..., 0:3] = states[..., 1:, 0:3] - states[..., :-1, 0:3]
    targets = states[..., 2:, :] - states[..., 1:-1, :]
    targets[..., ANGLES] = wrap(targets[..., ANGLES])
    return inputs, targets


class MinMax:
    """Per-feature min-max scaling to [0, 1] fitted on training data (paper eq. 29)."""

    def __init__(self, lo, hi):
        self.lo = np.asarray(lo, dtype=np.float64)
        span = np.asarray(hi, dtype=np.float64) - self.lo
        self.span = np.where(span > 1e-9, span, 1.0)  # a constant feature maps to 0

    @classmethod
    def fit(cls, x) -> MinMax:
        x = np.asarray(x).reshape(-1, np.shape(x)[-1])
        return cls(x.min(axis=0), x.max(axis=0))

    def apply(self, x):
        return (x - self.lo) / self.span

    def invert(self, x):
        return x * self.span + self.lo

    def to_dict(self) -> dict:
        return {"lo": torch.as_tensor(self.lo), "hi": torch.as_tensor(self.lo + self.span)}

    @classmethod
    def from_dict(cls, d: dict) -> MinMax:
        return cls(np.asarray(d["lo"], dtype=np.float64), np.asarray(d["hi"], dtype=np.float64))


def nominal_change(states, sigma, params, step: float):
    """Change of simulator states (S, 12) in feature layout after ``step`` s at throttle (S, 4), calm air.

    ``params`` (S, n_params) are the packed parameters of each row's vehicle. Integrated in
    ``NOMINAL_SUBSTEPS`` RK4 steps: at 5 ms its error is far below what the network
    learns anyway, and the rollout pays for every substep.
    """
    start = np.ascontiguousarray(states, dtype=np.float64)
    end = start.copy()
    zeros = np.zeros((len(start), 3))
    integrate(end, rotor_speed_from_throttle(np.asarray(sigma, dtype=np.float64), params), params,
              zeros, zeros, step / NOMINAL_SUBSTEPS, NOMINAL_SUBSTEPS)
    change = to_layout(end - start)
    change[:, ANGLES] = wrap(change[:, ANGLES])
    return change
