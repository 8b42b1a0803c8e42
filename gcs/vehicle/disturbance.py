"""Seeded, bounded, time-varying wind disturbances and sensor noise.

Each of the six channels (world force x, y, z in N; body torque x, y, z in N m) is

    clip(mean + sum_k A_k sin(2 pi f_k t + phase_k) + gust(t), -bound, +bound)

where ``gust`` is a first-order Gauss-Markov process (the form of the Dryden model's
longitudinal gust filter, time constant L/V) with the given stationary standard deviation.
Sensor noise is white Gaussian noise on what the controller measures.

Random numbers come from a counter-based generator: every value is a pure function of
(seed, vehicle stream, step, channel). A vehicle therefore sees the same wind alone or
in any batch, and however the run is cut into chunks: batch runs equal single runs bit
for bit, and any run is reproducible from its seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gcs.core.configfile import load_model
from gcs.core.jit import kernel

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Six = Annotated[list[Finite], Field(min_length=6, max_length=6)]
SixNonNegative = Annotated[list[NonNegative], Field(min_length=6, max_length=6)]

N_CHANNELS = 6
# counter = step * 128 + channel. Per step, normals 0-5 (uniform channels 0-11) drive the
# gusts and normals 8-19 (channels 16-39) the sensor noise; the initial gust state and the
# sinusoid phases (channels 16-111) use a reserved step index that no run reaches.
_SENSOR_CHANNEL = 8
_SETUP_STEP = np.uint64(2**56)


class Sinusoid(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    frequency: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = Field(description="Hz")
    amplitude: SixNonNegative = Field(description="per channel, N or N m")


class WindConfig(BaseModel):
    """Wind force (world frame) and torque (body frame) on every vehicle."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    mean: Six = [0.0] * 6
    sinusoids: list[Sinusoid] = Field(default_factory=list, max_length=16)
    gust_std: SixNonNegative = [0.0] * 6
    gust_time_constant: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    bound: SixNonNegative = Field(default=[1e9] * 6, description="|channel| never exceeds this")


class SensorNoise(BaseModel):
    """Standard deviations of the noise on the controller's measurements."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    position: NonNegative = 0.0  # m
    velocity: NonNegative = 0.0  # m/s
    attitude: NonNegative = 0.0  # rad
    rate: NonNegative = 0.0  # rad/s


class Disturbances(BaseModel):
    """Everything random about a run, with its seed."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0
    wind: WindConfig = WindConfig()
    sensor_noise: SensorNoise = SensorNoise()

    @model_validator(mode="after")
    def _mean_within_bound(self) -> Disturbances:
        for c, (mean, bound) in enumerate(zip(self.wind.mean, self.wind.bound, strict=True)):
            if abs(mean) > bound:
                raise ValueError(f"wind.mean[{c}] = {mean} lies outside wind.bound[{c}] = {bound}")
        return self

    @classmethod
    def load(cls, path: str | Path) -> Disturbances:
        """Read a disturbance file; errors name the file and the field."""
        return load_model(path, cls)

    def wind_arrays(self, dt: float) -> tuple:
        """(mean, gust_std, gust decay per step, bound, sin_freq (K,), sin_amp (K, 6)): wind_at's arguments."""
        w = self.wind
        freq = np.array([s.frequency for s in w.sinusoids], dtype=np.float64)
        amp = np.array([s.amplitude for s in w.sinusoids], dtype=np.float64).reshape(len(freq), N_CHANNELS)
        decay = float(np.exp(-dt / w.gust_time_constant))
        return np.array(w.mean), np.array(w.gust_std), decay, np.array(w.bound), freq, amp

    def start(self, streams, dt: float) -> tuple:
        """(keys, gust state, sinusoid phases) for vehicles with these random streams."""
        _, gust_std, _, _, freq, _ = self.wind_arrays(dt)
        return start_streams(self.seed, np.asarray(streams, dtype=np.int64), gust_std, len(freq))

    def noise_array(self) -> np.ndarray:
        """Standard deviation per state column (12,)."""
        n = self.sensor_noise
        return np.repeat([n.position, n.velocity, n.attitude, n.rate], 3).astype(np.float64)


