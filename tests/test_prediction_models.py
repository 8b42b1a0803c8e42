"""The networks, their model files and their training."""

import numpy as np
import pytest
import torch

from gcs.core.settings import GUSTY_WIND
from gcs.prediction.datagen import generate
from gcs.prediction.modelfile import ModelFileError, load_model
from gcs.prediction.networks import ARCHITECTURES, StreamingCnnLstm, build
from gcs.prediction.training import Examples, TrainingSettings, draw, gather, train, validation_trajectories
from gcs.vehicle.disturbance import Disturbances

WINDOW = 10


@pytest.fixture(scope="module")
def tiny_data(types):
    return generate(types["quad_a"], 3, 4.0, seed=5, disturbances=Disturbances.load(GUSTY_WIND), progress=False)


@pytest.fixture(scope="module")
def calm_data(types):
    """Calm air, no dither: every target is a function of the inputs, so a network can fit it."""
    return generate(types["quad_a"], 3, 4.0, seed=5, dither=0.0, progress=False)


@pytest.mark.parametrize("architecture", list(ARCHITECTURES))
def test_shapes_and_stepping_match_the_window_call(architecture):
    torch.manual_seed(0)
    net = build(architecture, WINDOW).eval()
    x, sigma = torch.rand(5, WINDOW, 12), torch.rand(5, 4)
    memory = net.start(x[:, :-1])
    y, _ = net.step(memory, x[:, -1], sigma)
    assert y.shape == (5, 12)
    if architecture == "cnn_lstm_stream":
        seq = net(x, sigma[:, None].expand(5, WINDOW, 4))
        assert seq.shape == (5, WINDOW, 12)
        assert torch.allclose(seq[:, -1], y, atol=1e-6)
    else:
        assert torch.allclose(net(x, sigma), y, atol=1e-6)


def test_streaming_model_steps_equal_its_sequence_pass():
    """Causal convolutions and carried LSTM state: step-by-step == one pass over the sequence."""
    torch.manual_seed(1)
    net = StreamingCnnLstm(WINDOW).eval()
    x, sigma = torch.rand(3, 25, 12), torch.rand(3, 25, 4)
    whole = net(x, sigma)
    memory = net.start(x[:, :WINDOW - 1])
    for k in range(WINDOW - 1, 25):
        y, memory = net.step(memory, x[:, k], sigma[:, k])
        assert torch.allclose(y, whole[:, k], atol=1e-5)


def test_unknown_architecture_is_named():
    with pytest.raises(ValueError, match="unknown model 'gru'"):
        build("gru", WINDOW)


@pytest.mark.slow
@pytest.mark.parametrize("architecture", ["fc", "cnn_lstm_stream"])
def test_tiny_model_overfits_tiny_data(architecture, calm_data, types):
    """The loss on the training examples falls by at least 100x within seconds."""
    settings = TrainingSettings(epochs=60, samples_per_epoch=2000, sequences_per_epoch=200, batch=64, patience=60,
                                seed=0, lr=3e-3)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    model = train(architecture, calm_data, types["quad_a"], settings, progress=False, log=lambda s: None)
    sequence = architecture == "cnn_lstm_stream"
    length = WINDOW + (29 if sequence else 0) + 2
    seen = calm_data.subset(~validation_trajectories(calm_data.trajectories))
    states, throttle = gather(seen, *draw(seen, rng, 200, 10, length), 10, length)
    examples = Examples(model, types["quad_a"], states, throttle, sequence)
    with torch.no_grad():
        trained = examples.loss(model.network).item()
        untrained = examples.loss(build(architecture, WINDOW).eval()).item()
    assert trained < untrained / 100


def test_model_file_round_trip_and_clear_errors(tiny_data, types, tmp_path):
    settings = TrainingSettings(epochs=1, samples_per_epoch=500)
    model = train("fc", tiny_data, types["quad_a"], settings, progress=False, log=lambda s: None)
    path = model.save(tmp_path / "quad_a_fc.pt")
    loaded = load_model(path, types["quad_a"])
    assert loaded.step == 0.01 and loaded.window == WINDOW and loaded.vehicle_type == "quad_a" and loaded.residual
    assert loaded.training["epochs_run"] == 1 and "pose_range" in loaded.training
    x, sigma = torch.rand(2, WINDOW, 12), torch.rand(2, 4)
    assert torch.equal(loaded.network(x, sigma), model.network(x, sigma))

    with pytest.raises(ModelFileError, match="trained for vehicle type 'quad_a', not 'quad_b'"):
        load_model(path, types["quad_b"])
    changed = types["quad_a"].model_copy(update={"airframe": types["quad_a"].airframe.model_copy(
        update={"mass": 1.1})})
    with pytest.raises(ModelFileError, match="earlier version of vehicle type 'quad_a'"):
        load_model(path, changed)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ModelFileError, match="not a readable model file"):
        load_model(corrupt)
    with pytest.raises(ModelFileError, match="does not exist"):
        load_model(tmp_path / "missing.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="not a predictor model"):
        load_model(tmp_path / "other.pt")


def test_training_refuses_data_of_another_type(tiny_data, types):
    with pytest.raises(ValueError, match="flights of 'quad_a', not 'quad_b'"):
        train("fc", tiny_data, types["quad_b"], TrainingSettings(epochs=1), progress=False)
