"""Batching and seeding: a vehicle flies the same alone or in any batch, chunked any way."""

import numpy as np
import pytest

from gcs.vehicle.disturbance import Disturbances, wind_series
from gcs.vehicle.simulation import Fleet
from tests.conftest import hold

NOISY_WIND = Disturbances.model_validate({
    "seed": 5,
    "wind": {"mean": [0.5, 0, 0, 0, 0, 0], "gust_std": [0.8, 0.8, 0.4, 0.01, 0.01, 0.005],
             "sinusoids": [{"frequency": 0.5, "amplitude": [0.3, 0.2, 0.1, 0.0, 0.0, 0.0]}],
             "gust_time_constant": 0.5, "bound": [2.0, 2.0, 1.0, 0.03, 0.03, 0.01]},
    "sensor_noise": {"position": 0.01, "velocity": 0.02, "attitude": 0.002, "rate": 0.01},
})
START = np.array([[0, 0, 0], [3, 0, 0], [0, 3, 0], [3, 3, 0]], float)
GOAL = START + np.array([4.0, -3.0, 2.0])


def _fly(types, streams, steps=3000, chunks=1, disturbances=NOISY_WIND):
    fleet = Fleet(types, Fleet.hovering_at(START[streams]), disturbances, streams=streams)
    ref = hold(GOAL[streams], steps)
    parts = [fleet.run(r) for r in np.array_split(ref, chunks)]
    return np.concatenate([p.state for p in parts]), np.concatenate([p.throttle for p in parts])


def test_batch_equals_single_runs_bit_for_bit(mixed):
    """With wind and sensor noise on: each vehicle's random stream follows the vehicle."""
    state, throttle = _fly(mixed, [0, 1, 2, 3])
    for k in range(4):
        s, u = _fly([mixed[k]], [k])
        np.testing.assert_array_equal(state[:, k : k + 1], s)
        np.testing.assert_array_equal(throttle[:, k : k + 1], u)


def test_chunking_does_not_change_the_flight(mixed):
    whole, _ = _fly(mixed, [0, 1, 2, 3], chunks=1)
    cut, _ = _fly(mixed, [0, 1, 2, 3], chunks=7)
    np.testing.assert_array_equal(whole, cut)


def test_same_seed_reproduces_other_seed_differs(mixed):
    a, _ = _fly(mixed, [0, 1, 2, 3])
    b, _ = _fly(mixed, [0, 1, 2, 3])
    np.testing.assert_array_equal(a, b)
    c, _ = _fly(mixed, [0, 1, 2, 3], disturbances=NOISY_WIND.model_copy(update={"seed": 6}))
    assert np.abs(a - c).max() > 1e-3  # a different wind moved the vehicles differently


def test_wind_is_bounded_time_varying_and_has_its_statistics():
    steps = 200_000  # 200 s: 400 gust time constants, so sample statistics are within ~5 %
    calm_bound = NOISY_WIND.model_copy(update={"wind": NOISY_WIND.wind.model_copy(
        update={"bound": [1e9] * 6, "sinusoids": []})})
    w = wind_series(calm_bound, [0, 1], steps, 1e-3)
    np.testing.assert_allclose(w.mean(axis=0)[:, 0], 0.5, atol=0.15)
    np.testing.assert_allclose(w.std(axis=0)[:, :3], np.broadcast_to([0.8, 0.8, 0.4], (2, 3)), rtol=0.1)
    lag = round(0.5 / 1e-3)  # Gauss-Markov: correlation exp(-1) one time constant apart
    x = w[:, 0, 1] - w[:, 0, 1].mean()
    assert np.corrcoef(x[:-lag], x[lag:])[0, 1] == pytest.approx(np.exp(-1), abs=0.1)
    assert np.abs(w[:, 0] - w[:, 1]).max() > 0.5  # independent streams per vehicle
    bounded = wind_series(NOISY_WIND, [0, 1, 2], 50_000, 1e-3)
    assert np.all(np.abs(bounded) <= np.array(NOISY_WIND.wind.bound) + 1e-12)
    assert np.abs(bounded[:, :, 0]).max() == pytest.approx(2.0)  # the bound does bite


def test_disturbance_file_errors_name_the_field(tmp_path):
    path = tmp_path / "wind.yaml"
    path.write_text("wind:\n  mean: [9, 0, 0, 0, 0, 0]\n  bound: [1, 1, 1, 1, 1, 1]\n")
    with pytest.raises(ValueError, match=r"wind\.yaml.*wind\.mean\[0\] = 9"):
        Disturbances.load(path)
    path.write_text("wind:\n  gust_std: [1, 1, 1]\n")
    with pytest.raises(ValueError, match=r"wind\.gust_std"):
        Disturbances.load(path)


def test_step_kernels_compose_to_the_fleet_simulation(mixed):
    """control() then integrate(), one step at a time, is exactly what Fleet.run does (calm air)."""
    from gcs.vehicle.controller import control
    from gcs.vehicle.dynamics import integrate

    steps = 300
    fleet = Fleet(mixed, Fleet.hovering_at(START))
    recorded = fleet.run(hold(GOAL, steps))
    twin = Fleet(mixed, Fleet.hovering_at(START))
    c, zeros = twin.controller, np.zeros((4, 3))
    for t in range(steps):
        np.testing.assert_array_equal(twin.state, recorded.state[t])
        sigma = control(twin.state, GOAL, zeros, zeros, np.zeros(4), twin.params, twin.centres,
                        c.observer_rate, c.observer_weights, c.command_filter, c.applied_speed, twin.dt)
        np.testing.assert_array_equal(sigma, recorded.throttle[t])
        integrate(twin.state, c.applied_speed, twin.params, zeros, zeros, twin.dt, 1)