@kernel(inline=True)
def _mix(z):
    """SplitMix64 finaliser: a bijective 64-bit hash."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@kernel(inline=True)
def stream_key(seed, stream):
    return _mix(_mix(np.uint64(seed)) ^ (np.uint64(stream) * np.uint64(0x9E3779B97F4A7C15)))


@kernel(inline=True)
def uniform(key, step, channel):
    """Uniform in (0, 1), a pure function of its arguments."""
    z = _mix(key ^ _mix(np.uint64(step) * np.uint64(128) + np.uint64(channel)))
    return (np.float64(z >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@kernel(inline=True)
def normal(key, step, channel):
    """Standard normal (Box-Muller on two counter-based uniforms)."""
    u1 = uniform(key, step, 2 * channel)
    u2 = uniform(key, step, 2 * channel + 1)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


@kernel(inline=True)
def initial_gust(key, gust_std, gust):
    """Start each gust channel in its stationary distribution."""
    for c in range(N_CHANNELS):
        gust[c] = gust_std[c] * normal(key, _SETUP_STEP, c) if gust_std[c] > 0.0 else 0.0


@kernel(inline=True)
def wind_at(key, step, dt, mean, gust_std, decay, bound, sin_freq, sin_amp, phase, gust, out):
    """Wind of one vehicle at ``step``; advances its gust state ``gust`` (6,) in place.

    ``phase`` (K, 6) holds the vehicle's sinusoid phases, drawn once by :func:`start_streams`.
    """
    t = step * dt
    drive = np.sqrt(1.0 - decay * decay)
    for c in range(N_CHANNELS):
        v = mean[c] + gust[c]
        for k in range(sin_freq.shape[0]):
            if sin_amp[k, c] > 0.0:
                v += sin_amp[k, c] * np.sin(2.0 * np.pi * sin_freq[k] * t + phase[k, c])
        out[c] = min(max(v, -bound[c]), bound[c])
        if gust_std[c] > 0.0:
            gust[c] = decay * gust[c] + drive * gust_std[c] * normal(key, step, c)


@kernel(inline=True)
def measure(key, step, state, noise_std, out):
    """What the controller sees: ``state`` (12,) plus seeded sensor noise."""
    for j in range(12):
        out[j] = state[j]
        if noise_std[j] > 0.0:
            out[j] += noise_std[j] * normal(key, step, _SENSOR_CHANNEL + j)


@kernel
def _wind_series(steps, dt, keys, gust, phase, mean, gust_std, decay, bound, sin_freq, sin_amp):
    out = np.empty((steps, keys.shape[0], N_CHANNELS))
    for i in range(keys.shape[0]):
        for t in range(steps):
            wind_at(keys[i], t, dt, mean, gust_std, decay, bound, sin_freq, sin_amp, phase[i], gust[i], out[t, i])
    return out


def wind_series(disturbances: Disturbances, streams, steps: int, dt: float) -> np.ndarray:
    """(steps, N, 6) wind that vehicles with these streams meet from step 0: for plots and checks."""
    keys, gust, phase = disturbances.start(streams, dt)
    return _wind_series(steps, dt, keys, gust, phase, *disturbances.wind_arrays(dt))


@kernel
def start_streams(seed, streams, gust_std, n_sinusoids):
    """Per-vehicle random keys, initial gust states and sinusoid phases."""
    n = streams.shape[0]
    keys = np.empty(n, dtype=np.uint64)
    gust = np.empty((n, N_CHANNELS))
    phase = np.empty((n, n_sinusoids, N_CHANNELS))
    for i in range(n):
        keys[i] = stream_key(seed, streams[i])
        initial_gust(keys[i], gust_std, gust[i])
        for k in range(n_sinusoids):
            for c in range(N_CHANNELS):
                phase[i, k, c] = 2.0 * np.pi * uniform(keys[i], _SETUP_STEP, 16 + k * N_CHANNELS + c)
    return keys, gust, phase
