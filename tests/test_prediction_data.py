"""Data generation, features and the normaliser."""

import numpy as np
import pytest

from gcs.core.settings import GUSTY_WIND
from gcs.prediction.datagen import FlightData, FlightDataError, generate
from gcs.prediction.features import MinMax, from_layout, inputs_and_targets, to_layout, wrap
from gcs.prediction.references import V_MAX, planner_like
from gcs.vehicle.disturbance import Disturbances

WIND = Disturbances.load(GUSTY_WIND)


def test_datagen_is_seed_reproducible_and_seeds_differ(types, tmp_path):
    a = generate(types["quad_a"], 4, 2.0, seed=11, disturbances=WIND, progress=False)
    b = generate(types["quad_a"], 4, 2.0, seed=11, disturbances=WIND, progress=False)
    c = generate(types["quad_a"], 4, 2.0, seed=12, disturbances=WIND, progress=False)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.throttle, b.throttle)
    assert not np.array_equal(a.state, c.state)
    loaded = FlightData.load(a.save(tmp_path / "a.npz"))
    assert np.array_equal(loaded.state, a.state) and loaded.vehicle_type == "quad_a"
    assert loaded.meta["seed"] == 11 and loaded.meta["wind_level"] == [0.0, 0.0, 0.25, 0.25]


def test_datagen_records_what_the_issue_asks(types):
    data = generate(types["quad_b"], 3, 3.0, seed=1, disturbances=WIND, progress=False)
    assert data.state.shape == (3, 3000, 12) and data.throttle.shape == (3, 3000, 4)
    assert data.ref_position.shape == (3, 3000, 3) and data.ref_yaw.shape == (3, 3000)
    assert np.isfinite(data.state).all()
    assert data.throttle.min() >= 0.0 and data.throttle.max() <= 1.0
    # the flight follows its reference: within a few metres even through 10 m/s speed jumps
    assert np.linalg.norm(data.state[..., :3] - data.ref_position, axis=-1).max() < 10.0


@pytest.mark.slow
def test_references_cover_hover_to_full_speed_climbs_turns_and_stops():
    refs = planner_like(200, 40.0, 1e-3, seed=3)
    speed = np.linalg.norm(refs.velocity, axis=-1)
    assert speed.max() == pytest.approx(V_MAX, abs=0.05)
    assert (speed == 0).mean() > 0.05  # stops and hovering
    assert (speed > 8).mean() > 0.1  # fast legs
    assert np.abs(refs.velocity[..., 2]).max() > 4  # climbs and descents
    heading_rate = np.diff(np.unwrap(np.arctan2(refs.velocity[..., 1], refs.velocity[..., 0]), axis=1), axis=1) / 1e-3
    moving = speed[:, 1:] > 1
    assert np.abs(heading_rate[moving]).max() > 1.0  # turns
    assert np.allclose(refs.position[:, 0], 0)


def test_corrupt_or_foreign_data_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FlightDataError, match="cannot read flight data"):
        FlightData.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, meta=np.array('{"format": "something else"}'))
    with pytest.raises(FlightDataError, match="not flight data"):
        FlightData.load(other)


def test_layout_and_normaliser_round_trip():
    rng = np.random.default_rng(0)
    state = rng.normal(size=(5, 7, 12))
    assert np.array_equal(from_layout(to_layout(state)), state)
    scaler = MinMax.fit(state)
    scaled = scaler.apply(state)
    assert scaled.min() == pytest.approx(0) and scaled.max() == pytest.approx(1)
    assert np.allclose(scaler.invert(scaled), state)
    restored = MinMax.from_dict(scaler.to_dict())
    assert np.allclose(restored.apply(state), scaled)
    constant = MinMax.fit(np.ones((4, 2)))  # a constant feature must not divide by zero
    assert np.isfinite(constant.apply(np.ones((4, 2)))).all()


def test_inputs_and_targets_shapes_and_meaning():
    states = np.zeros((2, 6, 12))
    states[:, :, 0] = np.arange(6) * 0.1  # x moves 0.1 per sample
    states[:, :, 5] = [3.1, -3.1, -3.0, 3.0, 3.1, -3.1]  # yaw across the wrap
    inputs, targets = inputs_and_targets(states)
    assert inputs.shape == (2, 5, 12) and targets.shape == (2, 4, 12)
    assert np.allclose(inputs[..., 0], 0.1) and np.allclose(targets[..., 0], 0.1)
    assert np.abs(targets[..., 5]).max() < 0.3  # wrapped, not 6 rad
    assert np.allclose(wrap(np.array([np.pi + 0.1])), -np.pi + 0.1)
