"""`gcs datagen`, `gcs train` and `gcs evaluate-predictors` end to end, on tiny sizes."""

import json

import numpy as np
import pytest

from gcs.cli import main
from gcs.prediction.datagen import FlightData
from gcs.prediction.modelfile import load_model


@pytest.mark.slow
def test_datagen_train_evaluate(tmp_path, types, capsys):
    data = tmp_path / "quad_a.npz"
    assert main(["datagen", "--vehicle-type", "quad_a", "--trajectories", "4", "--duration", "12",
                 "--seed", "3", "--out", str(data)]) == 0
    assert FlightData.load(data).state.shape == (4, 12000, 12)
    test = tmp_path / "test_a.npz"
    assert main(["datagen", "--vehicle-type", "quad_a", "--trajectories", "2", "--duration", "12",
                 "--seed", "99", "--dither", "0", "--out", str(test)]) == 0

    model = tmp_path / "models" / "quad_a_fc.pt"
    assert main(["train", "--model", "fc", "--data", str(data), "--epochs", "2", "--samples-per-epoch", "2000",
                 "--out", str(model)]) == 0
    assert "wrote" in capsys.readouterr().out
    trained = load_model(model, types["quad_a"])
    assert trained.training["epochs_run"] == 2 and trained.training["settings"]["batch"] == 64

    out_json, out_png = tmp_path / "eval.json", tmp_path / "eval.png"
    assert main(["evaluate-predictors", "--vehicle-types", "quad_a", "--predictors", "physics", "fc",
                 "--data", str(test), "--rollouts", "4", "--models-dir", str(model.parent),
                 "--json", str(out_json), "--plot", str(out_png)]) == 0
    printed = capsys.readouterr().out
    assert "Table 5" in printed and "physics" in printed
    result = json.loads(out_json.read_text())["quad_a"]
    assert set(result) == {"physics", "fc"}
    assert set(result["fc"]["steps"]) == {"1", "5", "10", "50", "100"}
    # the physics predictor is the simulator in calm air; the test flights have no dither
    assert result["physics"]["closed_loop"]["rollouts"] == 4
    assert np.isfinite(result["fc"]["closed_loop"]["mae_m"])
    assert out_png.stat().st_size > 10_000


def test_cli_errors_name_the_problem(tmp_path, capsys):
    assert main(["datagen", "--vehicle-type", "quad_z", "--out", str(tmp_path / "x.npz")]) == 2
    assert "unknown vehicle type(s) quad_z" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_text("garbage")
    assert main(["train", "--model", "fc", "--data", str(bad)]) == 2
    assert "cannot read flight data" in capsys.readouterr().err
    assert main(["evaluate-predictors", "--vehicle-types", "quad_a", "--predictors", "fc",
                 "--models-dir", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
