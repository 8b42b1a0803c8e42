"""Closed-loop simulation of a batch of vehicles: sensing, control, wind, physics at 1 kHz.

:class:`Fleet` owns the batch's state, controller memory and gust state and advances
them in chunks of steps; references for a chunk are given per step and per vehicle. A chunk
runs in compiled code with no Python per step, in blocks of vehicles (vehicles are
independent within a chunk), so results do not depend on the batch they are in or on how
a run is cut into chunks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs.core.jit import kernel
from gcs.core.vehicle_types import VehicleType
from gcs.vehicle.controller import ControllerState, control_vehicle
from gcs.vehicle.disturbance import Disturbances, measure, wind_at
from gcs.vehicle.dynamics import DT, STATE_SIZE, rk4_step, speed_of_throttle
from gcs.vehicle.params import P, pack_parameters, pack_rbf_centres

BLOCK = 16  # vehicles stepped together: their per-step references and records are adjacent in memory


@kernel
def _run_chunk(steps, step0, dt, state, params, centres,
               obs_rate, obs_weights, command_filter, applied, gust, phase, keys,
               ref_pos, ref_vel, ref_acc, ref_yaw,
               wind_mean, gust_std, decay, bound, sin_freq, sin_amp, noise_std, throttle_offset,
               rec_state, rec_throttle):
    n = state.shape[0]
    for block in range((n + BLOCK - 1) // BLOCK):
        first, last = block * BLOCK, min((block + 1) * BLOCK, n)
        seen = np.empty(STATE_SIZE)
        wind = np.empty(6)
        scratch = np.empty(12)
        for t in range(steps):
            step = step0 + t
            for i in range(first, last):
                s = state[i]
                measure(keys[i], step, s, noise_std, seen)
                control_vehicle(params, centres, i, seen, ref_pos[t, i], ref_vel[t, i], ref_acc[t, i],
                                ref_yaw[t, i], obs_rate[i], obs_weights[i], command_filter[i],
                                applied[i], dt, rec_throttle[t, i], scratch)
                if throttle_offset.shape[0]:  # excitation added after the controller (data generation)
                    for j in range(4):
                        sigma = min(max(rec_throttle[t, i, j] + throttle_offset[t, i, j], 0.0), 1.0)
                        rec_throttle[t, i, j] = sigma
                        applied[i, j] = speed_of_throttle(params, i, sigma)
                wind_at(keys[i], step, dt, wind_mean, gust_std, decay, bound, sin_freq, sin_amp,
                        phase[i], gust[i], wind)
                rec_state[t, i] = s
                w = applied[i]
                rk4_step(params, i, s, w[0], w[1], w[2], w[3], wind[:3], wind[3:], dt)


@dataclass
class Chunk:
    """What a chunk recorded: per step, the state at the step's start and the throttle then applied."""

    state: np.ndarray  # (T, N, 12)
    throttle: np.ndarray  # (T, N, 4)


class Fleet:
    """A batch of simulated vehicles of any mix of types.

    ``streams`` names each vehicle's random stream (default: its index in the batch); a
    vehicle with the same seed and stream sees the same wind and noise in any batch.
    ``observers=False`` switches both RBF observers off for every vehicle.
    """

    def __init__(
        self,
        types: Sequence[VehicleType],
        initial_state: np.ndarray,
        disturbances: Disturbances | None = None,
        streams: Sequence[int] | None = None,
        observers: bool | None = None,
        dt: float = DT,
    ):
        initial_state = np.array(initial_state, dtype=np.float64)
        if initial_state.shape != (len(types), STATE_SIZE):
            raise ValueError(f"initial_state must be ({len(types)}, {STATE_SIZE}), got {initial_state.shape}")
        self.types = list(types)
        self.dt = dt
        self.params = pack_parameters(self.types)
        if observers is not None:
            self.params[:, P.POBS_ON] = self.params[:, P.AOBS_ON] = float(observers)
        self.centres = pack_rbf_centres(self.types)
        self.state = initial_state
        self.controller = ControllerState.at_rest(self.state, self.params, self.centres)
        self.disturbances = disturbances or Disturbances()
        self._wind = self.disturbances.wind_arrays(dt)
        self._noise = self.disturbances.noise_array()
        streams = np.arange(len(types)) if streams is None else np.asarray(streams)
        if streams.shape != (len(types),):
            raise ValueError(f"streams must name one stream per vehicle ({len(types)})")
        self._keys, self._gust, self._phase = self.disturbances.start(streams, dt)
        self.step_count = 0

    @property
    def size(self) -> int:
        return len(self.types)

    @staticmethod
    def hovering_at(positions: np.ndarray, yaw: np.ndarray | float = 0.0) -> np.ndarray:
        """Initial states at rest at ``positions`` (N, 3) with heading ``yaw`` (rad, ENU)."""
        positions = np.asarray(positions, dtype=np.float64)
        state = np.zeros((positions.shape[0], STATE_SIZE))
        state[:, :3] = positions
        state[:, 8] = yaw
        return state

    def run(self, ref_pos, ref_vel=None, ref_acc=None, ref_yaw=None, throttle_offset=None) -> Chunk:
        """Fly ``T`` steps towards per-step references (T, N, 3); yaw (T, N) defaults to 0.

        ``throttle_offset`` (T, N, 4) is added to the controller's throttle before the motors
        (clipped to [0, 1]; recorded as applied): excitation for system identification.
        """
        ref_pos = np.ascontiguousarray(ref_pos, dtype=np.float64)
        steps = ref_pos.shape[0]
        if ref_pos.shape[1:] != (self.size, 3):
            raise ValueError(f"ref_pos must be (T, {self.size}, 3), got {ref_pos.shape}")
        zeros = np.zeros_like(ref_pos)
        ref_vel = zeros if ref_vel is None else np.ascontiguousarray(ref_vel, dtype=np.float64)
        ref_acc = zeros if ref_acc is None else np.ascontiguousarray(ref_acc, dtype=np.float64)
        ref_yaw = (np.zeros((steps, self.size)) if ref_yaw is None
                   else np.ascontiguousarray(np.broadcast_to(ref_yaw, (steps, self.size)), dtype=np.float64))
        throttle_offset = (np.zeros((0, self.size, 4)) if throttle_offset is None
                           else np.ascontiguousarray(throttle_offset, dtype=np.float64))
        if throttle_offset.shape[0] and throttle_offset.shape != (steps, self.size, 4):
            raise ValueError(f"throttle_offset must be ({steps}, {self.size}, 4), got {throttle_offset.shape}")
        chunk = Chunk(np.empty((steps, self.size, STATE_SIZE)), np.empty((steps, self.size, 4)))
        c = self.controller
        _run_chunk(steps, self.step_count, self.dt, self.state, self.params, self.centres,
                   c.observer_rate, c.observer_weights, c.command_filter, c.applied_speed,
                   self._gust, self._phase, self._keys, ref_pos, ref_vel, ref_acc, ref_yaw,
                   *self._wind, self._noise, throttle_offset, chunk.state, chunk.throttle)
        self.step_count += steps
        return chunk
