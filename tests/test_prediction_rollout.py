"""The rollout API: every predictor, batched over vehicles of mixed types."""

import numpy as np
import pytest

from gcs.prediction.datagen import generate
from gcs.prediction.predictors import (
    MassPointPredictor,
    NetworkPredictor,
    PhysicsPredictor,
    load_predictor,
)
from gcs.prediction.training import TrainingSettings, train
from gcs.vehicle.simulation import Fleet

HORIZON_MS = 300


@pytest.fixture(scope="module")
def tiny_models(types, tmp_path_factory):
    """One quickly trained model per paper type (accuracy is not the point here)."""
    folder = tmp_path_factory.mktemp("models")
    for k, name in enumerate(("quad_a", "quad_b")):
        data = generate(types[name], 2, 3.0, seed=20 + k, progress=False)
        model = train("cnn_lstm_stream", data, types[name], TrainingSettings(epochs=1, sequences_per_epoch=64),
                      progress=False, log=lambda s: None)
        model.save(folder / f"{name}_cnn_lstm_stream.pt")
    return folder


def _case(mixed, history_length, seed=0):
    """Histories of vehicles hovering with small offsets, references towards different goals."""
    rng = np.random.default_rng(seed)
    n = len(mixed)
    history = np.repeat(Fleet.hovering_at(rng.normal(0, 5, (n, 3)))[:, None], history_length, axis=1)
    history[:, :, 3:6] += rng.normal(0, 0.5, (n, 1, 3))  # moving a little
    goal = history[:, -1, :3] + rng.normal(0, 3, (n, 3))
    ref = np.repeat(goal[:, None], HORIZON_MS, axis=1)
    return history, ref


def test_physics_predictor_reproduces_the_simulator_exactly(mixed):
    history, ref = _case(mixed, 1)
    predicted = PhysicsPredictor(step=0.01).rollout(history, mixed, ref)
    fleet = Fleet(mixed, history[:, -1])
    fleet.run(ref[:, :100].swapaxes(0, 1))
    assert np.array_equal(predicted[:, 9], fleet.state)  # after 100 ms
    fleet.run(ref[:, 100:].swapaxes(0, 1))
    assert np.array_equal(predicted[:, -1], fleet.state)
    assert predicted.shape == (4, HORIZON_MS // 10, 12)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["physics", "mass_point", "cnn_lstm_stream"])
def test_batched_rollout_equals_per_vehicle_rollouts(name, mixed, tiny_models):
    predictor = load_predictor(name, mixed, tiny_models)
    history, ref = _case(mixed * 2, predictor.history_length)
    together = predictor.rollout(history, mixed * 2, ref)
    for k, vehicle_type in enumerate(mixed * 2):
        alone = predictor.rollout(history[k:k + 1], [vehicle_type], ref[k:k + 1])
        # one vehicle or eight in a batch: same arithmetic up to float32 GEMM blocking in torch
        assert np.allclose(alone[0], together[k], rtol=0, atol=1e-5)


def test_network_predictor_groups_types_and_refuses_a_type_it_has_no_model_for(types, mixed, tiny_models):
    predictor = load_predictor("cnn_lstm_stream", mixed, tiny_models)
    assert isinstance(predictor, NetworkPredictor) and set(predictor.models) == {"quad_a", "quad_b"}
    only_a = NetworkPredictor({"quad_a": predictor.models["quad_a"]})
    history, ref = _case(mixed, predictor.history_length)
    with pytest.raises(ValueError, match="no cnn_lstm_stream model for vehicle type 'quad_b'"):
        only_a.rollout(history, mixed, ref)


def test_mass_point_keeps_the_paper_limits(mixed):
    history, ref = _case(mixed, 1, seed=3)
    ref = np.repeat(ref[:, :1], 3000, axis=1) + np.array([200.0, -150.0, 80.0])  # far: 3 s reach 10 m/s at 5 m/s^2
    out = MassPointPredictor(step=0.001).rollout(history, mixed, ref)
    v = out[..., 3:6]
    a = np.diff(v, axis=1) / 1e-3
    assert np.abs(v).max() <= 10.0 + 1e-9 and np.abs(v).max() > 9.9
    assert np.abs(a).max() <= 5.0 + 1e-6


def test_rollout_input_errors_are_clear(mixed):
    predictor = PhysicsPredictor()
    history, ref = _case(mixed, 1)
    with pytest.raises(ValueError, match="history must be"):
        predictor.rollout(history[:, :, :6], mixed, ref)
    with pytest.raises(ValueError, match="ref_pos must be"):
        predictor.rollout(history, mixed, ref[:2])
    with pytest.raises(ValueError, match="multiple of the step"):
        predictor.rollout(history, mixed, ref[:, :105])
    with pytest.raises(ValueError, match="unknown predictor 'kalman'"):
        load_predictor("kalman", mixed)
